"""Angle-of-repose measurement on a settled pile, done the way the paper measured its images.

Source: Xia et al. (2025), Agronomy 15(4):971, Section 2 / Figure 4: front-view image of the pile ->
binarise -> remove noise -> contour -> a straight line fitted to the contour points of each flank ->
angle of repose from the mean of the two slopes.

Conventions: positions (N, 3) and radii (N,) in metres, z up, table at ``z = z_table``; the pile
axis is vertical through ``axis_xy`` (default: the particles' mean x, y). A view at azimuth phi
looks along the horizontal direction (-sin phi, cos phi); the image abscissa is
``u = (x - x0) cos phi + (y - y0) sin phi`` (phi = 0: front view onto the x–z plane).

Steps (``measure_repose``):

1. Silhouette: every sphere projects to a disc of its radius; a pixel is filled when its centre lies
   in a disc (the pixel holding a disc centre is always filled, so sub-pixel particles are kept).
   Only ``z >= z_table`` is imaged; row 0 is the table.
2. Noise: 8-connected components are labelled and only the largest component touching the table
   is kept (drops bounced particles, isolated pixels and specks); interior holes are filled.
3. Upper contour: per pixel column the top-most filled pixel; its height is the pixel's top edge.
4. Flank fit (exclusion rule): with H the pile height (the top of the silhouette), the flank
   points are the silhouette's edge pixels (filled pixels with an empty pixel above, left or
   right: the outline an edge detector finds, risers and treads of a stepped outline alike)
   whose centre lies in ``[band[0] H, band[1] H]`` (default 15 %–85 %: this drops the rounded
   top and the toe), split at the apex (the mean position of the top row) into the left and
   the right flank.  When that leaves a flank with fewer than 3 points (a cohesive lump whose
   top overhangs one side), each row is split at the middle of its filled extent instead: the
   lump still has a left and a right outline in every row.  A straight line is fitted to each
   flank's points by orthogonal (total) least squares, which treats u and h alike and stays
   defined for steep and vertical flanks; flank angle = the line's angle to the horizontal;
   ``angle_deg`` = atan of the mean of the two slopes (as the paper).  Fit quality: R² (share
   of the points' variance along the line), RMS perpendicular residual, number of points.
   ``base_width_mm`` is the distance between the points where the two fitted lines meet the
   table (robust to single particles at the toe); ``footprint_width_mm`` is the silhouette's
   full horizontal extent.
5. Views: the same measurement from ``n_views`` azimuths evenly spaced over [0, 180) deg
   (a view and its opposite give mirror images); ``angle_mean_over_views_deg`` is their mean.
   **The simulated angle** (:func:`simulated_angle`, what the experiment reports and the
   calibration fits) is that mean over views: a simulated pile is one sample of a
   random pile whose front view is an arbitrary azimuth, so the expectation over azimuths is
   what a photograph of a real pile estimates.  The front view alone (azimuth 0) is kept as
   ``front_view_deg``; it scattered from the 8-view mean by up to 8 deg on one pile.

Accuracy (tests/test_repose_measure.py): on random spheres (radii 0.15–1 mm) inscribed in cones of
30 and 40 deg the angle comes back 0.1–0.3 deg low (a silhouette point near the apex is set only
by particles close to the view plane); a 60 deg mesa with a flat top comes back within 2 deg and
a vertical column at > 85 deg (cohesive material that stuck where it landed).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from scipy import ndimage

#: fewest edge points a flank line is fitted to
MIN_FLANK_POINTS = 3

__all__ = [
    "FlankFit",
    "ReposeResult",
    "render_silhouette",
    "clean_silhouette",
    "upper_contour",
    "fit_flanks",
    "measure_repose",
    "plot_repose",
]


@dataclass
class FlankFit:
    """Straight-line fit u = c + d h of one flank's edge points (u, h relative to axis / table).

    ``slope`` = dh/du = 1/d and ``intercept_mm`` (h at u = 0) describe the same line in the
    form h = a + b u (``slope`` is +-1e12 for a vertical flank)."""

    slope: float
    intercept_mm: float
    angle_deg: float
    r2: float
    rms_residual_mm: float
    n_points: int
    u_min_mm: float
    u_max_mm: float
    u_at_table_mm: float = math.nan
    du_dh: float = math.nan


@dataclass
class ReposeResult:
    """Result of ``measure_repose``; ``to_dict()`` gives the JSON-serialisable fields."""

    angle_deg: float
    left_deg: float
    right_deg: float
    left_fit: FlankFit
    right_fit: FlankFit
    pile_height_mm: float
    base_width_mm: float
    footprint_width_mm: float
    apex_u_mm: float
    azimuth_deg: float
    pixel_size_mm: float
    band: tuple
    n_particles: int
    angle_mean_over_views_deg: float | None = None
    angle_sd_over_views_deg: float | None = None
    view_azimuths_deg: list = field(default_factory=list)
    view_angles_deg: list = field(default_factory=list)
    # arrays for plotting (not serialised)
    image: np.ndarray | None = field(default=None, repr=False)
    u0_m: float = field(default=0.0, repr=False)
    contour_u_m: np.ndarray | None = field(default=None, repr=False)
    contour_h_m: np.ndarray | None = field(default=None, repr=False)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for key in ("image", "u0_m", "contour_u_m", "contour_h_m"):
            d.pop(key)
        d["band"] = list(self.band)
        return d


def _axis(positions: np.ndarray, axis_xy) -> tuple[float, float]:
    if axis_xy is None:
        return float(positions[:, 0].mean()), float(positions[:, 1].mean())
    return float(axis_xy[0]), float(axis_xy[1])


def render_silhouette(positions, radii, z_table: float = 0.0, pixel_size: float = 0.25e-3,
                      azimuth_rad: float = 0.0, axis_xy=None, margin_px: int = 4):
    """Binary silhouette (rows: z upward from the table; columns: u) of spheres seen side-on.

    Returns ``(image, u0)``: ``image[i, j]`` covers z in [z_table + i px, z_table + (i+1) px) and
    u in [u0 + j px, u0 + (j+1) px) (u relative to the pile axis, metres; u0 is a whole number of
    pixels, so the grid is fixed relative to the axis).
    """
    pos = np.asarray(positions, dtype=float)
    rad = np.asarray(radii, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 3 or rad.shape != (pos.shape[0],):
        raise ValueError("positions must be (N, 3) and radii (N,)")
    if pos.shape[0] == 0:
        raise ValueError("no particles to image")
    x0, y0 = _axis(pos, axis_xy)
    c, s = math.cos(azimuth_rad), math.sin(azimuth_rad)
    u = (pos[:, 0] - x0) * c + (pos[:, 1] - y0) * s
    h = pos[:, 2] - z_table
    keep = h + rad > 0.0
    u, h, rad = u[keep], h[keep], rad[keep]
    px = float(pixel_size)
    # grid origin snapped to whole pixels from the axis, so stray particles cannot shift the grid
    u0 = (math.floor(float(np.min(u - rad)) / px) - margin_px) * px
    ncol = int(math.ceil((float(np.max(u + rad)) - u0) / px)) + margin_px
    nrow = int(math.ceil(float(np.max(h + rad)) / px)) + margin_px
    img = np.zeros((nrow, ncol), dtype=bool)
    # continuous pixel coordinates of the disc centres
    cj = (u - u0) / px
    ci = h / px
    rp = rad / px
    # pixel holding each centre (always filled)
    jc = np.clip(np.floor(cj).astype(int), 0, ncol - 1)
    ic = np.floor(ci).astype(int)
    ok = ic >= 0
    img[ic[ok], jc[ok]] = True
    half = np.ceil(rp).astype(int) + 1
    for k in np.unique(half):
        sel = half == k
        ci_k, cj_k, r2_k = ci[sel], cj[sel], rp[sel] ** 2
        bi = np.floor(ci_k).astype(int)
        bj = np.floor(cj_k).astype(int)
        for di in range(-k, k + 1):
            ii = bi + di
            dz2 = (ii + 0.5 - ci_k) ** 2
            for dj in range(-k, k + 1):
                jj = bj + dj
                inside = (dz2 + (jj + 0.5 - cj_k) ** 2 <= r2_k) & (ii >= 0) & (ii < nrow) \
                    & (jj >= 0) & (jj < ncol)
                img[ii[inside], jj[inside]] = True
    return img, u0


def clean_silhouette(image: np.ndarray) -> np.ndarray:
    """Keep the largest 8-connected component touching the table (row 0); fill its holes."""
    labels, n = ndimage.label(image, structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        raise ValueError("empty silhouette")
    touching = np.unique(labels[0][labels[0] > 0])
    if touching.size == 0:
        raise ValueError("no part of the silhouette touches the table")
    sizes = ndimage.sum(np.ones_like(labels), labels, index=touching)
    best = touching[int(np.argmax(sizes))]
    return ndimage.binary_fill_holes(labels == best)


def upper_contour(image: np.ndarray, u0: float, pixel_size: float):
    """Per column the top-most filled pixel: returns (u [m], h [m] above table) of filled columns."""
    filled = image.any(axis=0)
    cols = np.nonzero(filled)[0]
    nrow = image.shape[0]
    top = nrow - 1 - np.argmax(image[::-1, cols], axis=0)
    u = u0 + (cols + 0.5) * pixel_size
    h = (top + 1) * pixel_size
    return u, h


def flank_edges(image: np.ndarray, u0: float, pixel_size: float, band=(0.15, 0.85)):
    """Edge points of both flanks (module docstring, step 4).

    Returns ``(u_left, h_left, u_right, h_right, pile_height_m, apex_u_m)`` in metres (pixel
    centres)."""
    lo, hi = band
    if not 0.0 <= lo < hi <= 1.0:
        raise ValueError(f"band must satisfy 0 <= low < high <= 1, got {band}")
    rows = np.nonzero(image.any(axis=1))[0]
    if rows.size == 0:
        raise ValueError("empty silhouette")
    top = int(rows.max())
    height = float(top + 1) * pixel_size
    apex_u = float(u0 + (np.nonzero(image[top])[0].mean() + 0.5) * pixel_size)
    padded = np.pad(image, 1)
    core = padded[1:-1, 1:-1]
    edge = core & (~padded[2:, 1:-1] | ~padded[1:-1, :-2] | ~padded[1:-1, 2:])
    ii, jj = np.nonzero(edge)
    h = (ii + 0.5) * pixel_size
    u = u0 + (jj + 0.5) * pixel_size
    keep = (h >= lo * height) & (h <= hi * height)
    u, h, ii, jj = u[keep], h[keep], ii[keep], jj[keep]
    left, right = u < apex_u, u > apex_u
    if min(left.sum(), right.sum()) < MIN_FLANK_POINTS:
        # the top overhangs one side: split each row at the middle of its filled extent (an
        # edge pixel's row is never empty, so argmax finds its first and last filled column)
        first = np.argmax(image, axis=1)
        last = image.shape[1] - 1 - np.argmax(image[:, ::-1], axis=1)
        twice_mid = first[ii] + last[ii]
        left, right = 2 * jj < twice_mid, 2 * jj > twice_mid
    return u[left], h[left], u[right], h[right], height, apex_u


def _ratio(num: float, den: float) -> float:
    """num / den, held at +-1e12 (sign of the ratio) when den vanishes (a vertical or flat line)."""
    if abs(den) > 1e-12:
        return num / den
    return math.copysign(1e12, num * (den if den != 0 else 1.0))


def _fit(u: np.ndarray, h: np.ndarray) -> FlankFit:
    if u.size < MIN_FLANK_POINTS:
        raise ValueError(f"too few edge points on a flank ({u.size}); pile too small for the "
                         f"pixel size?")
    um, hm = float(u.mean()), float(h.mean())
    X = np.c_[u - um, h - hm]
    evals, evecs = np.linalg.eigh(X.T @ X)          # ascending eigenvalues
    du, dh = evecs[:, 1]
    normal = evecs[:, 0]
    res = X @ normal
    total = float(evals.sum())
    r2 = float(evals[1] / total) if total > 0 else float("nan")
    du_dh = _ratio(du, dh)
    slope = _ratio(dh, du)
    return FlankFit(slope=float(slope), intercept_mm=float(hm - slope * um) * 1e3,
                    angle_deg=math.degrees(math.atan2(abs(dh), abs(du))), r2=r2,
                    rms_residual_mm=float(np.sqrt(np.mean(res ** 2))) * 1e3,
                    n_points=int(u.size), u_min_mm=float(u.min()) * 1e3,
                    u_max_mm=float(u.max()) * 1e3, u_at_table_mm=float(um - du_dh * hm) * 1e3,
                    du_dh=float(du_dh))


def fit_flanks(image: np.ndarray, u0: float, pixel_size: float, band=(0.15, 0.85)):
    """Apply the exclusion rule (module docstring, step 4) and fit both flanks.

    Returns ``(left_fit, right_fit, pile_height_m, apex_u_m)``."""
    ul, hl, ur, hr, height, apex_u = flank_edges(image, u0, pixel_size, band)
    return _fit(ul, hl), _fit(ur, hr), height, apex_u


def _mean_angle(lf: FlankFit, rf: FlankFit) -> float:
    """atan of the mean of the two flank slopes (as the paper)."""
    return math.degrees(math.atan(0.5 * (abs(lf.slope) + abs(rf.slope))))


def _measure_view(pos, rad, z_table, pixel_size, azimuth_rad, axis_xy, band):
    img, u0 = render_silhouette(pos, rad, z_table, pixel_size, azimuth_rad, axis_xy)
    img = clean_silhouette(img)
    u, h = upper_contour(img, u0, pixel_size)
    lf, rf, height, apex_u = fit_flanks(img, u0, pixel_size, band)
    return img, u0, u, h, lf, rf, height, apex_u


def measure_repose(positions, radii, z_table: float = 0.0, pixel_size: float = 0.25e-3,
                   azimuth_deg: float = 0.0, axis_xy=None, band=(0.15, 0.85),
                   n_views: int = 8) -> ReposeResult:
    """Angle of repose of a settled pile from its silhouette (see module docstring).

    ``n_views`` = 0 skips the multi-view cross-check. Lengths in m on input, mm/deg on output.
    """
    pos = np.asarray(positions, dtype=float)
    rad = np.asarray(radii, dtype=float)
    axis = _axis(pos, axis_xy) if pos.size else None
    img, u0, u, h, lf, rf, height, apex_u = _measure_view(
        pos, rad, z_table, pixel_size, math.radians(azimuth_deg), axis, band)
    angle = _mean_angle(lf, rf)
    result = ReposeResult(
        angle_deg=angle, left_deg=lf.angle_deg, right_deg=rf.angle_deg, left_fit=lf,
        right_fit=rf, pile_height_mm=height * 1e3,
        base_width_mm=rf.u_at_table_mm - lf.u_at_table_mm,
        footprint_width_mm=float(u.max() - u.min() + pixel_size) * 1e3, apex_u_mm=apex_u * 1e3,
        azimuth_deg=float(azimuth_deg), pixel_size_mm=pixel_size * 1e3, band=tuple(band),
        n_particles=int(pos.shape[0]), image=img, u0_m=u0, contour_u_m=u, contour_h_m=h)
    if n_views and n_views > 0:
        az = [azimuth_deg + 180.0 * k / n_views for k in range(n_views)]
        angles = []
        for a in az:
            # a cross-check view whose flanks cannot be fitted is recorded as NaN
            # (the front view above still has to succeed)
            try:
                *_, lf_k, rf_k, _, _ = _measure_view(pos, rad, z_table, pixel_size,
                                                     math.radians(a), axis, band)
            except ValueError:
                angles.append(math.nan)
                continue
            angles.append(_mean_angle(lf_k, rf_k))
        result.view_azimuths_deg = [float(a) for a in az]
        result.view_angles_deg = [float(a) for a in angles]
        good = np.array([a for a in angles if math.isfinite(a)])
        result.angle_mean_over_views_deg = float(good.mean()) if good.size else math.nan
        result.angle_sd_over_views_deg = float(good.std(ddof=1)) if good.size > 1 else 0.0
    return result


def simulated_angle(result: ReposeResult) -> float:
    """The angle a simulated pile reports: the mean over its views when any view was measured
    (see the module docstring, step 5), else the front view's."""
    m = result.angle_mean_over_views_deg
    return float(m) if m is not None and math.isfinite(m) else float(result.angle_deg)


