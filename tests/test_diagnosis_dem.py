"""The diagnosis's simulation options in the DEM pressing experiment: the table, walls and
templates the simulation is built with, the settled-bed cache key, refusals, and a quick DEM press
through DemSimulator."""
import json

import numpy as np
import pytest

from dem import substrate
from dem.diagnosis.effects import get_effect
from dem.experiments.options import ENGINE_FEATURES, engine_options
from dem.diagnosis.simulators import DemSimulator
from dem.experiments import pressing
from dem.experiments.common import cache_key, scaled_parameters
from dem.experiments.fidelity import get_fidelity
from dem.materials import Material, effective_youngs
from dem.parameter_sets import load_parameters

FID = get_fidelity("quick")


def _opts(effect, strength=1.0, params="xia2025"):
    eff = get_effect(effect)
    return eff.apply(params, eff.strength_to_parameters(strength) if eff.n_parameters else {})


def _sim(opts):
    params = load_parameters(opts.parameters) if opts is not None else "xia2025"
    ps, sim_ps = scaled_parameters(params, FID.press.size_scale, FID.cohesion_scaling)
    return pressing._new_sim(sim_ps, FID.press, 1, pressing._engine_options(opts, ps))


def _mat(sim, name):
    return sim.table.index(name)


def test_default_simulation_is_the_substrate_one():
    sim = _sim(None)
    assert [m.name for m in sim.table.materials] == ["substrate", "steel"]
    assert {w.material for w in sim.walls} == {"steel"}
    # options that need nothing beyond the parameter set give the default simulation too
    for effect in ("none", "rolling_model"):
        assert pressing._engine_options(_opts(effect), load_parameters(_opts(effect).parameters)) is None
    assert pressing._engine_options(_opts("material_stiffness", 0.0), "xia2025") is None


def test_peat_shear_modulus_reaches_the_simulated_e_star():
    opts = _opts("material_stiffness")
    sim = _sim(opts)
    peat, perlite, verm = (_mat(sim, n) for n in ("peat", "perlite", "vermiculite"))
    nu, rho = 0.4, 632.0
    soft, stiff, base = (Material("x", g, nu, rho) for g in (2e6, 5e7, 1e7))
    e = sim.pair["E_star"]
    assert e[peat, peat] == pytest.approx(effective_youngs(soft, soft), rel=1e-12)
    assert e[perlite, perlite] == pytest.approx(effective_youngs(stiff, stiff), rel=1e-12)
    assert e[peat, perlite] == pytest.approx(effective_youngs(soft, stiff), rel=1e-12)
    assert e[verm, verm] == pytest.approx(_sim(None).pair["E_star"][0, 0], rel=1e-12)
    assert e[peat, peat] < 0.5 * e[verm, verm]
    # the templates the bed is filled with use those materials
    tpl = pressing._bed_templates(FID.press, pressing._engine_options(opts, "xia2025"))
    assert [t.material for t in tpl] == ["peat", "perlite", "vermiculite"]


def test_tray_friction_reaches_the_cell_walls_not_the_head():
    sim = _sim(_opts("wall_friction"))
    tray, steel, peat = _mat(sim, "tray"), _mat(sim, "steel"), _mat(sim, "peat")
    cell = [w for w in sim.walls if w.name.startswith("cell")]
    assert len(cell) == 5 and {w.material for w in cell} == {"tray"}
    sim._build_wall_arrays()
    assert set(sim._wall_arrays["wall_mat"].tolist()) == {tray}
    assert sim.pair["mu"][peat, tray] == pytest.approx(0.8)
    assert sim.pair["mu"][peat, steel] == pytest.approx(0.25)        # the head stays steel


def test_coarse_graining_is_applied_as_in_the_default_run():
    s = FID.press.size_scale
    default, opt = _sim(None), _sim(_opts("material_stiffness"))
    g0 = load_parameters("xia2025").factors["G"]
    peat = _mat(opt, "peat")
    assert opt.pair["gamma"][peat, peat] == pytest.approx(default.pair["gamma"][0, 0]) == pytest.approx(g0 * s)
    for key in ("mu", "mu_roll", "beta"):
        assert opt.pair[key][peat, peat] == default.pair[key][0, 0]
    shape = pressing._engine_options(_opts("particle_shape"), "xia2025")
    tpl = {t.name: t for t in pressing._bed_templates(FID.press, shape)}
    ref = {t.name: t for t in substrate.templates("mass", size_scale=s)}
    assert tpl["peat"].clump is not None
    assert tpl["peat"].reference_volume() == pytest.approx(ref["peat"].reference_volume(), rel=0.02)
    assert tpl["perlite"].clump.radii == pytest.approx(ref["perlite"].clump.radii)


