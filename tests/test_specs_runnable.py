"""A spec the API accepts is one the worker can run: each body that used to pass ``POST /jobs``
(202) and then fail in its runner is now a 422 naming the field and what is allowed, and its
valid neighbour is still accepted and gets past the checks the runner makes before it runs
(the library's own: parameter set, coarse-graining, pressing depths, the diagnosis' data)."""
import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

import dibble_testkit as kit
from dem.experiments.fidelity import PRESETS, get_fidelity
from service import specs
from service.app import ServiceConfig, create_app

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(scope="module")
def idle(tmp_path_factory):
    """A service without workers: accepted jobs stay queued, nothing runs."""
    config = ServiceConfig(data_dir=tmp_path_factory.mktemp("idle") / "data", workers=0,
                           token=None, **kit.FAST)
    with TestClient(create_app(config)) as c:
        yield c


def refused(client, body, field):
    """The API's 422 for ``body``: its error at ``field`` (asserted to be there)."""
    r = client.post("/jobs", json=body)
    assert r.status_code == 422, r.text
    hits = [d for d in r.json()["detail"] if d["field"] == field]
    assert hits, r.json()["detail"]
    assert hits[0]["msg"].startswith(field + ":")
    return hits[0]


def accepted(client, body):
    r = client.post("/jobs", json=body)
    assert r.status_code == 202, r.text
    return r.json()["spec"]


def runs_to_the_pair_table(params, size_scale):
    """What a DEM run does with its parameter set before it steps: coarse-grain it for its
    preset and build the contact pairs (each checked against the contact law's bounds)."""
    from dem.experiments.common import scaled_parameters
    from dem.substrate import interaction_table

    _, sim_ps = scaled_parameters(params, size_scale)
    return interaction_table(sim_ps)


# -- the surface energy G: its range [0, 50] J/m2 is the material's, before coarse-graining --
@pytest.mark.parametrize("kind, extra, scale", [
    ("press", {"depth_mm": 5, "speed_mm_s": 6}, lambda f: f.press.size_scale),
    ("aor", {}, lambda f: f.aor.size_scale),
])
@pytest.mark.parametrize("fidelity", list(PRESETS))
def test_a_surface_energy_in_range_runs_at_every_preset(idle, kind, extra, scale, fidelity):
    """G = 30 was accepted and then refused by the worker at standard pressing (30 x 2.5 = 75 >
    50); the range is the unscaled G's, so every G the API accepts runs at every preset."""
    for g in (30.0, 50.0):
        params = {"factors": {"G": g}}
        accepted(idle, {"kind": kind, **extra, "params": params, "fidelity": fidelity})
        s = scale(get_fidelity(fidelity))
        table = runs_to_the_pair_table(params, s)
        assert table.get("substrate", "substrate").surface_energy == pytest.approx(g * s)


@pytest.mark.parametrize("kind", ["press", "aor", "settle", "diagnosis"])
def test_a_surface_energy_out_of_range_is_a_422_naming_g_and_its_range(idle, kind):
    extra = {"depth_mm": 5, "speed_mm_s": 6} if kind == "press" else {}
    error = refused(idle, {"kind": kind, **extra, "params": {"factors": {"G": 50.5}}}, "params")
    assert "factors.G (JKR surface energy [J/m2]) = 50.5" in error["msg"]
    assert "[0, 50]" in error["msg"]


def test_coarse_graining_keeps_the_simulated_set_of_an_in_range_set():
    """The simulated set of an in-range set is what it was (bed caches keep their keys)."""
    from dem.experiments.common import scaled_parameters
    from dem.parameter_sets import load_parameters, with_extras

    ps = with_extras("hu", wall_surface_energy_J_m2=0.4)
    orig, sim = scaled_parameters(ps, 2.5)
    assert orig is load_parameters(ps)
    assert sim.factors == {**ps.factors, "G": ps.factors["G"] * 2.5}
    assert sim.extras["wall_surface_energy_J_m2"] == pytest.approx(1.0)
    assert sim.extras["eepa_pull_off_force_N"] == pytest.approx(ps.extras["eepa_pull_off_force_N"] * 6.25)
    assert sim.defaulted_factors == ()
    assert sim.source == f"{ps.source}; surface energy x 2.5 for coarse-graining, EEPA pull-off force x 6.25"
    assert scaled_parameters(ps, 1.0) == (ps, ps)


