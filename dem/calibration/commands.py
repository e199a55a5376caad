"""`dibble design | analyze | fit | calibrate | report`: the calibration sub-commands.

Designs are written as CSV in real units (one column per factor, one row per run); the
analysis and fit commands read a CSV of results. Bad input raises ValueError with a
one-line message naming the field and what is allowed (printed by ``service.cli``).
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import math
import signal
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

from ..commands import REFRESH_S, compile_notice
from ..experiments.common import to_jsonable
from .campaign import FIDELITY_PRESETS, SyntheticResponse
from .factors import FactorSpace, parse_factor_spec, reference_factors
from .responses import dem_available

# Columns that describe a run rather than a factor; never treated as factors by default.
BOOKKEEPING_COLUMNS = ("run", "replicate", "seed", "level")


def _synthetic_response(fidelity: str):
    """Analytic test response (not a DEM model): see ``SyntheticResponse``."""
    return SyntheticResponse()


def _aor_response(fidelity: str):
    """The DEM funnel angle of repose at ``fidelity`` (see ``responses.AorResponse``)."""
    from .responses import AorResponse

    return AorResponse(fidelity=fidelity)


# Responses `dibble calibrate --response NAME` can drive: name -> factory(fidelity) returning
# a picklable ``response(factors: dict, seed: int) -> float``. "aor" (the DEM angle of
# repose) is present when the DEM is installed and is then the default; "synthetic" is an
# analytic test response. ``register_response`` adds more.
RESPONSES: dict[str, Callable[[str], Callable[[dict, int], float]]] = {
    "synthetic": _synthetic_response,
}
if dem_available():
    RESPONSES["aor"] = _aor_response

#: The responses that run the DEM (their first run compiles its kernels).
DEM_RESPONSES = {"aor"}
#: Labels shown in --help.
RESPONSE_LABELS = {"aor": "DEM funnel angle of repose", "synthetic": "analytic test response, not a DEM model"}


def default_response() -> str:
    """``aor`` when the DEM is installed, else ``synthetic``."""
    return "aor" if "aor" in RESPONSES else "synthetic"


def register_response(name: str, factory: Callable[[str], Callable[[dict, int], float]]) -> None:
    """Make ``dibble calibrate --response NAME`` available; ``factory(fidelity)`` builds it."""
    if not name or not name.replace("-", "").replace("_", "").isalnum():
        raise ValueError(f"response name must be letters, digits, '-' or '_', got {name!r}")
    RESPONSES[name] = factory


# --------------------------------------------------------------------------- helpers

def _factor_space(specs: list[str] | None, default: FactorSpace | None = None):
    """Parse repeated --factor options into (space, directions)."""
    if not specs:
        space = default or reference_factors()
        return space, {}
    factors, directions = [], {}
    for text in specs:
        factor, direction = parse_factor_spec(text)
        factors.append(factor)
        if direction is not None:
            directions[factor.name] = direction
    return FactorSpace(tuple(factors)), directions


def _write_csv(path: str, header: list[str], rows: list[list]) -> None:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow([f"{v:.10g}" if isinstance(v, float) else v for v in row])
    if path in (None, "-"):
        sys.stdout.write(buffer.getvalue())
    else:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(buffer.getvalue())


def read_table(path: str) -> dict[str, np.ndarray]:
    """Read a numeric CSV into {column: values}; errors name the column and row."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"--csv {path}: no such file")
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    rows = [r for r in rows if any(cell.strip() for cell in r)]
    if not rows:
        raise ValueError(f"--csv {path}: the file is empty (expected a header row and data rows)")
    header = [h.strip() for h in rows[0]]
    if len(set(header)) != len(header) or any(not h for h in header):
        raise ValueError(f"--csv {path}: column names must be unique and non-empty, got {header}")
    data = rows[1:]
    if not data:
        raise ValueError(f"--csv {path}: no data rows after the header")
    columns: dict[str, list[float]] = {h: [] for h in header}
    for line, row in enumerate(data, start=2):
        if len(row) != len(header):
            raise ValueError(f"--csv {path}: line {line} has {len(row)} fields, expected {len(header)}")
        for name, cell in zip(header, row):
            try:
                value = float(cell)
            except ValueError:
                raise ValueError(
                    f"--csv {path}: column {name!r} line {line}: {cell.strip()!r} is not a number") from None
            columns[name].append(value)
    table = {k: np.asarray(v, dtype=float) for k, v in columns.items()}
    for name, values in table.items():
        if not np.all(np.isfinite(values)):
            raise ValueError(f"--csv {path}: column {name!r} holds a non-finite value (nan/inf)")
    return table


