"""Named parameter sets and parameter files (Xia et al. 2025, Agronomy 15(4):971)."""

import csv
import json
from pathlib import Path

import pytest

from dem.parameter_sets import (
    FACTORS,
    ParameterSet,
    ParameterSetError,
    UnsupportedContactModelError,
    get_parameter_set,
    list_parameter_sets,
    load_parameters,
)

XIA = {"A": 0.62, "B": 0.0349, "C": 0.5448, "D": 0.25, "E": 0.0233, "F": 0.16, "G": 0.4279}
SHARED_CSV = Path(__file__).resolve().parents[1] / ".." / "shared" / "reference"


def test_xia2025_values_and_model():
    p = load_parameters("xia2025")
    assert p.factors == XIA
    assert p.contact_model == "hertz_mindlin_jkr"
    assert p.defaulted_factors == ()
    assert p.require_supported() is p
    assert p.extras["shear_modulus_Pa"] == 1e7
    assert p.extras["poisson_ratio"] == 0.4
    assert p.extras["density_kg_m3"] == 632.0


def test_listing_contains_all_sets():
    names = [s["name"] for s in list_parameter_sets()]
    assert names[0] == "xia2025"
    assert set(names) == {"xia2025", "wang", "cui", "hu"}
    json.dumps(list_parameter_sets())  # serialisable


def _csv_rows(path):
    with open(path, newline="") as fh:
        return {r["name"]: r for r in csv.DictReader(fh)}


def test_prior_sets_follow_csv_and_take_xia_for_the_rest():
    rows = _csv_rows(Path(__file__).resolve().parents[1] / "dem" / "data" /
                     "prior_parameter_sets.csv")
    for name in ("wang", "cui", "hu"):
        p = get_parameter_set(name)
        r = rows[name]
        assert p.contact_model == r["contact_model"]
        assert p.factors["A"] == float(r["pp_static_friction"])
        assert p.factors["B"] == float(r["pp_rolling_friction"])
        assert p.factors["C"] == float(r["pp_restitution"])
        for k in ("D", "E", "F"):
            assert p.factors[k] == XIA[k]
            assert k in p.defaulted_factors
        assert "xia2025" in p.source
    assert get_parameter_set("wang").factors["G"] == 2.325
    assert "G" in get_parameter_set("cui").defaulted_factors
    assert get_parameter_set("cui").extras["critical_normal_stress_Pa"] == 30000.0
    assert get_parameter_set("hu").extras["eepa_pull_off_force_N"] == -0.002
    # the CSV's own xia2025 row agrees with the built-in set
    x = rows["xia2025"]
    assert float(x["pp_rolling_friction"]) == XIA["B"]
    assert float(x["jkr_surface_energy_J_m2"]) == XIA["G"]


@pytest.mark.skipif(not SHARED_CSV.is_dir(), reason="shared reference folder not present")
def test_shipped_csv_copies_match_shared_reference():
    pkg = Path(__file__).resolve().parents[1] / "dem" / "data"
    for name in ("prior_parameter_sets.csv", "pressing_measured.csv",
                 "pressing_measured_ranges.csv"):
        assert (pkg / name).read_text() == (SHARED_CSV / name).read_text()


@pytest.mark.parametrize("name,model", [("cui", "hertz_mindlin_bonding")])
def test_unsupported_models_refuse_to_run(name, model):
    p = load_parameters(name)
    assert not p.supported
    with pytest.raises(UnsupportedContactModelError, match=model):
        p.require_supported()
    get_parameter_set("wang").require_supported()


def test_unknown_name_lists_known():
    with pytest.raises(ParameterSetError) as e:
        load_parameters("xia2024")
    msg = str(e.value)
    assert "xia2024" in msg and "xia2025" in msg and "wang" in msg and "\n" not in msg


def test_json_file_missing_factors_take_xia(tmp_path):
    f = tmp_path / "mine.json"
    f.write_text(json.dumps({"factors": {"G": 1.2, "B": 0.05}, "poisson_ratio": 0.3,
                             "rolling_model": "epsd", "rolling_damping": 0.25}))
    p = load_parameters(f)
    assert p.name == "mine"
    assert p.factors["G"] == 1.2 and p.factors["B"] == 0.05
    assert {k: p.factors[k] for k in "ACDEF"} == {k: XIA[k] for k in "ACDEF"}
    assert p.defaulted_factors == ("A", "C", "D", "E", "F")
    assert p.extras["poisson_ratio"] == 0.3
    assert p.extras["rolling_model"] == "epsd"
    assert p.extras["rolling_damping"] == 0.25
    assert "rolling_damping" not in load_parameters("xia2025").extras
    assert p.extras["density_kg_m3"] == 632.0
    assert load_parameters(str(f)).factors == p.factors


