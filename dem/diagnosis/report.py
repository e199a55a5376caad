"""Diagnosis outputs: JSON summary, HDF5 file (:class:`dem.io.ResultWriter`) and PNGs
(matplotlib Agg): residuals vs x per depth, gap-closure bars per candidate, profiles before /
after against the measurement."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..experiments.common import to_jsonable
from ..io import ResultWriter


def public(result: dict) -> dict:
    """The JSON-serialisable part of a diagnosis result (internal arrays dropped)."""
    return to_jsonable({k: v for k, v in result.items() if not k.startswith("_")})


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _label(result):
    return "SURROGATE hole model, not DEM" if result["simulator"] == "surrogate" else f"simulator {result['simulator']}"


def plot_residuals(result: dict, png) -> str:
    plt = _plt()
    arr = result["_arrays"]
    obs, y, base = arr["observations"], arr["measured"], arr["baseline"]
    depths = sorted({o.depth_mm for o in obs})
    fig, axes = plt.subplots(1, len(depths), figsize=(4.6 * len(depths), 4), dpi=110, squeeze=False)
    for ax, D in zip(axes[0], depths):
        pts = [(i, o) for i, o in enumerate(obs) if o.depth_mm == D and o.kind == "point" and o.phase == "final"]
        if pts:
            for c in sorted({o.conditions[0] for _, o in pts}):
                sel = [(o.x_mm, base[i] - y[i]) for i, o in pts if o.conditions[0] == c]
                sel.sort()
                ax.plot(*zip(*sel), "o-", ms=3, label=f"{c.speed_mm_s:g} mm/s")
        else:
            for i, o in enumerate(obs):
                if o.depth_mm != D:
                    continue
                xm = {"centre": 0.0, "end": D * math.tan(math.radians(50)), "mean": None}[o.kind]
                if xm is None:
                    ax.axhline(base[i] - y[i], lw=0.8, ls="--", color="0.5")
                else:
                    ax.plot([-xm, xm] if xm else [0.0], [base[i] - y[i]] * (2 if xm else 1), "s", color="tab:red")
            ax.plot([], [], "s", color="tab:red", label="centre / end")
            ax.plot([], [], "--", color="0.5", label="mean depth (per speed)")
        ax.axhline(0, color="k", lw=0.6)
        ax.set_title(f"pressing depth {D:g} mm")
        ax.set_xlabel("x from axis [mm]")
        ax.set_ylabel("dZ = simulated - measured [mm]")
        ax.legend(fontsize=7)
    fig.suptitle(f"baseline residuals ({_label(result)})", fontsize=9)
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return str(png)


def plot_gap_closure(result: dict, png) -> str:
    plt = _plt()
    rows = [r for r in result["ranking"] if r["effect"] != "none"]
    fig, ax = plt.subplots(figsize=(7, 3.8), dpi=110)
    names = [r["effect"] for r in rows]
    vals = [r["gap_closed_fraction"] for r in rows]
    colours = ["tab:green" if r["evidence"]["explains"] else "0.6" for r in rows]
    ax.barh(names[::-1], vals[::-1], color=colours[::-1])
    for yi, r in enumerate(rows[::-1]):          # the gates each candidate met or missed
        ev = r["evidence"]
        if "delta_aicc_vs_none" not in ev:
            text = "not run"
        else:
            text = f"dAICc {ev['delta_aicc_vs_none']:+.1f}"
            if ev.get("null_test"):
                text += ", beats bed relief" if ev["null_test"]["passes"] else ", within bed relief"
        ax.text(max(r["gap_closed_fraction"], 0.0) + 0.01, yi, text, va="center", fontsize=7)
    ax.axvline(0, color="k", lw=0.6)
    if vals:
        ax.set_xlim(min(0.0, min(vals)) - 0.05, max(0.0, max(vals)) + 0.45)
    ax.set_xlabel("fraction of the held-out gap closed (1 - RMSE_after / RMSE_before)")
    ax.set_title(f"candidates (green: explains the gap); {_label(result)}", fontsize=9)
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return str(png)


def plot_profiles(result: dict, png) -> str:
    plt = _plt()
    arr = result["_arrays"]
    obs, y, base = arr["observations"], arr["measured"], arr["baseline"]
    best = result["best_effect"]
    after = arr["details"][best]["fold_pred"] if best != "none" else base
    depths = sorted({o.depth_mm for o in obs})
    fig, axes = plt.subplots(1, len(depths), figsize=(4.6 * len(depths), 4.2), dpi=110, squeeze=False)
    for ax, D in zip(axes[0], depths):
        idx = [i for i, o in enumerate(obs) if o.depth_mm == D and o.phase == "final"]
        pts = [i for i in idx if obs[i].kind == "point"]
        if pts:
            c0 = sorted({obs[i].conditions[0] for i in pts})[len({obs[i].conditions[0] for i in pts}) // 2]
            sel = sorted((obs[i].x_mm, i) for i in pts if obs[i].conditions[0] == c0)
            xs = [s[0] for s in sel]
            ii = [s[1] for s in sel]
            ax.plot(xs, -y[ii], "ko", ms=3, label="measured")
            ax.plot(xs, -base[ii], "-", color="tab:red", label="baseline")
            ax.plot(xs, -after[ii], "-", color="tab:green", label=f"{best} (held-out prediction)")
            ax.set_title(f"{D:g} mm, {c0.speed_mm_s:g} mm/s")
        else:
            kinds = [obs[i].kind + (f" {obs[i].conditions[0].speed_mm_s:g}" if len(obs[i].conditions) == 1 else "")
                     for i in idx]
            xx = np.arange(len(idx))
            ax.plot(xx, -y[idx], "ko", label="measured")
            ax.plot(xx, -base[idx], "s", color="tab:red", label="baseline")
            ax.plot(xx, -after[idx], "^", color="tab:green", label=f"{best} (held-out prediction)")
            ax.set_xticks(xx, kinds, rotation=60, fontsize=7)
            ax.set_title(f"pressing depth {D:g} mm")
        ax.set_ylabel("height relative to the surface [mm]")
        ax.legend(fontsize=7)
    fig.suptitle(f"before / after ({_label(result)})", fontsize=9)
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return str(png)


def write_outputs(result: dict, out_h5, png_dir=None) -> dict:
    """Write the HDF5 file and the three PNGs; return the public JSON with the file names."""
    out_h5 = Path(out_h5)
    if out_h5.suffix.lower() not in (".h5", ".hdf5"):
        raise ValueError(f"out = {out_h5}: must end in .h5")
    png_dir = Path(png_dir) if png_dir else out_h5.parent
    png_dir.mkdir(parents=True, exist_ok=True)
    stem = out_h5.stem
    pngs = {"residuals_png": plot_residuals(result, png_dir / f"{stem}_residuals.png"),
            "gap_closure_png": plot_gap_closure(result, png_dir / f"{stem}_gap_closure.png"),
            "profiles_png": plot_profiles(result, png_dir / f"{stem}_profiles.png")}
    pub = public(result)
    pub["files"] = {"h5": str(out_h5), **pngs}
    arr = result["_arrays"]
    obs = arr["observations"]
    meta = {"kind": "diagnosis", "simulator": result["simulator"], "fidelity": result["fidelity"],
            "params": result["params"], "seed": result["seed"], "best_effect": result["best_effect"]}
    with ResultWriter(out_h5, meta) as w:
        w.set_group("diagnosis", {"json": json.dumps(pub)})
        w.set_group("observations", {
            "kind": [o.kind for o in obs], "phase": [o.phase for o in obs],
            "depth_mm": np.array([o.depth_mm for o in obs]),
            "speed_mm_s": np.array([o.conditions[0].speed_mm_s if len(o.conditions) == 1 else np.nan for o in obs]),
            "x_mm": np.array([np.nan if o.x_mm is None else o.x_mm for o in obs]),
            "measured_mm": arr["measured"], "baseline_mm": arr["baseline"],
            "heldout_index": np.asarray(arr["heldout_index"], int)})
        if len(arr.get("null_predictions", ())):
            w.set_group("null_beds", {"seeds": np.asarray(result["bed_relief"]["seeds"], int),
                                      "prediction_mm": arr["null_predictions"]})
        for name, d in arr["details"].items():
            w.set_group(f"candidates/{name}", {"full_prediction_mm": d["full_pred"],
                                               "heldout_prediction_mm": d["fold_pred"],
                                               "grid_unit_coordinates": d["grid_u"],
                                               "grid_prediction_mm": d["grid_pred"],
                                               "fitted_unit_coordinates": d["fitted_u"]})
    return pub
