"""Angle-of-repose image measurement (Xia et al. 2025, Agronomy 15(4):971, Fig. 4) on synthetic
piles whose flank angles are known by construction."""

import json
import math

import numpy as np
import pytest

from dem.experiments.repose_measure import (
    clean_silhouette,
    measure_repose,
    plot_repose,
    render_silhouette,
    upper_contour,
)

R_MIN, R_MAX = 0.15e-3, 1.0e-3  # substrate radii (peat / vermiculite / perlite range), m


def synthetic_pile(alpha_left, alpha_right=None, base_r=0.02, seed=0, fill=3.0,
                   round_frac=0.0, toe_frac=1.0, toe_slope_ratio=0.25, centre=(0.0, 0.0)):
    """Random spheres (radii 0.15–1 mm, overlaps allowed) inside an axisymmetric pile surface.

    Surface height z_s(rho): a cone H - t rho of flank angle alpha (left half x < 0 may differ
    from the right half); optionally a parabolic cap tangent to the cone for rho < round_frac R
    (rounded top) and a flatter toe of slope toe_slope_ratio * t for rho > toe_frac R.
    A sphere is kept when its distance to the local flank line is at least its radius.
    ``fill`` is the summed sphere volume over the pile volume (> 1 because spheres overlap).
    """
    alpha_right = alpha_left if alpha_right is None else alpha_right
    rng = np.random.default_rng(seed)
    tl, tr = math.tan(math.radians(alpha_left)), math.tan(math.radians(alpha_right))
    H = base_r * max(tl, tr)
    mean_vol = 4 / 3 * math.pi * (R_MAX ** 4 - R_MIN ** 4) / (4 * (R_MAX - R_MIN))
    n_target = int(fill * math.pi * base_r ** 2 * H / 3 / mean_vol)
    rc, rt = round_frac * base_r, toe_frac * base_r
    pos, rad, n = [], [], 0
    while n < n_target:
        m = 40000
        r = rng.uniform(R_MIN, R_MAX, m)
        rho = 1.3 * base_r * np.sqrt(rng.uniform(0, 1, m))
        th = rng.uniform(0, 2 * np.pi, m)
        x, y = rho * np.cos(th), rho * np.sin(th)
        z = rng.uniform(0, H, m)
        t = np.where(x < 0, tl, tr)
        zs = H - t * rho
        slope = t.copy()
        if rc > 0:
            cap = rho < rc
            zs = np.where(cap, H - t * rc / 2 - t * rho ** 2 / (2 * rc), zs)
            slope = np.where(cap, t * rho / rc, slope)
        if toe_frac < 1.0:
            toe = rho > rt
            zs = np.where(toe, H - t * rt - toe_slope_ratio * t * (rho - rt), zs)
            slope = np.where(toe, toe_slope_ratio * t, slope)
        ok = ((zs - z) * np.cos(np.arctan(slope)) >= r) & (z >= r)
        pos.append(np.c_[x + centre[0], y + centre[1], z][ok])
        rad.append(r[ok])
        n += int(ok.sum())
    return np.concatenate(pos)[:n_target], np.concatenate(rad)[:n_target]


@pytest.mark.parametrize("alpha", [30.0, 40.0])
def test_cone_angle_recovered(alpha):
    p, r = synthetic_pile(alpha, seed=int(alpha))
    res = measure_repose(p, r)
    assert abs(res.angle_deg - alpha) < 1.0
    assert abs(res.left_deg - alpha) < 1.5 and abs(res.right_deg - alpha) < 1.5
    assert abs(res.angle_mean_over_views_deg - alpha) < 1.0
    assert len(res.view_angles_deg) == 8
    assert res.left_fit.r2 > 0.98 and res.right_fit.r2 > 0.98
    assert res.left_fit.n_points > 20 and res.right_fit.n_points > 20
    assert res.left_fit.slope > 0 > res.right_fit.slope
    # pile height and base width are those of the constructed cone (within a particle size)
    assert abs(res.pile_height_mm - 20 * math.tan(math.radians(alpha))) < 2.0
    assert abs(res.base_width_mm - 40.0) < 1.5
    assert 40.0 - 5.0 < res.footprint_width_mm < 40.0 + 2 * R_MAX * 1e3