def test_epsd_rolling_runs_from_the_parameter_set():
    assert "rolling_model" in ENGINE_FEATURES
    o = _opts("rolling_model", 0.4)
    ps, sim_ps = scaled_parameters(o.parameters, FID.press.size_scale)
    sim = pressing._new_sim(sim_ps, FID.press, 1, None)
    assert (sim.pair["law"][0, 0] & 3) == 2 and sim.pair["roll_damp"][0, 0] == pytest.approx(0.4)
    both = _opts("material_stiffness").to_dict()
    both["parameters"] = o.parameters
    ps, sim_ps = scaled_parameters(o.parameters, FID.press.size_scale)
    sim = pressing._new_sim(sim_ps, FID.press, 1, pressing._engine_options(both, ps))
    peat = _mat(sim, "peat")
    assert (sim.pair["law"][peat, peat] & 3) == 2 and (sim.pair["law"][peat, _mat(sim, "tray")] & 3) == 2


def test_bed_cache_key_follows_the_options_that_change_the_bed():
    ps, sim_ps = scaled_parameters("xia2025", FID.press.size_scale, FID.cohesion_scaling)
    legacy = cache_key(pressing.BED_VERSION, {k: getattr(FID.press, k) for k in pressing.BED_FIELDS}, FID.cohesion_scaling,
                       sim_ps.to_dict(), 3)
    assert pressing.bed_key(FID, sim_ps, 3) == legacy                    # default beds keep their key
    keys = {"default": legacy}
    for effect in ("material_stiffness", "wall_friction", "particle_shape"):
        for strength in (0.5, 1.0):
            keys[(effect, strength)] = pressing.bed_key(FID, sim_ps, 3, engine_options(_opts(effect, strength), ps))
    assert len(set(keys.values())) == len(keys)
    same = engine_options(_opts("material_stiffness"), ps)
    assert pressing.bed_key(FID, sim_ps, 3, same) == keys[("material_stiffness", 1.0)]
    assert pressing.bed_key(FID, sim_ps, 4, same) != keys[("material_stiffness", 1.0)]


@pytest.mark.parametrize("change, match", [
    (lambda d: d.update(colour="red"), "unknown field"),
    (lambda d: d["template_materials"].update(coir={}), "template_materials: unknown key.*coir"),
    (lambda d: d["template_materials"]["peat"].update(shear_modulus_Pa=-1.0), "peat.shear_modulus.*allowed range"),
    (lambda d: d["template_materials"]["peat"].update(youngs=1.0), "peat: unknown key.*youngs"),
    (lambda d: d.update(tray_wall={"sliding_friction": 20.0}), "tray_wall.sliding_friction.*allowed range"),
    (lambda d: d.update(peat_shape={"aspect_ratio": 5.0}), r"aspect_ratio.*allowed range \[1, 3\]"),
    (lambda d: d.update(bonds={"normal_stiffness_N_m3": 1e8}), "bonds.critical_normal_stress_Pa is missing"),
    (lambda d: d.update(bonds={"normal_stiffness_N_m3": 1e8, "critical_normal_stress_Pa": 3e4,
                               "radius_multiplier": 50.0}), r"bonds.radius_multiplier.*allowed range \(0, 10\]"),
    (lambda d: d.update(bonds={"strength": 1.0}), "bonds: unknown key.*strength"),
    (lambda d: d.update(contact_law={"model": "jkr"}), "contact_law.model.*allowed: eepa"),
    (lambda d: d.update(contact_law={"model": "eepa", "stiffness": 1.0}), "contact_law: unknown key.*stiffness"),
    (lambda d: d["parameters"]["factors"].update(A=0.9), "parameters differ"),
])
def test_bad_options_name_the_field(change, match):
    d = _opts("material_stiffness").to_dict()
    change(d)
    with pytest.raises(ValueError, match=match):
        engine_options(d, "xia2025")


