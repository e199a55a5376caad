"""Pressed-hole measurement on a substrate bed, done the way the paper compared its holes.

Source: Xia et al. (2025), Agronomy 15(4):971, Section 3 (pressing validation, Table 2,
Figures 12–14): the simulated hole's cross-section in a 2 mm thick slice on the XOZ plane through
the head axis; its surface contour; depths below the undisturbed surface at sampling points every
2 mm on both sides of the axis (m = 5, 11, 17 points for 5, 10, 15 mm pressing depth); mean depth
Z = (1/m) sum z_i (Z_S simulated, Z_E measured); deviation dZ = Z_S - Z_E; two-way ANOVA of
pressing speed and depth on the mean depths.

Conventions: positions (N, 3) and radii (N,) in metres, z up; the head axis is vertical through
``axis_xy = (x0, y0)``; x in profiles is ``x - x0``; depths are positive below the undisturbed
surface. Outputs carry units in their names (``_mm``).

Contour (``slice_profile``): a sphere (centre c, radius r) cut by the slab |y - y0| <= w projects
onto the XOZ plane as a disc of radius r_eff = sqrt(r^2 - d^2), d = max(0, |c_y - y0| - w) (the
largest cross-section inside the slab). The contour is the upper envelope of these discs on a fine
x grid (default 0.1 mm, aligned so x = 0 is a node): z_top(x) = max (c_z + sqrt(r_eff^2 - (x -
c_x)^2)). The undisturbed surface (``surface_height``) uses the same "top of the particles"
convention.  Given the bed before pressing, it is that bed's own slab contour
(``slab_surface_height``): its mean height within the nominal hole radius over 8 orientations of
the slab about the axis, so that a bed that was never pressed reads Z_S = 0 in expectation.
Without it, the pressed bed's outer annulus is used: the median over 2 mm x 2 mm columns of the
highest sphere top in each column (``surface_height``), which on a coarse bed can read up to ~1 mm
off the contour's level.

Slice effect: the slab's contour is the highest material anywhere in |y - y0| <= w, so even an
ideal conical hole reads shallower than its axis-plane profile: depth(x) = D - sqrt(x^2 + w^2) /
tan(theta/2) (``ideal_cone_slab_depth_mm``), i.e. w / tan(theta/2) = 0.84 mm shallower at the
centre for w = 1 mm and theta = 100 deg, and nearly unchanged far from the axis.

Probe (``probe_contour``): the measured hole is a 3D scan with a fitted edge (REFERENCE.md), which
cannot enter gaps between grains.  The slab contour of a coarse-grained bed can: at ``standard``
(grains 2.5x) a 0.6 mm wide gap between two grains at the axis read 15.3 mm at x = 0 after a
10 mm press, 7 mm below its neighbours at +-2 mm.  With ``probe_radius`` the contour is the one a
disc of that radius traces rolled over it (a morphological closing of the material): gaps
narrower than the disc are bridged, any surface whose curvature radius exceeds it is unchanged,
and the tip of an ideal 100 deg cone reads rho (1/sin 50 deg - 1) = 0.305 rho shallower.  The
undisturbed surface (``slab_surface_height``) is probed the same way, so an unpressed bed still
reads zero.  The pressing experiment probes with the median grain radius of its bed, so the
probe scales with the coarse-graining (``dem.experiments.pressing``).

Sampling rule (``sampling_points_mm``): x_i = i s, i = -k..k, s = 2 mm, m = 2k + 1 with
k = floor(D tan(theta/2) / s), D the pressing depth and theta the head's included angle (100 deg):
the points that lie inside the nominal hole radius D tan(theta/2). For D = 5, 10, 15 mm this gives
k = 2, 5, 8, i.e. m = 5, 11, 17 and outermost points at +-4, +-10, +-16 mm, as in the paper.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from dem.data import read_csv

__all__ = [
    "HoleResult",
    "sampling_points_mm",
    "ideal_cone_slab_depth_mm",
    "surface_height",
    "slab_surface_height",
    "slice_profile",
    "probe_contour",
    "measure_hole",
    "measured_mean_depth_mm",
    "measured_ranges_mm",
    "plot_hole_profiles",
    "plot_force_displacement",
    "two_way_anova",
]

DEFAULT_HEAD_ANGLE_DEG = 100.0
DEFAULT_SPACING_MM = 2.0


def sampling_points_mm(pressing_depth_mm: float, spacing_mm: float = DEFAULT_SPACING_MM,
                       head_angle_deg: float = DEFAULT_HEAD_ANGLE_DEG) -> np.ndarray:
    """Sampling abscissae [mm] relative to the axis: 0, +-s, ..., +-k s (rule in module doc)."""
    if not pressing_depth_mm > 0:
        raise ValueError(f"pressing_depth_mm = {pressing_depth_mm} must be > 0")
    if not spacing_mm > 0:
        raise ValueError(f"spacing_mm = {spacing_mm} must be > 0")
    if not 0 < head_angle_deg < 180:
        raise ValueError(f"head_angle_deg = {head_angle_deg} must be in (0, 180)")
    radius = pressing_depth_mm * math.tan(math.radians(head_angle_deg) / 2)
    k = int(math.floor(radius / spacing_mm + 1e-9))
    return np.arange(-k, k + 1, dtype=float) * spacing_mm


def ideal_cone_slab_depth_mm(x_mm, pressing_depth_mm: float,
                             head_angle_deg: float = DEFAULT_HEAD_ANGLE_DEG,
                             slice_half_width_mm: float = 1.0) -> np.ndarray:
    """Depth [mm] that the slab contour of an ideal conical hole (no rebound) reads at x [mm].

    D - sqrt(x^2 + w^2) / tan(theta/2), clipped at 0 (see "Slice effect" in the module doc).
    """
    x = np.asarray(x_mm, dtype=float)
    t = math.tan(math.radians(head_angle_deg) / 2)
    return np.maximum(0.0, pressing_depth_mm - np.sqrt(x ** 2 + slice_half_width_mm ** 2) / t)


def _check(positions, radii):
    pos = np.asarray(positions, dtype=float)
    rad = np.asarray(radii, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 3 or rad.shape != (pos.shape[0],):
        raise ValueError("positions must be (N, 3) and radii (N,)")
    return pos, rad


def surface_height(positions, radii, axis_xy=(0.0, 0.0), r_min: float = 0.0,
                   r_max: float = math.inf, cell_size: float = 2e-3, min_cells: int = 4) -> float:
    """Undisturbed surface height [m]: median over xy columns of the highest sphere top z + r.

    Columns are ``cell_size`` squares; a particle counts for the annulus r_min <= rho < r_max
    (rho = horizontal distance of its centre from the axis). Use the whole bed before pressing
    (r_min = 0), or an outer annulus of the pressed bed, clear of the hole and its rim.
    """
    pos, rad = _check(positions, radii)
    rho = np.hypot(pos[:, 0] - axis_xy[0], pos[:, 1] - axis_xy[1])
    sel = (rho >= r_min) & (rho < r_max)
    if not sel.any():
        raise ValueError(f"no particles in the surface annulus {r_min * 1e3:g}–"
                         f"{r_max * 1e3:g} mm from the axis")
    ix = np.floor((pos[sel, 0] - axis_xy[0]) / cell_size).astype(np.int64)
    iy = np.floor((pos[sel, 1] - axis_xy[1]) / cell_size).astype(np.int64)
    top = pos[sel, 2] + rad[sel]
    key = (ix - ix.min()) * (iy.max() - iy.min() + 1) + (iy - iy.min())
    order = np.lexsort((top, key))
    key, top = key[order], top[order]
    last = np.r_[key[1:] != key[:-1], True]  # highest top in each column
    tops = top[last]
    if tops.size < min_cells:
        raise ValueError(f"only {tops.size} surface columns in the annulus (need {min_cells}); "
                         f"widen it")
    return float(np.median(tops))


def slab_surface_height(positions, radii, axis_xy=(0.0, 0.0), radius: float = 10e-3,
                        slice_half_width: float = 1e-3, n_views: int = 8, dx: float = 0.1e-3,
                        probe_radius: float | None = None) -> float:
    """Undisturbed surface height [m] seen the way the hole is read: the mean height of the slab
    contour (:func:`slice_profile`) within ``radius`` of the axis, over ``n_views`` orientations of
    the slab about the axis (0 to 180 deg).  The hole measurement reads its sampling points from
    the same contour, so an unpressed bed reads a mean depth of zero in expectation, whatever the
    roughness of the surface and the size of its particles (a column statistic such as
    :func:`surface_height` reads coarse beds up to ~1 mm high or low).  With ``probe_radius``
    the contour is probed first (:func:`probe_contour`), as the hole's is."""
    pos, rad = _check(positions, radii)
    if not (radius > 0 and n_views >= 1):
        raise ValueError(f"radius = {radius!r} must be > 0 and n_views = {n_views!r} >= 1")
    x0, y0 = axis_xy
    heights = []
    for ang in np.linspace(0.0, math.pi, int(n_views), endpoint=False):
        c, s = math.cos(ang), math.sin(ang)
        q = pos.copy()
        q[:, 0] = x0 + c * (pos[:, 0] - x0) + s * (pos[:, 1] - y0)
        q[:, 1] = y0 - s * (pos[:, 0] - x0) + c * (pos[:, 1] - y0)
        pr = float(probe_radius or 0.0)       # the probe reaches pr beyond the window's edge
        x, z = slice_profile(q, rad, axis_xy, slice_half_width, dx, x_range=(-radius - pr, radius + pr))
        if pr:
            z = probe_contour(x, z, pr)
        heights.append(z[np.isfinite(z) & (np.abs(x) <= radius + 1e-12)])
    h = np.concatenate(heights)
    if h.size < 2:
        raise ValueError(f"no bed surface within {radius * 1e3:g} mm of the axis")
    return float(h.mean())


