"""Twin experiments: synthetic "measured" data with a withheld effect, and the blind validation.

:func:`make_twin` runs the simulator with one effect switched on (``strength`` in [0, 1] mapped
onto the effect's prior, or exact values), on the nine conditions of the paper's grid by
default, and adds independent Gaussian measurement noise (sd ``noise_mm``) to every sampling
point; Z_E, centre and end depths are computed from the noisy profile.  The beds use seed
1000 + ``seed`` so they never coincide with the diagnosis's own beds (seed 0 by default).  The
result has the columns of ``pressing_measured.csv`` plus the profiles and says nothing about the
effect or its value.

:func:`validate` diagnoses twins of every candidate and of ``none`` blind, at several strengths,
noise levels and seeds, and reports the confusion matrix, the identification accuracy per noise
level, false attributions when the truth is ``none``, and the gap closure: on the held-out
conditions, ``gap_closed_fraction`` (against the noisy data, as the diagnosis reports it) and
``systematic_gap_closed_fraction`` = 1 - RMSE(prediction - noise-free twin) / RMSE(baseline -
noise-free twin), the share of the effect's own gap that the diagnosis removes.  A twin the
simulator cannot run (:class:`~dem.diagnosis.simulators.RunFault`) is listed under
``twin_faults`` and left out of the matrix and the scores, never counted as a hit or a miss.
"""
from __future__ import annotations

import itertools
import math
import time

import numpy as np

from .data import Condition, MeasuredCondition, MeasuredData
from .diagnose import diagnose, predict
from .effects import get_effect, list_effects
from .simulators import RunFault
from .null_test import NULL_BEDS_DEFAULT

GRID_DEPTHS_MM = (5.0, 10.0, 15.0)
GRID_SPEEDS_MM_S = (4.0, 6.0, 8.0)
TWIN_SEED_OFFSET = 1000


def twin_values(effect: str, strength=None, exact=None) -> dict:
    eff = get_effect(effect)
    if exact:
        return eff.complete(exact)
    return eff.strength_to_parameters(1.0 if strength is None else float(strength)) if eff.n_parameters else {}


