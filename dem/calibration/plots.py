"""PNG plots of a calibration campaign (matplotlib, Agg canvas; no display needed).

Figures are built on ``matplotlib.figure.Figure`` with the Agg canvas directly, so they
neither need nor change pyplot's global backend.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure


def _figure(width=6.4, height=4.2) -> Figure:
    fig = Figure(figsize=(width, height), dpi=120)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, format="png")
    return path


def pareto_chart(t_values: Mapping[str, float], t_critical: float, path,
                 p_threshold: float = 0.1, effects: Mapping[str, float] | None = None) -> Path:
    """Pareto chart of the standardised effects |t| with the significance line."""
    names = sorted(t_values, key=lambda n: abs(t_values[n]))
    values = [abs(t_values[n]) for n in names]
    fig = _figure()
    ax = fig.add_subplot()
    colours = ["tab:red" if v > t_critical else "tab:gray" for v in values]
    ax.barh(names, values, color=colours)
    ax.axvline(t_critical, color="k", linestyle="--",
               label=f"|t| = {t_critical:.2f} (p = {p_threshold:g})")
    if effects is not None:
        for i, n in enumerate(names):
            ax.text(values[i], i, f"  {effects[n]:+.3g}", va="center", fontsize=8)
        ax.set_xlim(0.0, 1.2 * max(max(values), t_critical))   # room for the longest bar's label
    ax.set_xlabel("standardised effect |t|")
    ax.set_title("Plackett-Burman screening: main effects")
    ax.legend(loc="lower right")
    return _save(fig, path)


def steepest_path_plot(level_means: Sequence[float], target: float, path,
                       best_index: int | None = None, window: Sequence[int] | None = None,
                       replicates: np.ndarray | None = None, response_label: str = "response",
                       skipped: Sequence[int] | None = None, pending: Sequence[int] | None = None,
                       title: str = "Steepest ascent") -> Path:
    """Response along the steepest-ascent levels against the target (``skipped``: levels
    not run because the path had moved away from the target; ``pending``: levels whose runs
    are not all finished yet, in a campaign still running)."""
    level_means = np.array([np.nan if m is None else m for m in level_means], dtype=float)
    levels = np.arange(1, len(level_means) + 1)
    fig = _figure()
    ax = fig.add_subplot()
    if window is not None:
        ax.axvspan(min(window) + 0.5, max(window) + 1.5, color="tab:green", alpha=0.12,
                   label="next range")
    if replicates is not None and np.asarray(replicates).ndim == 2 and np.asarray(replicates).shape[1] > 1:
        reps = np.asarray(replicates)
        for j in range(reps.shape[1]):
            ax.plot(levels, reps[:, j], "o", color="tab:blue", alpha=0.3, ms=4)
    ax.plot(levels, level_means, "o-", color="tab:blue", label="mean response")
    not_run = np.zeros(level_means.size, dtype=bool)
    not_run[[int(k) for k in (skipped or [])]] = True
    waiting = np.zeros(level_means.size, dtype=bool)
    waiting[[int(k) for k in (pending or [])]] = True
    missing = ~np.isfinite(level_means) & ~not_run & ~waiting
    floor = np.nanmin(np.r_[level_means[np.isfinite(level_means)], target])
    if missing.any():
        ax.plot(levels[missing], np.full(missing.sum(), floor),
                "x", color="0.3", ms=9, mew=2, label="no response (e.g. no pile)")
    if not_run.any():
        ax.plot(levels[not_run], np.full(not_run.sum(), floor), "|", color="0.5", ms=14, mew=2,
                label="not run (path moved away)")
    if waiting.any():
        ax.plot(levels[waiting], np.full(waiting.sum(), floor), "o", mfc="none", color="0.6", ms=7,
                label="not finished yet")
    ax.axhline(target, color="tab:red", linestyle="--", label=f"target {target:g}")
    if best_index is not None:
        ax.plot([best_index + 1], [level_means[best_index]], "s", ms=10, mfc="none",
                color="tab:red", label="nearest level")
    ax.set_xticks(levels)
    ax.set_xlabel("steepest-ascent level")
    ax.set_ylabel(response_label)
    ax.set_title(title)
    ax.legend()
    return _save(fig, path)


def predicted_vs_simulated(y_train, p_train, y_test, p_test, path,
                           metrics: Mapping[str, float] | None = None,
                           response_label: str = "response") -> Path:
    """Surrogate prediction against the simulated response, train and test sets."""
    fig = _figure(8.8, 4.0)
    data = (("train", y_train, p_train, "r2_train", "mse_train"),
            ("test", y_test, p_test, "r2_test", "mse_test"))
    for i, (label, y, p, r2_key, mse_key) in enumerate(data):
        ax = fig.add_subplot(1, 2, i + 1)
        y, p = np.asarray(y, dtype=float), np.asarray(p, dtype=float)
        ax.plot(np.arange(1, y.size + 1), y, "o-", label="simulated")
        ax.plot(np.arange(1, p.size + 1), p, "s--", mfc="none", label="predicted")
        title = f"{label}"
        if metrics:
            r2, mse = metrics.get(f"ensemble_{r2_key}", metrics.get(r2_key)), \
                metrics.get(f"ensemble_{mse_key}", metrics.get(mse_key))
            if r2 is not None and mse is not None:
                title += f": R2 = {r2:.4f}, MSE = {mse:.4g}"
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("sample")
        ax.set_ylabel(response_label)
        ax.legend(fontsize=8)
    return _save(fig, path)


def ga_convergence(best_per_generation, mean_per_generation, path) -> Path:
    """Best and mean |prediction - target| per generation, one curve per restart."""
    best = np.atleast_2d(np.asarray(best_per_generation, dtype=float))
    mean = np.atleast_2d(np.asarray(mean_per_generation, dtype=float))
    gens = np.arange(1, best.shape[1] + 1)
    fig = _figure()
    ax = fig.add_subplot()
    floor = 1e-12
    for r in range(best.shape[0]):
        ax.plot(gens, np.maximum(best[r], floor), color="tab:blue", alpha=0.8,
                label="best" if r == 0 else None)
        ax.plot(gens, np.maximum(mean[r], floor), color="tab:orange", alpha=0.5,
                label="population mean" if r == 0 else None)
    ax.set_yscale("log")
    ax.set_xlabel("generation")
    ax.set_ylabel("|prediction - target|")
    ax.set_title(f"Genetic algorithm convergence ({best.shape[0]} restart(s))")
    ax.legend()
    return _save(fig, path)


def parameter_table(rows: Sequence[Sequence[str]], path, title: str = "Calibrated parameters",
                    header: Sequence[str] = ("factor", "entry", "value", "unit")) -> Path:
    """A table of the final parameters (and any summary rows) as a PNG."""
    fig = _figure(7.5, 0.5 + 0.32 * (len(rows) + 2))
    ax = fig.add_subplot()
    ax.axis("off")
    widths = [0.12, 0.50, 0.22, 0.16] if len(header) == 4 else None
    table = ax.table(cellText=[list(map(str, r)) for r in rows], colLabels=list(header),
                     loc="center", cellLoc="left", colWidths=widths)
    table.auto_set_font_size(False)
    table.set_fontsize(9)
    table.scale(1.0, 1.3)
    ax.set_title(title)
    return _save(fig, path)


def _steepest_in_progress(runs: Sequence[Mapping], config: Mapping, path) -> Path:
    """The steepest-ascent plot of a stage still running: every finished replicate, the mean
    of each level whose replicates have all finished, the others marked not finished."""
    level = [int(r["run_id"].split(":", 1)[1].split("-r")[0]) for r in runs]
    n_levels = max(level) + 1
    n_reps = max(int(r["replicate"]) for r in runs) + 1
    values = np.full((n_levels, n_reps), np.nan)
    finished = np.zeros((n_levels, n_reps), dtype=bool)
    for k, r in zip(level, runs):
        if r["status"] == "done":
            values[k, int(r["replicate"])] = r["value"]
        finished[k, int(r["replicate"])] = r["status"] in ("done", "undefined", "skipped")
    complete = finished.all(axis=1)
    # a level's mean as the campaign takes it: all replicates finished, none undefined
    means = np.array([values[k].mean() if complete[k] else np.nan for k in range(n_levels)])
    return steepest_path_plot(means, float(config["target"]), path, replicates=values,
                              pending=[k for k in range(n_levels) if not complete[k]],
                              title=f"Steepest ascent (running: {int(complete.sum())} of {n_levels} levels finished)")


def write_campaign_plots(summary: Mapping, out_dir) -> list[Path]:
    """All plots of a campaign summary (:func:`dem.calibration.campaign.load_summary`)."""
    out_dir = Path(out_dir)
    stages = summary["stages"]
    config = summary["config"]
    written: list[Path] = []
    pb = stages.get("pb", {}).get("outputs")
    if pb:
        written.append(pareto_chart(pb["t_values"], pb["t_critical"], out_dir / "pb_pareto.png",
                                    pb.get("p_threshold") or 0.1, pb["effects"]))
    steep = stages.get("steepest", {})
    if steep.get("outputs"):
        o = steep["outputs"]
        written.append(steepest_path_plot(o["level_means"], o["target"],
                                          out_dir / "steepest_path.png", o["best_index"],
                                          o["window"], steep["arrays"].get("response"),
                                          skipped=o.get("skipped_levels")))
    elif steep.get("runs"):  # still running: the levels finished so far
        written.append(_steepest_in_progress(steep["runs"], config, out_dir / "steepest_path.png"))
    rounds = sorted((name for name in stages if name.startswith("surrogate")),
                    key=lambda n: (len(n), n))
    if rounds:
        last = stages[rounds[-1]]
        a = last["arrays"]
        if last.get("outputs") and "y" in a:
            y = a["y"]
            written.append(predicted_vs_simulated(
                y[a["train_index"]], a["predicted_train"], y[a["test_index"]], a["predicted_test"],
                out_dir / "surrogate_fit.png", last["outputs"]))
    ga_names = sorted((name for name in stages if name.startswith("ga")), key=lambda n: (len(n), n))
    if ga_names:
        a = stages[ga_names[-1]]["arrays"]
        if "best_per_generation" in a:
            written.append(ga_convergence(a["best_per_generation"], a["mean_per_generation"],
                                          out_dir / "ga_convergence.png"))
    final = summary.get("final")
    if final:
        entries = {f["name"]: f for f in config["factors"]}
        rows = []
        for name, value in final["factors"].items():
            f = entries.get(name, {})
            entry = f"{f.get('pair', '')}.{f.get('parameter', '')}".strip(".")
            rows.append((name, entry, f"{value:.4g}", f.get("unit", "")))
        rows.append(("target", "", f"{final['target']:.4g}", ""))
        spread = final.get("prediction_spread")
        rows.append(("predicted", "surrogate ensemble mean (+- spread)",
                     f"{final['predicted']:.4g}" + (f" +- {spread:.2g}" if spread else ""), ""))
        sd = final.get("measured_sd")
        rows.append(("verified", f"mean of {len(final.get('measured', []))} run(s) (+- sd)",
                     f"{final['measured_mean']:.4g}" + (f" +- {sd:.2g}" if sd else ""), ""))
        written.append(parameter_table(rows, out_dir / "parameters.png"))
    return written