def slice_profile(positions, radii, axis_xy=(0.0, 0.0), slice_half_width: float = 1e-3,
                  dx: float = 0.1e-3, x_range=None):
    """Upper envelope of the slab's disc sections (module docstring). Returns (x [m], z_top [m]).

    ``x`` is relative to the axis on a grid of step ``dx`` containing 0; ``z_top`` is NaN where no
    disc covers x. ``x_range = (lo, hi)`` [m] limits the grid (default: the slab's extent).
    """
    pos, rad = _check(positions, radii)
    dy = np.abs(pos[:, 1] - axis_xy[1])
    d = np.maximum(0.0, dy - slice_half_width)
    sel = d < rad
    if not sel.any():
        raise ValueError("no particle intersects the measuring slice")
    xc = pos[sel, 0] - axis_xy[0]
    zc = pos[sel, 2]
    re = np.sqrt(rad[sel] ** 2 - d[sel] ** 2)
    lo, hi = (float((xc - re).min()), float((xc + re).max())) if x_range is None else x_range
    j0, j1 = int(math.floor(lo / dx)), int(math.ceil(hi / dx))
    x = np.arange(j0, j1 + 1) * dx
    z = np.full(x.size, -np.inf)
    jc = np.round(xc / dx).astype(np.int64) - j0
    half = np.ceil(re / dx).astype(np.int64) + 1
    for k in np.unique(half):
        s = half == k
        jck, xck, zck, rek = jc[s], xc[s], zc[s], re[s]
        for off in range(-k, k + 1):
            j = jck + off
            ok = (j >= 0) & (j < x.size)
            dxj = x[np.clip(j, 0, x.size - 1)] - xck
            inside = ok & (np.abs(dxj) <= rek)
            if inside.any():
                np.maximum.at(z, j[inside],
                              zck[inside] + np.sqrt(rek[inside] ** 2 - dxj[inside] ** 2))
    z[~np.isfinite(z)] = np.nan
    return x, z


