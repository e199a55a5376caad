"""Sim-to-real gap diagnosis: where the gap lies, which candidate effect explains it, how far.

The pressing simulator is injected (``simulate(condition, params, effect, effect_params, seed)``,
:mod:`dem.diagnosis.simulators`), so the whole procedure runs on the DEM or on the surrogate.

1. **Observations** (:func:`build_observations`): one per measured sampling point where a
   profile is given, else the mean depth Z_E per condition plus centre / end depths (per
   condition, or the midpoints of the published depth-level ranges, shared by all speeds).
   Residuals are dZ = simulated - measured [mm] (the paper's sign: positive = simulation deeper).
2. **Where** (:mod:`dem.diagnosis.localise`).
3. **Which**: for each candidate the simulator is run on a small grid of the effect's unit
   coordinates u in [0, 1]^k (k = 1: u = 0, .1, .3, .6, 1; k = 2: the 4 x 4 product of
   0, .15, .5, 1), every observation is interpolated over the grid (cubic where the grid allows)
   and the training sum of squares is minimised with L-BFGS-B inside the prior box.  Held-out
   conditions (leave one depth out, all ways, unless a holdout is given) are predicted by running
   the simulator at each fold's fitted values (``heldout_from = "runs"``, the default), or by
   the candidate's interpolated grid response at those values (``"grid"``: no further runs;
   the grid covers every condition, so this is the simulator's own response surface, and it
   saves 4 x (conditions) runs per candidate on the DEM).  Evidence per candidate: held-out RMSE before /
   after, the fraction of the held-out gap closed (1 - RMSE_after / RMSE_before), AICc of the fit
   to all data against the baseline's (Burnham & Anderson 2002: a candidate with delta AICc > -10
   has no strong support), and the cosine between its sensitivity pattern dZ/du at u = 0 and the
   residual pattern (measured - baseline).
   A candidate *explains* the gap when delta AICc <= -10, its held-out error is below the
   baseline's and (with ``null_beds`` > 0, the default) it fits the data better than it fits the
   baseline simulated on other beds (the bed-replicate null test of
   :mod:`dem.diagnosis.null_test`); the best effect is the explaining candidate with the lowest
   held-out RMSE, else ``none``.
4. **Repose constraint**: where the simulator can estimate the angle of repose
   (``simulate.repose_angle_deg``), a candidate value that moves the angle outside the measured
   32.86 +- 0.85 deg re-calibrates the rolling friction B to restore the baseline's angle, and the
   result says so.
5. **How far**: fitted values with standard errors from the Gauss-Newton covariance
   s^2 (J^T J)^-1 of the all-data fit (s^2 = SSE / (n - k)), in parameter units.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import RegularGridInterpolator
from scipy.optimize import brentq, minimize

from ..parameter_sets import load_parameters
from .data import Condition, MeasuredData
from .effects import get_effect, list_effects
from .localise import localise
from .null_test import NULL_BEDS_DEFAULT, null_evidence, null_seeds, relief_summary
from .simulators import RunFault

__all__ = ["Observation", "build_observations", "predict", "diagnose", "parse_holdout",
           "REPOSE_MEASURED_DEG", "REPOSE_SD_DEG", "AICC_THRESHOLD"]

REPOSE_MEASURED_DEG, REPOSE_SD_DEG = 32.86, 0.85
AICC_THRESHOLD = -10.0
GRID_1D = (0.0, 0.1, 0.3, 0.6, 1.0)
GRID_2D = (0.0, 0.15, 0.5, 1.0)
U_MIN_DISCONTINUOUS = 1e-3


@dataclass(frozen=True)
class Observation:
    kind: str                      # point, mean, centre, end
    conditions: tuple              # Conditions averaged over (one, or all speeds at a depth)
    value_mm: float
    x_mm: float | None = None
    phase: str = "final"           # final (after rebound) or loaded (head at maximum depth)

    @property
    def depth_mm(self) -> float:
        return self.conditions[0].depth_mm


def build_observations(data: MeasuredData) -> list[Observation]:
    """Observation list of the measured data (module docstring, step 1)."""
    obs: list[Observation] = []
    for m in data.conditions:
        c = (m.condition,)
        if m.has_profile:
            for x, z in zip(m.sample_x_mm, m.sample_depth_mm):
                obs.append(Observation("point", c, float(z), float(x)))
            if m.loaded_sample_depth_mm:
                for x, z in zip(m.sample_x_mm, m.loaded_sample_depth_mm):
                    obs.append(Observation("point", c, float(z), float(x), "loaded"))
            continue
        obs.append(Observation("mean", c, float(m.ZE_mm)))
        if m.centre_depth_mm is not None:
            obs.append(Observation("centre", c, float(m.centre_depth_mm)))
        if m.end_depth_mm is not None:
            obs.append(Observation("end", c, float(m.end_depth_mm)))
    profiled = {m.condition.depth_mm for m in data.conditions if m.has_profile}
    for depth, rng in sorted(data.ranges.items()):
        if depth in profiled:
            continue
        conds = tuple(k for k in data.keys() if math.isclose(k.depth_mm, depth)
                      and not any(o.kind in ("centre", "end") and o.conditions == (k,) for o in obs))
        if not conds:
            continue
        for point in ("centre", "end"):
            if point in rng:
                obs.append(Observation(point, conds, 0.5 * (rng[point][0] + rng[point][1])))
    return obs


def _value(obs: Observation, prof: dict) -> float:
    if obs.kind == "point":
        key = "sample_depth_mm" if obs.phase == "final" else "loaded_sample_depth_mm"
        if key not in prof:
            raise ValueError(f"the simulator gives no {key} for {obs.conditions[0].label}")
        return float(np.interp(obs.x_mm, prof["sample_x_mm"], prof[key]))
    if obs.kind == "mean":
        return float(prof["mean_depth_mm"])
    if obs.kind == "centre":
        return float(prof["centre_depth_mm"])
    return float(prof["end_depth_mm"])


def predict(observations, profiles: dict) -> np.ndarray:
    """Simulated value of every observation from ``profiles`` {Condition: profile dict}."""
    return np.array([np.mean([_value(o, profiles[c]) for c in o.conditions]) for o in observations])


def parse_holdout(text) -> list[tuple[str, float]] | None:
    """``"depth=15"`` / ``"speed=8"`` / ``"depth=10,depth=15"`` -> [(factor, level)]; None/"" -> None
    (leave each depth out in turn)."""
    if text in (None, "", "all"):
        return None
    out = []
    for part in str(text).split(","):
        k, _, v = part.partition("=")
        k = k.strip()
        if k not in ("depth", "speed") or not v.strip():
            raise ValueError(f"holdout = {text!r}: expected depth=<mm> or speed=<mm/s>")
        out.append((k, float(v)))
    return out


def _folds(data: MeasuredData, holdout):
    keys = data.keys()
    if holdout is None:
        if len(data.depths()) < 2:
            raise ValueError("leave-one-depth-out needs at least two pressing depths")
        return [(f"depth={d:g}", [k for k in keys if math.isclose(k.depth_mm, d)]) for d in data.depths()]
    folds = []
    for factor, level in holdout:
        attr = "depth_mm" if factor == "depth" else "speed_mm_s"
        held = [k for k in keys if math.isclose(getattr(k, attr), level)]
        if not held:
            raise ValueError(f"holdout {factor}={level:g}: no measured condition at that level")
        if len(held) == len(keys):
            raise ValueError(f"holdout {factor}={level:g} leaves nothing to fit on")
        folds.append((f"{factor}={level:g}", held))
    return folds


def _aicc(sse: float, n: int, k: int) -> float:
    sse = max(sse, 1e-300)
    corr = 2 * k * (k + 1) / (n - k - 1) if n - k - 1 > 0 else math.inf
    return n * math.log(sse / n) + 2 * k + corr


class _Constrained:
    """Parameter sets per effect value, re-calibrating B where the repose angle leaves the band."""

    def __init__(self, simulate, params, seed):
        self.simulate, self.seed = simulate, seed
        self.base = load_parameters(params)
        self.repose = getattr(simulate, "repose_angle_deg", None)
        self.base_angle = self.repose(self.base, "none", {}, seed) if self.repose else None
        self._cache: dict = {}

    def params_for(self, effect, values):
        key = (effect, tuple(sorted((k, round(float(v), 12)) for k, v in values.items())))
        if key in self._cache:
            return self._cache[key]
        if self.repose is None or effect == "none":
            res = (self.base, None)
        else:
            ang = self.repose(self.base, effect, values, self.seed)
            if abs(ang - REPOSE_MEASURED_DEG) <= REPOSE_SD_DEG:
                res = (self.base, {"angle_deg": ang, "recalibrated": False})
            else:
                d = self.base.to_dict()
                d.pop("defaulted_factors", None)

                def f(b):
                    dd = {**d, "factors": {**d["factors"], "B": b}}
                    return self.repose(dd, effect, values, self.seed) - self.base_angle
                try:
                    b_new = brentq(f, 0.0, 1.0, xtol=1e-7)
                    d["factors"] = {**d["factors"], "B": b_new}
                    ps = load_parameters(d)
                    res = (ps, {"angle_deg": ang, "recalibrated": True, "B_from": self.base.factors["B"],
                                "B_to": b_new, "angle_after_deg": self.repose(ps, effect, values, self.seed)})
                except ValueError:
                    res = (self.base, {"angle_deg": ang, "recalibrated": False,
                                       "note": "outside the measured band; B cannot restore it"})
        self._cache[key] = res
        return res


class _Candidate:
    """Grid evaluations and the interpolated response of one effect.

    A grid point the simulator cannot run (:class:`RunFault`, e.g. the DEM's exploding overlap
    for a very soft peat) takes its axis level and every stronger level of that axis out of the
    candidate's range: the fit is bounded by the strongest value that ran (``hi``), and the
    faults are reported.  A candidate left with fewer than two levels on an axis raises the fault;
    the diagnosis then ranks it as not run (``evidence["not_run"]``), never as the explanation.
    """

    def __init__(self, effect, ctx):
        self.effect, self.ctx = effect, ctx
        k = effect.n_parameters
        lo = 0.0 if getattr(effect, "continuous_at_zero", True) else U_MIN_DISCONTINUOUS
        axis = np.array(GRID_1D if k == 1 else GRID_2D, float)
        axis[0] = max(axis[0], lo)
        self.lo = lo
        mesh = np.stack(np.meshgrid(*([axis] * k), indexing="ij"), axis=-1).reshape(-1, k)
        runs, self.faults = [], []
        for u in mesh:
            try:
                runs.append(ctx.run_all(effect.name, u))
            except RunFault as fault:
                runs.append(None)
                self.faults.append({"unit_coordinates": [float(x) for x in u],
                                    "values": effect.from_unit(u), "fault": str(fault)})
        keep = [np.ones(len(axis), bool) for _ in range(k)]

        def kept(u):
            return all(keep[j][np.searchsorted(axis, u[j])] for j in range(k))

        failed = [u for u, v in zip(mesh, runs) if v is None]
        for u in sorted(failed, key=lambda u: -max(u)):
            if kept(u):
                j = int(np.argmax(u))                       # the strongest coordinate goes
                keep[j] &= axis < u[j]
                if keep[j].sum() < 2:
                    raise RunFault(f"candidate {effect.name}: too few grid values run on its axis "
                                   f"{effect.parameters[j].name}; {self.faults[0]['fault']}")
        self.axes = [axis[m] for m in keep]
        self.hi = np.array([a[-1] for a in self.axes])
        inside = [i for i, u in enumerate(mesh) if kept(u)]
        mesh = mesh[inside]
        vals = np.stack([runs[i] for i in inside])                                 # (m, n_obs)
        shape = tuple(len(a) for a in self.axes) + (vals.shape[1],)
        method = "cubic" if min(len(a) for a in self.axes) >= 4 else "linear"
        self.interp = RegularGridInterpolator(self.axes, vals.reshape(shape), method=method)
        self.mesh, self.vals = mesh, vals

    def response(self, u) -> np.ndarray:
        u = np.clip(np.asarray(u, float), self.lo, self.hi)
        return self.interp(u[None, :])[0]

    def fit(self, idx, y):
        """u* minimising the sum of squares over observations ``idx``."""
        def sse(u):
            r = self.response(u)[idx] - y[idx]
            return float(r @ r)
        grid_sse = ((self.vals[:, idx] - y[idx]) ** 2).sum(1)
        starts = [self.mesh[int(np.argmin(grid_sse))], np.full(self.effect.n_parameters, 0.5)]
        best = None
        for s in starts:
            r = minimize(sse, np.clip(s, self.lo, self.hi), method="L-BFGS-B",
                         bounds=[(self.lo, h) for h in self.hi])
            if best is None or r.fun < best.fun:
                best = r
        return np.clip(best.x, self.lo, self.hi), float(best.fun)

    def jacobian(self, u, idx, h=1e-3):
        cols = []
        for j in range(len(u)):
            a, b = u.copy(), u.copy()
            a[j] = max(self.lo, u[j] - h)
            b[j] = min(self.hi[j], u[j] + h)
            cols.append((self.response(b)[idx] - self.response(a)[idx]) / (b[j] - a[j]))
        return np.stack(cols, axis=1)

    def sensitivity(self):
        """dZ/du at the baseline end of the grid, one column per parameter (all observations).

        A parameter that acts only together with another (a bond strength without bond
        stiffness) has no slope there; its column is then the slope from its first grid step
        with the other parameters at their strongest run values.
        """
        k = self.effect.n_parameters
        base = self.ctx.baseline_pred
        cols = []
        for j in range(k):
            step = max(self.axes[j][1] - self.lo, 1e-12)
            u = np.full(k, self.lo)
            u[j] = self.axes[j][1]
            col = (self.response(u) - base) / step
            if np.abs(col).max() <= 1e-9:          # acts only with the others: where they act
                a, b = self.hi.copy(), self.hi.copy()
                a[j], b[j] = self.lo, self.axes[j][1]
                col = (self.response(b) - self.response(a)) / step
            cols.append(col)
        return np.stack(cols, axis=1)


class _Context:
    def __init__(self, data, simulate, params, seed, progress, should_stop):
        self.data, self.simulate, self.seed = data, simulate, seed
        self.obs = build_observations(data)
        self.y = np.array([o.value_mm for o in self.obs])
        self.keys = data.keys()
        self.constrained = _Constrained(simulate, params, seed)
        self.progress, self.should_stop = progress, should_stop
        self.baseline_profiles = self.profiles("none", {})
        self.baseline_pred = predict(self.obs, self.baseline_profiles)

    def profiles(self, effect, values, keys=None, seed=None):
        ps, _ = self.constrained.params_for(effect, values)
        if self.should_stop and self.should_stop():
            from ..stopping import Stopped
            raise Stopped()
        seed = self.seed if seed is None else seed
        return {k: self.simulate(k, ps, effect, values, seed) for k in (keys or self.keys)}

    def values(self, effect, u):
        return get_effect(effect).from_unit(u)

    def run_all(self, effect, u):
        return predict(self.obs, self.profiles(effect, self.values(effect, u)))

    def idx_for(self, keys):
        ks = set(keys)
        return np.array([i for i, o in enumerate(self.obs) if all(c in ks for c in o.conditions)], int)


def _rmse(r):
    return float(math.sqrt(np.mean(np.square(r)))) if len(r) else float("nan")


def _cosine(a, b):
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    return float(a @ b / (na * nb)) if na > 0 and nb > 0 else 0.0


def _mean_abs_dz(ctx, pred, idx):
    """Mean |dZ| of the condition means among observations idx (point data averaged per condition)."""
    by = {}
    for i in idx:
        o = ctx.obs[i]
        if o.kind in ("point", "mean") and o.phase == "final":
            by.setdefault(o.conditions, []).append(pred[i] - ctx.y[i])
    return float(np.mean([abs(np.mean(v)) for v in by.values()])) if by else None


HELDOUT_FROM = ("runs", "grid")


def diagnose(measured: MeasuredData, simulate, params="xia2025", effects=None, holdout=None, seed: int = 0,
             progress=None, should_stop=None, heldout_from: str = "runs",
             null_beds: int = NULL_BEDS_DEFAULT) -> dict:
    """Run the diagnosis (module docstring).  ``effects``: names (default: every candidate);
    ``holdout``: None (leave each depth out) or [(factor, level)] from :func:`parse_holdout`;
    ``heldout_from``: "runs" or "grid" (module docstring, step 3); ``null_beds``: beds of the
    baseline for the bed-replicate null test (:mod:`dem.diagnosis.null_test`; 0 = no test)."""
    if heldout_from not in HELDOUT_FROM:
        raise ValueError(f"heldout_from = {heldout_from!r} is not allowed; allowed: {', '.join(HELDOUT_FROM)}")
    seeds_null = null_seeds(seed, null_beds)
    t0 = time.perf_counter()
    names = [e.name for e in list_effects()] if not effects else list(effects)
    cands = [get_effect(n) for n in names if n != "none"]
    folds = _folds(measured, holdout)
    ctx = _Context(measured, simulate, params, seed, progress, should_stop)
    n, y, base = len(ctx.obs), ctx.y, ctx.baseline_pred
    if n < 3:
        raise ValueError("the measured data give fewer than three observations")
    all_idx = np.arange(n)
    fold_idx = [(label, ctx.idx_for([k for k in ctx.keys if k not in held]), ctx.idx_for(held), held)
                for label, held in folds]
    held_all = np.concatenate([f[2] for f in fold_idx])
    before = base[held_all] - y[held_all]
    sse_base = float(((base - y) ** 2).sum())
    aicc_none = _aicc(sse_base, n, 0)
    target = y - base
    loc = localise(ctx.obs, y, base, measured)
    null_y, null_ran, null_faults = [], [], []
    for s_null in seeds_null:
        try:
            null_y.append(predict(ctx.obs, ctx.profiles("none", {}, seed=s_null)))
            null_ran.append(s_null)
        except RunFault as fault:
            null_faults.append({"seed": s_null, "fault": str(fault)})
    null_used = len(null_y) >= 2
    relief = None
    if seeds_null:
        relief = {**(relief_summary(base, null_y, base - y, null_ran) if null_y else {"beds": 0, "seeds": []}),
                  "requested_beds": len(seeds_null), "faults": null_faults, "test_used": null_used}
        if not null_used:
            relief["note"] = "fewer than two null beds ran: the gate is delta AICc alone"
    ranking, details = [], {}
    for ci, eff in enumerate(cands):
        if progress:
            progress(0.05 + 0.9 * ci / max(1, len(cands)), f"candidate {eff.name}")
        try:
            cand = _Candidate(eff, ctx)
        except RunFault as fault:      # too little of its range runs: ranked, never chosen
            rb = _rmse(before)
            ranking.append({"effect": eff.name, "fitted_parameters": {}, "heldout_rmse_before_mm": rb,
                            "heldout_rmse_after_mm": rb, "gap_closed_fraction": 0.0,
                            "evidence": {"explains": False, "n_parameters": eff.n_parameters,
                                         "not_run": str(fault), "signature": eff.signature}})
            continue
        fold_preds, fold_fits = np.empty(0), []
        for label, tr, te, held in fold_idx:
            u, _ = cand.fit(tr, y)
            vals = eff.from_unit(u)
            if heldout_from == "grid":
                pred_te = cand.response(u)[te]
            else:
                pred_te = predict([ctx.obs[i] for i in te], ctx.profiles(eff.name, vals, held))
            fold_preds = np.concatenate([fold_preds, pred_te])
            fold_fits.append({"fold": label, "fitted_parameters": vals,
                              "heldout_rmse_before_mm": _rmse(base[te] - y[te]),
                              "heldout_rmse_after_mm": _rmse(pred_te - y[te])})
        after = fold_preds - y[held_all]
        u_all, sse_fit_all = cand.fit(all_idx, y)
        vals_all = eff.from_unit(u_all)
        full_pred = (cand.response(u_all) if heldout_from == "grid"
                     else predict(ctx.obs, ctx.profiles(eff.name, vals_all)))
        sse_full = float(((full_pred - y) ** 2).sum())
        k = eff.n_parameters
        aicc = _aicc(sse_full, n, k)
        J = cand.jacobian(u_all, all_idx)
        s2 = sse_full / max(1, n - k)
        fitted = {}
        try:
            jtj = J.T @ J
            cov = s2 * np.linalg.inv(jtj) if np.linalg.cond(jtj) < 1e10 else None
        except np.linalg.LinAlgError:
            cov = None
        for j, p in enumerate(eff.parameters):
            sd_u = math.sqrt(cov[j, j]) if cov is not None and cov[j, j] >= 0 else None
            fitted[p.name] = {"value": vals_all[p.name], "sd": None if sd_u is None else abs(sd_u * p.dvalue_du(u_all[j])),
                              "unit": p.unit, "prior_range": list(p.prior_range), "unit_coordinate": float(u_all[j]),
                              "at_prior_bound": bool(u_all[j] <= cand.lo + 1e-6 or u_all[j] >= 1 - 1e-6),
                              "at_run_bound": bool(u_all[j] >= cand.hi[j] - 1e-6)}
        S = cand.sensitivity()
        cosines = [_cosine(S[:, j], target) for j in range(k)]
        if k > 1 and np.linalg.matrix_rank(S) == k:
            proj = S @ np.linalg.lstsq(S, target, rcond=None)[0]
            multi = float(np.linalg.norm(proj) / max(np.linalg.norm(target), 1e-300))
        else:
            multi = abs(cosines[0]) if cosines else 0.0
        rb, ra = _rmse(before), _rmse(after)
        cv_before, cv_after = float(before @ before), float(after @ after)
        explains = bool(aicc - aicc_none <= AICC_THRESHOLD and cv_after < cv_before)
        null = None
        if null_used:
            t_data = sse_base - sse_fit_all
            t_null = [float(((base - yj) ** 2).sum()) - cand.fit(all_idx, yj)[1] for yj in null_y]
            null = null_evidence(t_data, t_null, len(cands), grid_values=len(cand.mesh))
            explains = explains and null["passes"]
        _, repose = ctx.constrained.params_for(eff.name, vals_all)
        ranking.append({
            "effect": eff.name, "fitted_parameters": fitted,
            "heldout_rmse_before_mm": rb, "heldout_rmse_after_mm": ra,
            "gap_closed_fraction": (1.0 - ra / rb) if rb > 0 else 0.0,
            "evidence": {
                "explains": explains, "n_parameters": k, "aicc": aicc, "delta_aicc_vs_none": aicc - aicc_none,
                "cv_sse_before_mm2": cv_before, "cv_sse_after_mm2": cv_after,
                "fit_rmse_all_mm": _rmse(full_pred - y), "fit_rmse_baseline_mm": _rmse(base - y),
                "heldout_abs_dZ_before_mm": _mean_abs_dz(ctx, base, held_all),
                "heldout_abs_dZ_after_mm": _mean_abs_dz(ctx, _scatter(n, held_all, fold_preds, base), held_all),
                "squared_gap_closed_fraction": 1.0 - cv_after / cv_before if cv_before > 0 else 0.0,
                "pattern_cosine": cosines, "pattern_match": multi,
                "signature": eff.signature, "repose": repose, "folds": fold_fits, "null_test": null,
                "grid_runs": int(len(cand.mesh)), "run_faults": cand.faults,
                "strongest_run_unit": [float(h) for h in cand.hi]}})
        details[eff.name] = {"full_pred": full_pred, "fold_pred": _scatter(n, held_all, fold_preds, base),
                             "grid_u": cand.mesh, "grid_pred": cand.vals, "fitted_u": u_all}
    ranking.sort(key=lambda r: (not r["evidence"]["explains"], "not_run" in r["evidence"],
                                r["heldout_rmse_after_mm"], r["evidence"].get("aicc", math.inf)))
    best = next((r["effect"] for r in ranking if r["evidence"]["explains"]), "none")
    rb = _rmse(before)
    ranking.append({"effect": "none", "fitted_parameters": {}, "heldout_rmse_before_mm": rb,
                    "heldout_rmse_after_mm": rb, "gap_closed_fraction": 0.0,
                    "evidence": {"explains": best == "none", "n_parameters": 0, "aicc": aicc_none,
                                 "delta_aicc_vs_none": 0.0, "cv_sse_before_mm2": float(before @ before),
                                 "cv_sse_after_mm2": float(before @ before),
                                 "fit_rmse_all_mm": _rmse(base - y), "fit_rmse_baseline_mm": _rmse(base - y),
                                 "signature": get_effect("none").signature}})
    best_row = next(r for r in ranking if r["effect"] == best)
    how_far = {"best_effect": best, "heldout_rmse_before_mm": best_row["heldout_rmse_before_mm"],
               "heldout_rmse_after_mm": best_row["heldout_rmse_after_mm"],
               "gap_closed_fraction": best_row["gap_closed_fraction"],
               "heldout_abs_dZ_before_mm": _mean_abs_dz(ctx, base, held_all),
               "heldout_abs_dZ_after_mm": best_row["evidence"].get("heldout_abs_dZ_after_mm",
                                                                    _mean_abs_dz(ctx, base, held_all)),
               "fitted_parameters": best_row["fitted_parameters"]}
    if progress:
        progress(1.0, "diagnosis done")
    return {"simulator": getattr(simulate, "name", "custom"), "fidelity": getattr(simulate, "fidelity", None),
            "params": load_parameters(params).name, "seed": int(seed), "measured": measured.source,
            "n_observations": n, "folds": [f[0] for f in folds], "localisation": loc, "ranking": ranking,
            "best_effect": best, "how_far": how_far, "simulator_runs": getattr(simulate, "runs", None),
            "heldout_from": heldout_from, "pooled_speed_mm_s": getattr(simulate, "pooled_speed_mm_s", None),
            "beds": getattr(simulate, "beds", 1), "bed_relief": relief, "wall_time_s": time.perf_counter() - t0,
            "_arrays": {"observations": ctx.obs, "measured": y, "baseline": base, "details": details,
                        "baseline_profiles": ctx.baseline_profiles, "heldout_index": held_all,
                        "null_predictions": np.array(null_y).reshape(len(null_y), n)}}


def _scatter(n, idx, values, fill):
    out = np.array(fill, float).copy()
    out[idx] = values
    return out
