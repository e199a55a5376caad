"""The composed contact law's sub-models by name: EDEM's standard rolling friction, the JKR forms,
the law codes and how parameter sets and campaigns carry them."""
import math

import numpy as np
import pytest

from dem.contact.law import (EDEM_FORMS, LIGGGHTS_FORMS, law_code, law_names, jkr_loads, tangential_rolling)
from dem.contact.rolling import STANDARD_CAP_CONTACTS, standard_torque
from dem.materials import SUBSTRATE, Interaction, InteractionTable
from dem.parameter_sets import ParameterSetError, load_parameters, with_extras


def test_standard_torque_opposes_the_body_s_own_spin_with_mu_r_fn_r():
    tx, ty, tz = standard_torque(0.0, 3.0, 4.0, 0.1, 2.0, 1e-3, 1.0, 1e-6)
    # magnitude mu_r F_n R_i, direction -w_hat (the normal component is not removed)
    assert math.isclose(math.sqrt(tx * tx + ty * ty + tz * tz), 0.1 * 2.0 * 1e-3, rel_tol=1e-12)
    assert tx == 0.0 and math.isclose(ty / tz, 3.0 / 4.0) and ty < 0 and tz < 0


def test_standard_torque_stops_a_spin_but_never_reverses_it():
    inertia, dt, w = 1e-12, 1e-6, 1e-3
    tx, _, _ = standard_torque(w, 0.0, 0.0, 0.5, 1.0, 1e-3, inertia, dt)
    # the cap: twelve such contacts together stop the spin exactly, none reverses it
    assert math.isclose(-STANDARD_CAP_CONTACTS * tx * dt / inertia, w, rel_tol=1e-12)
    assert STANDARD_CAP_CONTACTS == 12
    assert standard_torque(0.0, 0.0, 0.0, 0.5, 1.0, 1e-3, inertia, dt) == (0.0, 0.0, 0.0)
    assert standard_torque(1.0, 0.0, 0.0, 0.5, -1.0, 1e-3, 1.0, dt) == (0.0, 0.0, 0.0)   # tension: none


def _torques(code_name, wi, wj):
    mu_r = 0.2
    out = tangential_rolling(1.0, 1.0, 1e3, -1.0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), wi, wj, 1e-3, 2e-3, 0.8,
                             0.0, 0.5, mu_r if code_name == "cdt" else 0.0, mu_r if code_name == "standard" else 0.0,
                             0.6e-3, 1e-6, 1.0, 1.0, 0.5, 1e-6, (0.0, 0.0, 0.0), code_name == "standard")
    return np.array(out[7:10]), np.array(out[10:13])


def test_a_rigidly_turning_pair_is_braked_by_standard_rolling_and_left_free_by_cdt():
    w = (0.0, 5.0, 0.0)
    ti, tj = _torques("standard", w, w)
    np.testing.assert_allclose(ti, [0, -0.2 * 1e-3, 0], rtol=1e-12)      # lever cri = 1 mm
    np.testing.assert_allclose(tj, [0, -0.2 * 2e-3, 0], rtol=1e-12)      # lever crj = 2 mm
    ti, tj = _torques("cdt", w, w)
    assert not ti.any() and not tj.any()
    ti, tj = _torques("cdt", w, (0.0, 0.0, 0.0))                          # CDT: equal and opposite
    np.testing.assert_allclose(ti, -tj, rtol=0, atol=0)
    np.testing.assert_allclose(ti, [0, -0.2 * 0.6e-3, 0], rtol=1e-12)    # lever R*


def test_jkr_forms_read_the_contact_as_their_sources_state():
    e, r, g = 1e7, 2.5e-4, 0.4
    a, delta = 2e-5, -1e-7                                  # in the neck
    f_rep = 4 * e * a ** 3 / (3 * r)
    f_el = f_rep - 4 * math.sqrt(math.pi * g * e) * a ** 1.5
    roll, sn, fric = jkr_loads(f_rep, f_el, a, delta, e, r, g, law_code(**EDEM_FORMS))
    assert sn == 0.0 and fric == f_rep and roll == max(f_el, 0.0) == 0.0     # the neck is in tension
    roll, sn, fric = jkr_loads(f_rep, f_el, a, delta, e, r, g, law_code("standard", "edem", "repulsive"))
    assert roll == f_rep
    roll, sn, fric = jkr_loads(f_rep, f_el, a, delta, e, r, g, law_code("standard", "edem", "magnitude"))
    assert roll == abs(f_el) > 0
    roll, sn, fric = jkr_loads(f_rep, f_el, a, delta, e, r, g, law_code(**LIGGGHTS_FORMS))
    assert sn == 2 * e * a and math.isclose(fric, f_el + 6 * math.pi * g * r)


def test_law_codes_round_trip_and_bad_names_are_named():
    for rolling in ("none", "cdt", "epsd", "standard"):
        for form in ("edem", "thornton_yin"):
            for load in ("repulsive", "net", "magnitude"):
                names = {"rolling_model": rolling, "jkr_form": form, "rolling_load": load}
                assert law_names(law_code(**names)) == names
    with pytest.raises(ValueError, match="jkr_form = 'dmt'; allowed: edem, thornton_yin"):
        law_code("standard", "dmt")
    with pytest.raises(ValueError, match="rolling_load"):
        Interaction(rolling_load="gross")


def test_the_interaction_table_gives_each_pair_its_code():
    t = InteractionTable([SUBSTRATE])
    t.set("substrate", "substrate", Interaction(0.5, 0.05, 0.5, surface_energy=0.1, **LIGGGHTS_FORMS))
    assert law_names(t.arrays()["law"][0, 0]) == LIGGGHTS_FORMS
    t.set("substrate", "substrate", Interaction(0.5, 0.0, 0.5))           # no rolling coefficient: none
    assert law_names(t.arrays()["law"][0, 0])["rolling_model"] == "none"


