"""Diagnosis machinery on the surrogate simulator: localisation, ranking, twins, outputs, CLI."""
import json
from pathlib import Path

import numpy as np
import pytest

from dem.diagnosis.data import read_measured, reference_measured, write_measured
from dem.diagnosis.diagnose import build_observations, diagnose, parse_holdout
from dem.diagnosis.simulators import CachedSimulator, SurrogateSimulator
from dem.diagnosis.surrogate import simulate_profile
from dem.diagnosis.effects import get_effect
from dem.diagnosis.twin import make_twin, validate
from dem.experiments.hole_measure import ideal_cone_slab_depth_mm, sampling_points_mm


@pytest.fixture(scope="module")
def sim():
    return CachedSimulator(SurrogateSimulator())


def test_surrogate_baseline_follows_cone_and_paper_gap():
    none = get_effect("none").apply("xia2025", {})
    p = simulate_profile(10, 6, none, seed=0)
    assert p["simulator"] == "surrogate"
    assert p["sample_x_mm"] == list(sampling_points_mm(10))
    loaded = np.array(p["loaded_sample_depth_mm"])
    assert np.all(loaded >= ideal_cone_slab_depth_mm(p["sample_x_mm"], 10) - 1e-12)   # compaction deepens
    assert np.all(np.array(p["sample_depth_mm"]) < loaded + 0.1)                       # rebound lifts
    dz = p["mean_depth_mm"] - 4.804
    assert 0.5 < dz < 1.3          # paper: simulated dZ = 0.879 mm at 10 mm, 6 mm/s


def test_observations_and_holdout_parsing():
    obs = build_observations(reference_measured())
    assert sum(o.kind == "mean" for o in obs) == 9
    assert sum(o.kind in ("centre", "end") for o in obs) == 6
    assert all(len(o.conditions) == 3 for o in obs if o.kind != "mean")
    assert parse_holdout("depth=15") == [("depth", 15.0)] and parse_holdout(None) is None
    with pytest.raises(ValueError, match="depth="):
        parse_holdout("height=3")


def test_localisation_of_a_centre_gap(sim):
    data = make_twin("material_stiffness", 1.0, 0.0, 2, sim)
    r = diagnose(data, sim, effects=["none"])
    loc = r["localisation"]
    assert loc["by_zone"]["centre"]["share_of_squared_gap"] > 0.5
    assert loc["p_depth"] < 0.05 and loc["p_speed"] > 0.05
    assert "within 4 mm of the axis" in loc["summary"] and "grows with depth" in loc["summary"]
    assert "speed has no effect" in loc["summary"]
    assert loc["by_depth"]["15"]["centre_dZ_mm"] > loc["by_depth"]["5"]["centre_dZ_mm"] > 0


def test_twin_file_hides_the_effect(tmp_path, sim):
    data = make_twin("wall_friction", 0.8, 0.1, 4, sim)
    path = write_measured(data, tmp_path / "m.csv")
    text = path.read_text()
    assert text.splitlines()[0].startswith("depth_mm,speed_mm_s,ZE_mm")
    for word in ("wall", "friction", "tray", "0.69", "effect", "strength"):
        assert word not in text
    back = read_measured(path)
    assert len(back.conditions) == 9 and back.conditions[0].has_profile
    assert back.conditions[0].ZE_mm == pytest.approx(np.mean(back.conditions[0].sample_depth_mm), abs=1e-3)
    # noise is what was asked for
    clean = make_twin("wall_friction", 0.8, 0.0, 4, sim)
    d = np.concatenate([np.subtract(a.sample_depth_mm, b.sample_depth_mm)
                        for a, b in zip(data.conditions, clean.conditions)])
    assert 0.07 < d.std() < 0.13


@pytest.mark.parametrize("truth,strength", [("material_stiffness", 1.0), ("bonded_particles", 1.0),
                                            ("particle_shape", 1.0)])
