"""Candidate-effect interface, simulation options and the engine tables they produce."""
import math

import numpy as np
import pytest

from dem import substrate
from dem.diagnosis.effects import UnknownEffectError, effect_names, get_effect, list_effects
from dem.experiments.options import interaction_table, peat_clump, templates, unsupported_by_engine, wall_material

ISSUE_EFFECTS = ["material_stiffness", "elastoplastic_adhesion", "bonded_particles", "rolling_model",
                 "wall_friction", "particle_shape", "none"]


def test_registry_has_the_issue_effects_in_order():
    assert effect_names()[:7] == ISSUE_EFFECTS
    with pytest.raises(UnknownEffectError, match="known"):
        get_effect("magic")


@pytest.mark.parametrize("name", ISSUE_EFFECTS)
def test_strength_maps_onto_the_prior(name):
    eff = get_effect(name)
    assert 0 <= eff.n_parameters <= 2
    zero, one = eff.strength_to_parameters(0.0), eff.strength_to_parameters(1.0)
    for p in eff.parameters:
        assert zero[p.name] == pytest.approx(p.baseline)
        assert one[p.name] == pytest.approx(p.strongest)
        lo, hi = p.prior_range
        mid = eff.strength_to_parameters(0.5)[p.name]
        assert lo < mid < hi
        assert eff.to_unit({p.name: mid})[[q.name for q in eff.parameters].index(p.name)] == pytest.approx(0.5)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        eff.strength_to_parameters(1.5)
    # strength 0 leaves the simulation options at the baseline
    opts = eff.apply("xia2025", zero)
    assert opts.requires() == [] and opts.parameters == get_effect("none").apply("xia2025", {}).parameters


def test_out_of_prior_value_is_refused():
    with pytest.raises(ValueError, match="prior range"):
        get_effect("wall_friction").apply("xia2025", {"tray_wall_sliding_friction": 2.0})
    with pytest.raises(ValueError, match="unknown parameter"):
        get_effect("wall_friction").apply("xia2025", {"mu": 0.3})


def test_what_each_effect_asks_of_the_simulator():
    need = {n: get_effect(n).apply("xia2025", get_effect(n).strength_to_parameters(1.0)) for n in ISSUE_EFFECTS}
    assert need["material_stiffness"].requires() == ["template_materials"]
    assert need["elastoplastic_adhesion"].contact_law["model"] == "eepa"
    assert need["bonded_particles"].bonds["critical_shear_stress_Pa"] == pytest.approx(1.5e4)
    assert need["rolling_model"].requires() == [] and need["rolling_model"].parameters["rolling_model"] == "epsd"
    assert need["wall_friction"].tray_wall["sliding_friction"] == pytest.approx(0.8)
    assert need["particle_shape"].peat_shape["aspect_ratio"] == pytest.approx(2.0)
    assert unsupported_by_engine(need["bonded_particles"]) == []
    assert unsupported_by_engine(need["elastoplastic_adhesion"]) == []
    assert unsupported_by_engine(need["material_stiffness"]) == []


def test_null_options_reproduce_the_substrate_table():
    ref = substrate.interaction_table("xia2025").arrays()
    t = interaction_table(get_effect("none").apply("xia2025", {})).arrays()
    for key in ("E_star", "G_star", "beta", "mu", "mu_roll", "gamma"):
        for a in range(3):
            assert t[key][a, a] == pytest.approx(ref[key][0, 0])
            assert t[key][a, 3] == pytest.approx(ref[key][0, 1])     # steel head
            assert t[key][a, 4] == pytest.approx(ref[key][0, 1])     # tray = steel without the effect
    assert wall_material("cell_xlo") == "tray" and wall_material("head") == "steel"


def test_material_and_wall_options_reach_the_table():
    eff = get_effect("material_stiffness")
    t = interaction_table(eff.apply("xia2025", eff.strength_to_parameters(1.0)))
    g = t.arrays()["shear_modulus"]
    assert g[:3] == pytest.approx([2e6, 5e7, 1e7])
    w = get_effect("wall_friction")
    a = interaction_table(w.apply("xia2025", {"tray_wall_sliding_friction": 0.6})).arrays()
    assert a["mu"][0, 4] == pytest.approx(0.6) and a["mu"][0, 3] == pytest.approx(0.25)
    tpl = templates(eff.apply("xia2025", {}))
    assert [x.material for x in tpl] == ["peat", "perlite", "vermiculite"]


def test_peat_clump_shape_and_volume():
    c = peat_clump(2.0, 0.8e-3)
    ext = (c.offsets[:, 0].max() - c.offsets[:, 0].min() + 2 * c.radii[0]) / (2 * c.radii[0])
    assert ext == pytest.approx(2.0)
    assert c.mass_properties(96).volume == pytest.approx(math.pi / 6 * 0.8e-3 ** 3, rel=0.02)
    tpl = templates(get_effect("particle_shape").apply("xia2025", {"peat_aspect_ratio": 1.5}))
    assert tpl[0].clump is not None and tpl[0].diameter is None
    with pytest.raises(ValueError):
        peat_clump(0.5)
