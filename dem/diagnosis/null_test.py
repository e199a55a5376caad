"""Bed-replicate null test: does a candidate fit the data better than it fits the baseline itself?

Every grid value of a candidate is simulated on the diagnosis's one bed, and a DEM bed's
grain-scale relief differs from bed to bed by about as much as the candidate effects (at
``standard``, 1.1 mm RMS per sampling point).  The interpolated response through those grid
values therefore also fits relief, far more freely than the 1-2 parameters that AICc charges,
so delta AICc alone is not conservative.  This test measures what a candidate's grid reaches
when there is no effect at all:

* the baseline is simulated on B further beds (seeds ``seed + NULL_SEED_OFFSET + j``), and each
  of these null profiles is taken as data;
* the candidate is fitted to it; its improvement over the baseline is
  ``T_j = SSE(baseline) - SSE(fit)`` (the same grid fit as on the measured data);
* on the measured data the improvement is ``T``.  The candidate passes when ``T`` exceeds every
  ``T_j`` (a Monte Carlo test, Davison & Hinkley 1997, section 4.2) *and* the p-value of ``T``
  under a scaled chi-square fitted to the ``T_j`` by moments (``T_j ~ c chi2_nu``: ``c nu`` =
  mean, ``2 c^2 nu`` = variance; Satterthwaite 1946) is below ``alpha / m``, Bonferroni over the
  ``m`` candidates tested.  A fit through ``g`` grid values can use at most ``g`` directions of
  relief, so ``nu`` is capped at ``g``: a few null beds that happen to agree closely cannot make
  the null narrower than a chi-square of that many degrees of freedom.

With a simulator whose beds differ by little against the measurement noise (the surrogate), the
``T_j`` are small and the test passes whatever delta AICc passes; on DEM beds it turns fits of
bed relief into ``none``.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.stats import chi2

__all__ = ["NULL_SEED_OFFSET", "NULL_BEDS_DEFAULT", "NULL_BEDS_MAX", "NULL_ALPHA", "null_seeds",
           "scaled_chi2_pvalue", "null_evidence", "relief_summary"]

NULL_SEED_OFFSET = 500          # beds 500.. : apart from the diagnosis's (0..15) and the twins' (1000..)
NULL_BEDS_DEFAULT = 4
NULL_BEDS_MAX = 32
NULL_ALPHA = 0.05


def null_seeds(seed: int, beds: int) -> list[int]:
    """Bed seeds of the null profiles."""
    if not 0 <= int(beds) <= NULL_BEDS_MAX:
        raise ValueError(f"null_beds = {beds} is not allowed; allowed: an integer 0 to {NULL_BEDS_MAX}")
    return [int(seed) + NULL_SEED_OFFSET + j for j in range(int(beds))]


def scaled_chi2_pvalue(t: float, null_t, max_dof: float | None = None) -> float:
    """P(T >= t) under ``c chi2_nu`` matched to the mean and variance of ``null_t`` (at least two),
    ``nu`` at most ``max_dof`` (then ``c`` = mean / ``nu``).

    Null improvements that are all zero (beds that do not differ) give p = 0 for any t > 0."""
    null_t = np.maximum(np.asarray(null_t, float), 0.0)
    if null_t.size < 2:
        raise ValueError("the scaled chi-square needs at least two null improvements")
    if t <= 0:
        return 1.0
    m, v = float(null_t.mean()), float(null_t.var(ddof=1))
    if m <= 1e-300:
        return 0.0
    nu = 2 * m * m / v if v > 1e-300 else math.inf
    if max_dof is not None:
        nu = min(nu, float(max_dof))
    if math.isinf(nu):                  # identical null improvements and no cap: a point mass at m
        return 0.0 if t > m else 1.0
    return float(chi2.sf(t / (m / nu), nu))


def null_evidence(t: float, null_t, n_candidates: int, grid_values: int | None = None,
                  alpha: float = NULL_ALPHA) -> dict:
    """The test of the module docstring for one candidate (``grid_values``: its grid size, the cap
    on the degrees of freedom): its numbers and ``passes``."""
    null_t = [float(x) for x in null_t]
    exceed = sum(1 for x in null_t if x >= t)
    p = scaled_chi2_pvalue(t, null_t, grid_values)
    threshold = alpha / max(1, int(n_candidates))
    return {"improvement_mm2": float(t), "null_improvements_mm2": null_t,
            "monte_carlo_p": (1 + exceed) / (1 + len(null_t)), "p_value": p, "p_threshold": threshold,
            "passes": bool(t > 0 and exceed == 0 and p <= threshold)}


def relief_summary(baseline: np.ndarray, null_preds: list[np.ndarray], gap: np.ndarray, seeds) -> dict:
    """How far the baseline on other beds lies from the diagnosis's own bed, against the gap."""
    d = np.array([p - baseline for p in null_preds])
    rms = float(math.sqrt(np.mean(d ** 2)))
    gap_rms = float(math.sqrt(np.mean(np.square(gap))))
    return {"beds": len(null_preds), "seeds": [int(s) for s in seeds],
            "rms_vs_baseline_mm": rms, "gap_rms_mm": gap_rms,
            "summary": (f"the baseline on {len(null_preds)} other beds differs from its own bed by "
                        f"{rms:.2f} mm RMS per observation; the gap is {gap_rms:.2f} mm RMS"
                        f" ({gap_rms / rms:.1f} times that)" if rms > 0 else
                        f"the baseline on {len(null_preds)} other beds does not differ from its own bed")}