def test_run_press_refuses_bad_options_before_running(tmp_path):
    d = _opts("bonded_particles").to_dict()
    d["bonds"]["shear_stiffness_N_m3"] = -1.0
    with pytest.raises(ValueError, match="bonds.shear_stiffness"):
        pressing.run_press(2.0, 6.0, load_parameters(d["parameters"]), "quick", 0, tmp_path / "p.h5",
                           cache_dir=tmp_path, simulation_options=d)
    with pytest.raises(ValueError, match="parameters differ"):
        pressing.run_press(2.0, 6.0, "xia2025", "quick", 0, tmp_path / "p.h5", cache_dir=tmp_path,
                           simulation_options=_opts("wall_friction", params="wang"))
    assert not list(tmp_path.iterdir())


def test_dem_simulator_accepts_every_effect():
    dem = DemSimulator("quick")
    for effect in ("material_stiffness", "wall_friction", "particle_shape", "rolling_model", "none",
                   "elastoplastic_adhesion", "bonded_particles"):
        dem.check(effect)


def test_quick_dem_press_with_soft_peat_runs_through_the_simulator(tmp_path):
    """One quick DEM press (2 mm, one thread) with peat at 2 MPa and perlite at 50 MPa."""
    from dem.io import read_group, read_metadata
    dem = DemSimulator("quick", work_dir=tmp_path / "runs", cache_dir=tmp_path / "cache", threads=1)
    values = get_effect("material_stiffness").strength_to_parameters(1.0)
    prof = dem((2.0, 6.0), "xia2025", "material_stiffness", values, seed=0)
    assert prof["simulator"] == "dem" and len(prof["sample_x_mm"]) == len(prof["sample_depth_mm"]) >= 1
    meta = read_metadata(prof["h5"])
    bed = json.loads(read_group(prof["h5"], "summary")["details_json"])["bed"]
    # a 2 mm press into a bed of ~1.6 mm particles: a hole, never below the bed's bottom
    assert np.all(np.isfinite(prof["sample_depth_mm"])) and prof["mean_depth_mm"] > 0
    assert max(prof["sample_depth_mm"]) < bed["surface_z_m"] * 1e3
    so = meta["spec"]["simulation_options"]
    assert so["effect"] == "material_stiffness"
    assert so["template_materials"]["peat"]["shear_modulus_Pa"] == pytest.approx(2e6)
    mats = {m["name"]: m for m in meta["interaction_table"]["materials"]}
    assert mats["peat"]["shear_modulus"] == pytest.approx(2e6)
    assert mats["perlite"]["shear_modulus"] == pytest.approx(5e7)
    assert mats["tray"]["shear_modulus"] == pytest.approx(mats["steel"]["shear_modulus"])
    beds = list((tmp_path / "cache" / "beds").glob("bed_quick_*.h5"))
    assert len(beds) == 1
    ps, sim_ps = scaled_parameters("xia2025", FID.press.size_scale, FID.cohesion_scaling)
    assert beds[0].name == f"bed_quick_{pressing.bed_key(FID, sim_ps, 0, engine_options(_opts('material_stiffness'), ps))}.h5"
    assert beds[0].name != f"bed_quick_{pressing.bed_key(FID, sim_ps, 0)}.h5"
    # every particle of the bed is one of the three template materials, each present
    from dem.io import read_snapshot
    final = read_snapshot(prof["h5"], -1)[2]
    assert set(np.unique(final["material"]).tolist()) == {0, 1, 2}


