"""The real-data DEM diagnosis at `standard`, recomputed from the presses kept in docs/stored.

Nothing is simulated: the simulator refuses to run, so every profile comes from the stored
records (keyed by fidelity, parameters, effect values, condition, seed, bed recipe and hole
measurement).  This is the result README and docs/diagnosis.md state, reproduced by the code of this checkout.  The presses were made
with LIGGGHTS' CDT rolling friction and the Thornton–Yin JKR form (the engine's law before the
sub-models were chosen by name; their keys name it since ``scripts/migrate_store_law.py``), so
the set is xia2025 with those forms.
"""
from pathlib import Path

import pytest

from dem.diagnosis.data import reference_measured
from dem.diagnosis.diagnose import diagnose
from dem.contact.law import LIGGGHTS_FORMS
from dem.diagnosis.simulators import CachedSimulator, DemSimulator, wrap_simulator
from dem.parameter_sets import with_extras

#: the set the stored presses ran
XIA2025_STORED = with_extras("xia2025", **LIGGGHTS_FORMS)
STORE = Path(__file__).resolve().parents[1] / "docs" / "stored" / "diagnosis_real_standard" / "results"


class _StoreOnly(DemSimulator):
    """The DEM simulator's identity (name, fidelity, model version) without its runs."""

    def __call__(self, *args, **kwargs):
        raise AssertionError(f"a press is missing from {STORE}: {args[:1]}, effect {args[2:4]}, seed {args[4:]}")


@pytest.fixture(scope="module")
def result():
    sim = wrap_simulator(CachedSimulator(_StoreOnly("standard"), store=STORE), 6.0)
    return diagnose(reference_measured(), sim, XIA2025_STORED,
                    ["material_stiffness", "wall_friction", "rolling_model", "bonded_particles",
                     "particle_shape", "elastoplastic_adhesion"], heldout_from="grid")


def test_the_gap_is_at_the_centre_and_grows_with_depth(result):
    loc = result["localisation"]
    assert loc["by_zone"]["centre"]["share_of_squared_gap"] > 0.9
    assert loc["p_depth"] < 0.01 and loc["p_speed"] > 0.05


def test_bonds_explain_the_real_gap_beyond_bed_relief(result):
    rows = {r["effect"]: r for r in result["ranking"]}
    bonds = rows["bonded_particles"]
    assert result["best_effect"] == "bonded_particles"
    assert bonds["gap_closed_fraction"] > 0.6
    ev = bonds["evidence"]
    assert ev["delta_aicc_vs_none"] <= -10 and ev["null_test"]["passes"]
    assert ev["heldout_abs_dZ_after_mm"] < 0.5 * ev["heldout_abs_dZ_before_mm"]
    # the bond strength acts only with bond stiffness: its pattern is taken where the bonds exist
    assert all(abs(c) > 0.1 for c in ev["pattern_cosine"]) and ev["pattern_match"] > 0.8
    for other in ("material_stiffness", "wall_friction", "rolling_model", "particle_shape"):
        assert not rows[other]["evidence"]["explains"]
        assert rows[other]["gap_closed_fraction"] < 0.1
    # EEPA cannot press 15 mm without adhesion at plasticity 0.09: ranked not run, with the fault
    eepa = rows["elastoplastic_adhesion"]["evidence"]
    assert not eepa["explains"] and "exploding overlap" in eepa["not_run"]
    assert result["bed_relief"]["beds"] == 4
    assert result["bed_relief"]["rms_vs_baseline_mm"] < result["bed_relief"]["gap_rms_mm"] / 2


TWIN = STORE.parents[1] / "validate_standard_dem" / "twin_bonds_fitted.csv"


def test_a_twin_with_bonds_at_the_fitted_values_is_diagnosed_blind_as_bonds():
    """The twin (bed seed 1001, kn 5.9e7 N/m3, 15 kPa, 0.1 mm noise) gives the file only."""
    from dem.diagnosis.data import read_measured
    sim = wrap_simulator(CachedSimulator(_StoreOnly("standard"), store=STORE), 6.0)
    res = diagnose(read_measured(TWIN), sim, XIA2025_STORED,
                   ["material_stiffness", "wall_friction", "rolling_model", "bonded_particles"],
                   heldout_from="grid")
    assert res["best_effect"] == "bonded_particles"
    kn = res["how_far"]["fitted_parameters"]["bond_normal_stiffness_N_m3"]
    sc = res["how_far"]["fitted_parameters"]["bond_critical_normal_stress_Pa"]
    assert abs(kn["value"] - 5.9e7) < 2 * kn["sd"] and abs(sc["value"] - 1.5e4) < 2 * sc["sd"]
    rows = {r["effect"]: r for r in res["ranking"]}
    assert rows["bonded_particles"]["gap_closed_fraction"] > rows["material_stiffness"]["gap_closed_fraction"] + 0.2
