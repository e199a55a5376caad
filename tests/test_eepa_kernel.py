"""The EEPA normal law inside the kernel (dem/engine/kernel.py:normal_law).

Checked against: the pure law of dem.contact.eepa along the path the engine took; Hertz
itself at zero plasticity; the parameter sets and diagnosis options that now run it.  The
analytic restitution of a plastic impact is a row of ``dibble verify`` (dem/verify.py).
"""
import math

import numpy as np
import pytest

from dem.contact.eepa import eepa_k1_hertz, eepa_min_force, eepa_normal_force
from dem.engine.simulation import Simulation
from dem.experiments.common import scaled_parameters
from dem.geometry.walls import Plane
from dem.materials import Interaction, InteractionTable, Material, effective_youngs
from dem.parameter_sets import load_parameters
from dem.substrate import interaction_table, particle_interaction

MAT = Material("s", 10e6, 0.4, 632.0)
R = 1e-3


def _pair(it: Interaction, v0=0.5, dt_safety=0.2, gap=1e-6):
    table = InteractionTable([MAT])
    table.set("s", "s", it)
    sim = Simulation(table, gravity=(0.0, 0.0, 0.0), threads=1, dt_safety=dt_safety)
    sim.add_spheres(np.array([[0.0, 0.0, 0.0], [2 * R + gap, 0.0, 0.0]]), np.array([R, R]), "s",
                    velocities=np.array([[v0, 0.0, 0.0], [-v0, 0.0, 0.0]]))
    return sim


def _collide(it, **kw):
    """Run a head-on collision until the spheres are apart; return (sim, [(overlap, x-force on the
    sphere at +x)]): a repulsive normal force f gives that sphere +f."""
    sim = _pair(it, **kw)
    path = []
    for _ in range(100_000):
        sim.run(steps=1)
        lo, hi = np.argsort(sim.a["pos"][:, 0])
        delta = 2 * R - (sim.a["pos"][hi, 0] - sim.a["pos"][lo, 0])
        path.append((delta, sim.force[hi, 0]))
        if delta < -2e-6 and len(path) > 20:
            return sim, np.array(path)
    raise AssertionError("the spheres did not separate")


def test_zero_plasticity_eepa_is_hertz():
    _, p_eepa = _collide(Interaction(0.0, 0.0, 1.0, normal_model="eepa"))
    sim, p_hertz = _collide(Interaction(0.0, 0.0, 1.0))
    assert p_eepa.shape == p_hertz.shape
    assert np.allclose(p_eepa[:, 1], p_hertz[:, 1], rtol=1e-9, atol=1e-12 * abs(p_hertz[:, 1]).max())
    assert sim.a["vel"][:, 0].max() / 0.5 == pytest.approx(1.0, abs=1e-3)


def test_kernel_force_follows_the_pure_law_with_pull_off_and_floor():
    """Undamped (e = 1) collision with f0 < 0 and a surface-energy floor: at every step the
    engine's force equals the pure EEPA law evaluated along the engine's own overlap path."""
    lam, f0, gamma = 0.5, -2e-4, 0.2
    it = Interaction(0.0, 0.0, 1.0, surface_energy=gamma, normal_model="eepa", plasticity_ratio=lam,
                     pull_off_force=f0)
    _, path = _collide(it, v0=0.05)
    e_star, r_star = effective_youngs(MAT, MAT), R / 2
    k1 = eepa_k1_hertz(e_star, r_star)
    dp, checked, negative = 0.0, 0, 0
    for delta, f_on_1 in path:
        if delta <= 0.0:
            assert f_on_1 == 0.0
            continue
        f, dp, _ = eepa_normal_force(delta, dp, k1, lam, 1.5, f0, math.inf, 1.0,
                                     eepa_min_force(f0, gamma, math.sqrt(r_star * delta)))
        assert f_on_1 == pytest.approx(f, rel=1e-9, abs=1e-15)
        checked += 1
        negative += f < 0.0
    assert checked > 10 and negative > 0       # the attractive part of the cycle was visited
    assert dp > 0.0


def test_time_step_shortens_with_plasticity():
    t0 = _pair(Interaction(0.0, 0.0, 1.0)).rayleigh_time()
    t6 = _pair(Interaction(0.0, 0.0, 1.0, normal_model="eepa", plasticity_ratio=0.6)).rayleigh_time()
    assert t6 == pytest.approx(t0 * math.sqrt(0.4), rel=1e-12)


def test_walls_refuse_eepa_pairs():
    steel = Material.from_youngs("steel", 193e9, 0.3, 7850.0)
    table = InteractionTable([MAT, steel])
    table.set("s", "steel", Interaction(normal_model="eepa", plasticity_ratio=0.2))
    sim = Simulation(table, threads=1)
    with pytest.raises(ValueError, match="particle-particle pairs only"):
        sim.add_wall(Plane(material="steel"))


@pytest.mark.parametrize("field,value,match", [
    ("normal_model", "jkr", "normal_model.*allowed: hertz, eepa"),
    ("plasticity_ratio", 1.0, r"plasticity_ratio.*allowed range \[0, 1\)"),
    ("pull_off_force", 1e-3, r"pull_off_force.*allowed range"),
    ("slope_exp", 0.5, r"slope_exp.*allowed range \[1, 3\]"),
    ("tangential_stiff_multiplier", 0.0, "tangential_stiff_multiplier.*allowed range"),
])
def test_bad_eepa_values_name_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        Interaction(**{field: value})


def test_hu_set_runs_eepa_and_coarse_graining_scales_the_pull_off_force():
    hu = load_parameters("hu")
    assert hu.supported
    it = particle_interaction(hu)
    assert it.normal_model == "eepa" and it.plasticity_ratio == 0.6 and it.pull_off_force == -0.002
    assert it.surface_energy == 3.5 and it.tangential_stiff_multiplier == 0.4
    a = interaction_table(hu).arrays()
    assert a["gamma"][0, 0] == 0.0 and a["eepa"][0, 0, 5] == 3.5       # gamma moved to the EEPA floor
    assert a["tangential_ratio"][0, 0] == pytest.approx(math.sqrt(0.4))
    assert a["eepa"][0, 1, 0] == 0.0                                    # the steel pair stays Hertz
    _, sim_ps = scaled_parameters("hu", 2.0)
    assert sim_ps.extras["eepa_pull_off_force_N"] == pytest.approx(-0.008)
    assert sim_ps.factors["G"] == pytest.approx(7.0)
    # a set that says EEPA but gives no EEPA values is refused, naming them
    d = hu.to_dict()
    d.pop("eepa_contact_plasticity_ratio")
    with pytest.raises(ValueError, match="eepa_contact_plasticity_ratio"):
        particle_interaction(load_parameters(d))
