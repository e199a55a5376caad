"""The batched Hertz–Mindlin and JKR pair passes agree with the contact-by-contact path."""
import numpy as np
import pytest

from grid_states import grid_state_file

from dem.contact.law import EDEM_FORMS, LIGGGHTS_FORMS
from dem.engine.batched_pairs import (BATCHED_HERTZ, BATCHED_HERTZ_STANDARD, BATCHED_JKR, BATCHED_JKR_STANDARD,
                                      GENERAL, batched_mode)
from dem.engine.simulation import Simulation
from dem.geometry.walls import Box
from dem.materials import STEEL, SUBSTRATE, Interaction, InteractionTable, Material

PERLITE = Material.from_youngs("perlite", 5e7, 0.3, 400.0)


#: the sub-model choices both passes are held to each other with (:mod:`dem.contact.law`)
FORMS = {"edem": EDEM_FORMS, "liggghts": LIGGGHTS_FORMS}
#: the batched modes of the two, without and with JKR cohesion
MODES = {"edem": (BATCHED_HERTZ_STANDARD, BATCHED_JKR_STANDARD), "liggghts": (BATCHED_HERTZ, BATCHED_JKR)}


def mixed_table(rolling=True, surface_energy=0.0, forms=EDEM_FORMS):
    """Two particle materials (one pair without rolling resistance) and steel walls;
    ``surface_energy`` > 0: JKR cohesion on the substrate pairs (perlite-perlite stays Hertz);
    ``forms``: the sub-models of every pair."""
    g = surface_energy
    t = InteractionTable([SUBSTRATE, PERLITE, STEEL])
    t.set("substrate", "substrate", Interaction(0.62, 0.0349, 0.5448, surface_energy=g, **forms))
    t.set("substrate", "perlite", Interaction(0.4, 0.02 if rolling else 0.0, 0.3, surface_energy=0.5 * g, **forms))
    t.set("perlite", "perlite", Interaction(0.3, 0.05, 0.6, **forms))
    for m in ("substrate", "perlite"):
        t.set(m, "steel", Interaction(0.25, 0.0233, 0.16, **forms))
    return t