def test_blind_diagnosis_finds_the_withheld_effect(sim, truth, strength):
    data = make_twin(truth, strength, 0.1, 11, sim)
    r = diagnose(data, sim)
    assert r["best_effect"] == truth
    top = r["ranking"][0]
    assert top["effect"] == truth and top["evidence"]["explains"]
    assert top["heldout_rmse_after_mm"] < top["heldout_rmse_before_mm"]
    true = get_effect(truth).strength_to_parameters(strength)
    for name, f in top["fitted_parameters"].items():
        lo, hi = f["prior_range"]
        assert abs(f["value"] - true[name]) < 0.35 * (hi - lo) or f["sd"] is None or \
            abs(f["value"] - true[name]) < 3 * f["sd"]


def test_none_twin_is_not_attributed(sim):
    data = make_twin("none", None, 0.1, 5, sim)
    r = diagnose(data, sim)
    assert r["best_effect"] == "none"
    assert all(not x["evidence"]["explains"] for x in r["ranking"] if x["effect"] != "none")


def test_extra_parameter_must_earn_its_place(sim):
    """A 1-parameter truth: the 2-parameter candidates may fit as well but not win on AICc."""
    data = make_twin("wall_friction", 1.0, 0.1, 6, sim)
    r = diagnose(data, sim)
    assert r["best_effect"] == "wall_friction"
    rows = {x["effect"]: x for x in r["ranking"]}
    assert rows["wall_friction"]["evidence"]["aicc"] < rows["bonded_particles"]["evidence"]["aicc"]


def test_repose_constraint_recalibrates(sim):
    data = make_twin("particle_shape", 1.0, 0.1, 7, sim)
    r = diagnose(data, sim, effects=["particle_shape"])
    rep = r["ranking"][0]["evidence"]["repose"]
    assert rep["recalibrated"] and rep["B_to"] < rep["B_from"]
    assert abs(rep["angle_after_deg"] - 32.46) < 1e-6


def test_validation_meets_the_goals_at_0p1_mm(sim):
    v = validate(sim, strengths=(0.5, 1.0), noise_levels_mm=(0.1,), seeds=(1,))
    b = v["by_noise"]["0.1"]
    assert b["accuracy"] >= 0.9
    assert b["false_attributions_for_none"] == 0
    assert b["median_systematic_gap_closed_fraction"] >= 0.7
    assert sum(v["confusion"]["none"].values()) == 2


def test_outputs_and_cli(tmp_path, monkeypatch):
    from service.cli import main
    monkeypatch.chdir(tmp_path)
    assert main(["diagnose", "twin", "--effect", "rolling_model", "--strength", "0.6", "--noise-mm", "0.1",
                 "--seed", "2", "--fidelity", "quick", "--simulator", "surrogate", "--out", "m.csv"]) == 0
    assert main(["diagnose", "--measured", "m.csv", "--params", "xia2025", "--fidelity", "quick",
                 "--effects", "rolling_model,wall_friction", "--holdout", "depth=15", "--simulator", "surrogate",
                 "--out", "diag.h5", "--json"]) == 0
    out = json.loads((tmp_path / "diag.json").read_text())
    assert out["best_effect"] == "rolling_model" and out["folds"] == ["depth=15"]
    assert {"effect", "fitted_parameters", "heldout_rmse_before_mm", "heldout_rmse_after_mm",
            "gap_closed_fraction", "evidence"} <= set(out["ranking"][0])
    for key in ("residuals_png", "gap_closure_png", "profiles_png"):
        assert (tmp_path / out["files"][key]).stat().st_size > 1000
    from dem.io import is_complete, read_group
    assert is_complete(tmp_path / "diag.h5")
    assert json.loads(read_group(tmp_path / "diag.h5", "diagnosis")["json"])["best_effect"] == "rolling_model"
    with pytest.raises(SystemExit) as exit_:  # argparse: --effect takes the registered effects only
        main(["diagnose", "twin", "--effect", "nope", "--strength", "1", "--simulator", "surrogate",
              "--out", "x.csv"])
    assert exit_.value.code == 2


