"""The real-data DEM diagnosis at `standard`, recomputed from the presses kept in docs/stored.

Nothing is simulated: the simulator refuses to run, so every profile comes from the stored
records (keyed by fidelity, parameters, effect values, condition, seed, bed recipe and hole
measurement).  This is the README's result, reproduced by the code of this checkout.
"""
from pathlib import Path

import pytest

from dem.diagnosis.data import reference_measured
from dem.diagnosis.diagnose import diagnose
from dem.diagnosis.simulators import CachedSimulator, DemSimulator, wrap_simulator

STORE = Path(__file__).resolve().parents[1] / "docs" / "stored" / "diagnosis_real_standard" / "results"


class _StoreOnly(DemSimulator):
    """The DEM simulator's identity (name, fidelity, model version) without its runs."""

    def __call__(self, *args, **kwargs):
        raise AssertionError(f"a press is missing from {STORE}: {args[:1]}, effect {args[2:4]}, seed {args[4:]}")


@pytest.fixture(scope="module")
def result():
    sim = wrap_simulator(CachedSimulator(_StoreOnly("standard"), store=STORE), 6.0)
    return diagnose(reference_measured(), sim, "xia2025",
                    ["material_stiffness", "wall_friction", "rolling_model", "bonded_particles"],
                    heldout_from="grid")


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
    for other in ("material_stiffness", "wall_friction", "rolling_model"):
        assert not rows[other]["evidence"]["explains"]
        assert rows[other]["gap_closed_fraction"] < 0.1
    assert result["bed_relief"]["beds"] == 4
    assert result["bed_relief"]["rms_vs_baseline_mm"] < result["bed_relief"]["gap_rms_mm"] / 2