def plot_repose(result: ReposeResult, png_path, title: str | None = None) -> str:
    """PNG like the paper's Figure 4f: silhouette, the two fitted flank lines and their angles."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if result.image is None:
        raise ValueError("result carries no image (was it rebuilt from a dict?)")
    px = result.pixel_size_mm
    img = result.image
    u0 = result.u0_m * 1e3
    extent = (u0, u0 + img.shape[1] * px, 0.0, img.shape[0] * px)
    fig, ax = plt.subplots(figsize=(8, 4.2), dpi=120)
    ax.imshow(img, origin="lower", extent=extent, cmap="Greys", interpolation="nearest",
              vmin=0, vmax=1.6)
    ax.plot(result.contour_u_m * 1e3, result.contour_h_m * 1e3, color="tab:blue", lw=0.8,
            label="upper contour")
    for fit, colour, side in ((result.left_fit, "tab:red", "left"),
                              (result.right_fit, "tab:green", "right")):
        h_top = result.pile_height_mm
        # draw the line from the table to the pile height
        hh = np.array([0.0, h_top])
        ax.plot(fit.u_at_table_mm + fit.du_dh * hh, hh, color=colour, lw=2,
                label=f"{side} fit: {fit.angle_deg:.2f}° (R² {fit.r2:.3f})")
        ax.axvspan(fit.u_min_mm, fit.u_max_mm, ymax=0.02, color=colour, alpha=0.6)
    lo, hi = result.band
    for frac in (lo, hi):
        ax.axhline(frac * result.pile_height_mm, color="0.5", lw=0.6, ls=":")
    if result.angle_mean_over_views_deg is not None:
        text = (f"angle of repose {simulated_angle(result):.2f}° ± {result.angle_sd_over_views_deg:.2f}° "
                f"(mean over {len(result.view_angles_deg)} views)\nthis view {result.angle_deg:.2f}°")
    else:
        text = f"angle of repose {result.angle_deg:.2f}°"
    ax.text(0.02, 0.95, text, transform=ax.transAxes, va="top", fontsize=10,
            bbox=dict(facecolor="white", alpha=0.8, edgecolor="none"))
    ax.set_xlabel("u [mm] (horizontal, relative to pile axis)")
    ax.set_ylabel("height above table [mm]")
    ax.set_aspect("equal")
    ax.set_title(title or f"pile silhouette, view azimuth {result.azimuth_deg:.0f}°")
    # at the foot of the figure: inside the (equal-aspect) axes it can cover the angle text,
    # just below them it can cover the axis label of a flat pile
    fig.legend(*ax.get_legend_handles_labels(), loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0.0, 0.07, 1.0, 1.0))
    fig.savefig(png_path)
    plt.close(fig)
    return str(png_path)