def test_service_runner_on_the_surrogate(tmp_path):
    from worker.runners.diagnosis import run_diagnosis_job
    seen = []
    out = run_diagnosis_job({"measured": "reference", "params": "xia2025", "fidelity": "quick", "seed": 0,
                             "effects": ["material_stiffness", "rolling_model"], "holdout_depth_mm": 15,
                             "simulator": "surrogate"}, tmp_path, lambda f, s: seen.append(f), lambda: False)
    assert out["simulator"] == "surrogate" and out["folds"] == ["depth=15"]
    assert (tmp_path / "diagnosis.h5").exists() and (tmp_path / "diagnosis.json").exists()
    assert seen and seen[-1] == 1.0


@pytest.mark.slow
def test_validation_study_all_strengths_and_noise(sim, tmp_path):
    v = validate(sim, strengths=(0.25, 0.5, 1.0), noise_levels_mm=(0.1, 0.3), seeds=(1, 2))
    (tmp_path / "validation.json").write_text(json.dumps({k: v[k] for k in ("confusion", "by_noise")}))
    assert v["by_noise"]["0.1"]["accuracy"] >= 0.9
    assert v["false_attributions_for_none"] == 0


class _CountingSimulator:
    """A stand-in simulator that counts its calls (the profile is the surrogate's)."""

    name, fidelity = "counting", "quick"

    def __init__(self):
        self.calls = 0
        self.inner = SurrogateSimulator()

    def __call__(self, condition, params, effect="none", effect_params=None, seed=0):
        self.calls += 1
        return self.inner(condition, params, effect, effect_params, seed)


def test_a_stored_simulator_resumes_without_rerunning(tmp_path):
    store = tmp_path / "results"
    first = CachedSimulator(_CountingSimulator(), store=store)
    a = first((5.0, 6.0), "xia2025", "wall_friction", {"tray_wall_sliding_friction": 0.3}, seed=1)
    b = first((10.0, 6.0), "xia2025", "none", None, seed=1)
    assert first.runs == 2 and len(list(store.glob("*.json"))) == 2
    assert not list(store.glob(".*"))                       # no partial file left behind
    again = CachedSimulator(_CountingSimulator(), store=store)   # a new process, same store
    assert again((5.0, 6.0), "xia2025", "wall_friction", {"tray_wall_sliding_friction": 0.3}, seed=1) == a
    assert again((10.0, 6.0), "xia2025", "none", None, seed=1) == b
    assert again.inner.calls == 0 and again.reused == 2
    again((5.0, 6.0), "xia2025", "wall_friction", {"tray_wall_sliding_friction": 0.31}, seed=1)  # another value
    again((5.0, 6.0), "xia2025", "wall_friction", {"tray_wall_sliding_friction": 0.3}, seed=2)   # another seed
    assert again.inner.calls == 2
    # a damaged record is ignored and recomputed, not trusted
    for f in store.glob("*.json"):
        f.write_text("{not json")
    third = CachedSimulator(_CountingSimulator(), store=store)
    third((5.0, 6.0), "xia2025", "wall_friction", {"tray_wall_sliding_friction": 0.3}, seed=1)
    assert third.inner.calls == 1 and third.reused == 0


def test_a_stored_result_of_another_model_version_is_not_reused(tmp_path):
    store = tmp_path / "results"
    old, new = _CountingSimulator(), _CountingSimulator()
    old.model_version, new.model_version = "bed-v3", "bed-v4"
    CachedSimulator(old, store=store)((5.0, 6.0), "xia2025", "none", None, seed=1)
    same = _CountingSimulator()
    same.model_version = "bed-v3"
    again = CachedSimulator(same, store=store)
    again((5.0, 6.0), "xia2025", "none", None, seed=1)
    assert same.calls == 0 and again.reused == 1
    upgraded = CachedSimulator(new, store=store)
    upgraded((5.0, 6.0), "xia2025", "none", None, seed=1)
    assert new.calls == 1 and upgraded.reused == 0


def test_the_dem_simulator_is_versioned_by_its_bed_recipe_and_measurement():
    from dem.diagnosis.simulators import DemSimulator
    from dem.experiments.pressing import BED_VERSION, MEASUREMENT_VERSION
    assert DemSimulator("quick").model_version == f"{BED_VERSION}/{MEASUREMENT_VERSION}"