def _columns(table: dict[str, np.ndarray], response: str, factors: str | None):
    if response not in table:
        raise ValueError(f"--response {response!r}: no such column; columns are {', '.join(table)}")
    if factors:
        names = [n.strip() for n in factors.split(",") if n.strip()]
        missing = [n for n in names if n not in table]
        if missing:
            raise ValueError(f"--factors: column(s) {', '.join(missing)} not in the CSV; "
                             f"columns are {', '.join(table)}")
        if response in names:
            raise ValueError(f"--factors: {response!r} is the response, not a factor")
    else:
        names = [n for n in table if n != response and n not in BOOKKEEPING_COLUMNS]
    if not names:
        raise ValueError("--factors: the CSV has no factor columns besides the response")
    return names, np.column_stack([table[n] for n in names]), table[response]


def _print_json(data) -> None:
    print(json.dumps(to_jsonable(data), indent=2, sort_keys=False))


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


# --------------------------------------------------------------------------- design

def cmd_design(args) -> int:
    from .designs import box_behnken, plackett_burman, replicate_runs, steepest_ascent

    if args.kind == "steepest":
        default = reference_factors().subset("BCEG")
        space, directions = _factor_space(args.factor, default)
        if not args.factor:
            directions = {"B": 1, "C": -1, "E": 1, "G": 1}
        coefficients = {}
        if args.effects_json:
            data = json.loads(Path(args.effects_json).read_text())
            source = data.get("coefficients") or {k: v / 2 for k, v in data.get("effects", {}).items()}
            coefficients.update({k: float(v) for k, v in source.items() if k in space})
        for text in args.effect or []:
            name, _, value = text.partition("=")
            try:
                coefficients[name.strip()] = float(value)
            except ValueError:
                raise ValueError(f"--effect {text!r}: expected NAME=VALUE with a number") from None
        path = steepest_ascent(space, args.levels, args.mode, directions=directions,
                               coefficients=coefficients or None, start=args.start,
                               key_step=args.key_step)
        values = path.coded if args.coded else path.real
        rows = [[i + 1] + [float(v) for v in row] for i, row in enumerate(values)]
        _write_csv(args.out, ["level"] + space.names, rows)
        return 0
    space, _ = _factor_space(args.factor)
    design = plackett_burman(space) if args.kind == "pb" else box_behnken(space, args.center)
    runs = replicate_runs(design, args.replicates, args.seed, 1 if args.kind == "pb" else 3)
    rows = []
    for run in runs:
        values = (design.coded[run["run"]] if args.coded
                  else [run["factors"][n] for n in space.names])
        rows.append([run["run"] + 1, run["replicate"] + 1, run["seed"]] + [float(v) for v in values])
    _write_csv(args.out, ["run", "replicate", "seed"] + space.names, rows)
    return 0


# --------------------------------------------------------------------------- analyze

def cmd_analyze(args) -> int:
    from .analysis import analyze_pb, code_three_level, code_two_level, fit_quadratic

    table = read_table(args.csv)
    names, X, y = _columns(table, args.response, args.factors)
    if args.kind == "pb":
        coded = np.column_stack([code_two_level(X[:, j], n) for j, n in enumerate(names)])
        result = analyze_pb(coded, y, names, p_threshold=args.p_threshold, top_k=args.top_k,
                            average=not args.no_average)
        out = {"effects": result.effects, "p_values": result.p_values,
               "t_values": result.t_values, "coefficients": result.coefficients,
               "contributions_pct": result.contributions_pct,
               "ranking": result.ranking, "significant": result.significant,
               "df_resid": result.df_resid, "n_runs": result.n_runs,
               "r_squared": result.r_squared}
        if args.json:
            _print_json(out)
        else:
            print(f"Plackett-Burman main effects ({result.n_runs} runs, "
                  f"{result.df_resid} residual df, R2 = {result.r_squared:.4f})")
            print(f"{'factor':>10} {'effect':>12} {'t':>9} {'p':>10}")
            for n in result.ranking:
                mark = " *" if n in result.significant else ""
                print(f"{n:>10} {result.effects[n]:>12.5g} {result.t_values[n]:>9.3f} "
                      f"{result.p_values[n]:>10.4g}{mark}")
            print("significant: " + (", ".join(result.significant) or "none"))
        return 0
    coded, ranges = [], {}
    for j, n in enumerate(names):
        c, lo, hi = code_three_level(X[:, j], n)
        coded.append(c)
        ranges[n] = [lo, hi]
    fit = fit_quadratic(np.column_stack(coded), y, names)
    out = fit.to_dict()
    out["ranges"] = ranges
    if args.json:
        _print_json(out)
    else:
        print(f"Quadratic response surface (coded units), R2 = {fit.r_squared:.4f}, "
              f"adj R2 = {fit.adj_r_squared:.4f}, pred R2 = {fit.pred_r_squared:.4f}")
        print(f"model F = {fit.model_f:.4g}, p = {fit.model_p:.4g}"
              + (f"; lack of fit p = {fit.lack_of_fit_p:.4g}" if fit.lack_of_fit_p is not None else ""))
        print(f"{'term':>12} {'coefficient':>13} {'p':>10}")
        print(f"{'intercept':>12} {fit.intercept:>13.5g}")
        for t in fit.terms:
            print(f"{t:>12} {fit.coefficients[t]:>13.5g} {fit.p_values[t]:>10.4g}")
    return 0


