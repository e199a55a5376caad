"""CLI sub-commands of the virtual experiments (Xia et al. 2025, Agronomy 15:971):
``aor``, ``press``, ``press-grid`` and ``measure``.

The options of an experiment's inputs are generated from its spec model in :mod:`dem.specs`
(``AorSpec``, ``PressSpec``, ``PressGridSpec``), the same models ``dibble submit`` and the
service's jobs use, so a direct run and a job take the same fields with the same ranges; the
options of a run on this machine (``--threads``, ``--out``, ``--json``, ...) are added here.

Bad input raises ValueError with one line naming the field and its allowed range; the
``dibble`` entry point prints it and exits with status 2.
"""
from __future__ import annotations

import json
from contextlib import nullcontext
from pathlib import Path

from ..specs import AorSpec, PressGridSpec, PressSpec, add_spec_options, spec_from_args
from .fidelity import PRESETS, costs_text


def fidelity_help(default="standard", presets=None):
    """--fidelity help: the presets and what one run of each costs (their ``cost`` field)."""
    presets = list(presets or PRESETS)
    return f"one of {', '.join(presets)} (default {default}). {costs_text(presets)}".replace("%", "%%")


def _run_options(p, out_default, out_help):
    """The options of a run on this machine, beside the spec's fields."""
    p.add_argument("--threads", type=int, default=1, help="Numba threads (default 1)")
    p.add_argument("--out", default=out_default, help=f"{out_help} (default {out_default})")
    p.add_argument("--json", action="store_true", help="print the JSON result")


def _params(args, spec):
    """The run's params: as given (a set name or the JSON file's path, which names the set
    after the file), after the spec has validated them."""
    return getattr(args, "params", spec.params)


def _result_help(name):
    return ("result file, a name ending in .h5 (any other name is refused), or an existing folder, "
            f"in which the result is written as {name}; the .xdmf and PNGs go beside it")


def register(sub):
    p = sub.add_parser("aor", help="angle of repose by the funnel method (HDF5 + XDMF + PNG)")
    add_spec_options(p, AorSpec)
    p.add_argument("--checkpoint-dir", default=None,
                   help="keep a checkpoint here (every minute of wall time) and resume from it if one is "
                        "there: a long run (the paper preset, ~8-11 h) goes on where it stopped")
    _run_options(p, "runs/aor.h5", _result_help("aor.h5"))
    p.set_defaults(func=_aor)

    p = sub.add_parser("press", help="press one hole in the plug-tray cell (HDF5 + XDMF + PNGs)")
    add_spec_options(p, PressSpec)
    p.add_argument("--head-angle-deg", type=float, default=100.0, help="cone included angle (default 100)")
    p.add_argument("--head-stl", default=None, help="STL file of the head (metres), tip down")
    p.add_argument("--cache-dir", default=None, help="where settled beds are kept (default ~/.cache/dibble)")
    _run_options(p, "runs/press.h5", _result_help("press_d<depth>_v<speed>.h5, e.g. press_d10_v6.h5"))
    p.set_defaults(func=_press)

    p = sub.add_parser("press-grid", help="the speed x depth grid of Table 2 with two-way ANOVA")
    add_spec_options(p, PressGridSpec)
    p.add_argument("--cache-dir", default=None, help="where settled beds are kept (default ~/.cache/dibble)")
    _run_options(p, "runs/press_grid", "output folder: one press_d<depth>_v<speed>.h5 per run, the profile "
                 "PNG and press_grid.json")
    p.set_defaults(func=_press_grid)

    p = sub.add_parser("measure", help="re-measure a result file (aor or press) without re-simulating")
    p.add_argument("h5", help="result file written by dibble aor / press")
    p.add_argument("--png", default=None, help="PNG to write (default <file>.remeasured.png)")
    p.add_argument("--json", action="store_true", help="print the JSON result")
    p.set_defaults(func=_measure)


def _check_out(args, folder_name):
    """Check --out before any work (see :func:`dem.io.check_result_path`); the result path."""
    from ..io import check_result_path
    args.out = str(check_result_path(args.out, "--out", folder_name))
    return args.out


def _emit(result, as_json, what):
    if as_json:
        print(json.dumps(result, indent=2))
    else:
        print(what(result))
    return 0


def _bar(args):
    """The run's progress bar, after the compile notice on a first run; none with --json."""
    from ..commands import progress_bar
    return nullcontext() if args.json else progress_bar()