def test_dem_run_files_are_named_by_their_inputs(tmp_path, monkeypatch):
    """A resumed diagnosis writes a run's file under the same name, another run under another."""
    from dem.diagnosis.simulators import DemSimulator
    import dem.experiments.pressing as pressing
    outs = []

    def fake_press(depth_mm, speed_mm_s, params, fidelity, seed, out, simulation_options=None, **kw):
        outs.append(Path(out).name)
        return {"sample_x_mm": [0.0], "sample_depth_mm": [1.0], "mean_depth_mm": 1.0}

    monkeypatch.setattr(pressing, "run_press", fake_press)
    for _ in range(2):
        sim = DemSimulator("quick", work_dir=tmp_path)
        sim((4.0, 6.0), "xia2025", "wall_friction", {"tray_wall_sliding_friction": 0.3}, seed=0)
    DemSimulator("quick", work_dir=tmp_path)((4.0, 6.0), "xia2025", "wall_friction", {"tray_wall_sliding_friction": 0.4}, seed=0)
    assert outs[0] == outs[1] != outs[2] and outs[0].startswith("press_wall_friction_d4_v6_s0_")


def test_heldout_from_the_grid_needs_no_further_runs_and_finds_the_same_effect():
    data = make_twin("material_stiffness", 1.0, 0.1, 11, CachedSimulator(SurrogateSimulator()))
    by_runs, by_grid = CachedSimulator(SurrogateSimulator()), CachedSimulator(SurrogateSimulator())
    r_runs = diagnose(data, by_runs, effects=["material_stiffness", "wall_friction"])
    r_grid = diagnose(data, by_grid, effects=["material_stiffness", "wall_friction"], heldout_from="grid")
    assert r_grid["best_effect"] == r_runs["best_effect"] == "material_stiffness"
    assert r_grid["heldout_from"] == "grid" and by_grid.runs < by_runs.runs
    # 9 conditions x (baseline + 4 null beds + 16 + 5 grid points), nothing more
    assert by_grid.runs == 9 * (1 + 4 + 16 + 5)
    top = r_grid["ranking"][0]
    assert top["heldout_rmse_after_mm"] < top["heldout_rmse_before_mm"]
    with pytest.raises(ValueError, match="heldout_from"):
        diagnose(data, by_grid, effects=["wall_friction"], heldout_from="interpolated")


def test_pooled_speeds_run_each_depth_once_and_label_the_profile():
    from dem.diagnosis.simulators import SpeedPooledSimulator
    counting = _CountingSimulator()
    pooled = SpeedPooledSimulator(CachedSimulator(counting), 6.0)
    profs = [pooled((d, v), "xia2025", "none", None, seed=0) for d in (5.0, 10.0, 15.0) for v in (4.0, 6.0, 8.0)]
    assert counting.calls == 3 and pooled.runs == 3
    assert [p["speed_mm_s"] for p in profs[:3]] == [4.0, 6.0, 8.0]
    assert all(p["simulated_speed_mm_s"] == 6.0 for p in profs)
    assert profs[0]["sample_depth_mm"] == profs[2]["sample_depth_mm"]
    v = validate(pooled, effects=["wall_friction"], strengths=(1.0,), noise_levels_mm=(0.1,), seeds=(1,),
                 heldout_from="grid")
    assert v["pooled_speed_mm_s"] == 6.0 and v["heldout_from"] == "grid"
    with pytest.raises(ValueError, match="pool_speeds"):
        SpeedPooledSimulator(counting, 0.0)