def stirred_bed(materials=("substrate", "perlite"), n=240, seed=3, settle_s=0.06, surface_energy=0.0, threads=1,
                forms=EDEM_FORMS):
    """A bed dropped into a box, then stirred with random velocities so contacts open and close."""
    sim = Simulation(mixed_table(surface_energy=surface_energy, forms=forms), threads=threads)
    sim.add_walls(Box((0, 0, 0), (6e-3, 6e-3, 0.03), material="steel"))
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(np.arange(5), np.arange(5), np.arange(n // 25 + 1), indexing="ij"), -1)
    g = g.reshape(-1, 3)[:n] * 1.15e-3 + 0.6e-3
    radius = rng.uniform(0.25e-3, 0.5e-3, len(g))
    mats = np.array(materials)[rng.integers(0, len(materials), len(g))]
    for m in materials:
        sel = mats == m
        sim.add_spheres(g[sel], radius[sel], m)
    sim.run(duration=settle_s)
    sim.a["vel"][:] += np.random.default_rng(seed + 1).normal(0, 0.05, (sim.n, 3))
    return sim


def test_the_batched_pass_follows_the_table_s_pair_laws():
    p = mixed_table(forms=LIGGGHTS_FORMS).arrays()
    assert batched_mode(p["gamma"], p["eepa"], p["law"]) == BATCHED_HERTZ
    t = mixed_table()
    p = t.arrays()
    assert batched_mode(p["gamma"], p["eepa"], p["law"]) == BATCHED_HERTZ_STANDARD
    t.set("substrate", "perlite", Interaction(0.4, 0.02, 0.3, surface_energy=0.1))
    p = t.arrays()
    assert batched_mode(p["gamma"], p["eepa"], p["law"]) == BATCHED_JKR_STANDARD
    t.set("perlite", "perlite", Interaction(0.3, 0.05, 0.6, rolling_model="epsd"))
    p = t.arrays()
    assert batched_mode(p["gamma"], p["eepa"], p["law"]) == GENERAL
    sim = Simulation(t, threads=1)
    assert sim._pair_pass_args()[0] == GENERAL
    sim = Simulation(mixed_table(surface_energy=0.2), threads=1)
    assert sim._pair_pass_args()[0] == BATCHED_JKR_STANDARD
    sim.pair_pass = "general"
    assert sim._pair_pass_args()[0] == GENERAL
    sim.pair_pass = "fast"
    with pytest.raises(ValueError, match="pair_pass = 'fast' must be 'auto' or 'general'"):
        sim._pair_pass_args()


@pytest.mark.parametrize("forms", sorted(FORMS))
@pytest.mark.parametrize("materials", [("substrate", "perlite"), ("perlite",)])
def test_batched_forces_equal_the_general_path_to_rounding(materials, forms):
    """Same state, both passes: forces, torques and the new shear springs agree to 1e-12 of
    their scale, and the same pairs are flagged touching."""
    sim = stirred_bed(materials, forms=FORMS[forms])
    mode, uniform = sim._pair_pass_args()
    assert mode == MODES[forms][0] and (uniform >= 0) == (len(materials) == 1)
    hist0, touch0 = sim._nl[2].copy(), sim._nl[3].copy()
    out = {}
    for mode in ("general", "auto"):
        sim._nl[2][:] = hist0
        sim._nl[3][:] = touch0
        sim.pair_pass = mode
        sim._initial_forces()
        out[mode] = sim.force.copy(), sim.torque.copy(), sim._nl[2].copy(), sim._nl[3].copy()
    (fg, tg, hg, cg), (fb, tb, hb, cb) = out["general"], out["auto"]
    assert np.count_nonzero(cg) > sim.n // 2                # a settling bed: contacts everywhere
    np.testing.assert_array_equal(cb, cg)
    for a, b in ((fb, fg), (tb, tg), (hb, hg)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.abs(b).max())


def test_batched_run_follows_the_general_run():
    """500 steps of a stirred bed (contacts opening and closing) stay within rounding
    amplified by the flow: 1e-9 of a radius."""
    a, b = stirred_bed(), stirred_bed()
    np.testing.assert_array_equal(a.a["pos"], b.a["pos"])       # the same start (bitwise)
    a.pair_pass = "general"
    a.run(steps=500)
    b.run(steps=500)
    assert np.abs(a.a["pos"] - b.a["pos"]).max() < 1e-9 * a.a["radius"].min()
    assert np.abs(a.a["omega"] - b.a["omega"]).max() < 1e-6 * np.abs(a.a["omega"]).max()
    assert a.rebuilds == b.rebuilds


def test_a_contact_that_opens_forgets_its_spring_in_the_batched_pass():
    sim = Simulation(mixed_table(), threads=1)
    sim.add_spheres([[0, 0, 0], [0.99e-3, 0, 0]], 5e-4, "substrate",
                    velocities=[[0.02, 0.01, 0], [-0.02, -0.01, 0]])
    sim.gravity[:] = 0.0
    sim.run(steps=2)
    assert sim._pair_pass_args() == (BATCHED_HERTZ_STANDARD, 0)
    assert sim._nl[3][0] == 1 and np.abs(sim._nl[2][0]).max() > 0   # touching, spring loaded
    sim.a["vel"][0, 0], sim.a["vel"][1, 0] = -0.5, 0.5
    sim.run(steps=20)                         # 50 um apart: still in the list (within the skin)
    assert sim.a["pos"][1, 0] - sim.a["pos"][0, 0] > 1e-3 + 2e-5
    assert sim._nl[1].size == 1 and sim._nl[3][0] == 0 and not np.any(sim._nl[2][0])


def _one_force_pass_both_ways(sim):
    hist0, touch0, wall0 = sim._nl[2].copy(), sim._nl[3].copy(), sim._wall_hist.copy()
    out = {}
    for mode in ("general", "auto"):
        sim._nl[2][:] = hist0
        sim._nl[3][:] = touch0
        sim._wall_hist[:] = wall0
        sim.pair_pass = mode
        sim._initial_forces()
        out[mode] = sim.force.copy(), sim.torque.copy(), sim._nl[2].copy(), sim._nl[3].copy()
    return out["general"], out["auto"]


def _necks(sim):
    """Touching pairs at negative overlap (held by the JKR neck)."""
    start, nbr, touch = sim._nl[0], sim._nl[1], sim._nl[3]
    i_of = np.repeat(np.arange(sim.n), np.diff(start))
    pos, r = sim.a["pos"], sim.a["radius"]
    d = np.linalg.norm(pos[i_of] - pos[nbr], axis=1)
    return int(np.count_nonzero((touch == 1) & (d > r[i_of] + r[nbr])))


@pytest.mark.parametrize("forms", sorted(FORMS) + ["repulsive", "magnitude"])
@pytest.mark.parametrize("materials", [("substrate", "perlite"), ("substrate",)])
def test_batched_jkr_forces_equal_the_general_path_to_rounding(materials, forms):
    """A cohesive stirred bed (JKR on the substrate pairs, Hertz between perlite spheres), taken
    when some adhesive necks hold at negative overlap: forces, torques, springs and contact
    radii agree to 1e-12 of their scale and the same pairs are touching; in EDEM's and in
    LIGGGHTS-Thornton-Yin forms, and with the other two rolling loads."""
    chosen = {**EDEM_FORMS, "rolling_load": forms} if forms in ("repulsive", "magnitude") else FORMS[forms]
    sim = stirred_bed(materials, surface_energy=0.1, forms=chosen)
    assert sim._pair_pass_args()[0] == MODES["liggghts" if forms == "liggghts" else "edem"][1]
    for _ in range(12):                       # the stirred contacts stretch and open
        sim.run(steps=50)
        if _necks(sim):
            break
    assert _necks(sim) > 0
    (fg, tg, hg, cg), (fb, tb, hb, cb) = _one_force_pass_both_ways(sim)
    assert np.count_nonzero(cg) > sim.n // 2
    np.testing.assert_array_equal(cb, cg)
    for a, b in ((fb, fg), (tb, tg), (hb, hg)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.abs(b).max())


@pytest.mark.parametrize("threads", [1, 2])
def test_batched_jkr_run_follows_the_general_run(threads):
    """600 steps of a cohesive stirred bed (necks forming, stretching and breaking; new contacts
    taking the scalar cold start) stay within rounding amplified by the flow, on one thread and
    on two (pairs reaching into the other thread's rows)."""
    a, b = (stirred_bed(surface_energy=0.1, threads=threads) for _ in range(2))
    np.testing.assert_array_equal(a.a["pos"], b.a["pos"])
    a.pair_pass = "general"
    assert a.threads == threads
    touching0 = int(a._nl[3].sum())
    a.run(steps=600)
    b.run(steps=600)
    assert touching0 > 0 and a._nl[3].sum() > 0
    assert np.abs(a.a["pos"] - b.a["pos"]).max() < 1e-9 * a.a["radius"].min()
    assert np.abs(a.a["omega"] - b.a["omega"]).max() < 1e-6 * np.abs(a.a["omega"]).max()
    assert a.rebuilds == b.rebuilds


def test_a_jkr_neck_breaks_at_the_same_step_in_both_passes():
    """Two cohesive spheres pulled apart at constant speed: the contact outlives zero overlap
    and breaks below delta_c; the batched pass (break test taken cubed) breaks it at the
    general path's step."""
    from dem.contact.jkr import jkr_break_overlap
    broke = {}
    for mode in ("general", "auto"):
        sim = Simulation(mixed_table(surface_energy=0.3), threads=1)
        sim.add_spheres([[0, 0, 0], [0.995e-3, 0, 0]], 5e-4, "substrate",
                        velocities=[[0.0, 0, 0], [0.0, 0, 0]])
        sim.gravity[:] = 0.0
        sim.pair_pass = mode
        sim.run(steps=5)
        assert sim._nl[3][0] == 1
        steps = 0
        min_overlap = 0.0
        while sim._nl[3][0] == 1 and steps < 2000:
            sim.a["vel"][:] = 0.0
            sim.a["vel"][0, 0], sim.a["vel"][1, 0] = -0.01, 0.01
            sim.run(steps=1)
            steps += 1
            if sim._nl[3][0] == 1:
                min_overlap = min(min_overlap, 1e-3 - (sim.a["pos"][1, 0] - sim.a["pos"][0, 0]))
        broke[mode] = steps
        p = sim.pair
        e, g = p["E_star"][0, 0], p["gamma"][0, 0]
        dc = jkr_break_overlap(e, 2.5e-4, g)
        assert min_overlap < 0.5 * dc < 0.0        # held together well below zero overlap
    assert broke["general"] == broke["auto"] < 2000


@pytest.mark.parametrize("pass_name", ["general", "auto"])
def test_every_force_buffer_row_written_lies_in_a_flagged_block(pass_name):
    """The summing pass reads only flagged blocks, so the force pass must flag every row it
    writes: its own rows, rows of a later chunk, and rows touched by a wall (2 threads, JKR
    necks, a box)."""
    from dem.engine.kernel import BLOCK_SHIFT, compute_forces, list_owners
    sim = stirred_bed(surface_energy=0.05, threads=2)
    sim.pair_pass = pass_name
    (pos, vel, omega, radius, mass, inertia, material, clump, nl_start, nl_nbr, hist, touch, pos_build, skin,
     wall_kind, wall_geom, wall_mat, wall_off, wall_vel, wall_ref0, wall_ref, wall_hist, motion_t, motion_v,
     motion_n, wall_off_build, tri, tri_wall, mc_start, mc_tri, wall_mask, *rest) = sim._kernel_args()
    E, TR, BETA, MU, MUR, GAM, EPA, LAW, RDAMP, mode, uniform = rest[-11:]
    fb, tb, wb = sim._buffers()
    assert not fb.any() and not tb.any()                   # the invariant between steps
    err = np.zeros(4, dtype=np.int64)
    compute_forces(pos, vel, omega, radius, mass, inertia, material, nl_start, nl_nbr, hist, touch,
                   wall_kind, wall_geom, wall_mat, wall_off, wall_vel, wall_ref, wall_hist,
                   tri, tri_wall, mc_start, mc_tri, wall_mask, E, TR, BETA, MU, MUR, GAM, EPA, LAW,
                   RDAMP, 1e-7, sim._chunks, fb, tb, wb, sim._dirty, np.empty(nl_nbr.size, np.int32),
                   np.empty(nl_nbr.size, np.int32), *list_owners(nl_start, wall_mask), err, sim.step, mode, uniform)
    assert err[0] == 0
    rows = np.arange(sim.n)
    for t in range(2):
        written = np.flatnonzero(np.any(fb[t] != 0, axis=1) | np.any(tb[t] != 0, axis=1))
        assert written.size > 0
        assert np.all(sim._dirty[t, written >> BLOCK_SHIFT] == 1), f"thread {t}"
    own = (rows >= sim._chunks[0]) & (rows < sim._chunks[1])
    assert np.any(fb[0][own] != 0) and np.any(wb[0] != 0)  # own rows and walls were written
    fb[:] = 0.0
    tb[:] = 0.0


@pytest.mark.parametrize("surface_energy", [0.0, 0.05])
def test_the_prefetching_pass_of_a_large_bed_agrees_with_the_general_path(surface_energy, tmp_path):
    """From PREFETCH_MIN_PARTICLES on the batched pass hints the next batch's rows; the hints
    change no value: forces, torques and shear springs of a squeezed, jostling bed (400 spheres
    on a grid closer than their diameters, tiled 8 x 8: 25,600 particles, one thread) agree with
    the contact-by-contact path as on a small bed."""
    from dem import bench
    from dem.engine.kernel import PREFETCH_MIN_PARTICLES, compute_forces, list_owners
    path = grid_state_file(tmp_path / "squeezed_400.txt", 0.63e-3, seed=2)
    state = bench.load_state(path, 8)
    sim = bench.settle_simulation(state, threads=1, surface_energy=surface_energy)
    assert sim.n >= PREFETCH_MIN_PARTICLES
    sim.run(steps=20)
    (pos, vel, omega, radius, mass, inertia, material, clump, nl_start, nl_nbr, hist, touch, pos_build, skin,
     wall_kind, wall_geom, wall_mat, wall_off, wall_vel, wall_ref0, wall_ref, wall_hist, motion_t, motion_v,
     motion_n, wall_off_build, tri, tri_wall, mc_start, mc_tri, wall_mask, *rest) = sim._kernel_args()
    E, TR, BETA, MU, MUR, GAM, EPA, LAW, RDAMP, mode, uniform = rest[-11:]
    assert mode == (BATCHED_JKR if surface_energy > 0 else BATCHED_HERTZ)     # the deck's LIGGGHTS forms
    out = {}
    for m in (GENERAL, mode):
        fb, tb, wb = sim._buffers()
        fb[:] = 0.0
        tb[:] = 0.0
        h, tc, whist = hist.copy(), touch.copy(), wall_hist.copy()
        err = np.zeros(4, dtype=np.int64)
        compute_forces(pos, vel, omega, radius, mass, inertia, material, nl_start, nl_nbr, h, tc,
                       wall_kind, wall_geom, wall_mat, wall_off, wall_vel, wall_ref, whist,
                       tri, tri_wall, mc_start, mc_tri, wall_mask, E, TR, BETA, MU, MUR, GAM, EPA, LAW,
                       RDAMP, sim.dt, sim._chunks, fb, tb, wb, sim._dirty, np.empty(nl_nbr.size, np.int32),
                       np.empty(nl_nbr.size, np.int32), *list_owners(nl_start, wall_mask), err, sim.step, m,
                       uniform)
        assert err[0] == 0
        out[m] = (fb[0].copy(), tb[0].copy(), h, tc)
        fb[:] = 0.0
        tb[:] = 0.0
    (f0, t0, h0, c0), (f1, t1, h1, c1) = out[GENERAL], out[mode]
    assert np.count_nonzero(c0) > sim.n                    # a dense bed: more contacts than particles
    np.testing.assert_array_equal(c0, c1)
    scale = np.abs(f0).max()
    np.testing.assert_allclose(f1, f0, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(t1, t0, rtol=0, atol=1e-12 * np.abs(t0).max())
    np.testing.assert_allclose(h1, h0, rtol=0, atol=1e-12 * np.abs(h0).max())