def test_asymmetric_pile_left_right_and_mean_slope():
    p, r = synthetic_pile(30.0, 40.0, seed=3)
    res = measure_repose(p, r, n_views=0)
    assert abs(res.left_deg - 30.0) < 1.0
    assert abs(res.right_deg - 40.0) < 1.0
    expected = math.degrees(math.atan((math.tan(math.radians(30)) + math.tan(math.radians(40))) / 2))
    assert abs(res.angle_deg - expected) < 1.0
    assert res.angle_mean_over_views_deg is None
    # seen from behind (azimuth 180) the flanks swap
    back = measure_repose(p, r, azimuth_deg=180.0, n_views=0)
    assert abs(back.left_deg - res.right_deg) < 0.3 and abs(back.right_deg - res.left_deg) < 0.3


def test_exclusion_band_removes_rounded_top_and_toe():
    p, r = synthetic_pile(35.0, seed=5, round_frac=0.25, toe_frac=0.88, toe_slope_ratio=0.25)
    res = measure_repose(p, r, n_views=0)
    assert abs(res.angle_deg - 35.0) < 1.0
    # the rule matters: fitting the whole contour is biased low by the cap and the toe
    whole = measure_repose(p, r, n_views=0, band=(0.0, 1.0))
    assert whole.angle_deg < 35.0 - 2.0


def test_noise_removed_and_axis_offset_irrelevant():
    p, r = synthetic_pile(32.0, seed=7, centre=(0.05, -0.03))
    clean = measure_repose(p, r, n_views=0)
    rng = np.random.default_rng(1)
    # bounced particles lying on the table away from the pile, and specks in the air
    strays = np.c_[0.05 + rng.choice([-1, 1], 6) * rng.uniform(0.03, 0.05, 6),
                   -0.03 + rng.uniform(-0.01, 0.01, 6), np.full(6, 0.5e-3)]
    floating = np.c_[0.05 + rng.uniform(-0.02, 0.02, 4), np.full(4, -0.03),
                     np.full(4, 0.03)]
    pn = np.vstack([p, strays, floating])
    rn = np.concatenate([r, np.full(6, 0.5e-3), np.full(4, 0.2e-3)])
    noisy = measure_repose(pn, rn, n_views=0, axis_xy=(float(p[:, 0].mean()),
                                                         float(p[:, 1].mean())))
    assert noisy.angle_deg == pytest.approx(clean.angle_deg, abs=1e-9)
    assert noisy.base_width_mm == pytest.approx(clean.base_width_mm)
    assert abs(clean.angle_deg - 32.0) < 1.0


def test_silhouette_pixels_and_contour_heights():
    # one sphere of radius 1 mm resting on the table, 0.1 mm pixels
    img, u0 = render_silhouette(np.array([[0.0, 0.0, 1e-3]]), np.array([1e-3]), 0.0, 1e-4)
    area = img.sum() * 1e-8
    assert area == pytest.approx(math.pi * 1e-6, rel=0.03)
    u, h = upper_contour(clean_silhouette(img), u0, 1e-4)
    assert h.max() == pytest.approx(2e-3, abs=1e-4)
    assert u[h == h.max()].mean() == pytest.approx(0.0, abs=1e-4)
    # sub-pixel particle still imaged
    img2, _ = render_silhouette(np.array([[0.0, 0.0, 5e-3]]), np.array([1e-5]), 0.0, 1e-4)
    assert img2.sum() == 1


def test_errors():
    with pytest.raises(ValueError):
        render_silhouette(np.zeros((3, 2)), np.ones(3))
    with pytest.raises(ValueError, match="touches the table"):
        clean_silhouette(np.pad(np.ones((2, 2), bool), ((3, 0), (0, 0))))
    with pytest.raises(ValueError, match="too few"):
        measure_repose(np.array([[0.0, 0.0, 1e-3]]), np.array([1e-3]), pixel_size=1e-3)