def test_bed_averaging_means_k_beds_reuses_them_and_keeps_twins_to_one_bed(tmp_path):
    from dem.diagnosis.simulators import BedAveragedSimulator
    counting = _CountingSimulator()
    cached = CachedSimulator(counting, store=tmp_path / "results")
    three = BedAveragedSimulator(cached, 3)
    p = three((10.0, 6.0), "xia2025", "wall_friction", {"tray_wall_sliding_friction": 0.5}, seed=4)
    singles = [cached((10.0, 6.0), "xia2025", "wall_friction", {"tray_wall_sliding_friction": 0.5}, seed=s)
               for s in (4, 5, 6)]
    assert counting.calls == 3                      # the single beds were the averaged profile's own runs
    assert p["beds"] == 3 and p["bed_seeds"] == [4, 5, 6]
    z = np.array([s["sample_depth_mm"] for s in singles])
    assert np.allclose(p["sample_depth_mm"], z.mean(0))
    assert p["mean_depth_mm"] == pytest.approx(np.mean([s["mean_depth_mm"] for s in singles]))
    assert p["bed_sd_mean_depth_mm"] == pytest.approx(np.std([s["mean_depth_mm"] for s in singles], ddof=1))
    assert p["bed_sd_mean_depth_mm"] > 0            # the surrogate's beds differ by their realisation
    # a larger average reuses the stored beds and runs only the new ones
    again = CachedSimulator(_CountingSimulator(), store=tmp_path / "results")
    BedAveragedSimulator(again, 4)((10.0, 6.0), "xia2025", "wall_friction", {"tray_wall_sliding_friction": 0.5},
                                   seed=4)
    assert again.inner.calls == 1 and again.reused == 3
    # averaging shrinks the bed scatter seen by the diagnosis: 9 conditions, 8 beds vs 1
    one = [BedAveragedSimulator(CachedSimulator(SurrogateSimulator()), 1)((d, 6.0), "xia2025", "none", None, seed=s)
           for d in (5.0, 10.0) for s in range(0, 80, 8)]
    eight = [BedAveragedSimulator(CachedSimulator(SurrogateSimulator()), 8)((d, 6.0), "xia2025", "none", None,
                                                                            seed=s)
             for d in (5.0, 10.0) for s in range(0, 80, 8)]
    sd1 = np.std([q["mean_depth_mm"] for q in one[:10]]), np.std([q["mean_depth_mm"] for q in one[10:]])
    sd8 = np.std([q["mean_depth_mm"] for q in eight[:10]]), np.std([q["mean_depth_mm"] for q in eight[10:]])
    assert sd8[0] < 0.6 * sd1[0] and sd8[1] < 0.6 * sd1[1]
    for bad in (0, 17, 2.0, True):
        with pytest.raises(ValueError, match="beds"):
            BedAveragedSimulator(cached, bad)
    # the validation diagnoses with the average but makes its twins on one bed each
    twins = _CountingSimulator()
    diag = BedAveragedSimulator(CachedSimulator(_CountingSimulator()), 2)
    v = validate(diag, effects=["wall_friction"], strengths=(1.0,), noise_levels_mm=(0.1,), seeds=(1,),
                 heldout_from="grid", twin_simulate=CachedSimulator(twins))
    assert v["beds"] == 2 and twins.calls == 2 * 9          # wall_friction and none twins, 9 conditions each
    r = diagnose(make_twin("wall_friction", 1.0, 0.1, 3, CachedSimulator(SurrogateSimulator())), diag,
                 effects=["wall_friction"], heldout_from="grid")
    assert r["beds"] == 2


def test_cli_diagnose_beds_is_checked_and_reported(tmp_path, capsys):
    from service.cli import main
    out = tmp_path / "d.h5"
    assert main(["diagnose", "--simulator", "surrogate", "--effects", "wall_friction", "--beds", "2",
                 "--heldout-from", "grid", "--out", str(out), "--json"]) == 0
    assert json.loads(out.with_suffix(".json").read_text())["beds"] == 2
    capsys.readouterr()
    assert main(["diagnose", "--simulator", "surrogate", "--beds", "0", "--out", str(out)]) != 0
    assert "beds = 0 is outside the allowed range" in capsys.readouterr().err


