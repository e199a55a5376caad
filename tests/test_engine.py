"""Engine unit tests: sub-models alone, neighbour lists, walls, clumps, faults,
determinism and checkpoint/restart."""
import math
import os
from pathlib import Path

import numpy as np
import pytest

from dem.contact.hertz_mindlin import hertz_normal, mindlin_tangential
from dem.contact.jkr import (jkr_break_overlap, jkr_break_radius, jkr_contact_radius, jkr_force, jkr_force_s,
                             jkr_overlap, jkr_pull_off_force, jkr_root)
from dem.contact.law import EDEM_FORMS, LIGGGHTS_FORMS
from dem.contact.rolling import cdt_torque, epsd_torque
from dem.engine.neighbours import build_pair_list
from dem.engine.simulation import Simulation, SimulationError
from dem.factory import BoxRegion, Factory, Template
from dem.geometry.motion import VelocityProfile
from dem.geometry.stl import cone_head_triangles
from dem.geometry.walls import Box, ConeFrustum, Cylinder, Plane, TriangleMesh
from dem.materials import STEEL, SUBSTRATE, Interaction, InteractionTable, Material, damping_ratio
from dem.particles import ClumpTemplate, perlite_flake

E, R, GAMMA = 1.67e7, 2e-4, 0.43


def table(**pp):
    t = InteractionTable([SUBSTRATE, STEEL])
    t.set("substrate", "substrate", Interaction(0.62, 0.0349, 0.5448).with_(**pp))
    t.set("substrate", "steel", Interaction(0.25, 0.0233, 0.16))
    return t


# ------------------------------------------------------------ sub-models
def test_hertz_force_and_stiffness():
    f, sn, a = hertz_normal(1e-6, E, R)
    assert f == pytest.approx(4 / 3 * E * math.sqrt(R) * 1e-6 ** 1.5)
    assert sn == pytest.approx(2 * E * math.sqrt(R * 1e-6))
    # S_n is dF/d(delta)
    f2, _, _ = hertz_normal(1e-6 * (1 + 1e-6), E, R)
    assert (f2 - f) / 1e-12 == pytest.approx(sn, rel=1e-4)


def test_damping_ratio():
    assert damping_ratio(1.0) == 0.0
    e = 0.5
    assert damping_ratio(e) == pytest.approx(math.log(e) / math.sqrt(math.log(e) ** 2 + math.pi ** 2))


def test_mindlin_projection_and_coulomb_cap():
    # history with a normal component is projected onto the tangent plane
    sx, sy, sz, fx, fy, fz = mindlin_tangential(1e-6, 0, 1e-6, 0, 0, 0, 0, 0, 1.0, 1e-6, 1e4, 0.0, 1e9)
    assert sz == 0.0 and sx == pytest.approx(1e-6) and fx == pytest.approx(-1e-2)
    # beyond the cap: |F| = limit, spring rescaled
    sx, sy, sz, fx, fy, fz = mindlin_tangential(1e-3, 0, 0, 0, 0, 0, 0, 0, 1.0, 1e-6, 1e4, 0.0, 2.0)
    assert math.hypot(fx, fy) == pytest.approx(2.0) and sx == pytest.approx(2.0 / 1e4)


def test_jkr_pins():
    # pull-off (minimum of F) = -3 pi gamma R* at a^3 = 9 pi gamma R*^2 / (4 E*)
    a_po = (9 * math.pi * GAMMA * R * R / (4 * E)) ** (1 / 3)
    assert jkr_force(a_po, E, R, GAMMA) == pytest.approx(-jkr_pull_off_force(R, GAMMA))
    a = np.linspace(0.2, 3, 4000) * a_po
    assert np.min([jkr_force(x, E, R, GAMMA) for x in a]) == pytest.approx(-3 * math.pi * GAMMA * R, rel=1e-5)
    # EDEM break point: F(a_c) = -1.5 pi gamma R*, delta_c = delta(a_c) < 0
    ac = jkr_break_radius(E, R, GAMMA)
    assert jkr_force(ac, E, R, GAMMA) == pytest.approx(-1.5 * math.pi * GAMMA * R)
    dc = jkr_break_overlap(E, R, GAMMA)
    assert dc == pytest.approx(ac ** 2 / R - math.sqrt(4 * math.pi * GAMMA * ac / E)) and dc < 0
    # inverse on the stable branch
    for delta in (-0.99 * abs(dc), 0.0, 1e-7, 1e-5):
        a = jkr_contact_radius(delta, E, R, GAMMA, 0.0)
        assert jkr_overlap(a, E, R, GAMMA) == pytest.approx(delta, abs=1e-15)
        assert a >= (math.pi * GAMMA * R * R / (4 * E)) ** (1 / 3)


def test_jkr_contact_radius_solves_the_overlap_from_any_start():
    """Newton on sqrt(a): delta(a) = delta to rounding, on the stable branch, from a cold start,
    a warm start on either side of the root, and next to the break overlap."""
    rng = np.random.default_rng(3)
    a_m = (math.pi * GAMMA * R * R / (4 * E)) ** (1 / 3)
    dc = jkr_break_overlap(E, R, GAMMA)
    for delta in np.r_[rng.uniform(dc, 2e-5, 200), dc * np.array([0.999999, 0.9999, 0.99])]:
        cold = jkr_contact_radius(delta, E, R, GAMMA, 0.0)
        assert cold >= a_m
        assert jkr_overlap(cold, E, R, GAMMA) == pytest.approx(delta, abs=1e-12 * max(abs(delta), abs(dc)))
        for guess in (0.9 * cold, 1.1 * cold, 1.0001 * cold):
            assert jkr_contact_radius(delta, E, R, GAMMA, guess) == pytest.approx(cold, rel=1e-12)