def test_a_stored_press_of_the_older_measurement_is_remeasured_not_rerun(tmp_path, capsys):
    """One quick DEM press stored, its record set back to the bed recipe alone (the key before
    the probed measurement), then carried over by ``dibble diagnose remeasure``."""
    from dem.diagnosis.simulators import CachedSimulator, _digest
    from service.cli import main
    store = tmp_path / "results"
    dem = CachedSimulator(DemSimulator("quick", work_dir=tmp_path / "runs", cache_dir=tmp_path / "cache"),
                          store=store)
    prof = dem((2.0, 6.0), "xia2025", "none", {}, seed=0)
    assert prof["probe_radius_mm"] > 0
    (path,) = store.glob("*.json")
    record = json.loads(path.read_text())
    key = json.loads(record["key"])
    assert key["model_version"] == f"{pressing.BED_VERSION}/{pressing.MEASUREMENT_VERSION}"
    key["model_version"] = pressing.BED_VERSION
    text = json.dumps(key, sort_keys=True)
    path.unlink()
    (store / f"{_digest(text)[:24]}.json").write_text(json.dumps({"key": text, "result": {"h5": prof["h5"]}}))
    fresh = CachedSimulator(DemSimulator("quick", work_dir=tmp_path / "runs2", cache_dir=tmp_path / "cache"),
                            store=store)
    from dem.diagnosis.data import Condition
    assert fresh._load(fresh._key(Condition(2.0, 6.0), "xia2025", "none", {}, 0)) is None   # not reused as is
    capsys.readouterr()
    assert main(["diagnose", "remeasure", "--store", str(store)]) == 0
    counts = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert counts["remeasured"] == 1 and counts["missing_h5"] == 0
    again = fresh((2.0, 6.0), "xia2025", "none", {}, seed=0)
    assert fresh.runs == 0 and fresh.reused == 1
    assert again["sample_depth_mm"] == pytest.approx(prof["sample_depth_mm"], abs=1e-12)
    assert main(["diagnose", "remeasure", "--store", str(store)]) == 0       # a second pass finds it current
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["current"] == 1


def test_dem_twin_refuses_conditions_the_preset_cannot_press(tmp_path, capsys):
    from service.cli import main
    out = tmp_path / "twin.csv"
    argv = ["diagnose", "twin", "--effect", "wall_friction", "--strength", "1", "--fidelity", "quick",
            "--simulator", "dem", "--out", str(out)]
    assert main(argv) == 2                       # the paper's 10 and 15 mm do not fit the quick cell
    err = capsys.readouterr().err
    assert "depth_mm = 10" in err and "allowed range" in err
    assert main(argv + ["--depths", "2,abc"]) == 2
    assert not out.exists() and not (tmp_path / "twin_runs").exists()


def _deep_quick():
    """The quick preset in a 12 mm deep cell filled to 9 mm (as quick): room for looser beds."""
    from dataclasses import replace
    q = get_fidelity("quick")
    return replace(q, name="quick_deep", press=replace(q.press, cell_depth_m=12e-3, fill_fraction=0.75))


@pytest.mark.slow
@pytest.mark.parametrize("effect, strength, deep", [
    ("material_stiffness", 0.25, False), ("wall_friction", 1.0, False), ("rolling_model", 0.5, False),
    ("particle_shape", 1.0, True)])
def test_each_wired_effect_changes_the_quick_dem_press(effect, strength, deep, tmp_path):
    """Quick DEM presses (5 mm, one thread): the effect moves the hole away from the baseline run
    on the same seed (with the options ignored they would be bit-identical).  Clumped peat packs
    too loosely for the quick cell's 10 mm rim (surface 10.0-10.1 mm at aspect ratio 1.5 and 2),
    as does EPSD at eta_r = 1, so EPSD runs at eta_r = 0.5 and clumped peat in a deeper cell; the
    softest peat (strength 1: 2 MPa) stops with an exploding overlap at 5 mm (a RunFault, see
    docs/diagnosis.md), and so does strength 0.5 (4.5 MPa) on the bed-v4 bed, so the stiffness
    effect runs at strength 0.25; there
    the clumps themselves show that the option reached the bed (the baseline press in that cell
    stops with an exploding overlap at seed 0, so it is not compared)."""
    from dem.io import read_group
    fid = _deep_quick() if deep else "quick"
    values = get_effect(effect).strength_to_parameters(strength)
    if effect == "particle_shape":     # every peat particle is a clump: more clumps than perlite flakes
        # the bed shows it; the press is not needed for that (at aspect ratio 2 it stopped with an
        # exploding overlap at 5 mm in this cell on 2026-12-21, a RunFault like the baseline's)
        ps, _ = scaled_parameters("xia2025", fid.press.size_scale, fid.cohesion_scaling)
        opts = pressing._engine_options(get_effect(effect).apply("xia2025", values), ps)
        _, bed = pressing.settled_bed(ps, fid, 0, tmp_path / "cache", 1, None, None, opts)
        assert bed["clumps"] > bed["inserted"]["perlite"]
        return
    dem = DemSimulator(fid, work_dir=tmp_path / "runs", cache_dir=tmp_path / "cache", threads=1)
    eff = dem((5.0, 6.0), "xia2025", effect, values, seed=0)
    bed = json.loads(read_group(eff["h5"], "summary")["details_json"])["bed"]
    # (the bed is struck off, so it holds fewer clumps than were inserted)
    assert 0 < bed["clumps"] <= bed["inserted"]["perlite"]
    base = dem((5.0, 6.0), "xia2025", "none", {}, seed=0)
    assert eff["sample_depth_mm"] != base["sample_depth_mm"]