def probe_contour(x, z, probe_radius: float):
    """The contour a disc of ``probe_radius`` [m] rolled over (x, z) traces (module docstring).

    ``x`` is a uniform grid [m], ``z`` the contour [m] (NaN where no disc covers x).  Dilation
    h(c) = max_x' z(x') + sqrt(rho^2 - (x' - c)^2) gives the lowest centre height of a disc at c;
    the traced surface is s(x) = min_c h(c) - sqrt(rho^2 - (x - c)^2) over |x - c| <= rho, with
    s >= z everywhere and s = z where the disc touches.  NaN where the disc cannot rest.
    """
    x = np.asarray(x, float)
    z = np.asarray(z, float)
    if not probe_radius > 0:
        raise ValueError(f"probe_radius = {probe_radius!r} must be > 0")
    if x.size < 2:
        return z.copy()
    dx = float(x[1] - x[0])
    k = int(math.floor(probe_radius / dx + 1e-9))
    if k == 0:
        return z.copy()
    offs = np.arange(-k, k + 1)
    cap = np.sqrt(np.maximum(probe_radius ** 2 - (offs * dx) ** 2, 0.0))
    n = z.size
    zz = np.where(np.isfinite(z), z, -np.inf)
    pad = np.full(n + 2 * k, -np.inf)
    pad[k:k + n] = zz
    h = np.full(n, -np.inf)
    for o, c in zip(offs, cap):
        np.maximum(h, pad[k + o:k + o + n] + c, out=h)
    pad = np.full(n + 2 * k, np.inf)
    pad[k:k + n] = h
    s = np.full(n, np.inf)
    for o, c in zip(offs, cap):
        np.minimum(s, pad[k + o:k + o + n] - c, out=s)
    s = np.maximum(s, zz)            # rounding: never below the material
    s[~np.isfinite(s)] = np.nan
    return s