def _aor(args):
    from .angle_of_repose import run_aor
    from .common import scaled_parameters
    from ..io import check_output_folder
    spec = spec_from_args(AorSpec, args)
    scaled_parameters(_params(args, spec), 1.0)  # a set the engine cannot run is refused now
    _check_out(args, "aor.h5")
    if args.checkpoint_dir is not None:
        check_output_folder(args.checkpoint_dir, "--checkpoint-dir")
        Path(args.checkpoint_dir).mkdir(parents=True, exist_ok=True)
    with _bar(args) as bar:
        r = run_aor(_params(args, spec), spec.fidelity, spec.seed, args.out, progress=bar,
                    threads=args.threads, checkpoint_dir=args.checkpoint_dir)
    return _emit(r, args.json, lambda r: f"angle of repose {r['angle_of_repose_deg']:.2f} deg (mean over 8 views; "
                 f"front view {r['front_view_deg']:.2f}, left {r['left_deg']:.2f}, right {r['right_deg']:.2f}); "
                 f"{r['particles']} particles, "
                 f"{r['sim_time_s']:.3f} s simulated in {r['wall_time_s']:.0f} s; {args.out}, {r['png']}")


def _press(args):
    from .pressing import run_press
    from .common import scaled_parameters
    spec = spec_from_args(PressSpec, args)  # the depth within the preset's cell, too
    scaled_parameters(_params(args, spec), 1.0)
    _check_out(args, f"press_d{spec.depth_mm:g}_v{spec.speed_mm_s:g}.h5")
    with _bar(args) as bar:
        r = run_press(spec.depth_mm, spec.speed_mm_s, _params(args, spec), spec.fidelity, spec.seed, args.out,
                      progress=bar, threads=args.threads, cache_dir=args.cache_dir,
                      head_angle_deg=args.head_angle_deg, head_stl=args.head_stl)
    return _emit(r, args.json, lambda r: f"Z_S {r['mean_depth_mm']:.3f} mm (centre {r['centre_depth_mm']:.3f} mm"
                 + (f", Z_E {r['measured_mean_depth_mm']:.3f} mm, dZ {r['deviation_mm']:+.3f} mm"
                    if r['measured_mean_depth_mm'] is not None else "")
                 + f"); max force {r['max_force_N']:.3g} N; {args.out}, {r['png']}")


def _press_grid(args):
    from ..io import check_output_folder
    from .pressing import run_press_grid
    from .common import scaled_parameters
    spec = spec_from_args(PressGridSpec, args)
    scaled_parameters(_params(args, spec), 1.0)
    check_output_folder(args.out, "--out")
    with _bar(args) as bar:
        r = run_press_grid(_params(args, spec), spec.fidelity, spec.seed, args.out, progress=bar,
                           threads=args.threads, cache_dir=args.cache_dir, depths_mm=spec.depths_mm,
                           speeds_mm_s=spec.speeds_mm_s)

    def text(r):
        lines = [f"{x['depth_mm']:>5g} mm {x['speed_mm_s']:>4g} mm/s  Z_S {x['mean_depth_mm']:.3f} mm"
                 + (f"  Z_E {x['measured_mean_depth_mm']:.3f}  dZ {x['deviation_mm']:+.3f}"
                    if x["measured_mean_depth_mm"] is not None else "") for x in r["results"]]
        if r["anova"]:
            for k, s in r["anova"]["sources"].items():
                if s["p"] is not None:
                    lines.append(f"ANOVA {k}: F = {s['F']:.3g}, p = {s['p']:.3g}")
        lines.append(r["png"])
        return "\n".join(lines)
    return _emit(r, args.json, text)


def _measure(args):
    from ..io import is_complete, read_metadata
    path = Path(args.h5)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such result file")
    try:
        meta = read_metadata(path)
    except OSError:
        raise ValueError(f"{path}: not an HDF5 result file") from None
    if not is_complete(path):
        raise ValueError(f"{path}: result file is incomplete")
    kind = meta.get("kind")
    if kind == "aor":
        from .angle_of_repose import measure_aor_file
        r = measure_aor_file(path, args.png)
    elif kind == "press":
        from .pressing import measure_press_file
        r = measure_press_file(path, args.png)
    else:
        raise ValueError(f"{path}: kind = {kind!r} cannot be measured; allowed kinds: aor, press")
    return _emit(r, args.json, lambda r: json.dumps(r))