def test_to_json_round_trip(tmp_path):
    for name in ("xia2025", "wang", "hu"):
        p = get_parameter_set(name)
        f = tmp_path / f"{name}.json"
        f.write_text(p.to_json(indent=2))
        q = load_parameters(f)
        assert q.factors == p.factors and q.extras == p.extras
        assert q.contact_model == p.contact_model and q.name == p.name
        assert q.defaulted_factors == p.defaulted_factors
    assert isinstance(p, ParameterSet) and hash(p) == hash(q)


@pytest.mark.parametrize("factors,field,rng", [
    ({"C": 0.0}, "factors.C", "(0, 1]"),
    ({"C": 1.01}, "factors.C", "(0, 1]"),
    ({"F": -0.1}, "factors.F", "(0, 1]"),
    ({"A": -0.1}, "factors.A", "[0, 2]"),
    ({"D": 2.5}, "factors.D", "[0, 2]"),
    ({"B": 1.5}, "factors.B", "[0, 1]"),
    ({"E": -0.01}, "factors.E", "[0, 1]"),
    ({"G": -1.0}, "factors.G", "[0, 50]"),
    ({"G": 51.0}, "factors.G", "[0, 50]"),
])
def test_factor_range_errors(factors, field, rng):
    with pytest.raises(ParameterSetError) as e:
        load_parameters({"factors": factors})
    msg = str(e.value)
    assert field in msg and rng in msg and "\n" not in msg


def test_boundary_values_accepted():
    p = load_parameters({"factors": {"C": 1.0, "A": 0.0, "B": 1.0, "G": 0.0, "D": 2.0}})
    assert p.factors["C"] == 1.0 and p.factors["G"] == 0.0


@pytest.mark.parametrize("data,needle", [
    ({"factors": {"H": 1.0}}, "unknown factor 'H'"),
    ({"factors": {"A": "high"}}, "must be a number"),
    ({"factors": {"A": True}}, "must be a number"),
    ({"factors": {}, "restitution": 0.5}, "allowed keys"),
    ({"factors": {}, "poisson_ratio": 0.5}, "poisson_ratio"),
    ({"factors": {}, "shear_modulus_Pa": 0}, "shear_modulus_Pa"),
    ({"factors": {}, "density_kg_m3": -1}, "density_kg_m3"),
    ({"factors": {}, "wall_youngs_modulus_Pa": -5}, "wall_youngs_modulus_Pa"),
    ({"factors": {}, "rolling_model": "viscous"}, "cdt, epsd"),
    ({"factors": {}, "rolling_damping": -0.1}, "rolling_damping"),
    ({"factors": {}, "contact_model": "hooke"}, "hertz_mindlin_jkr"),
    ({"A": 0.5}, "not a parameter set"),
])
def test_structure_errors(data, needle):
    with pytest.raises(ParameterSetError) as e:
        load_parameters(data)
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_unknown_key_lists_allowed_keys():
    with pytest.raises(ParameterSetError) as e:
        load_parameters({"factors": {}, "bogus": 1})
    for key in ("factors", "shear_modulus_Pa", "poisson_ratio", "rolling_model"):
        assert key in str(e.value)


def test_files_that_are_not_parameter_sets(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ParameterSetError, match="not a parameter set"):
        load_parameters(bad)
    arr = tmp_path / "list.json"
    arr.write_text("[1, 2, 3]")
    with pytest.raises(ParameterSetError, match="not a parameter set"):
        load_parameters(arr)
    binary = tmp_path / "blob.json"
    binary.write_bytes(b"\xff\xfe\x00\x01")
    with pytest.raises(ParameterSetError, match="not a parameter set"):
        load_parameters(binary)
    with pytest.raises(ParameterSetError, match="no such file"):
        load_parameters(tmp_path / "missing.json")


def test_all_factor_letters_present_everywhere():
    for s in list_parameter_sets():
        assert tuple(s["factors"]) == FACTORS
