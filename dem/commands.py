"""CLI sub-commands of the engine: demo, verify, bench."""
from __future__ import annotations

import json
import math
import sys
import time
from contextlib import contextmanager
from pathlib import Path


def register(sub):
    p = sub.add_parser("demo", help="a short settling run; writes HDF5 + XDMF (open the .xdmf in ParaView)")
    p.add_argument("--out", default="runs/demo", help="output folder (default runs/demo)")
    p.add_argument("--particles", type=int, default=1000,
                   help="substrate particles to settle, an integer in [10, 200000] (default 1000)")
    p.add_argument("--sim-time-s", type=float, default=0.1,
                   help="simulated time, in (0, 2] s (default 0.1)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the particle insertion (default 0)")
    p.add_argument("--threads", type=int, default=1, help="Numba threads (default 1)")
    p.set_defaults(func=_demo)

    p = sub.add_parser("verify", help="analytic verification suite (Chung & Ooi 2011 and more)")
    p.add_argument("--json", action="store_true", help="print the JSON array of results")
    p.set_defaults(func=_verify)

    p = sub.add_parser("bench", help="the 'settle' benchmark on an anchor state file")
    p.add_argument("--state", required=False, help="state file, e.g. ../shared/anchors/bed100ms_10000.txt")
    p.add_argument("--steps", type=int, default=None,
                   help="timed steps (default 20000; with --compare-liggghts: 20000 for the 10k states, "
                        "5000 for the 40k states)")
    p.add_argument("--warmup", type=int, default=1000,
                   help="untimed steps first, the compilation included (default 1000)")
    p.add_argument("--threads", type=int, default=1, help="Numba threads (default 1)")
    p.add_argument("--pair-pass", choices=("auto", "general"), default="auto",
                   help="general: the contact-by-contact pair pass even where a batched pass (Hertz-Mindlin "
                        "or JKR) applies (to compare the two)")
    p.add_argument("--surface-energy", type=float, default=0.0,
                   help="JKR surface energy [J/m2] of both pairs of the deck (default 0: the anchor deck, "
                        "no cohesion), to time the cohesive contact law of calibration and pressing runs")
    p.add_argument("--tile", type=int, default=1,
                   help="run the state repeated K x K times side by side (e.g. the 40k bed with --tile 5: "
                        "1,000,000 particles), for the cost per particle-step at large N")
    p.add_argument("--json", action="store_true", help="print the JSON result")
    p.add_argument("--compare-liggghts", action="store_true",
                   help="also run LIGGGHTS on the same states (1 and 2 cores) and print the side-by-side table")
    p.add_argument("--states", nargs="*", help="with --compare-liggghts: state files (default: the 4 anchors)")
    p.add_argument("--repeats", type=int, default=None,
                   help="with --compare-liggghts: alternating runs per engine (default 1); rows give the medians; "
                        "with --scaling: rounds (default 5)")
    p.add_argument("--scaling", action="store_true",
                   help="cost per particle-step against size: the 10k and 40k beds and the 40k bed tiled 5 x 5 "
                        "(1,000,000 particles), or the --states given (STATE or STATE:TILE), built in one process "
                        "and run in alternation (--repeats rounds); prints each size's cost relative to the first")
    p.add_argument("--particle-steps", type=float, default=5e7,
                   help="with --scaling: particle-steps per timed run (default 5e7)")
    p.set_defaults(func=_bench)


def _demo(args):
    from .demo import run_settle
    out = Path(args.out) / "settle.h5"
    print(f"settling {args.particles} substrate particles for {args.sim_time_s} s ...", file=sys.stderr)
    with progress_bar() as bar:
        s = run_settle(out, n_particles=args.particles, sim_time_s=args.sim_time_s, seed=args.seed,
                       threads=args.threads, progress=bar)
    print(json.dumps(s, indent=2))
    print(f"wrote {s['h5']} and {s['xdmf']} (open the .xdmf in ParaView)", file=sys.stderr)
    return 0


#: Seconds between two redraws of a progress bar: at most 4 a second.
REFRESH_S = 0.25
#: How long the first run's compilation takes, as the notice says it.
COMPILE_TIME = "a few minutes"


def kernels_cached() -> bool:
    """Whether Numba's cache already holds the compiled kernels.

    The rule: the cache index of ``dem.engine.kernel.compute_forces`` (the force pass every run
    uses; the cache is kept per digest of dem's sources, see :mod:`dem`) loads, fresh, with at
    least one compiled signature; the other kernels of a first run are compiled alongside it.
    Anything unexpected counts as not cached.
    """
    try:
        from .engine.kernel import compute_forces
        return bool(compute_forces._cache._cache_file._load_index())
    except Exception:
        return False