class _FaultingSimulator(_CountingSimulator):
    """The surrogate, except that peat softer than 3 MPa stops with a fault (as the DEM's
    exploding overlap does for a very soft peat under the quick press)."""

    def __call__(self, condition, params, effect="none", effect_params=None, seed=0):
        from dem.diagnosis.simulators import RunFault
        if (effect_params or {}).get("peat_shear_modulus_Pa", 1e9) < 3e6:
            self.calls += 1
            raise RunFault("exploding overlap between particle 19 and particle 47")
        return super().__call__(condition, params, effect, effect_params, seed)


def test_a_faulting_grid_value_bounds_the_candidate_and_is_stored(tmp_path):
    from dem.diagnosis.simulators import RunFault
    data = make_twin("material_stiffness", 0.5, 0.0, 11, CachedSimulator(SurrogateSimulator()))
    store = tmp_path / "results"
    sim = CachedSimulator(_FaultingSimulator(), store=store)
    r = diagnose(data, sim, effects=["material_stiffness", "wall_friction"], heldout_from="grid")
    row = next(x for x in r["ranking"] if x["effect"] == "material_stiffness")
    ev = row["evidence"]
    # the softest peat level (u = 1 on its axis, 2 MPa) faulted at every perlite level; it and
    # nothing else left the grid: 3 x 4 levels remain, and the fit stays inside them
    assert len(ev["run_faults"]) == 4 and all("exploding overlap" in f["fault"] for f in ev["run_faults"])
    assert ev["grid_runs"] == 12 and ev["strongest_run_unit"] == [0.5, 1.0]
    assert row["fitted_parameters"]["peat_shear_modulus_Pa"]["value"] >= 3e6 * (1 - 1e-9)
    assert r["best_effect"] == "material_stiffness"      # the twin's value (u = 0.5) is inside the range
    # the faults are stored: a second diagnosis on the same store simulates nothing
    again = CachedSimulator(_FaultingSimulator(), store=store)
    diagnose(data, again, effects=["material_stiffness", "wall_friction"], heldout_from="grid")
    assert again.inner.calls == 0
    with pytest.raises(RunFault, match="exploding overlap"):
        again((5.0, 6.0), "xia2025", "material_stiffness",
              {"peat_shear_modulus_Pa": 2e6, "perlite_shear_modulus_Pa": 1e7}, seed=0)


def test_a_twin_the_simulator_cannot_run_is_reported_not_scored():
    from dem.diagnosis.twin import validate
    sim = CachedSimulator(_FaultingSimulator())
    v = validate(sim, effects=["material_stiffness", "wall_friction"], strengths=(1.0,), noise_levels_mm=(0.1,),
                 seeds=(1,), heldout_from="grid")
    # the strongest stiffness twin (peat 2 MPa) faults; wall friction and none are diagnosed
    assert [f["truth"] for f in v["twin_faults"]] == ["material_stiffness"]
    assert "exploding overlap" in v["twin_faults"][0]["fault"]
    assert sorted(c["truth"] for c in v["cases"]) == ["none", "wall_friction"]
    assert sum(v["confusion"]["material_stiffness"].values()) == 0
    assert v["by_noise"]["0.1"]["n"] == 2


class _FaultingWallSimulator(_CountingSimulator):
    """Every tray-wall friction but the baseline's stops with a fault."""

    def __call__(self, condition, params, effect="none", effect_params=None, seed=0):
        from dem.diagnosis.simulators import RunFault
        if effect == "wall_friction" and effect_params and min(effect_params.values()) > 0.2500001:
            raise RunFault("exploding overlap between particle 55 and particle 85")
        return super().__call__(condition, params, effect, effect_params, seed)


def test_a_candidate_whose_range_does_not_run_is_ranked_not_run():
    data = make_twin("material_stiffness", 1.0, 0.1, 11, CachedSimulator(SurrogateSimulator()))
    r = diagnose(data, CachedSimulator(_FaultingWallSimulator()), effects=["material_stiffness", "wall_friction"],
                 heldout_from="grid")
    wall = next(x for x in r["ranking"] if x["effect"] == "wall_friction")
    assert "exploding overlap" in wall["evidence"]["not_run"] and not wall["evidence"]["explains"]
    assert r["best_effect"] == "material_stiffness" and r["ranking"][0]["effect"] == "material_stiffness"