def _measured_table():
    return [(float(r["depth_mm"]), float(r["speed_mm_s"]), float(r["ZE_mm"]))
            for r in read_csv("pressing_measured.csv")]


def measured_mean_depth_mm(pressing_depth_mm: float, speed_mm_s: float | None) -> float | None:
    """Measured mean hole depth Z_E [mm] (paper's Table 2), or None when not measured."""
    if speed_mm_s is None:
        return None
    for d, v, ze in _measured_table():
        if math.isclose(d, pressing_depth_mm, abs_tol=1e-6) and \
                math.isclose(v, speed_mm_s, abs_tol=1e-6):
            return ze
    return None


def measured_ranges_mm(pressing_depth_mm: float) -> dict[str, list[float]] | None:
    """Measured centre / end-point depth ranges [mm] over the three speeds, or None."""
    out = {}
    for r in read_csv("pressing_measured_ranges.csv"):
        if math.isclose(float(r["depth_mm"]), pressing_depth_mm, abs_tol=1e-6):
            out[r["point"]] = [float(r["min_depth_mm"]), float(r["max_depth_mm"])]
    return out or None


def _none_if_nan(v):
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else v


@dataclass
class HoleResult:
    """Result of ``measure_hole``; ``to_dict()`` is JSON-serialisable (NaN -> None)."""

    pressing_depth_mm: float
    speed_mm_s: float | None
    label: str
    surface_z_mm: float
    surface_source: str
    sample_x_mm: list
    sample_depth_mm: list
    n_points: int
    mean_depth_mm: float
    centre_depth_mm: float
    end_depth_mm: float
    max_depth_mm: float
    measured_mean_depth_mm: float | None
    deviation_mm: float | None
    measured_centre_range_mm: list | None
    measured_end_range_mm: list | None
    slice_half_width_mm: float
    spacing_mm: float
    head_angle_deg: float
    profile_x_mm: list = field(repr=False, default_factory=list)
    profile_depth_mm: list = field(repr=False, default_factory=list)
    probe_radius_mm: float | None = None
    contour_sample_depth_mm: list = field(repr=False, default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["profile_depth_mm"] = [_none_if_nan(v) for v in d["profile_depth_mm"]]
        d["sample_depth_mm"] = [_none_if_nan(v) for v in d["sample_depth_mm"]]
        d["contour_sample_depth_mm"] = [_none_if_nan(v) for v in d["contour_sample_depth_mm"]]
        return d


def measure_hole(positions, radii, pressing_depth_mm: float, axis_xy=(0.0, 0.0),
                 speed_mm_s: float | None = None, surface_z: float | None = None,
                 positions_before=None, radii_before=None, surface_r_min: float | None = None,
                 surface_r_max: float = math.inf, slice_half_width: float = 1e-3,
                 spacing_mm: float = DEFAULT_SPACING_MM,
                 head_angle_deg: float = DEFAULT_HEAD_ANGLE_DEG, dx: float = 0.1e-3,
                 label: str | None = None, probe_radius: float | None = None) -> HoleResult:
    """Measure the pressed hole (module docstring) and compare with the measured Z_E.

    Undisturbed surface, first that applies: ``surface_z`` [m] as given; the bed before pressing
    (``positions_before``, ``radii_before``, whole bed); the pressed bed itself in the annulus
    ``surface_r_min <= rho < surface_r_max`` (default r_min: nominal hole radius + 4 mm, clear of
    the rim). A sampling point not covered by any disc takes the linearly interpolated contour.
    ``deviation_mm`` = Z_S - Z_E, None where the condition was not measured.  ``probe_radius``
    [m]: read the contour a rolling disc of that radius traces (:func:`probe_contour`; the
    undisturbed surface from the bed before pressing is probed alike); the raw contour's samples
    are kept in ``contour_sample_depth_mm``.
    """
    if probe_radius is not None and not probe_radius > 0:
        raise ValueError(f"probe_radius = {probe_radius!r} must be > 0 (or None for the raw contour)")
    pos, rad = _check(positions, radii)
    xs_mm = sampling_points_mm(pressing_depth_mm, spacing_mm, head_angle_deg)
    hole_r = pressing_depth_mm * 1e-3 * math.tan(math.radians(head_angle_deg) / 2)
    if surface_z is not None:
        surf, source = float(surface_z), "given"
    elif positions_before is not None:
        if radii_before is None:
            raise ValueError("positions_before needs radii_before")
        surf = slab_surface_height(positions_before, radii_before, axis_xy, hole_r, slice_half_width,
                                   probe_radius=probe_radius)
        source = "bed before pressing: mean slice-contour height within the hole radius, 8 views"
    else:
        rmin = hole_r + 4e-3 if surface_r_min is None else surface_r_min
        surf = surface_height(pos, rad, axis_xy, r_min=rmin, r_max=surface_r_max)
        source = f"pressed bed, {rmin * 1e3:.1f}–{surface_r_max * 1e3:g} mm from the axis"
    x, z_raw = slice_profile(pos, rad, axis_xy, slice_half_width, dx)
    z = probe_contour(x, z_raw, probe_radius) if probe_radius else z_raw
    xs = xs_mm * 1e-3

    def sample(depth):
        good = np.isfinite(depth)
        if good.sum() < 2:
            raise ValueError("measuring slice holds too few particles for a contour")
        if xs.min() < x[good].min() or xs.max() > x[good].max():
            raise ValueError(f"sampling points +-{xs_mm.max():g} mm reach beyond the bed in the slice")
        out = np.interp(xs, x[good], depth[good])
        # exact grid values where covered (the grid contains the sampling points when s/dx is whole)
        idx = np.round(xs / dx).astype(np.int64) - int(round(x[0] / dx))
        on_grid = (idx >= 0) & (idx < x.size) & np.isclose(x[np.clip(idx, 0, x.size - 1)], xs)
        cover = on_grid & good[np.clip(idx, 0, x.size - 1)]
        out[cover] = depth[idx[cover]]
        return out

    depth = surf - z
    samples = sample(depth)
    raw_samples = sample(surf - z_raw) if probe_radius else samples
    mean_depth = float(samples.mean())
    ze = measured_mean_depth_mm(pressing_depth_mm, speed_mm_s)
    ranges = measured_ranges_mm(pressing_depth_mm) or {}
    mean_mm = mean_depth * 1e3
    return HoleResult(
        pressing_depth_mm=float(pressing_depth_mm),
        speed_mm_s=None if speed_mm_s is None else float(speed_mm_s),
        label=label or (f"{speed_mm_s:g} mm/s" if speed_mm_s is not None else "simulated"),
        surface_z_mm=surf * 1e3, surface_source=source,
        sample_x_mm=[float(v) for v in xs_mm],
        sample_depth_mm=[float(v) * 1e3 for v in samples], n_points=int(xs.size),
        mean_depth_mm=mean_mm, centre_depth_mm=float(samples[xs.size // 2]) * 1e3,
        end_depth_mm=float(0.5 * (samples[0] + samples[-1])) * 1e3,
        max_depth_mm=float(np.nanmax(depth)) * 1e3,
        measured_mean_depth_mm=ze, deviation_mm=None if ze is None else mean_mm - ze,
        measured_centre_range_mm=ranges.get("centre"), measured_end_range_mm=ranges.get("end"),
        slice_half_width_mm=slice_half_width * 1e3, spacing_mm=float(spacing_mm),
        head_angle_deg=float(head_angle_deg),
        profile_x_mm=[float(v) * 1e3 for v in x], profile_depth_mm=[float(v) * 1e3 for v in depth],
        probe_radius_mm=None if not probe_radius else float(probe_radius) * 1e3,
        contour_sample_depth_mm=[float(v) * 1e3 for v in raw_samples])


def _as_dict(r) -> Mapping[str, Any]:
    return r.to_dict() if hasattr(r, "to_dict") else r


def plot_hole_profiles(results: Iterable, png_path, title: str | None = None,
                       x_limit_mm: float | None = None) -> str:
    """PNG like the paper's Figures 12/14: simulated profiles vs the measured data, per depth.

    One panel per pressing depth; each result (HoleResult or its dict) gives its contour and its
    sampling points (markers) and Z_S (dotted); measured data (full measured profiles are not published): the
    measured mean depth Z_E as a dashed line over the sampled span, the measured centre and
    end-point depth ranges as bars; the nominal head cone is drawn thin grey.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = [_as_dict(r) for r in results]
    if not res:
        raise ValueError("no results to plot")
    depths = sorted({r["pressing_depth_mm"] for r in res})
    fig, axes = plt.subplots(1, len(depths), figsize=(5.2 * len(depths), 5.2), dpi=110,
                             squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, D in zip(axes[0], depths):
        group = [r for r in res if r["pressing_depth_mm"] == D]
        half = math.radians(group[0]["head_angle_deg"]) / 2
        xr = D * math.tan(half)
        lim = x_limit_mm or (xr + 6.0)
        ax.plot([-xr, 0, xr], [0, -D, 0], color="0.6", lw=0.8, label="head cone (nominal)")
        ax.axhline(0.0, color="0.8", lw=0.6)
        for i, r in enumerate(group):
            c = colours[i % len(colours)]
            px = np.array(r["profile_x_mm"], dtype=float)
            pd = np.array([np.nan if v is None else v for v in r["profile_depth_mm"]], float)
            keep = np.abs(px) <= lim
            ax.plot(px[keep], -pd[keep], color=c, lw=1.2,
                    label=f"{r['label']}: Z_S {r['mean_depth_mm']:.2f} mm")
            sx, sd = np.array(r["sample_x_mm"]), np.array(r["sample_depth_mm"], float)
            ax.plot(sx, -sd, "o", ms=4, color=c, mfc="white")
            ax.hlines(-r["mean_depth_mm"], sx.min(), sx.max(), colors=c, ls=":", lw=1)
            if r.get("measured_mean_depth_mm") is not None:
                ax.hlines(-r["measured_mean_depth_mm"], sx.min(), sx.max(), colors=c, ls="--",
                          lw=1, label=f"measured Z_E {r['measured_mean_depth_mm']:.2f} mm")
        r0 = group[0]
        xend = max(r0["sample_x_mm"])
        for key, xs_ in (("measured_centre_range_mm", [0.0]),
                         ("measured_end_range_mm", [-xend, xend])):
            rng = r0.get(key)
            if rng:
                for xv in xs_:
                    ax.plot([xv, xv], [-rng[0], -rng[1]], color="k", lw=4, alpha=0.45,
                            solid_capstyle="butt")
        if r0.get("measured_centre_range_mm") or r0.get("measured_end_range_mm"):
            ax.plot([], [], color="k", lw=4, alpha=0.45, label="measured range (centre/end)")
        ax.set_xlim(-lim, lim)
        ax.set_xlabel("x from axis [mm]")
        ax.set_ylabel("height relative to undisturbed surface [mm]")
        ax.set_title(f"pressing depth {D:g} mm")
        ax.set_ylim(-D - 1.5, 1.5)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png_path)
    plt.close(fig)
    return str(png_path)


def plot_force_displacement(displacement_mm: Sequence[float], force_N: Sequence[float], png_path,
                            label: str | None = None, title: str | None = None) -> str:
    """PNG of the head's force–displacement curve (down and back up), maximum force marked."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = np.asarray(displacement_mm, dtype=float)
    f = np.asarray(force_N, dtype=float)
    if d.shape != f.shape or d.ndim != 1 or d.size < 2:
        raise ValueError("displacement_mm and force_N must be 1-D arrays of the same length >= 2")
    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    ax.plot(d, f, lw=1.2, label=label)
    i = int(np.nanargmax(f))
    ax.plot(d[i], f[i], "v", color="tab:red")
    ax.annotate(f"max {f[i]:.3g} N at {d[i]:.2f} mm", (d[i], f[i]), textcoords="offset points",
                xytext=(-10, 8), ha="right", fontsize=8)
    ax.set_xlabel("head displacement [mm]")
    ax.set_ylabel("vertical force on head [N]")
    ax.set_title(title or "pressing force–displacement")
    if label:
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png_path)
    plt.close(fig)
    return str(png_path)


def two_way_anova(table, response: str = "mean_depth_mm", factor_a: str = "speed_mm_s",
                  factor_b: str = "depth_mm") -> dict[str, Any]:
    """Two-way ANOVA (statsmodels OLS, type 2 sums of squares) of two categorical factors.

    ``table``: rows (list of dicts / HoleResult), a dict of columns, or a DataFrame. Rows may use
    ``pressing_depth_mm`` for ``depth_mm``. With one observation per cell (the paper's 3 x 3 grid)
    the interaction is not estimable and the additive model ``y ~ A + B`` is fitted (the residual
    is the interaction); with replicates in every cell the model includes ``A:B``.
    Returns ``{"model", "interaction", "note", "typ", "n_obs", "sources": {source: {"sum_sq",
    "df", "F", "p"}}}``; sources named by the factor columns, ``A:B`` and ``residual``.
    """
    import pandas as pd
    import statsmodels.formula.api as smf
    from statsmodels.stats.anova import anova_lm

    if isinstance(table, Mapping):
        df = pd.DataFrame(table)
    elif isinstance(table, pd.DataFrame):
        df = table.copy()
    else:
        df = pd.DataFrame([dict(_as_dict(r)) for r in table])
    if factor_b not in df and factor_b == "depth_mm" and "pressing_depth_mm" in df:
        df[factor_b] = df["pressing_depth_mm"]
    for col in (response, factor_a, factor_b):
        if col not in df:
            raise ValueError(f"ANOVA table lacks column {col!r}")
    df = df[[response, factor_a, factor_b]].rename(
        columns={response: "y", factor_a: "a", factor_b: "b"}).dropna()
    df["y"] = df["y"].astype(float)
    counts = df.groupby(["a", "b"]).size()
    n_cells = df["a"].nunique() * df["b"].nunique()
    if df["a"].nunique() < 2 or df["b"].nunique() < 2:
        raise ValueError("each factor needs at least two levels")
    interaction = bool(len(counts) == n_cells and counts.min() >= 2)
    formula = "y ~ C(a) * C(b)" if interaction else "y ~ C(a) + C(b)"
    fit = smf.ols(formula, data=df).fit()
    aov = anova_lm(fit, typ=2)
    names = {"C(a)": factor_a, "C(b)": factor_b, "C(a):C(b)": f"{factor_a}:{factor_b}",
             "Residual": "residual"}

    def num(v):
        v = float(v)
        return None if math.isnan(v) else v

    sources = {names[idx]: {"sum_sq": num(row["sum_sq"]), "df": num(row["df"]),
                            "F": num(row["F"]), "p": num(row["PR(>F)"])}
               for idx, row in aov.iterrows()}
    note = ("replicates in every cell: model with interaction" if interaction else
            "one observation per cell (or incomplete replication): additive model without "
            "interaction; the residual holds the interaction")
    return {"model": formula.replace("C(a)", f"C({factor_a})").replace("C(b)", f"C({factor_b})")
            .replace("y", response, 1), "interaction": interaction, "note": note, "typ": 2,
            "n_obs": int(len(df)), "sources": sources}
