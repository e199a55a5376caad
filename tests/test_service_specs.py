"""Job specs: the contract shared by API, CLI and workers."""
import pytest
from pydantic import ValidationError

from service import specs
from service.cli import build_parser


def errors_of(body):
    with pytest.raises(ValidationError) as info:
        specs.parse_spec(body)
    return specs.describe_errors(info.value)


@pytest.fixture(autouse=True)
def known_sets(monkeypatch):
    """Pin the known set names so the tests do not depend on dem's list."""
    import dem.specs
    monkeypatch.setattr(dem.specs, "known_parameter_set_names", lambda: {"xia2025", "wang"})


def test_press_example_round_trips():
    body = {"kind": "press", "depth_mm": 5, "speed_mm_s": 6, "params": "xia2025",
            "fidelity": "quick", "seed": 0}
    spec = specs.parse_spec(body)
    assert isinstance(spec, specs.PressSpec)
    assert spec.model_dump(mode="json") == {**body, "depth_mm": 5.0, "speed_mm_s": 6.0}


@pytest.mark.parametrize("kind", ["aor", "press-grid", "calibration", "diagnosis", "settle"])
def test_every_kind_has_usable_defaults(kind):
    spec = specs.parse_spec({"kind": kind}).model_dump()
    assert spec["kind"] == kind and spec["seed"] == 0


@pytest.mark.parametrize("body, field, allowed", [
    ({"kind": "press", "depth_mm": 0, "speed_mm_s": 6}, "depth_mm", "(0, 16] mm"),
    ({"kind": "press", "depth_mm": 40, "speed_mm_s": 6}, "depth_mm", "standard (0, 16]"),
    ({"kind": "press", "depth_mm": "deep", "speed_mm_s": 6}, "depth_mm", "(0, 16] mm"),
    ({"kind": "press", "depth_mm": float("nan"), "speed_mm_s": 6}, "depth_mm", "(0, 16] mm"),
    ({"kind": "press", "depth_mm": 5, "speed_mm_s": 0}, "speed_mm_s", "(0, 100] mm/s"),
    ({"kind": "press", "depth_mm": 5, "speed_mm_s": 101}, "speed_mm_s", "(0, 100] mm/s"),
    ({"kind": "press", "speed_mm_s": 6}, "depth_mm", "(0, 16] mm"),
    ({"kind": "aor", "fidelity": "fast"}, "fidelity", "quick, standard, paper"),
    ({"kind": "aor", "seed": -1}, "seed", "[0, 4294967295]"),
    ({"kind": "aor", "params": "nope"}, "params", "parameter-set"),
    ({"kind": "aor", "params": 3}, "params", "parameter-set"),
    ({"kind": "aor", "params": {"factors": {"C": 1.5}}}, "params", "parameter-set"),
    ({"kind": "aor", "params": {"factors": {"Z": 1}}}, "params", "parameter-set"),
    ({"kind": "settle", "n_particles": 5}, "n_particles", "[10, 200000]"),
    ({"kind": "settle", "n_particles": 300_000}, "n_particles", "[10, 200000]"),
    ({"kind": "settle", "sim_time_s": 0}, "sim_time_s", "(0, 2] s"),
    ({"kind": "settle", "sim_time_s": 2.5}, "sim_time_s", "(0, 2] s"),
    ({"kind": "press-grid", "depths_mm": [5, 50]}, "depths_mm.1", "(0, 16] mm"),
    ({"kind": "calibration", "target": 95}, "target", "(0, 90) deg"),
    ({"kind": "calibration", "max_runs": 0}, "max_runs", "[1, 10000]"),
    ({"kind": "calibration", "max_refinements": 21}, "max_refinements", "[0, 20]"),
    ({"kind": "calibration", "max_attempts": 0}, "max_attempts", "[1, 10]"),
    ({"kind": "calibration", "response": "magic"}, "response", "aor"),
    ({"kind": "calibration", "steepest_patience": -1}, "steepest_patience", "[0, 20]"),
    ({"kind": "diagnosis", "simulator": "fem"}, "simulator", "dem or surrogate"),
    ({"kind": "diagnosis", "beds": 0}, "beds", "1 to 16"),
    ({"kind": "diagnosis", "null_beds": 33}, "null_beds", "0 to 32"),
    ({"kind": "diagnosis", "pool_speeds_mm_s": 0}, "pool_speeds_mm_s", "(0, 100] mm/s"),
    ({"kind": "diagnosis", "heldout_from": "fit"}, "heldout_from", "runs or grid"),
    ({"kind": "warp"}, "kind", "press-grid"),
    ({"depth_mm": 5}, "kind", "aor"),
    ({"kind": "aor", "colour": "red"}, "colour", None),
])
def test_invalid_field_is_named_with_its_range(body, field, allowed):
    errors = errors_of(body)
    hit = [e for e in errors if e["field"] == field]
    assert hit, errors
    assert hit[0]["msg"].startswith(field + ":")
    if allowed is not None:
        assert allowed in hit[0]["msg"]