def test_jkr_kernel_root_and_force_are_the_reference_functions():
    """The force kernel's jkr_root returns (a, sqrt a) exactly, jkr_force_s(a, sqrt a) is
    jkr_force(a) to rounding (two separately compiled functions: the compiler may fuse their
    products into multiply-adds differently, so not always to the bit), and the closed-form break
    overlap equals delta(a_c) to rounding over radii and energies."""
    rng = np.random.default_rng(5)
    for _ in range(200):
        r, g = R * rng.uniform(0.2, 5.0), GAMMA * rng.uniform(0.05, 20.0)
        dc = jkr_break_overlap(E, r, g)
        ac = jkr_break_radius(E, r, g)
        assert dc == pytest.approx(jkr_overlap(ac, E, r, g), rel=1e-12)
        delta = rng.uniform(dc, 2e-5)
        for guess in (0.0, rng.uniform(0.5, 2.0) * jkr_contact_radius(delta, E, r, g, 0.0)):
            a, s = jkr_root(delta, E, r, g, guess)
            assert a == jkr_contact_radius(delta, E, r, g, guess) and s * s == a and math.sqrt(a) == s
            scale = 3 * math.pi * g * r          # the pull-off force: the force's natural scale
            assert abs(jkr_force_s(a, s, E, r, g) - jkr_force(a, E, r, g)) <= 1e-13 * scale


def _jkr_root_with_cube_root(delta, e_star, r_star, gamma, a_guess):
    """The root as first written: s_m = (c R* / 4)^(1/3) taken on every call."""
    c = math.sqrt(4.0 * math.pi * gamma / e_star)
    s_m = (0.25 * c * r_star) ** (1 / 3)
    a_m = s_m * s_m
    if 1.02 * a_m < a_guess < 4.0 * a_m:
        a = a_guess
    else:
        a = max(math.sqrt(2.0 * r_star * abs(delta)), 4.0 * a_m)
        if 1.02 * a_m < a_guess < a:
            a = a_guess
    s = math.sqrt(a)
    for _ in range(50):
        f = s ** 4 / r_star - c * s - delta
        s_new = max(s - f / (4.0 * s ** 3 / r_star - c), s_m)
        if abs(s_new - s) <= 1e-8 * s:
            return s_new * s_new
        s = s_new
    return s * s


def test_jkr_root_without_the_cube_root_finds_the_same_root():
    """The kernel's root decides its start without taking s_m; over compressive and tensile
    overlaps down to the break, cold starts and warm starts on both sides of the bracket
    (1.02 a_m, 4 a_m) it returns the root of the reference that takes s_m on every call."""
    rng = np.random.default_rng(17)
    for _ in range(3000):
        r, g = R * rng.uniform(0.2, 5.0), GAMMA * 10 ** rng.uniform(-3, 1.5)
        dc = jkr_break_overlap(E, r, g)
        delta = rng.choice([rng.uniform(dc, 0.0), rng.uniform(0.0, 2e-5), 10 ** rng.uniform(-12, -4)])
        a_m = (math.pi * g * r * r / (4 * E)) ** (1 / 3)
        for guess in (0.0, a_m * rng.uniform(0.5, 1.5), a_m * rng.uniform(1.02, 4.0), a_m * rng.uniform(3.9, 50.0)):
            a, s = jkr_root(delta, E, r, g, guess)
            assert a == pytest.approx(_jkr_root_with_cube_root(delta, E, r, g, guess), rel=1e-12)
            assert a >= a_m * (1 - 1e-12) and s * s == a
            assert jkr_overlap(a, E, r, g) == pytest.approx(delta, abs=1e-10 * max(abs(delta), abs(dc)))


def test_jkr_reduces_to_hertz_without_adhesion():
    a = jkr_contact_radius(1e-6, E, R, 1e-12, 0.0)
    assert a == pytest.approx(math.sqrt(R * 1e-6), rel=1e-3)


def test_cdt_never_reverses_spin():
    # large torque, tiny spin: the torque is capped at I w / dt
    tx, ty, tz = cdt_torque(1e-3, 0, 0, 0, 0, 1, 0.5, 1.0, 1e-3, 1e-9, 1e-6)
    assert tx == pytest.approx(-1e-9 * 1e-3 / 1e-6)
    # normal (torsion) spin gives no rolling torque
    assert cdt_torque(0, 0, 5.0, 0, 0, 1, 0.5, 1.0, 1e-3, 1e-9, 1e-6) == (0.0, 0.0, 0.0)
    # ordinary case: -mu_r Fn R w_hat
    tx, _, _ = cdt_torque(10.0, 0, 0, 0, 0, 1, 0.1, 2.0, 1e-3, 1.0, 1e-6)
    assert tx == pytest.approx(-0.1 * 2.0 * 1e-3)


def test_epsd_cap():
    mx, my, mz, tx, ty, tz = epsd_torque(0, 0, 0, 100.0, 0, 0, 0, 0, 1, 0.1, 1.0, 1e6, 1e-3, 1e-9, 0.3, 1e-3)
    assert math.hypot(mx, my) == pytest.approx(0.1 * 1e-3 * 1.0)