# -- a pressing depth: within the preset's cell and no deeper than its head is tall ----------
@pytest.mark.parametrize("fidelity", list(PRESETS))
def test_every_presets_deepest_hole_is_one_its_head_can_press(fidelity):
    """run_press refuses a hole deeper than the head is tall, after the bed has settled: the
    preset's limit, which the spec checks, must not promise more (paper promised 20 mm with a
    16.8 mm head)."""
    from dem.experiments.hole_measure import DEFAULT_HEAD_ANGLE_DEG
    from dem.experiments.pressing import cone_head_triangles

    p = PRESETS[fidelity].press
    z = cone_head_triangles(DEFAULT_HEAD_ANGLE_DEG, radius_m=p.head_radius_m, n_segments=48)[..., 2]
    assert p.depth_limit_mm <= (z.max() - z.min()) * 1e3


def test_a_paper_press_deeper_than_its_head_is_a_422_and_its_deepest_hole_is_accepted(idle):
    error = refused(idle, {"kind": "press", "depth_mm": 18, "speed_mm_s": 6, "fidelity": "paper"},
                    "depth_mm")
    assert "paper (0, 16]" in error["msg"]
    accepted(idle, {"kind": "press", "depth_mm": 16, "speed_mm_s": 6, "fidelity": "paper"})
    error = refused(idle, {"kind": "press-grid", "depths_mm": [5, 18], "fidelity": "paper"},
                    "depths_mm.1")
    assert "paper (0, 16]" in error["msg"]


# -- an EEPA set: the values its law needs, in the ranges the law runs -----------------------
EEPA = {"factors": {}, "contact_model": "edinburgh_elasto_plastic_adhesion",
        "eepa_contact_plasticity_ratio": 0.5, "eepa_pull_off_force_N": -0.002}


@pytest.mark.parametrize("change, key, allowed", [
    ({"eepa_contact_plasticity_ratio": None}, "eepa_contact_plasticity_ratio", "(0, 1)"),
    ({"eepa_pull_off_force_N": None}, "eepa_pull_off_force_N", "[-100, 0]"),
    ({"eepa_contact_plasticity_ratio": 1.0}, "eepa_contact_plasticity_ratio", "(0, 1)"),
    ({"eepa_slope_exp": 5.0}, "eepa_slope_exp", "[1, 3]"),
    ({"eepa_slope_exp": 0.5}, "eepa_slope_exp", "[1, 3]"),
    ({"eepa_tensile_exp": 5.0}, "eepa_tensile_exp", "(0, 3]"),
    ({"eepa_tangential_stiff_multiplier": 20.0}, "eepa_tangential_stiff_multiplier", "(0, 10]"),
    ({"eepa_pull_off_force_N": -500.0}, "eepa_pull_off_force_N", "[-100, 0]"),
])
def test_an_eepa_set_the_law_cannot_run_is_a_422_naming_the_key_and_its_range(idle, change, key,
                                                                              allowed):
    """Each was accepted and then refused where the EEPA pair is built (the law's bounds, or
    'the EEPA law needs ...')."""
    params = {k: v for k, v in {**EEPA, **change}.items() if v is not None}
    error = refused(idle, {"kind": "aor", "params": params}, "params")
    assert key in error["msg"] and allowed in error["msg"], error["msg"]


@pytest.mark.parametrize("change", [{}, {"eepa_contact_plasticity_ratio": 0.99},
                                    {"eepa_slope_exp": 3.0, "eepa_tensile_exp": 3.0},
                                    {"eepa_tangential_stiff_multiplier": 10.0},
                                    {"eepa_pull_off_force_N": -100.0}])