@pytest.mark.parametrize("fidelity, deepest", [("quick", 5), ("standard", 16), ("paper", 16)])
def test_a_press_deeper_than_its_presets_cell_is_refused_with_the_librarys_message(fidelity, deepest):
    from dem.experiments.fidelity import PRESETS
    from dem.experiments.pressing import validate_press_input
    assert PRESETS[fidelity].press.depth_limit_mm == deepest
    specs.parse_spec({"kind": "press", "depth_mm": deepest, "speed_mm_s": 6, "fidelity": fidelity})
    body = {"kind": "press", "depth_mm": deepest + 0.5, "speed_mm_s": 6, "fidelity": fidelity}
    errors = errors_of(body)
    with pytest.raises(ValueError) as library:
        validate_press_input(deepest + 0.5, 6, PRESETS[fidelity])
    from dem.specs import DEEPEST_HOLE_MM
    if deepest + 0.5 <= DEEPEST_HOLE_MM:   # within the bound of every preset
        (error,) = errors
        assert error["type"] == "preset_limit"
        assert error["msg"] == f"depth_mm: {library.value}"
        assert f"(0, {deepest:g}] mm for fidelity {fidelity}" in error["msg"]
    else:   # deeper than any preset presses: refused by the field's own bound
        (error,) = errors
        assert error["field"] == "depth_mm" and f"{fidelity} (0, {deepest:g}]" in error["msg"]


def test_a_10_mm_press_at_quick_is_refused_naming_depth_mm_and_quicks_range():
    (error,) = errors_of({"kind": "press", "depth_mm": 10, "speed_mm_s": 6, "fidelity": "quick"})
    assert error["field"] == "depth_mm" and error["loc"] == ["depth_mm"]
    assert "(0, 5] mm for fidelity quick" in error["msg"]


def test_press_grid_depths_are_checked_against_the_preset_each_at_its_index():
    errors = errors_of({"kind": "press-grid", "fidelity": "quick", "depths_mm": [5, 10, 4, 15]})
    assert [e["field"] for e in errors] == ["depths_mm.1", "depths_mm.3"]
    assert all("(0, 5] mm for fidelity quick" in e["msg"] for e in errors)
    # the default grid (5, 10, 15 mm) is the paper's: standard presses it, quick's cell cannot
    assert specs.parse_spec({"kind": "press-grid"}).depths_mm == [5.0, 10.0, 15.0]
    assert [e["field"] for e in errors_of({"kind": "press-grid", "fidelity": "quick"})] == \
        ["depths_mm.1", "depths_mm.2"]


def test_unknown_set_names_the_known_ones():
    (error,) = errors_of({"kind": "aor", "params": "nope"})
    assert "unknown parameter set 'nope'" in error["msg"] and "xia2025" in error["msg"]


def test_parameter_object_accepted_and_kept():
    params = {"factors": {"A": 0.62, "G": 0.4279}, "name": "mine", "rolling_model": "cdt"}
    spec = specs.parse_spec({"kind": "aor", "params": params})
    assert spec.params == params


@pytest.mark.parametrize("params", [
    {"factors": {"A": float("inf")}},
    {"factors": "all"},
    {"factors": {}, "deep": {"a": {"b": {"c": {"d": {"e": 1}}}}}},
    {"factors": {}, "bad key!": 1},
])
def test_parameter_object_must_be_plain_bounded_json(params):
    (error,) = errors_of({"kind": "aor", "params": params})
    assert error["field"] == "params"


def test_non_object_body_is_rejected():
    assert errors_of([1, 2])[0]["field"] == "body"


def test_submit_options_are_generated_from_the_specs():
    args = build_parser().parse_args(
        ["submit", "press", "--depth-mm", "5", "--speed-mm-s", "4", "--fidelity", "quick"])
    assert args.kind == "press"
    assert (args.depth_mm, args.speed_mm_s, args.fidelity) == (5.0, 4.0, "quick")
    assert not hasattr(args, "seed")  # omitted options keep the spec default
    args = build_parser().parse_args(["submit", "calibrate", "--target", "33"])
    assert args.kind == "calibration" and args.target == 33.0
    args = build_parser().parse_args(["submit", "press-grid", "--depths-mm", "5", "10"])
    assert args.depths_mm == [5.0, 10.0]