def compile_notice() -> None:
    """One line on stderr before a run's bar when the kernels are not compiled yet
    (:func:`kernels_cached`). Not measured on a cold cache here: the issue's trial saw a bar at
    0 % for over two minutes, hence "a few minutes"."""
    if not kernels_cached():
        print(f"compiling kernels (first run only, {COMPILE_TIME})", file=sys.stderr, flush=True)


@contextmanager
def progress_bar(notice: bool = True):
    """``update(fraction, stage)`` drawing a tqdm bar on stderr at most every REFRESH_S s
    (None without tqdm), after :func:`compile_notice` unless ``notice`` is False. On leaving,
    by an error too, the bar's line is cleared: what is printed next starts on a clean line."""
    if notice:
        compile_notice()
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        yield None
        return
    bar = tqdm(total=100, unit="%", file=sys.stderr, leave=False, mininterval=REFRESH_S)
    last = -math.inf

    def update(frac, stage):
        nonlocal last
        bar.set_description(stage, refresh=False)
        bar.n = int(100 * frac)
        now = time.monotonic()
        if now - last >= REFRESH_S:
            last = now
            bar.refresh()
    try:
        yield update
    finally:
        bar.close()


def _verify(args):
    from .verify import main_json, run_verification
    if args.json:
        return main_json()
    rows = run_verification()
    for r in rows:
        print(f"{'PASS' if r['pass'] else 'FAIL'}  {r['test']:<40} {r['quantity']:<32} expected {r['expected']:.6g} "
              f"got {r['got']:.6g} (rel {r['rel_error']:.2e}, tol {r['tolerance']:.1e})")
    return 0 if all(r["pass"] for r in rows) else 1


def _anchors() -> Path:
    anchors = Path("../shared/anchors")                # beside the checkout, as the README says
    if not anchors.is_dir():                           # else beside the installed package's checkout
        anchors = Path(__file__).resolve().parents[2] / "shared" / "anchors"
    return anchors


def _size(spec: str):
    """STATE or STATE:TILE of ``--scaling --states``."""
    path, _, tile = spec.rpartition(":") if ":" in spec else (spec, "", "1")
    try:
        k = int(tile)
    except ValueError:
        raise ValueError(f"--states: tile {tile!r} of {spec!r} must be an integer >= 1") from None
    if k < 1:
        raise ValueError(f"--states: tile {k} of {spec!r} must be an integer >= 1")
    return path, k


def _require_files(paths):
    missing = [p for p in paths if not Path(p).is_file()]
    if missing:
        raise FileNotFoundError(f"--states: no such state file {missing[0]} (give the anchor states' paths)")


def _bench(args):
    from . import bench
    if args.scaling:
        a = _anchors()
        sizes = ([_size(s) for s in args.states] if args.states else
                 [(str(a / "bed100ms_10000.txt"), 1), (str(a / "bed100ms_40000.txt"), 1),
                  (str(a / "bed100ms_40000.txt"), 5)])
        _require_files([p for p, _ in sizes])
        out = bench.scaling(sizes, threads=args.threads, repeats=args.repeats or 5,
                            particle_steps=args.particle_steps, warmup=min(args.warmup, 200),
                            progress=lambda line: print(line, file=sys.stderr, flush=True))
        print(bench.dumps(out) if args.json else "\n".join(
            f"{r['particles']:>9} particles: median {r['median_ns']:.1f} ns per particle-step, "
            f"{r['cost_ratio']:.2f}x the first (rounds: {', '.join(f'{x:.2f}' for x in r['paired_ratios'])})"
            for r in out["sizes"]))
        return 0
    if args.compare_liggghts:
        anchors = _anchors()
        states = args.states or [str(anchors / f) for f in
                                 ("bed100ms_10000.txt", "bed100ms_40000.txt", "init_10000.txt", "init_40000.txt")]
        _require_files(states)
        steps_for = (lambda s: args.steps) if args.steps else bench.default_compare_steps
        rows = bench.compare(states, steps_for, repeats=args.repeats or 1,
                             progress=lambda line: print(line, file=sys.stderr, flush=True))
        print(bench.dumps(rows) if args.json else bench.markdown_table(rows))
        return 0
    if not args.state:
        raise ValueError("--state is required (or use --compare-liggghts)")
    r = bench.run_bench(args.state, args.steps or 20000, threads=args.threads, warmup=args.warmup,
                        pair_pass=args.pair_pass, tile=args.tile, surface_energy=args.surface_energy)
    print(json.dumps(r, indent=2) if args.json else
          f"{r['particles']} particles, {r['steps']} steps, {r['threads']} thread(s): "
          f"{r['particle_steps_per_s'] / 1e6:.2f} M particle-steps/s, bed height {r['bed_height_m'] * 1e3:.3f} mm "
          f"({r['pair_pass']} pair pass)")
    return 0