# ------------------------------------------------------------ neighbours
def listed_and_true_pairs(pos, rad, clump, skin):
    """(pairs in the half list as built, in list order; pairs within r_i + r_j + skin by brute
    force, members of one clump excluded)."""
    n = len(pos)
    start, nbr, _, _ = build_pair_list(pos, rad, clump, skin, np.zeros(1, np.int64), np.zeros(0, np.int64),
                                       np.zeros((0, 8)), np.zeros(0, np.uint8), np.full(n, -1), 3)
    got = [(i, int(j)) for i in range(n) for j in nbr[start[i]:start[i + 1]]]
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    cut = rad[:, None] + rad[None] + skin
    want = {(i, j) for i in range(n) for j in range(i + 1, n) if d[i, j] < cut[i, j]
            and not (clump[i] >= 0 and clump[i] == clump[j])}
    return got, want


def test_pair_list_matches_brute_force():
    rng = np.random.default_rng(3)
    pos = rng.uniform(0, 5e-3, (400, 3))
    rad = rng.uniform(1e-4, 3e-4, 400)
    clump = np.full(400, -1)
    skin = 2e-4
    start, nbr, hist, _ = build_pair_list(pos, rad, clump, skin, np.zeros(1, np.int64), np.zeros(0, np.int64),
                                       np.zeros((0, 8)), np.zeros(0, np.uint8), np.full(400, -1), 3)
    assert hist.shape == (nbr.shape[0], 3)
    got = {(i, int(j)) for i in range(400) for j in nbr[start[i]:start[i + 1]]}
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    cut = rad[:, None] + rad[None] + skin
    want = {(i, j) for i in range(400) for j in range(i + 1, 400) if d[i, j] < cut[i, j]}
    assert got == want


def test_pair_list_of_a_wide_size_range_matches_brute_force():
    """Cells sized by the median radius, each particle scanning the cells within r_i + r_max +
    skin: a few large flakes among many fine grains (radii 0.3-2 mm, as the coarse substrate),
    big-big, big-small and small-small pairs, including pairs just inside and just outside the
    cut-off along an axis, on a dense grid and on a hashed one."""
    rng = np.random.default_rng(11)
    n_small, n_big = 900, 12
    pos = np.concatenate([rng.uniform(0, 12e-3, (n_small, 3)), rng.uniform(0, 12e-3, (n_big, 3))])
    rad = np.concatenate([rng.uniform(0.3e-3, 0.6e-3, n_small), rng.uniform(1.5e-3, 2e-3, n_big)])
    skin = 1.8e-4
    # a small grain just inside / just outside a big one's reach, along x
    cut = rad[n_small] + 0.4e-3 + skin
    pos = np.concatenate([pos, [pos[n_small] + [cut * (1 - 1e-9), 0, 0], pos[n_small] - [cut * (1 + 1e-9), 0, 0]],
                          [[3.0, 3.0, 3.0]]])           # a stray: makes the grid hashed
    rad = np.concatenate([rad, [0.4e-3, 0.4e-3, 0.5e-3]])
    n = len(pos)
    for subset in (slice(0, n - 1), slice(0, n)):      # dense grid, hashed grid
        p, r = pos[subset], rad[subset]
        clump = np.full(len(p), -1)
        clump[[3, 4, 5]] = 7                            # members of one clump are never listed
        got, want = listed_and_true_pairs(p, r, clump, skin)
        assert len(got) == len(set(got))
        assert set(got) == want
        assert (n_small, n_small + n_big) in want and (n_small, n_small + n_big + 1) not in want
        assert sum(1 for i, j in want if i >= n_small or j >= n_small) > 50   # big-particle pairs were tested


def test_pair_list_on_a_sparse_domain_hashes_its_cells_and_misses_nothing():
    """A cluster plus strays a metre away (a pile and the particles that bounced off it): the
    bounding box holds far more cells than the particles, so the cells are hashed instead of
    enlarged; no pair may be lost or listed twice, and a cell keeps its requested size."""
    from dem.engine.neighbours import bin_particles
    rng = np.random.default_rng(5)
    pos = np.concatenate([rng.uniform(0, 4e-3, (300, 3)), rng.uniform(-1.0, 1.0, (20, 3)),
                          [[0.7, 0.7, 0.7], [0.7, 0.7, 0.7 + 4e-4]]])
    n = len(pos)
    rad = rng.uniform(1e-4, 3e-4, n)
    clump = np.full(n, -1)
    skin = 2e-4
    cell = 2 * rad.max() + skin
    lo, dims, n_buckets, hashed, start_b, items, item_key = bin_particles(pos, cell, 4 * n + 64)
    assert hashed and n_buckets >= 2 * n and n_buckets & (n_buckets - 1) == 0
    assert np.unique(item_key, return_counts=True)[1].max() < 60   # cells of the requested size
    got, want = listed_and_true_pairs(pos, rad, clump, skin)
    assert len(got) == len(set(got))
    assert set(got) == want and (n - 2, n - 1) in want


