"""Where the gap lies: residuals dZ = simulated - measured by position, condition and phase.

* position: sampling points are grouped into centre (|x| <= 4 mm), rim (|x| > max(4 mm, 2/3 of the
  outermost sampling point)) and flank (between); with mean-only data the centre / end depths
  stand for centre / rim.  Reported: share of the squared gap and mean dZ per zone.
* condition: the mean dZ of each condition, a two-way ANOVA of those residuals on speed and
  depth (:func:`dem.experiments.hole_measure.two_way_anova`, additive model with one value per
  cell), and the least-squares slope of dZ against depth.
* phase: where loaded-phase profiles (head at maximum depth) exist, the gap with the head in place
  against the gap after rebound.
* summary: one plain-words sentence, e.g. "84 % of the squared gap lies within 4 mm of the axis;
  it grows with depth; speed has no effect".
"""
from __future__ import annotations

import math

import numpy as np

from ..experiments.hole_measure import two_way_anova

CENTRE_MM = 4.0
ALPHA = 0.05


def zone(x_mm: float, x_max_mm: float) -> str:
    ax = abs(x_mm)
    if ax <= CENTRE_MM:
        return "centre"
    if ax > max(CENTRE_MM, 2.0 / 3.0 * x_max_mm):
        return "rim"
    return "flank"


def localise(observations, measured_values, simulated_values, data=None) -> dict:
    """Localisation of dZ = simulated - measured over the observations (module docstring)."""
    y = np.asarray(measured_values, float)
    s = np.asarray(simulated_values, float)
    r = s - y
    final = [i for i, o in enumerate(observations) if o.phase == "final"]
    points = [i for i in final if observations[i].kind == "point"]
    xmax = {}
    for i in points:
        o = observations[i]
        xmax[o.conditions] = max(xmax.get(o.conditions, 0.0), abs(o.x_mm))
    zones = {"centre": [], "flank": [], "rim": []}
    for i in final:
        o = observations[i]
        if o.kind == "point":
            zones[zone(o.x_mm, xmax[o.conditions])].append(i)
        elif o.kind == "centre":
            zones["centre"].append(i)
        elif o.kind == "end":
            zones["rim"].append(i)
    zoned = [i for z in zones.values() for i in z]
    total = float(np.sum(r[zoned] ** 2)) if zoned else 0.0
    by_zone = {z: {"n": len(ix), "mean_dZ_mm": float(np.mean(r[ix])) if ix else None,
                   "rms_dZ_mm": float(math.sqrt(np.mean(r[ix] ** 2))) if ix else None,
                   "share_of_squared_gap": float(np.sum(r[ix] ** 2) / total) if ix and total > 0 else None}
               for z, ix in zones.items()}
    # per condition: mean dZ of the condition's mean depth
    cond_res: dict = {}
    for i in final:
        o = observations[i]
        if o.kind in ("point", "mean") and len(o.conditions) == 1:
            cond_res.setdefault(o.conditions[0], []).append(r[i])
    rows = [{"depth_mm": c.depth_mm, "speed_mm_s": c.speed_mm_s, "dZ_mm": float(np.mean(v))}
            for c, v in sorted(cond_res.items())]
    anova, slope, p_depth, p_speed = None, None, None, None
    depths = sorted({row["depth_mm"] for row in rows})
    speeds = sorted({row["speed_mm_s"] for row in rows})
    if len(depths) >= 2 and len(speeds) >= 2 and len(rows) > len(depths) + len(speeds) - 1:
        try:
            anova = two_way_anova(rows, response="dZ_mm")
            p_depth = anova["sources"]["depth_mm"]["p"]
            p_speed = anova["sources"]["speed_mm_s"]["p"]
        except Exception as exc:  # degenerate table (e.g. exact zeros)
            anova = {"error": str(exc)}
    if len(depths) >= 2:
        d = np.array([row["depth_mm"] for row in rows])
        z = np.array([row["dZ_mm"] for row in rows])
        slope = float(np.polyfit(d, z, 1)[0])
    per_depth = {}
    for D in depths:
        sel = [row["dZ_mm"] for row in rows if row["depth_mm"] == D]
        entry = {"mean_dZ_mm": float(np.mean(sel))}
        for kind in ("centre", "end"):
            vals = [r[i] for i in final if observations[i].kind == kind and observations[i].depth_mm == D]
            if not vals:
                vals = [r[i] for i in points if observations[i].depth_mm == D and
                        (abs(observations[i].x_mm) < 1e-9 if kind == "centre"
                         else abs(abs(observations[i].x_mm) - xmax[observations[i].conditions]) < 1e-9)]
            entry[f"{kind}_dZ_mm"] = float(np.mean(vals)) if vals else None
        per_depth[f"{D:g}"] = entry
    phase = None
    loaded = [i for i, o in enumerate(observations) if o.phase == "loaded"]
    if loaded and points:
        rl = float(math.sqrt(np.mean(r[loaded] ** 2)))
        rf = float(math.sqrt(np.mean(r[points] ** 2)))
        phase = {"rms_dZ_loaded_mm": rl, "rms_dZ_after_rebound_mm": rf,
                 "gap_arises": "after the head leaves (rebound)" if rl < 0.5 * rf else
                 ("with the head in place" if rf < 0.5 * rl else "in both phases")}
    deeper = sum(1 for row in rows if row["dZ_mm"] > 0)
    words = []
    share_c = by_zone["centre"]["share_of_squared_gap"]
    if share_c is not None:
        if points:
            words.append(f"{100 * share_c:.0f} % of the squared gap lies within {CENTRE_MM:g} mm of the axis")
        else:
            words.append(f"{100 * share_c:.0f} % of the squared centre/end gap is at the centre")
    if slope is not None:
        if p_depth is not None and p_depth < ALPHA:
            words.append(f"it {'grows' if slope * np.sign(np.mean([row['dZ_mm'] for row in rows])) > 0 else 'shrinks'} "
                         f"with depth (p = {p_depth:.2g})")
        elif p_depth is not None:
            words.append(f"depth has no significant effect (p = {p_depth:.2g})")
        else:
            words.append(f"dZ changes by {slope:+.3f} mm per mm of depth")
    if p_speed is not None:
        words.append(f"speed has no effect (p = {p_speed:.2g})" if p_speed >= ALPHA
                     else f"speed matters (p = {p_speed:.2g})")
    if rows:
        words.append(f"the simulation is deeper than the measurement in {deeper} of {len(rows)} conditions")
    if phase:
        words.append(f"the gap arises {phase['gap_arises']}")
    return {"by_zone": by_zone, "by_condition": rows, "by_depth": per_depth, "anova": anova,
            "dZ_slope_per_mm_depth": slope, "p_depth": p_depth, "p_speed": p_speed, "phase": phase,
            "rms_dZ_mm": float(math.sqrt(np.mean(r[final] ** 2))) if final else None,
            "summary": "; ".join(words)}