def test_an_eepa_set_at_the_edge_of_its_ranges_is_accepted_and_runs_at_every_preset(idle, change):
    params = {**EEPA, **change}
    accepted(idle, {"kind": "aor", "params": params})
    for fid in PRESETS.values():
        for s in (fid.aor.size_scale, fid.press.size_scale):
            assert runs_to_the_pair_table(params, s).get("substrate", "substrate").normal_model == "eepa"
    accepted(idle, {"kind": "aor", "params": "hu"})


def test_the_eepa_keys_a_set_needs_are_the_ones_the_law_reads():
    from dem import parameter_sets, substrate

    assert parameter_sets.EEPA_REQUIRED == substrate.EEPA_REQUIRED
    assert parameter_sets.EEPA_MODEL == substrate.EEPA_MODEL


# -- a parameter set of a contact model the DEM lacks (cui: hertz_mindlin_bonding) ----------
BONDED = {"factors": {}, "contact_model": "hertz_mindlin_bonding"}
DEM_KINDS = [("aor", {}), ("press", {"depth_mm": 5, "speed_mm_s": 6}), ("press-grid", {}),
             ("settle", {}), ("diagnosis", {}), ("diagnosis", {"simulator": "dem"})]


@pytest.mark.parametrize("kind, extra", DEM_KINDS)
@pytest.mark.parametrize("params", ["cui", BONDED], ids=["cui", "bonding-object"])
def test_a_set_the_dem_cannot_run_is_a_422_at_params_for_every_dem_kind(idle, kind, extra, params):
    """The runners refuse it (require_supported, 'refusing to run a substitute'); the API
    accepted it."""
    from dem.parameter_sets import UnsupportedContactModelError, load_parameters

    with pytest.raises(UnsupportedContactModelError):
        load_parameters(params).require_supported()
    error = refused(idle, {"kind": kind, **extra, "params": params}, "params")
    assert error["type"] == "run_limit"
    assert "'hertz_mindlin_bonding', which the engine does not implement" in error["msg"]
    assert "hertz_mindlin_jkr or edinburgh_elasto_plastic_adhesion: hu, wang, xia2025" in error["msg"]
    for neighbour in ("wang", "hu", {**BONDED, "contact_model": "hertz_mindlin_jkr"}):
        accepted(idle, {"kind": kind, **extra, "params": neighbour})


def test_the_surrogate_diagnosis_takes_a_set_the_dem_cannot_run(idle):
    assert accepted(idle, {"kind": "diagnosis", "simulator": "surrogate", "params": "cui"})["params"] == "cui"


def test_the_schema_of_a_dem_kinds_params_lists_only_what_the_dem_runs():
    from dem.parameter_sets import SUPPORTED_CONTACT_MODELS

    for model in (specs.AorSpec, specs.PressSpec, specs.PressGridSpec, specs.SettleSpec):
        name, obj = model.model_json_schema()["properties"]["params"]["anyOf"]
        assert set(name["enum"]) == {"xia2025", "wang", "hu"}
        assert set(obj["properties"]["contact_model"]["enum"]) == SUPPORTED_CONTACT_MODELS
    schema = specs.DiagnosisSpec.model_json_schema()
    name, _ = schema["properties"]["params"]["anyOf"]   # the surrogate takes every set
    assert "cui" in name["enum"]
    surrogate, dem = schema["allOf"][0]["anyOf"]
    assert surrogate == {"properties": {"simulator": {"const": "surrogate"}}, "required": ["simulator"]}
    assert "cui" not in dem["properties"]["params"]["anyOf"][0]["enum"]


