"""``dibble diagnose`` commands.

    dibble diagnose --measured FILE|reference --params NAME|FILE --fidelity F [--effects a,b]
                    [--holdout depth=15] [--simulator dem|surrogate] --out diag.h5 [--json]
    dibble diagnose twin --effect NAME (--strength X | --set PARAM=VALUE ...) --noise-mm S --seed K
                    --fidelity F [--simulator dem|surrogate] [--depths 5,10,15] [--speeds 4,6,8]
                    --out measured.csv
    dibble diagnose validate [--effects ...] [--strengths 0.5,1] [--noise-mm 0.1,0.3] [--seeds 1,2]
                    [--simulator surrogate] --out validation.json
    dibble diagnose remeasure --store DIR

The DEM simulator is the default; ``--simulator surrogate`` uses the reduced-order model of
:mod:`dem.diagnosis.surrogate` (results labelled as such).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from contextlib import contextmanager
from pathlib import Path



def _add_common(p, out_help, required=True):
    from ..experiments.commands import fidelity_help
    p.add_argument("--params", default="xia2025", help="baseline parameter set name or JSON file")
    p.add_argument("--fidelity", default="standard", choices=["quick", "standard", "paper"],
                   help="DEM preset of the presses: " + fidelity_help())
    p.add_argument("--simulator", default="dem", choices=["dem", "surrogate"],
                   help="dem (default) or the reduced-order surrogate hole model")
    p.add_argument("--out", required=required, default=None, help=out_help)
    p.add_argument("--threads", type=int, default=1, help="Numba threads per DEM run (default 1)")
    p.add_argument("--pool-speeds", type=float, default=None, metavar="MM_S",
                   help="simulate every condition at this press speed and use the profile for all speeds "
                        "of its depth (a third of the runs; only where speed does not move the hole)")


def _add_beds(p, extra=""):
    from .null_test import NULL_BEDS_DEFAULT, NULL_BEDS_MAX
    p.add_argument("--beds", type=int, default=1, metavar="K",
                   help=f"average every simulated profile over K beds (seeds seed..seed+K-1; 1 to 16){extra}: "
                        f"bed-to-bed scatter divided by about sqrt(K) at K times the runs")
    p.add_argument("--null-beds", type=int, default=NULL_BEDS_DEFAULT, metavar="B",
                   help=f"beds of the baseline for the bed-replicate null test (0 to {NULL_BEDS_MAX}, default "
                        f"{NULL_BEDS_DEFAULT}, 0 = none): a candidate must fit the data better than it fits "
                        f"the baseline on those beds")


def register(subparsers) -> None:
    from .effects import effect_names
    p = subparsers.add_parser("diagnose", help="sim-to-real gap diagnosis of the pressing test",
                              description="Sim-to-real gap diagnosis of the pressing test: where the gap "
                                          "lies, which candidate effect explains it, how far it shrinks.")
    p.add_argument("--measured", default="reference",
                   help="measured CSV (depth_mm,speed_mm_s,ZE_mm[,profiles]) or 'reference'")
    p.add_argument("--ranges", default=None,
                   help="depth-level centre/end ranges CSV, or 'reference' (default: reference for "
                        "--measured reference)")
    p.add_argument("--effects", default=None, help="comma-separated candidates (default: all)")
    p.add_argument("--holdout", default=None, help="depth=<mm> or speed=<mm/s> (default: each depth in turn)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated beds (default 0)")
    p.add_argument("--heldout-from", default="runs", choices=["runs", "grid"],
                   help="predict held-out conditions by new runs at the fitted values (default) or from "
                        "the candidate's interpolated grid runs (no further runs)")
    p.add_argument("--json", action="store_true", help="print the JSON summary")
    _add_beds(p)
    _add_common(p, "diagnosis HDF5 file (PNGs and a .json are written beside it)", required=False)
    p.set_defaults(func=cmd_diagnose)
    sp = p.add_subparsers(dest="diagnose_command", metavar="{twin,validate,remeasure,list-effects}")
    t = sp.add_parser("twin", help="make a synthetic measured data set with a withheld effect")
    t.add_argument("--effect", required=True, choices=effect_names(), metavar="EFFECT",
                   help="the withheld effect, one of: " + ", ".join(effect_names())
                        + " (`dibble diagnose list-effects` describes them)")
    t.add_argument("--strength", type=float, default=None, help="in [0, 1] along the effect's prior")
    t.add_argument("--set", action="append", default=[], metavar="PARAM=VALUE", help="exact parameter values")
    t.add_argument("--noise-mm", type=float, default=0.1,
                   help="sd of the Gaussian measurement noise added to every profile point, in [0, 5] mm "
                        "(default 0.1)")
    t.add_argument("--seed", type=int, default=0,
                   help="seed of the noise; the twin's beds use 1000 + seed (default 0)")
    t.add_argument("--loaded", action="store_true", help="also write the loaded-phase profile")
    t.add_argument("--depths", default="5,10,15",
                   help="pressing depths [mm] (default: the paper's grid; fidelity quick allows <= 5 mm)")
    t.add_argument("--speeds", default="4,6,8", help="pressing speeds [mm/s] (default: the paper's grid)")
    _add_common(t, "measured CSV to write")
    t.set_defaults(func=cmd_twin)
    v = sp.add_parser("validate", help="blind diagnosis of twins of every candidate and of none")
    v.add_argument("--effects", default=None,
                   help="comma-separated candidates to diagnose and make twins of (default: all of "
                        + ", ".join(effect_names()) + ")")
    v.add_argument("--strengths", default="0.5,1",
                   help="comma-separated twin strengths, each in [0, 1] along the effect's prior (default 0.5,1)")
    v.add_argument("--noise-mm", default="0.1,0.3",
                   help="comma-separated twin noise levels [mm] (default 0.1,0.3)")
    v.add_argument("--seeds", default="1", help="comma-separated twin seeds (default 1)")
    v.add_argument("--holdout", default=None, help="depth=<mm> or speed=<mm/s> (default: each depth in turn)")
    v.add_argument("--heldout-from", default="runs", choices=["runs", "grid"],
                   help="predict held-out conditions by new runs (default) or from the grid runs")
    v.add_argument("--depths", default="5,10,15",
                   help="twin pressing depths [mm] (default: the paper's grid; fidelity quick allows <= 5 mm)")
    v.add_argument("--speeds", default="4,6,8", help="twin pressing speeds [mm/s]")
    v.add_argument("--json", action="store_true", help="print the JSON summary")
    _add_beds(v, " (the twins stay one bed each)")
    _add_common(v, "validation JSON file")
    v.set_defaults(func=cmd_validate)
    rm = sp.add_parser("remeasure", help="carry stored DEM presses over to the current hole measurement "
                                         "(measured again from their HDF5 files, no simulation)")
    rm.add_argument("--store", required=True, help="folder of stored runs (<out stem>_runs/results)")
    rm.set_defaults(func=cmd_remeasure)
    ls = sp.add_parser("list-effects", help="the candidate effects with their parameters and priors")
    ls.set_defaults(func=cmd_list)


def _floats(text, what):
    try:
        return [float(t) for t in str(text).split(",") if t.strip()]
    except ValueError:
        raise ValueError(f"{what} = {text!r}: expected comma-separated numbers") from None


def _simulator(args, work):
    from .simulators import CachedSimulator, make_simulator, wrap_simulator
    if args.simulator == "surrogate":
        sim = CachedSimulator(make_simulator(args.simulator, args.fidelity))
    else:    # DEM runs are kept in <out stem>_runs/results: the same command started again resumes
        sim = CachedSimulator(make_simulator(args.simulator, args.fidelity, work_dir=work, threads=args.threads),
                              store=Path(work) / "results")
    return wrap_simulator(sim, args.pool_speeds)


def _bed_averaged(sim, args):
    """``sim`` averaged over ``--beds`` beds (itself for 1)."""
    from .simulators import wrap_simulator
    return wrap_simulator(sim, beds=getattr(args, "beds", 1))


def _effects(text):
    from .effects import get_effect
    if not text:
        return None
    names = [t.strip() for t in text.split(",") if t.strip()]
    for n in names:
        get_effect(n)
    return names


def _check_dem(sim, effects, params, conditions=None):
    """Effects to run and {effect: reason} skipped.  Named effects the DEM cannot run raise;
    with the default (all effects) they are skipped and listed.  Conditions the DEM preset cannot
    press raise ValueError before anything runs."""
    from .effects import effect_names
    from .simulators import SimulatorUnavailable
    names = effects or effect_names()
    skipped = {}
    if sim.name == "dem" and conditions is not None:
        sim.check_conditions(conditions)
    if sim.name == "dem":
        sim.check("none", params)
        for e in list(names):
            try:
                sim.check(e, params)
            except SimulatorUnavailable as exc:
                if effects:
                    raise
                skipped[e] = str(exc)
    return [e for e in names if e not in skipped], skipped


def cmd_diagnose(args) -> int:
    if not args.out:
        raise ValueError("--out is required (the diagnosis HDF5 file)")
    from .data import read_measured, reference_measured
    from .diagnose import diagnose, parse_holdout
    from .report import write_outputs
    from .simulators import SimulatorUnavailable
    out = Path(args.out)
    if args.measured == "reference":
        data = reference_measured()
        if args.ranges not in (None, "reference"):
            from .data import _read_ranges
            data.ranges = _read_ranges(args.ranges)
    else:
        data = read_measured(args.measured, args.ranges)
    effects = _effects(args.effects)
    sim = _bed_averaged(_simulator(args, out.parent / (out.stem + "_runs")), args)
    try:
        effects, skipped = _check_dem(sim, effects, args.params, data.keys())
        with _progress_line() as progress:
            result = diagnose(data, sim, args.params, effects, parse_holdout(args.holdout), args.seed,
                              progress=progress, heldout_from=args.heldout_from, null_beds=args.null_beds)
        result["skipped_effects"] = skipped
    except SimulatorUnavailable as exc:
        raise ValueError(str(exc)) from None
    pub = write_outputs(result, out)
    json_path = out.with_suffix(".json")
    json_path.write_text(json.dumps(pub, indent=2))
    if args.json:
        print(json.dumps(pub, indent=2))
    else:
        print(f"{pub['localisation']['summary']}")
        if pub.get("bed_relief") and pub["bed_relief"].get("summary"):
            print(f"bed relief: {pub['bed_relief']['summary']}")
        print(f"best effect: {pub['best_effect']} ({pub['simulator']}); results in {out} and {json_path}")
    if sim.store is not None:
        print(f"{sim.runs} simulator runs, {sim.reused} reused from {sim.store}", file=sys.stderr)
    return 0


@contextmanager
def _progress_line():
    """``progress(fraction, stage)`` as one line on stderr, rewritten at most every REFRESH_S s
    (and at 100 %); an unfinished line is ended on leaving, by an error too, so what is printed
    next starts on a line of its own."""
    from ..commands import REFRESH_S
    state = {"drawn": -math.inf, "open": False}

    def progress(frac, stage):
        now = time.monotonic()
        if frac < 1.0 and now - state["drawn"] < REFRESH_S:
            return
        state["drawn"] = now
        print(f"\r[{frac:5.0%}] {stage:60s}", end="", file=sys.stderr, flush=True)
        state["open"] = frac < 1.0
        if frac >= 1.0:
            print(file=sys.stderr)
    try:
        yield progress
    finally:
        if state["open"]:
            print(file=sys.stderr, flush=True)


def cmd_twin(args) -> int:
    from .data import write_measured
    from .twin import make_twin
    exact = {}
    for s in args.set:
        k, _, v = s.partition("=")
        if not v:
            raise ValueError(f"--set {s!r}: expected PARAM=VALUE")
        exact[k.strip()] = float(v)
    if exact and args.strength is not None:
        raise ValueError("give --strength or --set, not both")
    out = Path(args.out)
    depths, speeds = _floats(args.depths, "depths"), _floats(args.speeds, "speeds")
    if not depths or not speeds:
        raise ValueError("--depths and --speeds need at least one value each")
    sim = _simulator(args, out.parent / (out.stem + "_runs"))
    from .simulators import SimulatorUnavailable
    try:
        _check_dem(sim, [args.effect], args.params, [(d, v) for d in depths for v in speeds])
        data = make_twin(args.effect, args.strength, args.noise_mm, args.seed, sim, args.params,
                         exact=exact or None, include_loaded=args.loaded, depths_mm=depths, speeds_mm_s=speeds)
    except SimulatorUnavailable as exc:
        raise ValueError(str(exc)) from None
    write_measured(data, out)
    print(f"wrote {out} ({len(data.conditions)} conditions, {sim.name} simulator)")
    return 0


def cmd_validate(args) -> int:
    from .twin import confusion_table, validate
    from .diagnose import parse_holdout
    out = Path(args.out)
    twin_sim = _simulator(args, out.parent / (out.stem + "_runs"))
    sim = _bed_averaged(twin_sim, args)
    effects = _effects(args.effects)
    from .simulators import SimulatorUnavailable
    try:
        depths, speeds = _floats(args.depths, "depths"), _floats(args.speeds, "speeds")
        if not depths or not speeds:
            raise ValueError("--depths and --speeds need at least one value each")
        effects, skipped = _check_dem(sim, effects, args.params, [(d, v) for d in depths for v in speeds])
        with _progress_line() as progress:
            v = validate(sim, args.params, effects, _floats(args.strengths, "strengths"),
                         _floats(args.noise_mm, "noise-mm"), [int(s) for s in _floats(args.seeds, "seeds")],
                         parse_holdout(args.holdout), progress=progress, depths_mm=depths, speeds_mm_s=speeds,
                         heldout_from=args.heldout_from, twin_simulate=twin_sim, null_beds=args.null_beds)
        v["skipped_effects"] = skipped
    except SimulatorUnavailable as exc:
        raise ValueError(str(exc)) from None
    out.parent.mkdir(parents=True, exist_ok=True)
    from ..experiments.common import to_jsonable
    out.write_text(json.dumps(to_jsonable(v), indent=2))
    if args.json:
        print(json.dumps(to_jsonable({k: v[k] for k in ("simulator", "confusion", "by_noise", "accuracy",
                                                        "false_attributions_for_none")}), indent=2))
    else:
        print(confusion_table(v))
        for n, b in v["by_noise"].items():
            print(f"noise {n} mm: accuracy {b['accuracy']:.0%}, false attributions for none "
                  f"{b['false_attributions_for_none']}/{b['none_cases']}, median held-out gap closed "
                  f"{b['median_gap_closed_fraction']}, systematic {b['median_systematic_gap_closed_fraction']}")
    return 0


def cmd_remeasure(args) -> int:
    from .simulators import remeasure_store
    with _progress_line() as progress:
        counts = remeasure_store(args.store, progress=progress)
    print(json.dumps(counts))
    return 0


def cmd_list(args) -> int:
    from .effects import list_effects
    print(json.dumps([e.describe() for e in list_effects()], indent=2))
    return 0
