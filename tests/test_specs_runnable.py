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
    surrogate, dem = schema["anyOf"]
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