def test_every_extreme_of_the_parameter_tables_builds_its_pairs_at_every_preset():
    """The ranges of a parameter set (FACTOR_INFO, EXTRA_KEYS) are ones the run's pairs take,
    at both ends and at every coarse-graining a preset applies: the table the spec checks
    sets with is the one the worker's run builds (a wall Young's modulus of 5e-324 Pa was
    accepted, and its wall's shear modulus underflowed to 0)."""
    import math

    from dem.parameter_sets import EXTRA_KEYS, FACTOR_INFO, NAMED_EXTRAS

    def ends(lo, hi, lo_inclusive, hi_inclusive):
        low = lo if lo_inclusive else (5e-324 if lo == 0 else -1.7e308 if lo == -math.inf
                                       else math.nextafter(lo, math.inf))
        high = hi if hi_inclusive else 1.7e308 if hi == math.inf else math.nextafter(hi, -math.inf)
        return low, high

    scales = sorted({1.0} | {f.aor.size_scale for f in PRESETS.values()}
                    | {f.press.size_scale for f in PRESETS.values()})
    sets = [{"factors": {k: v}} for k, (_, lo, hi, inc) in FACTOR_INFO.items()
            for v in ends(lo, hi, inc, True)]
    sets += [{**base, key: v} for key, (_, _, lo, hi, li, hi_i) in EXTRA_KEYS.items()
             if key not in NAMED_EXTRAS for v in ends(lo, hi, li, hi_i)
             for base in ({"factors": {}}, EEPA)]
    for params in sets:
        for s in scales:
            runs_to_the_pair_table(params, s)


def test_a_wall_too_soft_to_have_a_shear_modulus_is_a_422_and_one_pascal_is_accepted(idle):
    error = refused(idle, {"kind": "settle", "params": {"factors": {}, "wall_youngs_modulus_Pa": 5e-324}},
                    "params")
    assert "wall_youngs_modulus_Pa" in error["msg"] and "[1, 1e+13]" in error["msg"]
    accepted(idle, {"kind": "settle", "params": {"factors": {}, "wall_youngs_modulus_Pa": 1.0}})


# -- the diagnosis: data it can fit, depths its DEM preset presses, effects it knows ----------
ROWS = [{"depth_mm": d, "speed_mm_s": v, "ZE_mm": 0.8 * d} for d in (3.0, 5.0) for v in (4.0, 8.0)]


def diagnosis_checks(body, tmp_path):
    """What the diagnosis runner checks before its first run, the library's own calls, of the
    validated spec: the data's folds and observations, the DEM's conditions, effects and
    parameter set."""
    from dem.diagnosis.commands import _check_dem
    from dem.diagnosis.data import from_rows, reference_measured
    from dem.diagnosis.diagnose import _folds, build_observations
    from dem.diagnosis.simulators import make_simulator, wrap_simulator

    s = specs.parse_spec(body)
    data = reference_measured() if s.measured == "reference" else \
        from_rows([row.model_dump() for row in s.measured])
    holdout = None if s.holdout_depth_mm is None else [("depth", s.holdout_depth_mm)]
    assert _folds(data, holdout) and len(build_observations(data)) >= 3
    kw = {"work_dir": tmp_path} if s.simulator == "dem" else {}
    sim = wrap_simulator(make_simulator(s.simulator, s.fidelity, **kw), s.pool_speeds_mm_s, s.beds)
    _check_dem(sim, s.effects, s.params, data.keys())
    if s.simulator == "dem":
        runs_to_the_pair_table(s.params, get_fidelity(s.fidelity).press.size_scale)


class NoDemRun(Exception):
    """A DEM pressing run got past its checks and was about to rain its bed (the test stops it)."""