def test_calibration_budget_fields_reach_the_campaign_config():
    from worker.runners.calibration import job_config
    spec = specs.parse_spec({"kind": "calibration", "fidelity": "quick", "response": "synthetic",
                             "max_runs": 40, "max_refinements": 2}).model_dump()
    config = job_config(spec, spec["response"])
    assert (config.max_runs, config.max_refinements, config.response_name) == (40, 2, "synthetic")
    default = specs.parse_spec({"kind": "calibration"}).model_dump()
    assert default["response"] == "aor" and default["max_runs"] is None


def _numeric(info):
    from dem.specs import field_kind  # the CLI's reading of a field's type
    kind, detail = field_kind(info.annotation)
    return kind in ("int", "float") or (kind == "list" and detail in (int, float))


NUMERIC = [(model, name) for model in specs.BUILTIN_SPECS
           for name, info in model.model_fields.items() if _numeric(info)]
REQUIRED = {"press": {"depth_mm": 10, "speed_mm_s": 6}}


def test_every_numeric_field_is_covered():
    names = {name for _, name in NUMERIC}
    assert {"seed", "depth_mm", "speed_mm_s", "depths_mm", "target", "max_runs", "beds",
            "holdout_depth_mm", "n_particles", "sim_time_s"} <= names


@pytest.mark.parametrize("model, name", NUMERIC, ids=lambda v: getattr(v, "__name__", v))
@pytest.mark.parametrize("value", [True, False, "5", "1e1"])
def test_numeric_fields_refuse_booleans_and_numeric_strings(model, name, value):
    kind = model.model_fields["kind"].default
    body = {"kind": kind, **REQUIRED.get(kind, {}),
            name: [value] if name in ("depths_mm", "speeds_mm_s") else value}
    fields = [e["field"] for e in errors_of(body)]
    assert any(f == name or f.startswith(name + ".") for f in fields), fields


def test_measured_rows_are_strict_too():
    row = {"depth_mm": 5, "speed_mm_s": 4, "ZE_mm": 2.4}
    others = [{**row, "speed_mm_s": 8}, {**row, "depth_mm": 10}]
    assert specs.parse_spec({"kind": "diagnosis", "measured": [row, *others]}).measured[0].ZE_mm == 2.4
    for bad in (True, "2.4"):
        fields = [e["field"] for e in errors_of({"kind": "diagnosis",
                                                 "measured": [{**row, "ZE_mm": bad}, *others]})]
        assert "measured.0.ZE_mm" in fields, fields


def test_factor_ranges_are_the_librarys_one_table():
    from dem.parameter_sets import FACTOR_INFO
    schema = specs.params_json_schema()["anyOf"][1]["properties"]["factors"]["properties"]
    assert set(schema) == set(FACTOR_INFO)
    for name, (_meaning, lo, hi, lo_inclusive) in FACTOR_INFO.items():
        assert schema[name]["maximum"] == hi
        assert schema[name]["minimum" if lo_inclusive else "exclusiveMinimum"] == lo
        specs.parse_spec({"kind": "aor", "params": {"factors": {name: hi}}})
        (error,) = errors_of({"kind": "aor", "params": {"factors": {name: hi * 1.5}}})
        assert error["field"] == "params" and f"factors.{name}" in error["msg"]
        assert f"{'[' if lo_inclusive else '('}{lo:g}, {hi:g}]" in error["msg"], error["msg"]


def test_the_schema_states_each_presets_deepest_hole():
    from dem.experiments.fidelity import PRESETS
    for model, field in ((specs.PressSpec, "depth_mm"), (specs.PressGridSpec, "depths_mm")):
        branches = {b["properties"]["fidelity"]["const"]: b for b in model.model_json_schema()["anyOf"]}
        assert set(branches) == set(PRESETS)
        for name, branch in branches.items():
            bound = branch["properties"][field]
            bound = bound["items"] if field == "depths_mm" else bound
            assert bound["maximum"] == PRESETS[name].press.depth_limit_mm
        assert "required" not in branches["standard"]  # the default: a body may leave it out
        assert branches["quick"]["required"] == (["fidelity", "depths_mm"] if field == "depths_mm"
                                                 else ["fidelity"])  # quick cannot press 10, 15
