"""Parallel bonds in the engine (dem/engine/bonding.py, law: dem/contact/bonds.py).

Checked against: the axial stiffness kn A; bond identity across the spatial re-ordering of
particles; checkpoint/restart bit for bit; validation of the law's values.  The energy a
pulled-apart pair leaves in the bond when it breaks at sigma_c is a row of ``dibble verify``.
"""
import math

import numpy as np
import pytest

from dem.engine.bonding import ParallelBondLaw
from dem.engine.simulation import Simulation
from dem.materials import Interaction, InteractionTable, Material

MAT = Material("s", 10e6, 0.4, 632.0)
R = 1e-3
LAW = ParallelBondLaw(1e8, 5e7, 3e4, 1.5e4)


def _sim(positions, velocities=None, dt_safety=0.2, restitution=0.5):
    table = InteractionTable([MAT])
    table.set("s", "s", Interaction(0.3, 0.0, restitution))
    sim = Simulation(table, gravity=(0.0, 0.0, 0.0), threads=1, dt_safety=dt_safety)
    sim.add_spheres(np.asarray(positions, float), np.full(len(positions), R), "s", velocities=velocities)
    return sim


def test_axial_bond_force_is_kn_area_times_stretch():
    sim = _sim([[0, 0, 0], [2 * R, 0, 0]], velocities=[[-1e-3, 0, 0], [1e-3, 0, 0]], restitution=1.0)
    assert sim.form_bonds(LAW, gap=1e-9) == 1 and sim.n_bonds == 1
    ka = LAW.normal_stiffness * math.pi * R * R
    ratios = []
    for _ in range(50):
        sim.run(steps=3)
        stretch = abs(sim.a["pos"][1, 0] - sim.a["pos"][0, 0]) - 2 * R
        if abs(stretch) > 1e-9:
            ratios.append(sim.a["bond_state"][0, 0] / stretch)
    assert len(ratios) > 20
    assert np.allclose(ratios, ka, rtol=2e-2)          # incremental force vs the stretch itself
    assert sim.n_bonds == 1                            # 1 mm/s never reaches sigma_c


def test_bonds_follow_their_particles_through_spatial_reordering():
    rng = np.random.default_rng(3)
    # a shuffled chain of touching spheres: the engine's Morton sort reorders them at each build
    xs = rng.permutation(20) * 2 * R
    pos = np.c_[xs, np.zeros(20), np.zeros(20)]
    sim = _sim(pos)
    ids = sim.a["id"].copy()
    assert sim.form_bonds(LAW, gap=1e-9) == 19       # exact touching is at the mercy of rounding
    def bonded_ids(s):
        i, j = s.a["id"][s.a["bond_i"]], s.a["id"][s.a["bond_j"]]
        return sorted(zip(np.minimum(i, j).tolist(), np.maximum(i, j).tolist()))
    before = bonded_ids(sim)
    order = np.argsort(xs)
    expected = sorted((min(a, b), max(a, b)) for a, b in zip(ids[order][:-1].tolist(), ids[order][1:].tolist()))
    assert before == expected
    sim._permute(np.arange(20)[::-1].copy())
    sim._rebuild()
    assert bonded_ids(sim) == before
    assert sim.form_bonds(LAW, gap=1e-9) == 0        # already bonded pairs are not bonded twice


def test_checkpoint_restart_with_bonds_is_bit_identical():
    pos = [[0, 0, 0], [2 * R, 0, 0], [R, math.sqrt(3) * R, 0]]
    vel = [[-0.3, 0.1, 0], [0.3, 0, 0.2], [0, 0.4, 0]]
    ref = _sim(pos, velocities=vel)
    assert ref.form_bonds(LAW, gap=1e-9) == 3
    ref.run(steps=400)
    a = _sim(pos, velocities=vel)
    a.form_bonds(LAW, gap=1e-9)
    a.run(steps=150)
    state, scalars = a.checkpoint_state()
    b = _sim(pos, velocities=vel)
    b.restore_state({k: np.copy(v) for k, v in state.items()}, dict(scalars))
    b.run(steps=250)
    for k in ("pos", "vel", "omega", "bond_state", "bond_intact"):
        assert np.array_equal(ref.a[k], b.a[k]), k


@pytest.mark.parametrize("field,value", [("normal_stiffness", 0.0), ("critical_shear_stress", -1.0),
                                         ("radius_multiplier", 11.0), ("shear_stiffness", math.nan)])
def test_bad_bond_values_name_the_field(field, value):
    kw = dict(normal_stiffness=1e8, shear_stiffness=5e7, critical_normal_stress=3e4, critical_shear_stress=1.5e4)
    kw[field] = value
    with pytest.raises(ValueError, match=f"bonds.{field}.*allowed range"):
        ParallelBondLaw(**kw)
    with pytest.raises(ValueError, match="gap"):
        _sim([[0, 0, 0], [2 * R, 0, 0]]).form_bonds(LAW, gap=-1.0)