# --------------------------------------------------------------------------- fit

def cmd_fit(args) -> int:
    from .genetic import optimise_to_target
    from .surrogate import fit_surrogate

    table = read_table(args.csv)
    names, X, y = _columns(table, args.response, args.factors)
    if X.shape[0] < 6:
        raise ValueError(f"--csv: {X.shape[0]} rows is too few for a 7:3 train/test split, need >= 6")
    bounds = np.column_stack([X.min(axis=0), X.max(axis=0)])
    constant = [n for n, (lo, hi) in zip(names, bounds) if not hi > lo]
    if constant:
        raise ValueError(f"--csv: factor column(s) {', '.join(constant)} are constant; "
                         "every factor needs a range")
    report = fit_surrogate(X, y, test_fraction=args.test_fraction, seed=args.seed,
                           n_members=args.ensemble, input_bounds=bounds)
    ensemble = report.ensemble
    ga = optimise_to_target(ensemble.predict, bounds, args.target, names=names,
                            spread=lambda Z: ensemble.predict(Z, return_std=True)[1],
                            population=args.population, generations=args.generations,
                            tolerance=args.tolerance, seed=args.seed)
    out = {"hidden_neurons": report.hidden_neurons,
           "r2_train": report.r2_train, "r2_test": report.r2_test,
           "mse_train": report.mse_train, "mse_test": report.mse_test,
           "optimum": ga.best, "predicted": ga.predicted,
           "prediction_spread": ga.spread, "n_solutions_within_tol": ga.n_solutions_within_tol,
           "tolerance": args.tolerance, "target": args.target,
           "ensemble_r2_test": report.ensemble_r2_test,
           "ensemble_mse_test": report.ensemble_mse_test}
    if args.json:
        _print_json(out)
    else:
        print(f"MLP surrogate: {report.hidden_neurons} hidden neurons; R2 train {report.r2_train:.4f}"
              f" / test {report.r2_test:.4f}; MSE train {report.mse_train:.4g} / test {report.mse_test:.4g}")
        print("optimum: " + ", ".join(f"{n} = {v:.5g}" for n, v in ga.best.items()))
        print(f"predicted {ga.predicted:.4f} +- {ga.spread:.3f} (target {args.target}); "
              f"{ga.n_solutions_within_tol} distinct parameter sets within +-{args.tolerance}")
    return 0


# --------------------------------------------------------------------------- calibrate