def runner_refusal(body, tmp_path, monkeypatch):
    """The error the diagnosis runner raises for ``body`` taken as it is, unvalidated, as the
    API used to queue it; a DEM run that gets past its checks is stopped (``NoDemRun``)."""
    import types

    from dem.experiments import pressing
    from dem.specs import DiagnosisSpec, MeasuredPoint
    from worker.runners import diagnosis

    def no_dem_run(*args, **kwargs):
        raise NoDemRun()

    # a DEM press runs its checks (depth, parameter set, options), then rains its bed: stopped
    monkeypatch.setattr(pressing, "settled_bed", no_dem_run)
    # the runner reads the spec as it is, not through the model that now refuses it
    monkeypatch.setattr(diagnosis, "DiagnosisSpec", types.SimpleNamespace(model_validate=lambda s: s))
    fields = {**DiagnosisSpec().model_dump(), **body}
    if fields["measured"] != "reference":
        fields["measured"] = [MeasuredPoint(**row) for row in fields["measured"]]
    with pytest.raises(Exception) as info:
        diagnosis.run_diagnosis_job(DiagnosisSpec.model_construct(**fields), tmp_path,
                                    lambda *a: None, lambda: False)
    assert not isinstance(info.value, ValidationError)
    assert not isinstance(info.value, NoDemRun)
    return info.value


# the data cases on the surrogate (whose runs take seconds): the diagnosis refuses them on any
# simulator, the DEM's only after its baseline runs
@pytest.mark.parametrize("body, field, allowed, library", [
    ({"fidelity": "quick"}, "measured", "the reference data press to 5, 10, 15 mm: depth_mm = 10.0 "
     "is outside the allowed range (0, 5] mm for fidelity quick", "depth_mm = 10.0 is outside"),
    ({"fidelity": "quick", "measured": ROWS[:3] + [{**ROWS[0], "depth_mm": 7.5}]}, "measured.3.depth_mm",
     "depth_mm = 7.5 is outside the allowed range (0, 5] mm for fidelity quick", "depth_mm = 7.5"),
    ({"measured": ROWS[:3] + [{**ROWS[0], "depth_mm": 18.0}]}, "measured.3.depth_mm",
     "(0, 16] mm for fidelity standard", "depth_mm = 18.0"),
    ({"simulator": "surrogate", "measured": [ROWS[0], ROWS[2]]}, "measured", "3 to 1000 rows",
     "fewer than three observations"),
    ({"simulator": "surrogate", "measured": ROWS[:2] + [{**ROWS[0], "speed_mm_s": 6.0}]}, "measured",
     "rows at two or more depths", "needs at least two pressing depths"),
    ({"simulator": "surrogate", "holdout_depth_mm": 7.0}, "holdout_depth_mm", "one of 5, 10, 15 mm",
     "holdout depth=7: no measured condition"),
    ({"simulator": "surrogate", "measured": ROWS, "holdout_depth_mm": 10.0}, "holdout_depth_mm",
     "one of 3, 5 mm", "holdout depth=10: no measured condition"),
    ({"effects": ["wall_friction", "gravity_waves"]}, "effects.1",
     "unknown effect 'gravity_waves'; known: ", "unknown effect 'gravity_waves'"),
    ({"params": "cui"}, "params", "'hertz_mindlin_bonding', which the engine does not implement",
     "'hertz_mindlin_bonding', which the engine does not implement"),
])
def test_a_diagnosis_the_runner_refuses_is_a_422_naming_the_field(idle, tmp_path, monkeypatch, body,
                                                                  field, allowed, library):
    body = {"kind": "diagnosis", **body}
    assert library in str(runner_refusal(body, tmp_path, monkeypatch))
    error = refused(idle, body, field)
    assert allowed in error["msg"], error["msg"]


@pytest.mark.parametrize("body", [
    {}, {"simulator": "surrogate", "fidelity": "quick"}, {"fidelity": "paper", "holdout_depth_mm": 15.0},
    {"fidelity": "quick", "measured": ROWS}, {"fidelity": "quick", "measured": ROWS, "holdout_depth_mm": 5.0},
    {"measured": ROWS[:2] + [{**ROWS[0], "depth_mm": 16.0}]},
    {"measured": ROWS[:3], "pool_speeds_mm_s": 6.0, "beds": 2},
    {"effects": ["wall_friction", "none"], "holdout_depth_mm": 10.0},
    {"simulator": "surrogate", "measured": [{**r, "depth_mm": 4 * r["depth_mm"]} for r in ROWS]},
])
def test_a_diagnosis_next_to_a_refused_one_is_accepted_and_passes_the_runners_checks(idle, tmp_path,
                                                                                       body):
    body = {"kind": "diagnosis", **body}
    accepted(idle, body)
    diagnosis_checks(body, tmp_path)


