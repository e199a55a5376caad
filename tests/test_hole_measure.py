"""Pressed-hole measurement (Xia et al. 2025, Agronomy 15(4):971, Table 2, Figs. 12–14) on
synthetic beds with a conical hole of known depth cut out."""

import json
import math
import sys

import numpy as np
import pytest

from dem.data import read_csv
from dem.experiments.hole_measure import (
    ideal_cone_slab_depth_mm,
    measure_hole,
    measured_mean_depth_mm,
    measured_ranges_mm,
    plot_force_displacement,
    plot_hole_profiles,
    probe_contour,
    sampling_points_mm,
    slab_surface_height,
    slice_profile,
    surface_height,
    two_way_anova,
)

R_MIN, R_MAX = 0.15e-3, 1.0e-3
SURFACE = 0.020  # bed surface height, m
HALF = math.radians(50.0)  # 100 deg included head angle


def bed(seed=0, half_width=0.024, fill=2.0, y_half=None):
    """Random spheres (overlaps allowed) filling a box bed, tops at or below SURFACE.

    ``y_half`` limits the bed's y extent (faster beds for slice-only tests).
    """
    rng = np.random.default_rng(seed)
    yh = half_width if y_half is None else y_half
    mean_vol = 4 / 3 * math.pi * (R_MAX ** 4 - R_MIN ** 4) / (4 * (R_MAX - R_MIN))
    n = int(fill * (2 * half_width) * (2 * yh) * SURFACE / mean_vol)
    r = rng.uniform(R_MIN, R_MAX, n)
    p = np.c_[rng.uniform(-half_width, half_width, n), rng.uniform(-yh, yh, n),
              rng.uniform(0, 1, n) * (SURFACE - 2 * r) + r]
    return p, r


def cut_cone(p, r, depth, axis=(0.0, 0.0)):
    """Remove the spheres reaching into the cone of the head pressed ``depth`` below SURFACE."""
    rho = np.hypot(p[:, 0] - axis[0], p[:, 1] - axis[1])
    dz = p[:, 2] - (SURFACE - depth)  # height above the cone apex
    along = rho * math.sin(HALF) + dz * math.cos(HALF)
    line = dz * math.sin(HALF) - rho * math.cos(HALF)  # > 0 inside the cone (air)
    dist_out = np.where(along < 0, np.hypot(rho, dz), -line)  # distance outside the cone
    keep = (dist_out >= r) & ~((along >= 0) & (line > 0))
    return p[keep], r[keep]


def cone_depth_mm(x_mm, depth_mm):
    return np.maximum(0.0, depth_mm - np.abs(x_mm) / math.tan(HALF))


def test_sampling_rule_matches_paper():
    for depth, m, end in ((5, 5, 4), (10, 11, 10), (15, 17, 16)):
        xs = sampling_points_mm(depth)
        assert xs.size == m and xs.max() == end and xs.min() == -end
        assert np.allclose(np.diff(xs), 2.0) and 0.0 in xs
    # every sampled point lies inside the nominal hole radius, the next one would not
    for depth in (3.0, 7.5, 12.0):
        xs = sampling_points_mm(depth)
        radius = depth * math.tan(HALF)
        assert xs.max() <= radius < xs.max() + 2.0
    with pytest.raises(ValueError, match="pressing_depth_mm"):
        sampling_points_mm(-5)


def test_surface_height_is_bed_top():
    p, r = bed(seed=1)
    s = surface_height(p, r)
    assert SURFACE - 0.3e-3 < s <= SURFACE
    # outer annulus of a bed with a hole gives the same surface
    ph, rh = cut_cone(p, r, 0.010)
    s_out = surface_height(ph, rh, r_min=0.016)
    assert abs(s_out - s) < 0.2e-3
    # the annulus matters: measuring inside the hole would read far lower
    assert surface_height(ph, rh, r_max=0.004) < SURFACE - 0.005
    with pytest.raises(ValueError, match="annulus"):
        surface_height(p, r, r_min=1.0)


def test_slice_profile_single_sphere_and_slab():
    # sphere of r = 1 mm centred 1.5 mm off the slice plane: its section inside the
    # 2 mm slab has radius sqrt(1 - 0.5^2) mm
    p = np.array([[0.0, 1.5e-3, 5e-3], [0.0, 5e-3, 9e-3]])  # second one is outside the slab
    x, z = slice_profile(p, np.array([1e-3, 1e-3]), dx=0.05e-3)
    assert np.nanmax(z) == pytest.approx(5e-3 + math.sqrt(0.75) * 1e-3, abs=1e-9)
    covered = x[np.isfinite(z)]
    assert covered.max() == pytest.approx(math.sqrt(0.75) * 1e-3, abs=0.05e-3)
    assert 0.0 in np.round(x / 0.05e-3) * 0.05e-3