def test_parameter_sets_run_edem_s_forms_unless_they_name_others():
    ps = load_parameters("xia2025")
    assert {k: ps.extras[k] for k in EDEM_FORMS} == EDEM_FORMS
    old = with_extras("xia2025", **LIGGGHTS_FORMS)
    assert {k: old.extras[k] for k in LIGGGHTS_FORMS} == LIGGGHTS_FORMS and old.factors == ps.factors
    with pytest.raises(ParameterSetError, match="jkr_form = 'dmt' is not allowed; allowed: edem, thornton_yin"):
        load_parameters({"factors": {}, "jkr_form": "dmt"})
    with pytest.raises(ParameterSetError, match="unknown key 'rolling'"):
        with_extras("xia2025", rolling="cdt")
    from dem.substrate import interaction_table
    table = interaction_table(old)
    assert law_names(table.arrays()["law"][0, 0]) == LIGGGHTS_FORMS
    assert law_names(interaction_table("xia2025").arrays()["law"][0, 1]) == EDEM_FORMS   # walls too


def test_a_repose_campaign_records_the_contact_law_and_the_angle_rule():
    from dem.calibration.responses import AorResponse
    setup = AorResponse("quick").setup()
    assert setup["contact_law"] == EDEM_FORMS and setup["angle"] == "mean over 8 views"


def test_a_small_grain_wedged_among_six_is_spun_down_not_flipped():
    """Standard rolling friction on a 0.45 mm grain held by six 1 mm neighbours: every
    contact's torque points along -w, and all six are at the cap.  With a cap of I |w| / dt
    per contact the spin would flip and grow fivefold every step (w -> (1 - 6) w, what blew up
    a pressing run); with the cap shared by 12 contacts it only decays."""
    from dem.engine.simulation import Simulation
    table = InteractionTable([SUBSTRATE], default=Interaction(0.0, 0.3, 0.5, rolling_model="standard"))
    sim = Simulation(table, gravity=(0.0, 0.0, 0.0), threads=1)
    rs, rb = 0.45e-3, 1.0e-3
    gap = rs + rb - 0.02 * rs                 # each neighbour overlaps the grain by 2 % of rs
    sim.add_spheres([(0.0, 0.0, 0.0)], rs, "substrate")
    sim.add_spheres([(gap, 0, 0), (-gap, 0, 0), (0, gap, 0), (0, -gap, 0), (0, 0, gap), (0, 0, -gap)], rb,
                    "substrate")
    small = int(np.argmin(sim.a["radius"]))
    sim.run(steps=1)                          # the force pass of a step (with its time step) from here on
    w0 = 1.0
    sim.a["omega"][small] = (0.0, w0, 0.0)
    spins = []
    for _ in range(30):
        sim.run(steps=1)
        spins.append(float(np.linalg.norm(sim.a["omega"][small])))
    assert max(spins) <= w0                   # never grows
    assert spins[-1] < 0.5 * w0               # and is braked


def test_the_shipped_old_law_file_is_xia2025_with_liggghts_forms():
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "docs" / "params" / "xia2025_liggghts_forms.json"
    shipped, built = load_parameters(path), with_extras("xia2025", **LIGGGHTS_FORMS)
    assert shipped.factors == built.factors and shipped.extras == built.extras


def test_a_cohesive_wall_is_an_option_scaled_like_the_particles():
    from dem.experiments.common import scaled_parameters
    from dem.substrate import interaction_table
    assert interaction_table("xia2025").arrays()["gamma"][0, 1] == 0.0          # default: no wall cohesion
    ps = with_extras("xia2025", wall_surface_energy_J_m2=0.4)
    assert interaction_table(ps).arrays()["gamma"][0, 1] == 0.4
    _, sim = scaled_parameters(ps, 1.5)
    assert math.isclose(interaction_table(sim).arrays()["gamma"][0, 1], 0.6)
    with pytest.raises(ParameterSetError, match=r"wall_surface_energy_J_m2 .* -0.1"):
        with_extras("xia2025", wall_surface_energy_J_m2=-0.1)


def test_a_cohesive_table_alone_is_its_own_wall_material_of_the_funnel():
    from dem.experiments.angle_of_repose import build_funnel
    from dem.experiments.common import scaled_parameters
    from dem.experiments.fidelity import get_fidelity
    from dem.substrate import TABLE_MATERIAL, interaction_table
    assert [m.name for m in interaction_table("xia2025").materials] == ["substrate", "steel"]
    ps = with_extras("xia2025", table_surface_energy_J_m2=0.4)
    tab = interaction_table(ps)
    names = [m.name for m in tab.materials]
    assert names == ["substrate", "steel", TABLE_MATERIAL]
    g = tab.arrays()["gamma"]
    assert g[0, 1] == 0.0 and g[0, 2] == 0.4                  # the funnel stays dry, the table sticks
    assert tab.get("substrate", TABLE_MATERIAL).sliding_friction == ps.factors["D"]
    _, sim_ps = scaled_parameters(ps, 1.5)
    assert math.isclose(interaction_table(sim_ps).arrays()["gamma"][0, 2], 0.6)
    sim, _ = build_funnel(sim_ps, get_fidelity("quick").aor)
    walls = {w.name: w.material for w in sim.walls}
    assert walls == {"table": TABLE_MATERIAL, "funnel": "steel"}
    sim, _ = build_funnel("xia2025", get_fidelity("quick").aor)
    assert {w.name: w.material for w in sim.walls}["table"] == "steel"