def make_twin(effect: str, strength=None, noise_mm: float = 0.1, seed: int = 0, simulate=None,
              params="xia2025", exact=None, depths_mm=GRID_DEPTHS_MM, speeds_mm_s=GRID_SPEEDS_MM_S,
              include_loaded: bool = False, return_clean: bool = False):
    """Synthetic measured data (module docstring): a :class:`MeasuredData` whose ``to_rows()``
    gives the CSV rows; with ``return_clean`` also the noise-free profiles {Condition: profile}."""
    if simulate is None:
        from .simulators import SurrogateSimulator
        simulate = SurrogateSimulator()
    if not (isinstance(noise_mm, (int, float)) and 0 <= noise_mm <= 5):
        raise ValueError(f"noise_mm = {noise_mm!r} is outside the allowed range [0, 5] mm")
    values = twin_values(effect, strength, exact)
    rng = np.random.default_rng([int(seed), 7919])
    conds, clean = [], {}
    for d in depths_mm:
        for v in speeds_mm_s:
            c = Condition(float(d), float(v))
            prof = simulate(c, params, effect, values, TWIN_SEED_OFFSET + int(seed))
            clean[c] = prof
            z = np.asarray(prof["sample_depth_mm"], float) + rng.normal(0.0, noise_mm, len(prof["sample_depth_mm"]))
            m = MeasuredCondition(c, float(z.mean()), float(z[z.size // 2]), float(0.5 * (z[0] + z[-1])),
                                  [float(x) for x in prof["sample_x_mm"]], [float(x) for x in z])
            if include_loaded and "loaded_sample_depth_mm" in prof:
                zl = np.asarray(prof["loaded_sample_depth_mm"], float) + rng.normal(0.0, noise_mm, z.size)
                m.loaded_sample_depth_mm = [float(x) for x in zl]
            conds.append(m)
    data = MeasuredData(conds, source="twin")
    return (data, clean) if return_clean else data


def validate(simulate, params="xia2025", effects=None, strengths=(0.5, 1.0), noise_levels_mm=(0.1, 0.3),
             seeds=(1,), holdout=None, progress=None, should_stop=None, depths_mm=GRID_DEPTHS_MM,
             speeds_mm_s=GRID_SPEEDS_MM_S, heldout_from: str = "runs", twin_simulate=None,
             null_beds: int = NULL_BEDS_DEFAULT) -> dict:
    """Blind diagnosis of twins of every effect (module docstring); the twins are made on
    ``depths_mm`` x ``speeds_mm_s``, the diagnoses predict held-out conditions from
    ``heldout_from`` (see :func:`dem.diagnosis.diagnose.diagnose`).  ``twin_simulate`` makes the
    twins (default: ``simulate``): a diagnosis that averages several beds
    (:class:`~dem.diagnosis.simulators.BedAveragedSimulator`) still faces twins of one bed each,
    as a measurement is of one tray.  ``null_beds``: as :func:`~dem.diagnosis.diagnose.diagnose`
    (the null beds are the same for every twin, so they are simulated once)."""
    twin_simulate = simulate if twin_simulate is None else twin_simulate
    t0 = time.perf_counter()
    names = list(effects) if effects else [e.name for e in list_effects()]
    if "none" not in names:
        names.append("none")
    cases = []
    for truth in names:
        st = strengths if get_effect(truth).n_parameters else [0.0] * len(strengths)
        for s_i, (s, noise, seed) in enumerate(itertools.product(st, noise_levels_mm, seeds)):
            cases.append((truth, s, noise, seed + (1000 * s_i if truth == "none" else 0)))
    results, twin_faults = [], []
    for i, (truth, s, noise, seed) in enumerate(cases):
        if should_stop and should_stop():
            from ..stopping import Stopped
            raise Stopped()
        if progress:
            progress(i / len(cases), f"twin {truth} strength {s:g} noise {noise:g} mm")
        try:
            data, clean = make_twin(truth, s, noise, seed, twin_simulate, params, return_clean=True,
                                    depths_mm=depths_mm, speeds_mm_s=speeds_mm_s)
        except RunFault as fault:
            twin_faults.append({"truth": truth, "strength": s, "noise_mm": noise, "seed": seed, "fault": str(fault)})
            continue
        r = diagnose(data, simulate, params, effects=names, holdout=holdout, heldout_from=heldout_from,
                     null_beds=null_beds)
        arr = r["_arrays"]
        obs, held = arr["observations"], arr["heldout_index"]
        y_clean = predict(obs, clean)
        base = arr["baseline"]
        best = r["best_effect"]
        pred = arr["details"][best]["fold_pred"] if best != "none" else base
        rb = math.sqrt(np.mean((base[held] - y_clean[held]) ** 2))
        ra = math.sqrt(np.mean((pred[held] - y_clean[held]) ** 2))
        row = next(x for x in r["ranking"] if x["effect"] == best)
        results.append({"truth": truth, "strength": s, "noise_mm": noise, "seed": seed, "identified": best,
                        "correct": best == truth, "gap_closed_fraction": row["gap_closed_fraction"],
                        "systematic_gap_closed_fraction": (1 - ra / rb) if rb > 1e-9 else None,
                        "heldout_rmse_before_mm": row["heldout_rmse_before_mm"],
                        "heldout_rmse_after_mm": row["heldout_rmse_after_mm"],
                        "fitted_parameters": {k: v["value"] for k, v in row["fitted_parameters"].items()},
                        "true_parameters": twin_values(truth, s) if truth != "none" else {}})
    labels = names
    confusion = {t: {p: 0 for p in labels} for t in labels}
    for x in results:
        confusion[x["truth"]][x["identified"]] += 1
    by_noise = {}
    for noise in noise_levels_mm:
        sel = [x for x in results if x["noise_mm"] == noise]
        effect_rows = [x for x in sel if x["truth"] != "none" and x["correct"]]
        by_noise[f"{noise:g}"] = {
            "n": len(sel), "accuracy": float(np.mean([x["correct"] for x in sel])),
            "false_attributions_for_none": sum(1 for x in sel if x["truth"] == "none" and not x["correct"]),
            "none_cases": sum(1 for x in sel if x["truth"] == "none"),
            "median_gap_closed_fraction": float(np.median([x["gap_closed_fraction"] for x in effect_rows]))
            if effect_rows else None,
            "median_systematic_gap_closed_fraction": float(np.median(
                [x["systematic_gap_closed_fraction"] for x in effect_rows])) if effect_rows else None,
            "accuracy_by_strength": {f"{s:g}": float(np.mean([x["correct"] for x in sel
                                                               if x["strength"] == s and x["truth"] != "none"]))
                                     for s in strengths}}
    if progress:
        progress(1.0, "validation done")
    return {"simulator": getattr(simulate, "name", "custom"), "fidelity": getattr(simulate, "fidelity", None),
            "params": str(params), "labels": labels, "confusion": confusion, "by_noise": by_noise,
            "accuracy": float(np.mean([x["correct"] for x in results])),
            "false_attributions_for_none": sum(1 for x in results if x["truth"] == "none" and not x["correct"]),
            "cases": results, "twin_faults": twin_faults, "strengths": list(strengths), "noise_levels_mm": list(noise_levels_mm),
            "seeds": list(seeds), "depths_mm": list(depths_mm), "speeds_mm_s": list(speeds_mm_s),
            "heldout_from": heldout_from, "pooled_speed_mm_s": getattr(simulate, "pooled_speed_mm_s", None),
            "beds": getattr(simulate, "beds", 1), "null_beds": int(null_beds),
            "simulator_runs": getattr(simulate, "runs", None), "wall_time_s": time.perf_counter() - t0}


def confusion_table(v: dict) -> str:
    """Markdown confusion matrix (rows: truth, columns: identified)."""
    labels = v["labels"]
    short = {n: n.replace("elastoplastic_adhesion", "eepa").replace("material_stiffness", "stiffness")
             .replace("bonded_particles", "bonds").replace("rolling_model", "rolling")
             .replace("wall_friction", "wall").replace("particle_shape", "shape") for n in labels}
    out = ["| truth \\ identified | " + " | ".join(short[n] for n in labels) + " |",
           "|---|" + "---|" * len(labels)]
    for t in labels:
        out.append(f"| {short[t]} | " + " | ".join(str(v["confusion"][t][p]) for p in labels) + " |")
    return "\n".join(out)