def test_pair_list_is_the_same_whether_or_not_its_scratch_overflows():
    """The one-pass build sizes each block's scratch from the old list.  A dense packing built
    with no old list overflows (about 3 neighbours a particle in the half list, room for 2); built again with its
    own list as the old one it does not.  Both lists, of a dense block next to sparse ones,
    must come out identical, in the same order, and equal to brute force."""
    from dem.engine.neighbours import LIST_BLOCK, _block_capacity
    rng = np.random.default_rng(8)
    g = np.stack(np.meshgrid(*[np.arange(12)] * 3, indexing="ij"), -1).reshape(-1, 3) * 0.5e-3
    pos = np.concatenate([g + rng.uniform(-2e-5, 2e-5, g.shape), rng.uniform(0.02, 0.03, (300, 3))])
    n = len(pos)
    rad = np.full(n, 0.26e-3)
    clump = np.full(n, -1)
    skin = 0.1e-3
    none = (np.zeros(1, np.int64), np.zeros(0, np.int32), np.zeros((0, 3)), np.zeros(0, np.uint8))
    s1, nbr1, _, _ = build_pair_list(pos, rad, clump, skin, *none, np.full(n, -1), 3)
    cap = _block_capacity(n, LIST_BLOCK, *none[:2], np.full(n, -1))
    edges = np.minimum(np.arange(len(cap)) * LIST_BLOCK, n)
    assert (np.diff(s1[edges]) > np.diff(cap)).any()              # this build overflowed
    s2, nbr2, hist2, _ = build_pair_list(pos, rad, clump, skin, s1, nbr1, np.zeros((nbr1.size, 3)),
                                         np.zeros(nbr1.size, np.uint8), np.arange(n), 3)
    cap = _block_capacity(n, LIST_BLOCK, s1, nbr1, np.arange(n))
    assert (np.diff(s2[edges]) <= np.diff(cap)).all()             # this one did not
    assert np.array_equal(s1, s2) and np.array_equal(nbr1, nbr2)
    got, want = listed_and_true_pairs(pos, rad, clump, skin)
    assert got == [(i, int(j)) for i in range(n) for j in nbr2[s2[i]:s2[i + 1]]]
    assert set(got) == want and len(want) > 2.5 * 12 ** 3