def test_the_diagnosis_schema_states_the_depths_each_preset_presses_and_the_effects():
    from dem.diagnosis.effects import effect_names

    schema = specs.DiagnosisSpec.model_json_schema()
    props = schema["properties"]
    rows = props["measured"]["anyOf"][1]
    assert (rows["minItems"], rows["maxItems"]) == (3, 1000)
    assert props["effects"]["anyOf"][0]["items"]["enum"] == effect_names()
    by_simulator, by_data = schema["allOf"]
    _, dem = by_simulator["anyOf"]
    branches = {b["properties"]["fidelity"]["const"]: b for b in dem["anyOf"]}
    for name, fid in PRESETS.items():
        measured = branches[name]["properties"]["measured"]
        row_schema = measured["anyOf"][1] if "anyOf" in measured else measured
        assert row_schema["items"]["properties"]["depth_mm"]["maximum"] == fid.press.depth_limit_mm
    assert branches["quick"]["required"] == ["fidelity", "measured"]   # the reference is 15 mm deep
    assert "required" not in branches["standard"]
    reference = by_data["anyOf"][1]["properties"]
    assert reference["holdout_depth_mm"]["anyOf"][1]["enum"] == [5.0, 10.0, 15.0]


# -- a calibration budget: at least the runs of the stages a campaign cannot go without -------
@pytest.mark.parametrize("fidelity, least", [("quick", 34), ("standard", 74), ("paper", 74)])
def test_a_run_budget_below_what_the_campaign_needs_is_a_422_naming_max_runs(idle, fidelity, least):
    from dem.specs import ALLOWED, fewest_campaign_runs

    assert fewest_campaign_runs(fidelity) == least
    assert "(quick 34, standard and paper 74)" in ALLOWED["max_runs"]
    body = {"kind": "calibration", "fidelity": fidelity, "response": "synthetic"}
    error = refused(idle, {**body, "max_runs": least - 1}, "max_runs")
    assert error["type"] == "run_limit"
    assert f"allowed: null or an integer in [{least}, 10000]" in error["msg"], error["msg"]
    assert accepted(idle, {**body, "max_runs": least})["max_runs"] == least


def test_the_budget_the_spec_checks_is_the_runners_campaign_and_one_run_short_fails_it(tmp_path,
                                                                                       monkeypatch):
    """The bound is the worker's: its campaign configuration, and its campaign stops one run
    short of it (the synthetic response: no DEM)."""
    import types

    from dem.calibration.campaign_config import required_runs
    from dem.calibration.campaign_stages import BudgetExceeded
    from dem.specs import CalibrationSpec, _campaign_config
    from worker.runners import calibration

    for fidelity in PRESETS:
        spec = {"kind": "calibration", "fidelity": fidelity, "response": "synthetic"}
        config = calibration.job_config(spec, "synthetic")
        assert required_runs(config) == required_runs(_campaign_config(fidelity))
    # the runner reads the spec as it is, not through the model that now refuses it
    monkeypatch.setattr(calibration, "CalibrationSpec", types.SimpleNamespace(model_validate=lambda s: s))
    short = CalibrationSpec.model_construct(**{**CalibrationSpec().model_dump(), "fidelity": "quick",
                                               "response": "synthetic", "max_runs": 33})
    with pytest.raises(BudgetExceeded, match="max_runs=33"):
        calibration.run_calibration_job(short, tmp_path / "job", lambda *a: None, lambda: False)