@pytest.mark.parametrize("depth_mm", [5.0, 10.0, 15.0])
def test_conical_hole_depths_match_analytic(depth_mm):
    p, r = bed(seed=int(depth_mm), y_half=0.006, fill=3.0)
    ph, rh = cut_cone(p, r, depth_mm * 1e-3)
    res = measure_hole(ph, rh, depth_mm, surface_z=SURFACE, speed_mm_s=6)
    xs = np.array(res.sample_x_mm)
    assert res.n_points == {5.0: 5, 10.0: 11, 15.0: 17}[depth_mm]
    depths = np.array(res.sample_depth_mm)
    # the slab contour of the ideal hole bounds the measured one from above (bed particles lie
    # outside the cone), and the random bed fills up to it within a particle radius
    slab = ideal_cone_slab_depth_mm(xs, depth_mm)
    assert np.all(depths >= slab - 1e-9), depths - slab
    assert np.all(depths - slab < R_MAX * 1e3), depths - slab
    # against the axis-plane cone: within a particle radius, the mean within half of one
    axis_plane = cone_depth_mm(xs, depth_mm)
    assert np.all(np.abs(depths - axis_plane) < R_MAX * 1e3)
    assert abs(res.mean_depth_mm - axis_plane.mean()) < 0.5
    assert slab[xs.size // 2] <= res.centre_depth_mm < depth_mm
    ze = {5.0: 2.365, 10.0: 4.804, 15.0: 6.639}[depth_mm]
    assert res.measured_mean_depth_mm == ze
    assert res.deviation_mm == pytest.approx(res.mean_depth_mm - ze)


def test_ideal_slab_depth_formula():
    # centre: D - w / tan(50 deg); far out: close to the axis-plane cone
    assert ideal_cone_slab_depth_mm([0.0], 10.0)[0] == pytest.approx(10 - 1 / math.tan(HALF))
    assert ideal_cone_slab_depth_mm([8.0], 10.0)[0] == pytest.approx(
        cone_depth_mm(8.0, 10.0), abs=0.06)
    assert ideal_cone_slab_depth_mm([30.0], 10.0)[0] == 0.0


def test_hole_with_surface_from_outer_annulus_and_before_bed():
    p, r = bed(seed=4)
    ph, rh = cut_cone(p, r, 0.010)
    a = measure_hole(ph, rh, 10, speed_mm_s=4)  # surface from the pressed bed's outer annulus
    b = measure_hole(ph, rh, 10, speed_mm_s=4, positions_before=p, radii_before=r)
    assert a.surface_source.startswith("pressed bed")
    assert b.surface_source.startswith("bed before pressing")
    assert abs(a.mean_depth_mm - b.mean_depth_mm) < 0.2
    expect = cone_depth_mm(np.array(a.sample_x_mm), 10.0).mean()
    assert abs(a.mean_depth_mm - expect) < 0.5


def test_unpressed_coarse_bed_reads_zero_depth_from_its_own_contour(monkeypatch):
    # coarse rough beds (spheres 2-4 mm across) that were never pressed: measured against their
    # own slice contour they read Z_S ~ 0; against the column-top median they read ~0.6 mm high
    monkeypatch.setattr(sys.modules[__name__], "R_MIN", 1.0e-3)
    monkeypatch.setattr(sys.modules[__name__], "R_MAX", 2.0e-3)
    own, columns = [], []
    for seed in range(6):
        p, r = bed(seed=seed, fill=1.5)
        own.append(measure_hole(p, r, 10, positions_before=p, radii_before=r).mean_depth_mm)
        columns.append(measure_hole(p, r, 10, surface_z=surface_height(p, r)).mean_depth_mm)
    assert abs(np.mean(own)) < 0.25
    assert np.mean(columns) < -0.3
    hole_radius = 10e-3 * math.tan(HALF)
    assert measure_hole(p, r, 10, positions_before=p, radii_before=r).surface_z_mm == pytest.approx(
        slab_surface_height(p, r, radius=hole_radius) * 1e3)
    with pytest.raises(ValueError, match="radius"):
        slab_surface_height(p, r, radius=0.0)


def test_probe_bridges_gaps_narrower_than_it_and_keeps_the_cone():
    dx, rho = 0.1e-3, 0.9e-3
    x = np.arange(-150, 151) * dx
    flat = np.full(x.size, 0.02)
    assert np.allclose(probe_contour(x, flat, rho), flat)
    # a 0.6 mm wide, 5 mm deep slot at the axis (the gap a coarse-grained contour falls into)
    slot = flat.copy()
    slot[np.abs(x) <= 0.3e-3 + 1e-12] = 0.015
    probed = probe_contour(x, slot, rho)
    assert probed[150] > 0.02 - 0.1e-3 and np.all(probed >= slot - 1e-15)
    # a slot wider than the disc is kept: the disc reaches its floor
    wide = flat.copy()
    wide[np.abs(x) <= 2.5e-3 + 1e-12] = 0.015
    assert probe_contour(x, wide, rho)[150] == pytest.approx(0.015)
    # an uncovered (NaN) gap narrower than the disc is bridged, the grid's ends stay
    gap = flat.copy()
    gap[148:153] = np.nan
    assert np.all(np.isfinite(probe_contour(x, gap, rho)))
    # the 100 deg cone: unchanged on its flanks, the tip rho (1/sin 50 - 1) shallower
    cone = 0.02 - np.maximum(0.0, 0.010 - np.abs(x) / math.tan(HALF))
    pc = probe_contour(x, cone, rho)
    flank = (np.abs(x) > 2e-3) & (np.abs(x) < 10e-3)
    assert np.allclose(pc[flank], cone[flank], atol=1e-12)
    assert pc[150] - cone[150] == pytest.approx(rho * (1 / math.sin(HALF) - 1), abs=dx)
    with pytest.raises(ValueError, match="probe_radius"):
        probe_contour(x, cone, 0.0)


def test_probed_hole_keeps_the_raw_contour_and_reads_an_unpressed_bed_as_zero(monkeypatch):
    monkeypatch.setattr(sys.modules[__name__], "R_MIN", 1.0e-3)
    monkeypatch.setattr(sys.modules[__name__], "R_MAX", 2.0e-3)
    probed = []
    for seed in range(6):
        p, r = bed(seed=seed, fill=1.5)
        m = measure_hole(p, r, 10, positions_before=p, radii_before=r, probe_radius=float(np.median(r)))
        probed.append(m.mean_depth_mm)
        raw = measure_hole(p, r, 10, positions_before=p, radii_before=r)
        assert m.probe_radius_mm == pytest.approx(np.median(r) * 1e3)
        assert m.contour_sample_depth_mm == pytest.approx(
            [d + (m.surface_z_mm - raw.surface_z_mm) for d in raw.sample_depth_mm])
        assert m.surface_z_mm >= raw.surface_z_mm      # the disc bridges the dips of the surface too
    assert abs(np.mean(probed)) < 0.25
    with pytest.raises(ValueError, match="probe_radius"):
        measure_hole(p, r, 10, positions_before=p, radii_before=r, probe_radius=-1e-3)


def test_hole_off_axis_and_unmeasured_condition():
    axis = (3e-3, -2e-3)
    p, r = bed(seed=5, y_half=0.008, fill=3.0)
    ph, rh = cut_cone(p, r, 0.005, axis=axis)
    res = measure_hole(ph, rh, 5, axis_xy=axis, speed_mm_s=5, surface_z=SURFACE)
    assert res.measured_mean_depth_mm is None and res.deviation_mm is None
    assert res.measured_centre_range_mm == [3.166, 3.491]
    expect = cone_depth_mm(np.array(res.sample_x_mm), 5.0)
    assert np.all(np.abs(np.array(res.sample_depth_mm) - expect) < R_MAX * 1e3)
    d = json.loads(json.dumps(res.to_dict()))
    assert d["deviation_mm"] is None and len(d["sample_x_mm"]) == 5


def test_measured_tables():
    assert measured_mean_depth_mm(15, 8) == 6.303
    assert measured_mean_depth_mm(10, 7) is None
    assert measured_mean_depth_mm(10, None) is None
    assert measured_ranges_mm(15) == {"centre": [11.611, 12.347], "end": [1.234, 1.582]}
    assert measured_ranges_mm(12) is None


def _sums_of_squares(y):
    """Hand-computed additive two-way ANOVA for a rows x cols table (one obs per cell)."""
    g = y.mean()
    a = y.mean(axis=1) - g
    b = y.mean(axis=0) - g
    ssa = y.shape[1] * np.sum(a ** 2)
    ssb = y.shape[0] * np.sum(b ** 2)
    sse = np.sum((y - g - a[:, None] - b[None, :]) ** 2)
    return ssa, ssb, sse


def test_anova_depth_matters_speed_does_not():
    speeds, depths = [4.0, 6.0, 8.0], [5.0, 10.0, 15.0]
    # pure interaction-like scatter with zero row and column means: speed main effect is zero
    e = np.array([[0.1, -0.05, -0.05], [-0.05, 0.1, -0.05], [-0.05, -0.05, 0.1]])
    rows = [{"speed_mm_s": v, "depth_mm": d, "mean_depth_mm": 0.45 * d + e[i, j]}
            for i, v in enumerate(speeds) for j, d in enumerate(depths)]
    out = two_way_anova(rows)
    assert out["interaction"] is False and out["typ"] == 2 and out["n_obs"] == 9
    s = out["sources"]
    assert s["depth_mm"]["p"] < 1e-4
    assert s["speed_mm_s"]["p"] > 0.9
    assert s["speed_mm_s"]["df"] == 2 and s["depth_mm"]["df"] == 2 and s["residual"]["df"] == 4
    json.dumps(out)


def test_anova_matches_hand_computation_and_paper_measured_table():
    rows = [{"depth_mm": float(r["depth_mm"]), "speed_mm_s": float(r["speed_mm_s"]),
             "mean_depth_mm": float(r["ZE_mm"])} for r in read_csv("pressing_measured.csv")]
    out = two_way_anova(rows)
    y = np.array([[r["mean_depth_mm"] for r in rows if r["speed_mm_s"] == v]
                  for v in (4.0, 6.0, 8.0)])  # rows: speed, columns: depth
    ssa, ssb, sse = _sums_of_squares(y)
    s = out["sources"]
    assert s["speed_mm_s"]["sum_sq"] == pytest.approx(ssa)
    assert s["depth_mm"]["sum_sq"] == pytest.approx(ssb)
    assert s["residual"]["sum_sq"] == pytest.approx(sse)
    assert s["depth_mm"]["F"] == pytest.approx((ssb / 2) / (sse / 4))
    # paper's conclusion on its measurements: depth highly significant, speed not
    assert s["depth_mm"]["p"] < 1e-4
    assert s["speed_mm_s"]["p"] > 0.05


def test_anova_with_replicates_uses_interaction():
    rng = np.random.default_rng(2)
    rows = [{"speed_mm_s": v, "pressing_depth_mm": d, "mean_depth_mm": 0.4 * d + rng.normal(0, .1)}
            for v in (4, 6, 8) for d in (5, 10, 15) for _ in range(2)]
    out = two_way_anova(rows)
    assert out["interaction"] is True
    assert "speed_mm_s:depth_mm" in out["sources"]
    assert out["sources"]["residual"]["df"] == 9
    with pytest.raises(ValueError, match="lacks column"):
        two_way_anova([{"speed_mm_s": 4, "mean_depth_mm": 1.0}])


def test_pngs(tmp_path):
    results = []
    p, r = bed(seed=8, y_half=0.006, fill=1.5)
    for depth in (5.0, 10.0):
        ph, rh = cut_cone(p, r, depth * 1e-3)
        for v in (4.0, 8.0):
            results.append(measure_hole(ph, rh, depth, speed_mm_s=v, surface_z=SURFACE))
    png = plot_hole_profiles(results, tmp_path / "holes.png", title="synthetic")
    data = open(png, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20000
    # dicts (e.g. re-read from JSON) plot too
    plot_hole_profiles([json.loads(json.dumps(x.to_dict())) for x in results[:1]],
                       tmp_path / "one.png")
    d = np.r_[np.linspace(0, 10, 50), np.linspace(10, 0, 50)]
    f = np.r_[np.linspace(0, 3, 50) ** 1.5, np.zeros(50)]
    fd = plot_force_displacement(d, f, tmp_path / "fd.png", label="synthetic")
    assert open(fd, "rb").read()[:4] == b"\x89PNG"
    with pytest.raises(ValueError):
        plot_force_displacement([0, 1], [1.0], tmp_path / "bad.png")