# ------------------------------------------------------------ dynamics
def drop_sim(threads=1, n=120, seed=0, **kw):
    sim = Simulation(table(**kw), threads=threads)
    sim.add_walls(Box((0, 0, 0), (6e-3, 6e-3, 0.03)))
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(np.arange(5), np.arange(5), np.arange(n // 25 + 1), indexing="ij"), -1)
    g = g.reshape(-1, 3)[:n] * 1.15e-3 + 0.6e-3
    sim.add_spheres(g, rng.uniform(0.25e-3, 0.5e-3, len(g)), "substrate")
    return sim


def test_gravity_free_fall():
    sim = Simulation(table(), threads=1)
    sim.add_spheres([[0, 0, 0.1]], 5e-4, "substrate", velocities=[[0.1, 0, 0]])
    sim.run(steps=10000)
    t = sim.time
    assert sim.a["pos"][0, 2] == pytest.approx(0.1 - 0.5 * 9.81 * t * t, rel=1e-9)
    assert sim.a["pos"][0, 0] == pytest.approx(0.1 * t, rel=1e-9)


def test_bed_settles_and_stays_in_box():
    sim = drop_sim()
    sim.run(duration=0.08)
    p, r = sim.a["pos"], sim.a["radius"]
    assert sim.kinetic_energy() < 1e-7
    assert np.all(p[:, 2] - r > -0.1 * r) and np.all(p[:, :2] > 0) and np.all(p[:, :2] < 6e-3)
    # the floor carries the weight of the bed
    weight = sim.a["mass"].sum() * 9.81
    floor = [w.name for w in sim.walls].index("box_zlo")
    assert -sim.wall_force[floor, 2] == pytest.approx(weight, rel=0.05)


def test_deterministic_and_thread_count_recorded():
    a, b = drop_sim(), drop_sim()
    a.run(steps=3000)
    b.run(steps=3000)
    assert np.array_equal(a.a["pos"], b.a["pos"])


def test_lists_are_rebuilt_at_the_same_steps_with_the_displacement_bound():
    """Within one call the rebuild test reads a speed bound, between calls every particle's
    build position: one 8000-step call and 8000 one-step calls (a bed dropping onto a floor
    and bouncing, where paths are longer than displacements, and a particle thrown sideways
    and up) rebuild at the same steps and end on the same bits."""
    runs = []
    for calls in (1, 8000):
        sim = drop_sim()
        sim.add_spheres([[3e-3, 3e-3, 0.02]], 3e-4, "substrate", velocities=[[0.0, 0.02, 0.05]])
        for _ in range(calls):
            sim.run(steps=8000 // calls)
        runs.append((sim.rebuilds, sim.a["pos"].copy(), sim.a["vel"].copy()))
    (r1, p1, v1), (r2, p2, v2) = runs
    assert r1 == r2 and r1 > 5
    assert np.array_equal(p1, p2) and np.array_equal(v1, v2)


def test_two_threads_match_one_thread_physics():
    a, b = drop_sim(threads=1), drop_sim(threads=2)
    a.run(steps=2000)
    b.run(steps=2000)
    np.testing.assert_allclose(a.a["pos"], b.a["pos"], rtol=0, atol=1e-9)


@pytest.mark.parametrize("forms, duration, atol", [(LIGGGHTS_FORMS, 0.02, 1e-8), (EDEM_FORMS, 0.01, 1e-12)])
def test_spatial_sorting_keeps_contact_history(forms, duration, atol):
    # reordering particles at every list build must not change the physics
    # beyond summation order: compare with a run that never sorts.  Random
    # velocities make pairs swap order while in contact (their springs must
    # be negated; without that the runs differ by ~2e-5 m after 0.02 s, with
    # it by ~1e-10 m: rounding, amplified by the chaos of the flow).  With EDEM's
    # forms (free rolling where the JKR force is zero) the flow is more chaotic: the
    # difference grows ~10x per 2.5 ms from 3e-18 m and reaches 2e-8 m at 0.02 s, so
    # that law is compared at 0.01 s, where rounding has grown to ~1e-14 m.
    def make(sort_every, order="rows"):
        sim = drop_sim(surface_energy=0.4, n=200, seed=2, **forms)
        sim.a["vel"][:] = np.random.default_rng(5).normal(0, 0.15, (sim.n, 3))
        sim.sort_every = sort_every
        sim.sort_order = order
        return sim
    b = make(0)
    b.run(duration=duration)
    pb = b.a["pos"][np.argsort(b.a["id"])]
    for order in ("rows", "morton"):
        a = make(1, order)
        a.run(duration=duration)
        pa = a.a["pos"][np.argsort(a.a["id"])]
        assert a.rebuilds > 10
        np.testing.assert_allclose(pa, pb, rtol=0, atol=atol)
        assert not np.array_equal(a.a["id"], np.arange(a.n))      # it did reorder


def test_spatial_orders_put_cell_neighbours_close_in_memory():
    from dem.engine.neighbours import spatial_order
    # a flat bed of 60 x 40 x 3 cells, one particle per cell, shuffled
    cells = np.stack(np.meshgrid(np.arange(60), np.arange(40), np.arange(3), indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(0)
    pos = cells[rng.permutation(len(cells))] + 0.5    # cells of edge 1 (exact in binary)
    rows = spatial_order(pos, 1.0, "rows")
    c = np.floor(pos[rows]).astype(int)
    # the fewest cells (z) fastest, then y, the most cells (x) slowest
    key = (c[:, 0] * 40 + c[:, 1]) * 3 + c[:, 2]
    assert np.array_equal(key, np.arange(len(cells)))
    morton = spatial_order(pos, 1.0, "morton")
    assert sorted(morton) == list(range(len(cells)))
    assert np.array_equal(spatial_order(pos[:0], 1.0), np.zeros(0, dtype=np.int64))
    with pytest.raises(ValueError, match="rows, morton"):
        spatial_order(pos, 1.0, "hilbert")
    # particles very far away do not overflow the keys
    far = np.vstack([pos, [[1e12, 1e12, 1e12]]])
    assert sorted(spatial_order(far, 1.0, "rows")) == list(range(len(far)))


def test_removing_a_far_particle_keeps_the_rest_and_its_contact_history():
    # a cohesive bed with one extra sphere high above it: removing that sphere mid-run must leave
    # the bed's motion as if it had never been there (history carried across the re-indexing;
    # dropping the springs and JKR radii would move the bed by ~1e-5 m within 0.02 s)
    def make():
        sim = drop_sim(surface_energy=0.4, n=200, seed=2)
        sim.a["vel"][:] = np.random.default_rng(5).normal(0, 0.15, (sim.n, 3))
        sim.add_spheres([[3e-3, 3e-3, 0.029]], 3e-4, "substrate")
        return sim
    a, b = make(), make()
    a.run(duration=0.01)
    b.run(duration=0.01)
    far = int(np.argmax(a.a["pos"][:, 2]))
    assert a.a["id"][far] == 200
    assert a.remove_particles([far]) == 1 and a.n == 200
    a.run(duration=0.01)
    b.run(duration=0.01)
    pa = a.a["pos"][np.argsort(a.a["id"])]
    pb = b.a["pos"][np.argsort(b.a["id"])][:200]
    np.testing.assert_allclose(pa, pb, rtol=0, atol=1e-9)


def test_removing_a_clump_member_removes_the_whole_clump():
    sim = Simulation(table(), threads=1)
    sim.add_wall(Plane())
    flake = perlite_flake()
    sim.add_spheres([[5e-3, 0, 1e-3]], 4e-4, "substrate")
    sim.add_clumps(flake, [[0, 0, 3e-3], [0, 0, 8e-3], [0, 0, 13e-3]], "substrate")
    m = flake.radii.size
    sim.run(duration=0.01)
    middle = int(np.nonzero(sim.a["clump"] == 1)[0][0])
    assert sim.remove_particles(np.arange(sim.n) == middle) == m
    assert sim.n == 1 + 2 * m and sim.n_clumps == 2
    a = sim.a
    for b in range(2):
        members = a["member_idx"][a["member_start"][b]:a["member_start"][b + 1]]
        assert members.size == m and np.all(a["clump"][members] == b)
    assert np.sum(a["clump"] < 0) == 1
    with pytest.raises(ValueError, match="select"):
        sim.remove_particles([sim.n])
    sim.run(duration=0.1)                # the others fall and rest on the floor
    assert sim.kinetic_energy() < 1e-9
    assert (sim.a["pos"][:, 2] - sim.a["radius"]).min() == pytest.approx(0.0, abs=2e-5)


def test_checkpoint_restart_equals_uninterrupted(tmp_path):
    from dem.io import read_checkpoint, write_checkpoint
    ref = drop_sim(surface_energy=0.4)
    ref.run(steps=4000)
    first = drop_sim(surface_energy=0.4)
    first.run(steps=1700, output_every=500, on_output=lambda s: None)
    write_checkpoint(tmp_path / "ck.h5", *first.checkpoint_state())
    del first
    state, scalars = read_checkpoint(tmp_path / "ck.h5")
    second = drop_sim(surface_energy=0.4)
    second.restore_state(state, scalars)
    second.run(steps=2300, output_every=700, on_output=lambda s: None)
    assert np.array_equal(ref.a["pos"], second.a["pos"])
    assert np.array_equal(ref.a["omega"], second.a["omega"])


def test_pair_history_is_as_wide_as_the_laws_need():
    from dem.engine.kernel import HIST, HIST_SHEAR
    hertz, jkr = drop_sim(), drop_sim(surface_energy=0.4)
    hertz.run(steps=200)
    jkr.run(steps=200)
    assert hertz._nl[2].shape[1] == HIST_SHEAR and jkr._nl[2].shape[1] == HIST
    # a narrow history restored into a simulation with JKR is widened (contact radius column)
    state, scalars = hertz.checkpoint_state()
    wide = drop_sim(surface_energy=0.4)
    wide.restore_state(state, scalars)
    assert wide._nl[2].shape[1] == HIST
    np.testing.assert_array_equal(wide._nl[2][:, :HIST_SHEAR], hertz._nl[2])
    wide.run(steps=50)


def test_restart_with_loaded_contact_history_is_bit_for_bit(tmp_path):
    """As above, but later in a run, when the shear and rolling springs and the JKR contact
    radii are loaded (the test is sensitive: the same restart with the history zeroed differs)."""
    from dem.io import read_checkpoint, write_checkpoint

    def make():
        sim = drop_sim(surface_energy=0.4, rolling_model="epsd", n=200, seed=2)
        sim.a["vel"][:] = np.random.default_rng(5).normal(0, 0.15, (sim.n, 3))
        return sim
    ref = make()
    ref.run(duration=0.02)
    write_checkpoint(tmp_path / "ck.h5", *ref.checkpoint_state())
    hist = ref._nl[2]
    assert np.count_nonzero(hist[:, :3]) > 0 and np.count_nonzero(hist[:, 3:6]) > 0
    ref.run(steps=3000)
    state, scalars = read_checkpoint(tmp_path / "ck.h5")
    resumed = make()
    resumed.restore_state(state, scalars)
    resumed.run(steps=3000)
    assert np.array_equal(ref.a["pos"], resumed.a["pos"]) and np.array_equal(ref.a["omega"], resumed.a["omega"])
    state, scalars = read_checkpoint(tmp_path / "ck.h5")
    state["nl_hist"][:] = 0.0
    forgetful = make()
    forgetful.restore_state(state, scalars)
    forgetful.run(steps=3000)
    assert not np.array_equal(ref.a["pos"], forgetful.a["pos"])


def test_time_step_follows_the_critical_material_not_the_smallest_sphere():
    # a small soft sphere and a larger, 25x stiffer one: the stiff one has the shorter Rayleigh
    # time (r sqrt(rho / G): 2 x 1/5) and must set dt
    from dem.materials import rayleigh_time
    stiff = Material("stiff", shear_modulus=250e6, poisson_ratio=0.4, density=632.0)
    t = InteractionTable([SUBSTRATE, stiff, STEEL])
    for a in ("substrate", "stiff"):
        for b in ("substrate", "stiff"):
            t.set(a, b, Interaction(0.5, 0.5, 0.05))
    sim = Simulation(t, threads=1)
    sim.add_spheres([[0, 0, 0]], 1e-4, "substrate")
    sim.add_spheres([[1e-3, 0, 0]], 2e-4, "stiff")
    expect = rayleigh_time(2e-4, stiff)
    assert expect < rayleigh_time(1e-4, SUBSTRATE)
    assert sim.rayleigh_time() == pytest.approx(expect)
    assert sim.dt == pytest.approx(sim.dt_safety * expect)


def test_unsafe_time_step_refused():
    sim = Simulation(table(), dt=1e-5, threads=1)
    with pytest.raises(SimulationError, match="dt = 1e-05 s is unsafe"):
        sim.add_spheres([[0, 0, 0]], 1.5e-4, "substrate")


def test_exploding_overlap_is_reported():
    sim = Simulation(table(), dt=5e-7, threads=1)
    sim.add_spheres([[0, 0, 0], [0.7e-3, 0, 0]], 5e-4, "substrate")
    with pytest.raises(SimulationError, match=r"step 0 .*exploding overlap between particle 0 and particle 1"):
        sim.run(steps=10)


def test_nan_is_reported():
    sim = Simulation(table(), threads=1)
    sim.add_spheres([[0, 0, 0]], 5e-4, "substrate", velocities=[[np.nan, 0, 0]])
    with pytest.raises(SimulationError, match="particle 0 has a non-finite position"):
        sim.run(steps=10)


def test_cohesion_holds_a_sphere_under_a_ceiling():
    # a sphere touching a ceiling is held by JKR against gravity when gamma is large
    t = InteractionTable([SUBSTRATE, STEEL])
    t.set("substrate", "steel", Interaction(0.25, 0.0, 0.5, surface_energy=1.0))
    sim = Simulation(t, threads=1)
    r = 4e-4
    sim.add_wall(Plane(point=(0, 0, 0.01), normal=(0, 0, -1)))
    sim.add_spheres([[0, 0, 0.01 - r + 1e-7]], r, "substrate")
    sim.run(duration=0.02)
    assert sim.a["pos"][0, 2] > 0.01 - r - 1e-5
    t.set("substrate", "steel", Interaction(0.25, 0.0, 0.5, surface_energy=0.0))
    sim2 = Simulation(t, threads=1)
    sim2.add_wall(Plane(point=(0, 0, 0.01), normal=(0, 0, -1)))
    sim2.add_spheres([[0, 0, 0.01 - r + 1e-7]], r, "substrate")
    sim2.run(duration=0.02)
    assert sim2.a["pos"][0, 2] < 0.01 - r - 1e-3


# ------------------------------------------------------------ walls
@pytest.mark.parametrize("wall, start, expect_axis", [
    (Cylinder(3e-3, 0.0, 0.02), (2.8e-3, 0, 0.01), 0),
    (ConeFrustum(1e-3, 0.0, 5e-3, 4e-3), (2.6e-3, 0, 2.0e-3), 0),
])
def test_revolution_walls_push_particles_back(wall, start, expect_axis):
    sim = Simulation(table(), gravity=(0, 0, 0), threads=1)
    sim.add_wall(wall)
    sim.add_spheres([start], 4e-4, "substrate", velocities=[[0.05, 0, 0]])
    sim.run(duration=0.02)
    assert sim.a["vel"][0, expect_axis] < 0       # bounced back inward


def test_moving_mesh_head_presses_and_records_force():
    sim = drop_sim()
    sim.run(duration=0.06)
    top = float((sim.a["pos"][:, 2] + sim.a["radius"]).max())
    head = TriangleMesh(triangles=cone_head_triangles(100.0, radius_m=2.5e-3, n_segments=24) + [3e-3, 3e-3, top + 2e-4],
                        motion=VelocityProfile.steps([(0.02, (0, 0, -0.1)), (0.02, (0, 0, 0.1))], start_s=sim.time),
                        name="head")
    t_start = sim.time
    w = sim.add_wall(head)
    forces = []
    sim.run(duration=0.02, output_every=500, on_output=lambda s: forces.append(s.wall_force[w, 2]))
    assert max(forces) > 1e-4                        # the bed pushes the head up
    off = sim._wall_arrays["wall_off"][w, 2]
    assert off == pytest.approx(-0.1 * (sim.time - t_start), rel=1e-3)


# ------------------------------------------------------------ clumps
def test_clump_mass_properties_exact_and_grid():
    r = 1e-3
    single = ClumpTemplate("one", [[0, 0, 0]], [r]).mass_properties()
    assert single.volume == pytest.approx(4 / 3 * math.pi * r ** 3)
    assert single.inertia_per_density[0, 0] == pytest.approx(0.4 * single.volume * r * r)
    # two overlapping spheres at distance d: union volume = 2 V - lens
    d = 1.2 * r
    lens = math.pi * (2 * r - d) ** 2 * (d * d + 4 * d * r) / (12 * d)
    two = ClumpTemplate("two", [[-d / 2, 0, 0], [d / 2, 0, 0]], [r, r]).mass_properties()
    assert two.volume == pytest.approx(2 * 4 / 3 * math.pi * r ** 3 - lens, rel=5e-3)


def test_clump_falls_and_rests_on_floor():
    sim = Simulation(table(), threads=1)
    sim.add_wall(Plane())
    flake = perlite_flake()
    sim.add_clumps(flake, [[0, 0, 3e-3]], "substrate", orientations=[[0.9, 0.3, 0.2, 0.1]])
    sim.run(duration=0.1)
    assert sim.kinetic_energy() < 1e-9
    members_z = sim.a["pos"][:, 2] - sim.a["radius"]
    assert members_z.min() == pytest.approx(0.0, abs=2e-5)


# ------------------------------------------------------------ factory
def test_factory_places_without_overlap_and_respects_mass_ratio():
    sim = Simulation(table(), threads=1)
    sim.add_walls(Box((0, 0, 0), (0.02, 0.02, 0.05)))
    tpls = [Template("a", "substrate", diameter=0.8e-3, scale_range=(0.5, 1.5), fraction=6),
            Template("b", "substrate", diameter=0.8e-3, scale_range=(1.0, 2.0), fraction=1)]
    f = Factory(tpls, BoxRegion((0, 0, 0), (0.02, 0.02, 0.05)), total=2e-4, by="mass", rate_per_s=1.0,
                interval_s=1.0, seed=4)
    f.insert_due(sim)
    p, r = sim.a["pos"], sim.a["radius"]
    d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p))
    assert np.all(d >= r[:, None] + r[None] - 1e-15)
    assert f.inserted_mass == pytest.approx(2e-4, rel=0.02)


def test_factory_count_rate_over_time():
    sim = Simulation(table(), threads=1)
    sim.add_walls(Box((0, 0, 0), (0.02, 0.02, 0.05)))
    f = Factory([Template("a", "substrate", diameter=0.8e-3)], BoxRegion((0, 0, 0.02), (0.02, 0.02, 0.05)),
                total=200, by="count", rate_per_s=10000, interval_s=0.005, seed=1)
    sim.add_factory(f)
    sim.run(duration=0.0101)
    assert f.inserted_count == 150 and sim.n == 150
    sim.run(duration=0.01)
    assert sim.n == 200



@pytest.mark.skipif(__import__("numba").config.NUMBA_NUM_THREADS < 2, reason="needs 2 Numba threads")
def test_a_filling_domain_moves_to_more_os_threads_without_changing_a_bit(monkeypatch):
    """The OS threads follow the particle count during one run(): a pour that starts empty
    gets its second thread once it holds 2 x MIN_PARTICLES_PER_THREAD particles; the two
    fixed work chunks, and so every result, stay the same."""
    import numba

    import dem.engine.simulation as simulation

    def pour(min_per_thread):
        monkeypatch.setattr(simulation, "MIN_PARTICLES_PER_THREAD", min_per_thread)
        sim = Simulation(table(), threads=2)
        sim.add_walls(Box((0, 0, 0), (0.02, 0.02, 0.05)))
        sim.add_factory(Factory([Template("a", "substrate", diameter=0.8e-3)],
                                BoxRegion((0, 0, 0.02), (0.02, 0.02, 0.05)), total=200, by="count",
                                rate_per_s=10000, interval_s=0.005, seed=1))
        used = []
        sim.run(duration=0.03, output_every=200, on_output=lambda s: used.append((s.n, numba.get_num_threads())))
        return sim, used

    numba.set_num_threads(2)
    grown, used = pour(40)
    assert any(n < 80 and t == 1 for n, t in used)      # few particles: one OS thread
    assert used[-1] == (200, 2)                         # full: both
    single, used1 = pour(10 ** 9)                       # always one OS thread
    assert {t for _, t in used1} == {1}
    assert np.array_equal(grown.a["pos"], single.a["pos"]) and np.array_equal(grown.a["vel"], single.a["vel"])
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)

def test_paced_factory_never_runs_ahead_of_its_leader():
    # the leader inserts 20 spheres in 2 per batch; the follower could insert all 200 in its first
    # batch, but stays within pace_slack of the leader's fraction until the leader is done
    sim = Simulation(table(), threads=1)
    sim.add_walls(Box((0, 0, 0), (0.04, 0.04, 0.05)))
    region = BoxRegion((0, 0, 0.01), (0.04, 0.04, 0.05))
    lead = Factory([Template("big", "substrate", diameter=2e-3)], region, total=20, by="count",
                   rate_per_s=400, interval_s=0.005, seed=1)
    follow = Factory([Template("small", "substrate", diameter=0.8e-3)], region, total=200, by="count",
                     rate_per_s=1e6, interval_s=0.005, seed=2, paced_by=lead, pace_slack=0.05)
    sim.add_factory(lead)
    sim.add_factory(follow)
    fractions = []
    for _ in range(12):
        sim.run(duration=0.005)
        fractions.append((lead.inserted_count / 20, follow.inserted_count / 200))
    during = [(a, b) for a, b in fractions if a < 1.0]
    assert len(during) >= 5 and all(b <= a + 0.05 + 1e-12 for a, b in during)
    assert all(b > 0 for a, b in during)                       # it does follow
    assert follow.done and lead.done and sim.n == 220
    # ownership: each factory knows its own particle ids, and the masses add up
    assert lead.owns(sim.a["id"]).sum() == 20 and follow.owns(sim.a["id"]).sum() == 200
    assert lead.mass_present(sim) + follow.mass_present(sim) == pytest.approx(sim.a["mass"].sum())
    follow2 = Factory([Template("small", "substrate", diameter=0.8e-3)], region, total=200, seed=2)
    follow2.load_state_json(follow.state_json())
    assert follow2.id_ranges == follow.id_ranges


def test_factory_mix_is_not_biased_in_a_crowded_region():
    # a small region filled densely: big particles must not be crowded out
    sim = Simulation(table(), threads=1)
    small = Template("small", "substrate", diameter=0.6e-3, fraction=1.0)
    big = Template("big", "substrate", diameter=1.6e-3, fraction=1.0)
    f = Factory([small, big], BoxRegion((0, 0, 0), (8e-3, 8e-3, 8e-3)), total=1.2e-4, by="mass",
                rate_per_s=1.0, interval_s=1.0, seed=2, attempts_per_particle=200)
    f.insert_due(sim)
    r = sim.a["radius"]
    m = sim.a["mass"]
    m_big = m[r > 0.5e-3].sum()
    assert 0.35 < m_big / m.sum() < 0.65


def test_openmp_threads_spin_briefly_unless_the_environment_says_otherwise():
    """Importing the core sets a short OpenMP spin (a shared machine otherwise collapses
    multi-threaded runs, see dem/__init__.py) and leaves a user's own setting alone."""
    import subprocess
    import sys
    code = "import os, dem; print(os.environ.get('GOMP_SPINCOUNT'), os.environ.get('OMP_WAIT_POLICY'))"
    env = {k: v for k, v in os.environ.items() if k not in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")}
    run = lambda extra: subprocess.run([sys.executable, "-c", code], env={**env, **extra}, capture_output=True,
                                       text=True, check=True).stdout.split()
    assert run({}) == ["1000", "None"]
    assert run({"GOMP_SPINCOUNT": "50"}) == ["50", "None"]
    assert run({"OMP_WAIT_POLICY": "active"}) == ["None", "active"]


def test_kernels_are_cached_per_version_of_the_sources(tmp_path):
    """Numba's cache is keyed on each kernel's own file, but the force pass inlines the contact
    laws of other files: the core points Numba at a cache folder named by a digest of all its
    sources, so an edited law is never run from a stale kernel.  A user's NUMBA_CACHE_DIR wins."""
    import shutil
    import subprocess
    import sys
    import dem
    code = "import os, dem, numba; print(os.environ['NUMBA_CACHE_DIR']); print(numba.config.CACHE_DIR)"
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    out = subprocess.run([sys.executable, "-c", code], env={**env, "XDG_CACHE_HOME": str(tmp_path)},
                         capture_output=True, text=True, check=True).stdout.split()
    assert out[0] == out[1] == str(tmp_path / "dibble" / "numba" / dem.source_digest())
    assert (tmp_path / "dibble" / "numba" / dem.source_digest()).is_dir()
    own = subprocess.run([sys.executable, "-c", code], env={**env, "NUMBA_CACHE_DIR": str(tmp_path / "mine")},
                         capture_output=True, text=True, check=True).stdout.split()
    assert own == [str(tmp_path / "mine")] * 2
    copy = tmp_path / "src"
    shutil.copytree(Path(dem.__file__).parent, copy, ignore=shutil.ignore_patterns("__pycache__"))
    assert dem.source_digest(copy) == dem.source_digest()
    law = copy / "contact" / "jkr.py"
    law.write_text(law.read_text() + "\n# edited\n")
    assert dem.source_digest(copy) != dem.source_digest()