def _exit_on_sigterm():
    """Turn SIGTERM into SystemExit in the main thread, so a terminated campaign unwinds
    (its wall time is written, worker processes are ended); returns the previous handler,
    or None where no handler can be set (not the main thread)."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None

    def stop(signum, frame):
        raise SystemExit(128 + signum)

    return signal.signal(signal.SIGTERM, stop)


def cmd_calibrate(args) -> int:
    from ..io import check_result_path
    from .campaign import Campaign, InProcessExecutor, PoolExecutor, config_for_fidelity

    out = check_result_path(args.out, "--out")  # before any run: a writable .h5 file name
    if out.exists() and not args.resume:
        raise ValueError(f"--out {out} exists; pass --resume to continue that campaign "
                         "or choose another --out")
    config = None
    if args.resume and out.exists():
        stored = _stored_config(out)
        if args.target is not None and args.target != stored.target:
            raise ValueError(f"--target {args.target} differs from the campaign's stored target "
                             f"{stored.target}; a resumed campaign keeps its settings")
        if args.response is not None and stored.response_name and args.response != stored.response_name:
            raise ValueError(f"--response {args.response!r} differs from the campaign's response "
                             f"{stored.response_name!r}; a resumed campaign keeps its settings")
        response_name = stored.response_name or args.response or "synthetic"
        fidelity = stored.fidelity
    else:
        response_name = args.response or default_response()
        fidelity = args.fidelity
        target = 32.86 if args.target is None else args.target
        if response_name not in RESPONSES:
            raise ValueError(f"--response must be one of {', '.join(RESPONSES)}, got {response_name!r}")
        config = config_for_fidelity(fidelity, target=target, seed=args.seed,
                                     max_refinements=args.max_refinements, max_runs=args.max_runs,
                                     response_name=response_name)
    if response_name not in RESPONSES:
        raise ValueError(f"--response must be one of {', '.join(RESPONSES)}, got {response_name!r}")
    if args.workers is not None and args.workers < 0:
        raise ValueError(f"--workers must be >= 0, got {args.workers}")
    response = RESPONSES[response_name](fidelity)
    executor = InProcessExecutor() if args.workers == 0 else PoolExecutor(args.workers)
    bars: dict = {}
    drawn = {}

    def progress(stage, done, total, eta_s):
        """One bar per stage, redrawn at most every REFRESH_S s (and when the stage ends)."""
        if args.quiet:
            return
        from tqdm import tqdm

        bar = bars.get(stage)
        if bar is None:
            bar = bars[stage] = tqdm(total=total, desc=f"{stage:>10}", unit="run", file=sys.stderr,
                                     leave=True, mininterval=REFRESH_S)
        bar.n = done
        if eta_s is not None:
            bar.set_postfix_str(f"eta {eta_s:.0f} s", refresh=False)
        now = time.monotonic()
        if done >= total:
            bar.close()
        elif now - drawn.get(stage, -math.inf) >= REFRESH_S:
            drawn[stage] = now
            bar.refresh()

    if args.max_attempts < 1:
        raise ValueError(f"--max-attempts must be >= 1, got {args.max_attempts}")
    out.parent.mkdir(parents=True, exist_ok=True)  # checked above; made once all options are valid
    if not args.quiet and response_name in DEM_RESPONSES:
        compile_notice()
    campaign = Campaign(out, config, response, executor, progress, resume=args.resume,
                        max_attempts=args.max_attempts, retry_failed=args.retry_failed,
                        drop_failed=args.drop_failed, steepest_patience=args.steepest_patience)
    previous = _exit_on_sigterm()
    try:
        final = campaign.run()
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        for bar in bars.values():
            bar.close()
    if args.json:
        _print_json(final)
    else:
        print(f"verified {final['measured_mean']:.4f} vs predicted {final['predicted']:.4f} "
              f"vs target {final['target']} ({final['n_runs']} runs, round {final['round']})")
        print("parameters: " + ", ".join(f"{k} = {v:.5g}" for k, v in final["factors"].items()))
    return 0


def _stored_config(path: Path):
    from .campaign import CampaignConfig, CampaignStore

    with CampaignStore(path).read() as h5:
        if "config" not in h5.attrs:
            raise ValueError(f"--out {path} is not a Dibble calibration campaign file")
        return CampaignConfig.from_json(h5.attrs["config"])


# --------------------------------------------------------------------------- report

def _print_runs(runs_by_stage: dict) -> None:
    """The runs of each stage, one line each: id, factors, response (or error), status, time."""
    for name, runs in runs_by_stage.items():
        print(f"runs of {name}:")
        for r in runs:
            factors = " ".join(f"{k}={v:.4g}" for k, v in r["factors"].items())
            if r["value"] is not None:
                result = f"{r['value']:.4g}"
            elif r["error"]:
                result = "error: " + r["error"].splitlines()[0][:60]
            else:
                result = "-"
            took = f"{r['elapsed_s']:.0f} s" if r["elapsed_s"] is not None else ""
            print(f"  {r['run_id']:<14} {factors}  -> {result:<10} {r['status']:<9} {took}")


def remaining_estimate(summary: dict) -> dict | None:
    """For a running campaign: the runs still to do (stages not built yet estimated from the
    configuration, Box-Behnken on the factors screening carried on once it has) and the wall
    time they take at the median run time so far on the last session's workers; None once
    complete. Refinement rounds after the first verification are not counted."""
    import statistics

    from .campaign import CampaignConfig
    from .designs import bbd_edge_runs
    from .campaign import estimated_runs

    if summary["status"] == "complete":
        return None
    config = CampaignConfig.from_json(json.dumps(summary["config"]))
    stages = summary["stages"]
    guess = estimated_runs(config)
    pb = (stages.get("pb") or {}).get("outputs")
    if pb:
        guess["bbd"] = (bbd_edge_runs(len(pb["selected"])) + config.bbd_center) * config.bbd_replicates
    runs = 0
    for name in ("pb", "steepest", "bbd", "verify"):
        built = stages.get(name)
        runs += (built["runs_total"] - built["runs_done"] - built.get("runs_skipped", 0)
                 if built and "runs_total" in built else guess[name])
    times = [r["elapsed_s"] for s in stages.values() for r in s.get("runs", [])
             if r["status"] == "done" and r["elapsed_s"] is not None and math.isfinite(r["elapsed_s"])]
    sessions = summary.get("sessions") or []
    workers = (sessions[-1].get("workers") if sessions else None) or (
        summary.get("last_executor") or {}).get("max_workers") or 1
    run_s = statistics.median(times) if times else None
    return {"runs": int(runs), "median_run_s": run_s, "workers": int(workers),
            "wall_s": run_s * runs / workers if run_s is not None else None}


def replicate_scatter(runs) -> dict | None:
    """Scatter between the replicates of one point (same factors, other seeds) in a stage:
    the pooled standard deviation sqrt(sum (n_i - 1) s_i^2 / sum (n_i - 1)) over the points
    with two or more finished replicates, and the point with the widest range; None when no
    point has two.  Runs that record their ``factors`` are grouped by those values, so design
    points at the same factors (a Box-Behnken design's centre points) count as one point, named
    by the first of them."""
    groups: dict[object, list[float]] = {}
    names: dict[object, str] = {}
    for r in runs:
        if r["status"] == "done" and r["value"] is not None:
            point = r["run_id"].rsplit("-r", 1)[0]
            key = tuple(sorted(r["factors"].items())) if r.get("factors") else point
            groups.setdefault(key, []).append(float(r["value"]))
            names.setdefault(key, point)
    multi = {k: np.asarray(v) for k, v in groups.items() if len(v) >= 2}
    if not multi:
        return None
    dof = sum(v.size - 1 for v in multi.values())
    pooled = math.sqrt(sum(((v - v.mean()) ** 2).sum() for v in multi.values()) / dof)
    widest = max(multi, key=lambda k: np.ptp(multi[k]))
    return {"pooled_sd": pooled, "points": len(multi), "dof": dof,
            "widest_point": names[widest], "widest_range": float(np.ptp(multi[widest]))}


def verification_noise(stages: dict, config: dict) -> dict | None:
    """How precisely the verification's mean can hit the target, from the replicate scatter of
    the latest stage that has some (the nearest to the optimum): the standard error of the mean
    of ``verify_replicates`` runs against ``verify_tolerance``, and the replicates that would
    bring it down to the tolerance."""
    from .campaign import stage_order

    known = [(n, s["replicate_scatter"]) for n, s in stages.items() if s.get("replicate_scatter")]
    if not known:
        return None
    name, sc = max(known, key=lambda item: stage_order(item[0]))
    n = int(config.get("verify_replicates", 3))
    tol = float(config.get("verify_tolerance", 0.5))
    se = sc["pooled_sd"] / math.sqrt(n)
    return {"from_stage": name, "pooled_sd": sc["pooled_sd"], "verify_replicates": n,
            "standard_error": se, "verify_tolerance": tol,
            "replicates_for_tolerance": math.ceil((sc["pooled_sd"] / tol) ** 2) if tol > 0 else None}


def cmd_report(args) -> int:
    from .campaign import load_summary
    from .plots import write_campaign_plots

    summary = load_summary(args.campaign)
    campaign_path = Path(args.campaign)
    plot_dir = (Path(args.plots) if args.plots
                else campaign_path.with_name(campaign_path.stem + "_plots"))
    written = write_campaign_plots(summary, plot_dir)
    stages = summary["stages"]
    brief = {
        "status": summary["status"], "wall_time_s": summary["wall_time_s"],
        "runs_done": summary["runs_done"], "runs_total": summary["runs_total"],
        "stages": {n: {"complete": s["complete"], "runs_done": s.get("runs_done"),
                       "runs_total": s.get("runs_total"), "runs_failed": s.get("runs_failed"),
                       "runs_skipped": s.get("runs_skipped"),
                       "replicate_scatter": replicate_scatter(s.get("runs") or []),
                       "dropped_runs": (s.get("outputs") or {}).get("dropped_runs", [])}
                   for n, s in stages.items()},
        "final": summary["final"], "plots": [str(p) for p in written],
        "sessions": summary.get("sessions") or [],
        "response_setup": summary.get("response_setup"),
        "remaining": remaining_estimate(summary),
    }
    brief["verification_noise"] = verification_noise(brief["stages"], summary["config"])
    pb = stages.get("pb", {}).get("outputs")
    if pb:
        brief["pb"] = {"ranking": pb["ranking"], "significant": pb["significant"],
                       "selected": pb["selected"], "p_values": pb["p_values"]}
    steep = stages.get("steepest", {}).get("outputs")
    if steep:
        brief["steepest"] = {"best_index": steep["best_index"], "ranges": steep["ranges"],
                             "at_edge": steep["at_edge"],
                             "skipped_levels": steep.get("skipped_levels", []),
                             "patience": steep.get("patience")}
    sur = [n for n in stages if n.startswith("surrogate") and stages[n].get("outputs")]
    if sur:
        brief["surrogate"] = stages[sorted(sur, key=lambda n: (len(n), n))[-1]]["outputs"]
    if stages.get("bbd", {}).get("outputs"):
        brief["bbd_quadratic"] = stages["bbd"]["outputs"]["quadratic"]
    if args.runs:
        brief["runs"] = {n: s["runs"] for n, s in stages.items() if s.get("runs")}
    if args.json:
        _print_json(brief)
        return 0
    print(f"campaign {args.campaign}: {summary['status']}, {summary['runs_done']}/"
          f"{summary['runs_total']} runs done, wall time {summary['wall_time_s']:.1f} s"
          + (" (up to its last finished run; started " + str(summary.get("created_utc")) + ", last run "
             "finished " + str(summary.get("last_run_finished_utc")) + ")" if summary["status"] == "running" else ""))
    sessions = summary.get("sessions") or []
    if sessions:
        print(f"  {len(sessions)} session(s) recorded: " + "; ".join(
            f"{e['started_utc'][:16]} {e['wall_s'] / 3600:.2f} h, {e['runs_finished']} runs"
            for e in sessions))
    left = brief["remaining"]
    if left and left["wall_s"] is not None:
        print(f"  remaining: about {left['runs']} runs, {left['wall_s'] / 3600:.1f} h at the median "
              f"run time so far ({left['median_run_s']:.0f} s) on {left['workers']} worker(s)")
    setup = brief["response_setup"]
    if setup and isinstance(setup.get("aor_preset"), dict):
        a = setup["aor_preset"]
        print(f"  repose test ({setup.get('fidelity')}): {a.get('n_particles')} particles coarse-grained "
              f"{a.get('size_scale')}x, outlet radius {1e3 * float(a.get('outlet_radius_m', 0)):g} mm, "
              f"generated over {a.get('generation_s')} s")
    for name, s in brief["stages"].items():
        runs = f"{s['runs_done']}/{s['runs_total']} runs" if s["runs_total"] is not None else "model"
        failed = f", {s['runs_failed']} failed" if s.get("runs_failed") else ""
        if s.get("runs_skipped"):
            failed += f", {s['runs_skipped']} skipped"
        if s["dropped_runs"]:
            failed += f" (left out of its means: {', '.join(s['dropped_runs'])})"
        print(f"  {name:<12} {'complete' if s['complete'] else 'incomplete':<11} {runs}{failed}")
        sc = s["replicate_scatter"]
        if sc:
            print(f"               replicate scatter: pooled sd {sc['pooled_sd']:.3g} over {sc['points']} "
                  f"point(s) ({sc['dof']} dof), widest {sc['widest_range']:.3g} at {sc['widest_point']}")
    noise = brief["verification_noise"]
    if noise and noise["standard_error"] > noise["verify_tolerance"]:
        print(f"  note: at the replicate scatter of {noise['from_stage']} (sd {noise['pooled_sd']:.3g}) the mean of "
              f"{noise['verify_replicates']} verification runs has a standard error of {noise['standard_error']:.3g}, "
              f"above the tolerance {noise['verify_tolerance']:g}; about {noise['replicates_for_tolerance']} "
              "replicates would bring it there")
    if pb:
        print(f"PB ranking: {', '.join(pb['ranking'])}; significant: "
              f"{', '.join(pb['significant']) or 'none'}; carried on: {', '.join(pb['selected'])}")
    if steep:
        print(f"steepest ascent: level {steep['best_index'] + 1} nearest the target; next ranges "
              + ", ".join(f"{k} {lo:.4g}-{hi:.4g}" for k, (lo, hi) in steep["ranges"].items()))
        if steep.get("skipped_levels"):
            print(f"  levels {', '.join(str(k + 1) for k in steep['skipped_levels'])} not run: "
                  f"{steep['patience']} level(s) in a row after the nearest moved away from the target")
        if steep["at_edge"]:
            print("  warning: the nearest level is at the end of the path; the target may lie "
                  "beyond the Box-Behnken box")
    bbd = stages.get("bbd", {}).get("outputs")
    if bbd:
        q = bbd["quadratic"]
        lof = q.get("lack_of_fit_p")
        print(f"BBD quadratic baseline: R2 {q['r_squared']:.4f}, adj R2 {q['adj_r_squared']:.4f}, "
              f"pred R2 {q['pred_r_squared']:.4f}, model p {q['model_p']:.3g}"
              + (f", lack of fit p {lof:.3g}" if lof is not None else ""))
    if sur:
        m = brief["surrogate"]
        print(f"surrogate: {m['hidden_neurons']} hidden neurons, R2 train {m['r2_train']:.4f} / test "
              f"{m['r2_test']:.4f}, MSE train {m['mse_train']:.4g} / test {m['mse_test']:.4g}; "
              f"ensemble R2 test {m['ensemble_r2_test']:.4f}, MSE test {m['ensemble_mse_test']:.4g}")
    if args.runs:
        _print_runs(brief["runs"])
    final = summary["final"]
    if final:
        print(f"final: verified {final['measured_mean']:.4f} vs predicted {final['predicted']:.4f}"
              f" (+- {final['prediction_spread'] or 0:.3f}) vs target {final['target']}")
        print("parameters: " + ", ".join(f"{k} = {v:.5g}" for k, v in final["factors"].items()))
    for p in written:
        print(f"wrote {p}")
    return 0


# --------------------------------------------------------------------------- registration

def _fidelity_cost_help() -> str:
    """What each --fidelity costs: its runs before any refinement (Box-Behnken on four factors)
    and, with --response aor, the repose test's cost per run (the DEM presets' ``cost``)."""
    from ..experiments.fidelity import PRESETS
    from .campaign import config_for_fidelity
    from .campaign import estimated_runs

    runs = {n: sum(estimated_runs(config_for_fidelity(n)).values()) for n in sorted(FIDELITY_PRESETS)}
    text = ("Runs: " + ", ".join(f"{n} about {k}" for n, k in runs.items())
            + " (Box-Behnken on four factors, no refinement). Cost per run with --response aor: "
            + "; ".join(f"{n}: {PRESETS[n].cost}" for n in runs))
    return text.replace("%", "%%")


def register(subparsers) -> None:
    """Add design, analyze, fit, calibrate and report to the `dibble` CLI."""
    factor_help = ("NAME=LOW:HIGH, repeatable; a reference name (A-G) keeps its interaction-"
                   "table entry. Default: the reference factors A-G with their Table 1 levels")

    design = subparsers.add_parser("design", help="write a PB, steepest-ascent or BBD design as CSV")
    kinds = design.add_subparsers(dest="kind", metavar="KIND", required=True)
    pb = kinds.add_parser("pb", help="Plackett-Burman screening design (12 runs for 7 factors)")
    steep = kinds.add_parser("steepest", help="steepest-ascent levels")
    bbd = kinds.add_parser("bbd", help="Box-Behnken design")
    for p in (pb, steep, bbd):
        p.add_argument("--out", default="-", help="CSV path (default: stdout)")
        p.add_argument("--coded", action="store_true", help="write coded -1/0/+1 instead of real units")
        p.set_defaults(func=cmd_design)
    pb.add_argument("--factor", action="append", help=factor_help)
    bbd.add_argument("--factor", action="append", help=factor_help)
    steep.add_argument("--factor", action="append",
                       help="NAME=LOW:HIGH[:+|:-], repeatable; the sign is the direction in "
                            "equal-steps mode. Default: the reference path B:+ C:- E:+ G:+ on "
                            "their Table 1 levels")
    for p in (pb, bbd):
        p.add_argument("--replicates", type=_positive_int, default=3 if p is pb else 1,
                       help="runs per design point, each with its own seed (default %(default)s)")
        p.add_argument("--seed", type=int, default=0, help="base seed of the replicate seeds")
    bbd.add_argument("--center", type=int, default=5, help="centre points (default 5; >= 0)")
    steep.add_argument("--mode", choices=["equal-steps", "gradient"], default="equal-steps",
                       help="equal-steps (default, as in the reference): each range in equal steps "
                            "in the factor's direction; gradient: along the coded coefficients")
    steep.add_argument("--levels", type=int, default=6, help="levels on the path (default 6; >= 3)")
    steep.add_argument("--effect", action="append",
                       help="NAME=VALUE coded coefficient (gradient mode, or default directions)")
    steep.add_argument("--effects-json", help="the JSON of `dibble analyze pb --json`")
    steep.add_argument("--start", type=float, default=-1.0,
                       help="gradient mode: coded start of the key factor (default -1)")
    steep.add_argument("--key-step", type=float, default=None,
                       help="gradient mode: coded step of the key factor (default 2/(levels-1))")

    analyze = subparsers.add_parser("analyze", help="ANOVA of PB or BBD results from a CSV")
    akinds = analyze.add_subparsers(dest="kind", metavar="KIND", required=True)
    for name, text in (("pb", "Plackett-Burman main effects"),
                       ("bbd", "Box-Behnken quadratic response surface")):
        p = akinds.add_parser(name, help=text)
        p.add_argument("--csv", required=True, help="results, one row per run")
        p.add_argument("--response", required=True, help="name of the response column")
        p.add_argument("--factors", help="comma-separated factor columns (default: every column "
                                         "but the response and run/replicate/seed/level)")
        p.add_argument("--json", action="store_true", help="print the JSON result")
        p.set_defaults(func=cmd_analyze)
        if name == "pb":
            p.add_argument("--p-threshold", type=float, default=0.1,
                           help="significance level (default 0.1; in (0, 1))")
            p.add_argument("--top-k", type=int, default=None,
                           help="take the k largest effects as significant instead")
            p.add_argument("--no-average", action="store_true",
                           help="keep replicate rows instead of averaging them per run")

    fit = subparsers.add_parser("fit", help="MLP surrogate + GA on BBD results from a CSV")
    fit.add_argument("--csv", required=True,
                     help="results, one row per run: a column per factor and the response column "
                          "(e.g. a Box-Behnken design of `dibble design bbd` with its results)")
    fit.add_argument("--response", required=True, help="name of the response column")
    fit.add_argument("--target", type=float, required=True,
                     help="response value the GA searches parameters for")
    fit.add_argument("--seed", type=int, default=0,
                     help="seed of the train/test split, the network fits and the GA (default 0)")
    fit.add_argument("--factors", help="comma-separated factor columns (default: every column "
                                       "but the response and run/replicate/seed/level)")
    fit.add_argument("--tolerance", type=float, default=0.1,
                     help="|prediction - target| counted as reaching the target (default 0.1)")
    fit.add_argument("--ensemble", type=_positive_int, default=8, help="ensemble members (default 8)")
    fit.add_argument("--test-fraction", type=float, default=0.3,
                     help="share of the rows held out to test the surrogate, in (0, 1) (default 0.3)")
    fit.add_argument("--population", type=int, default=20, help="GA population, >= 4 (default 20)")
    fit.add_argument("--generations", type=int, default=100, help="GA generations, >= 1 (default 100)")
    fit.add_argument("--json", action="store_true", help="print the JSON result")
    fit.set_defaults(func=cmd_fit)

    cal = subparsers.add_parser(
        "calibrate", help="run a whole calibration campaign into one HDF5 file",
        description="PB -> steepest ascent -> BBD -> MLP surrogate -> GA -> verification. "
                    "--response aor (the default when the DEM is installed) runs the DEM funnel "
                    "angle-of-repose test at --fidelity for every run and keeps each run's HDF5 "
                    "in <out stem>.runs/; --response synthetic is an analytic test response, "
                    "not a DEM model.")
    cal.add_argument("--target", type=float, default=None,
                     help="target response (default 32.86, the measured angle of repose, deg)")
    cal.add_argument("--fidelity", choices=sorted(FIDELITY_PRESETS), default="standard",
                     help="budget preset, also passed to the response: quick (1 replicate, "
                          "smoke test) or standard (the reference's replicates and design sizes). "
                          + _fidelity_cost_help())
    cal.add_argument("--out", required=True,
                     help="campaign HDF5 file, a name ending in .h5 (a folder or any other name is "
                          "refused), in a folder that is writable or can be created")
    cal.add_argument("--resume", action="store_true", help="continue the campaign in --out")
    cal.add_argument("--response", default=None,
                     help="response to calibrate: " + "; ".join(
                         f"{n} ({RESPONSE_LABELS[n]})" if n in RESPONSE_LABELS else n
                         for n in RESPONSES) + f". Default {default_response()}; a resumed "
                         "campaign keeps its own")
    cal.add_argument("--workers", type=int, default=None,
                     help="worker processes (default: CPUs - 1; 0 = run in this process)")
    cal.add_argument("--seed", type=int, default=0,
                     help="base seed: every run's seed derives from it (default 0)")
    cal.add_argument("--max-refinements", type=int, default=0,
                     help="refinement rounds after the first verification (default 0)")
    cal.add_argument("--max-runs", type=int, default=None, help="run budget of the campaign")
    cal.add_argument("--max-attempts", type=int, default=2,
                     help="a run that failed this many times in a row with the same error is "
                          "not retried on resume (a run repeats its seed; default 2; a dead "
                          "worker process never counts)")
    cal.add_argument("--retry-failed", action="store_true",
                     help="retry the runs that gave up (e.g. after a fix in the code)")
    cal.add_argument("--drop-failed", action="store_true",
                     help="go on without the runs that gave up: each point's mean over its "
                          "other replicates (a Box-Behnken point may go altogether); the "
                          "dropped runs are recorded in the stage's outputs and the report")
    cal.add_argument("--steepest-patience", type=int, default=0, metavar="K",
                     help="end the steepest-ascent path once K levels in a row after the one "
                          "nearest the target moved farther from it (Montgomery's stopping rule; "
                          "the levels beyond are skipped and named in the stage's outputs); "
                          "default 0: every level, as in the reference")
    cal.add_argument("--quiet", action="store_true", help="no progress bar")
    cal.add_argument("--json", action="store_true", help="print the final result as JSON")
    cal.set_defaults(func=cmd_calibrate)

    rep = subparsers.add_parser("report", help="summary and plots of a campaign file")
    rep.add_argument("campaign", help="campaign HDF5 file")
    rep.add_argument("--plots", help="folder for the PNGs (default: <campaign>_plots)")
    rep.add_argument("--runs", action="store_true",
                     help="also list every run of every stage (factors, response, status, time)")
    rep.add_argument("--json", action="store_true", help="print the summary as JSON")
    rep.set_defaults(func=cmd_report)