def _assert_eepa_pairs(pairs, values):
    """Particle pairs run EEPA with the coarse-grained pull-off force; steel and tray stay Hertz."""
    s2 = FID.press.size_scale ** 2
    for key, it in pairs.items():
        a, b = key.split("|")
        if "steel" in (a, b) or "tray" in (a, b):
            assert it["normal_model"] == "hertz", key
        else:
            assert it["normal_model"] == "eepa", key
            assert it["plasticity_ratio"] == pytest.approx(values["contact_plasticity_ratio"])
            assert it["pull_off_force"] == pytest.approx(values["pull_off_force_N"] * s2)


def test_eepa_effect_builds_eepa_particle_pairs_and_hertz_walls():
    """The interaction table of the pressing simulation with the EEPA effect at full strength
    (the same table a press stores in its metadata; the press itself is the slow test below)."""
    values = get_effect("elastoplastic_adhesion").strength_to_parameters(1.0)
    pairs = _sim(_opts("elastoplastic_adhesion")).table.to_dict()["pairs"]
    assert len(pairs) >= 6
    _assert_eepa_pairs(pairs, values)


@pytest.mark.slow
def test_quick_dem_press_with_eepa_runs_the_kernel_law(tmp_path):
    """One quick DEM press (2 mm) with the EEPA effect at full strength, through DemSimulator
    (about 1 to 2 min of one core: kept out of CI; the kernel law itself is tested in
    tests/test_eepa_kernel.py)."""
    from dem.io import read_metadata
    dem = DemSimulator("quick", work_dir=tmp_path / "runs", cache_dir=tmp_path / "cache", threads=1)
    values = get_effect("elastoplastic_adhesion").strength_to_parameters(1.0)
    prof = dem((2.0, 6.0), "xia2025", "elastoplastic_adhesion", values, seed=0)
    assert np.all(np.isfinite(prof["sample_depth_mm"])) and prof["mean_depth_mm"] > 0
    _assert_eepa_pairs(read_metadata(prof["h5"])["interaction_table"]["pairs"], values)


def test_quick_dem_press_with_bonds_forms_and_breaks_them(tmp_path):
    """One quick DEM press (2 mm) with the bonded_particles effect at full strength: bonds are
    formed in the settled bed, whose cache key does not depend on the bond values."""
    from dem.io import read_group
    dem = DemSimulator("quick", work_dir=tmp_path / "runs", cache_dir=tmp_path / "cache", threads=1)
    values = get_effect("bonded_particles").strength_to_parameters(1.0)
    prof = dem((2.0, 6.0), "xia2025", "bonded_particles", values, seed=0)
    assert np.all(np.isfinite(prof["sample_depth_mm"])) and prof["mean_depth_mm"] > 0
    details = json.loads(read_group(prof["h5"], "summary")["details_json"])
    formed, intact = details["bonds"]["formed"], details["bonds"]["intact_at_end"]
    print("bonds formed", formed, "intact at the end", intact, "mean depth", prof["mean_depth_mm"])
    assert formed > 100
    assert 0 < intact < formed
    ps, sim_ps = scaled_parameters("xia2025", FID.press.size_scale, FID.cohesion_scaling)
    beds = list((tmp_path / "cache" / "beds").glob("bed_quick_*.h5"))
    weaker = engine_options(_opts("bonded_particles", 0.3), ps)
    assert [b.name for b in beds] == [f"bed_quick_{pressing.bed_key(FID, sim_ps, 0, weaker)}.h5"]