def test_json_and_png(tmp_path):
    p, r = synthetic_pile(33.0, seed=11, fill=1.0)
    res = measure_repose(p, r, n_views=4)
    d = json.loads(json.dumps(res.to_dict()))
    for key in ("angle_deg", "left_deg", "right_deg", "pile_height_mm", "base_width_mm",
                "angle_mean_over_views_deg"):
        assert isinstance(d[key], float)
    assert set(d["left_fit"]) >= {"r2", "rms_residual_mm", "n_points", "slope"}
    png = tmp_path / "pile.png"
    plot_repose(res, png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10000


def _solid_of_revolution(surface, rho_max, h_max, n, seed=0):
    """Random spheres (radii 0.15-1 mm) under z = surface(rho), kept a radius below it."""
    rng = np.random.default_rng(seed)
    pos, rad, got = [], [], 0
    while got < n:
        m = 40000
        r = rng.uniform(R_MIN, R_MAX, m)
        rho = rho_max * np.sqrt(rng.uniform(0, 1, m))
        th = rng.uniform(0, 2 * np.pi, m)
        z = rng.uniform(0, h_max, m)
        ok = (z >= r) & (z + r <= surface(rho)) & (rho + r <= rho_max)
        pos.append(np.c_[rho * np.cos(th), rho * np.sin(th), z][ok])
        rad.append(r[ok])
        got += int(ok.sum())
    return np.concatenate(pos)[:n], np.concatenate(rad)[:n]


def test_mesa_flanks_not_mixed_with_the_plateau():
    # a cohesive 'mesa': flat top 24 mm wide at 15 mm, flanks at 60 deg down to a 41 mm base
    t = math.tan(math.radians(60.0))
    p, r = _solid_of_revolution(lambda rho: np.minimum(15e-3, t * (20.5e-3 - rho)), 20.5e-3, 15e-3, 30000)
    res = measure_repose(p, r, n_views=4)
    assert abs(res.angle_deg - 60.0) < 2.0
    assert res.left_fit.r2 > 0.95 and res.right_fit.r2 > 0.95
    assert abs(res.pile_height_mm - 15.0) < 1.0


def test_vertical_tower_measures_about_90_degrees():
    # material that stuck where it landed: a column 10 mm wide and 30 mm high
    p, r = _solid_of_revolution(lambda rho: np.full_like(rho, 30e-3), 5e-3, 30e-3, 8000, seed=2)
    res = measure_repose(p, r, n_views=4)
    assert res.angle_deg > 85.0 and res.left_deg > 80.0 and res.right_deg > 80.0
    assert all(math.isfinite(a) for a in res.view_angles_deg)
    assert abs(res.base_width_mm - 10.0) < 2.0
    json.dumps(res.to_dict())


def test_lump_whose_top_overhangs_one_side_still_has_two_flanks():
    """A cohesive lump as the high-surface-energy corner of the screening design poured: a
    column 30 mm wide and 30 mm high with a 4 mm slab on top that overhangs its left side, so
    the top row lies left of the whole column and every left edge point in the 15-85 % band
    lies right of it.  Split at the apex the left flank had no point and the measurement
    failed; split row by row both flanks are the column's sides."""
    col_p, col_r = _solid_of_revolution(lambda rho: np.full_like(rho, 30e-3), 15e-3, 30e-3, 30000, seed=4)
    slab_p, slab_r = _solid_of_revolution(lambda rho: np.full_like(rho, 4e-3), 10e-3, 4e-3, 3000, seed=5)
    slab_p = slab_p + [-18e-3, 0.0, 30e-3]             # on the column's left rim, 13 mm beyond it
    p, r = np.concatenate([col_p, slab_p]), np.concatenate([col_r, slab_r])
    res = measure_repose(p, r, n_views=0, axis_xy=(0.0, 0.0))
    assert res.apex_u_mm < -15.0                         # the top is left of the column
    assert res.left_fit.n_points >= 10 and res.right_fit.n_points >= 10
    assert res.left_deg > 80.0 and res.right_deg > 80.0
    assert -16.0 < res.left_fit.u_at_table_mm < -13.0 and 13.0 < res.right_fit.u_at_table_mm < 16.0
    # a cone keeps the split at the apex
    cone_p, cone_r = synthetic_pile(35.0, seed=3)
    cone = measure_repose(cone_p, cone_r, n_views=0)
    assert cone.left_fit.u_max_mm < cone.apex_u_mm < cone.right_fit.u_min_mm


def test_the_simulated_angle_is_the_mean_over_views():
    """A pile steep on one side (30 deg / 40 deg): the front view sees the two flanks, a view
    at 90 deg sees two sides of the same slope; the reported angle is the views' mean, and the
    front view's where no view was measured."""
    from dem.experiments.repose_measure import simulated_angle
    p, r = synthetic_pile(30.0, 40.0, seed=3)
    res = measure_repose(p, r, n_views=8)
    assert simulated_angle(res) == pytest.approx(np.mean(res.view_angles_deg))
    assert abs(simulated_angle(res) - res.angle_deg) > 0.1
    assert simulated_angle(measure_repose(p, r, n_views=0)) == measure_repose(p, r, n_views=0).angle_deg
