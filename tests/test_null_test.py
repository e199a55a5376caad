"""The bed-replicate null test of the diagnosis (dem.diagnosis.null_test)."""
import json
import zlib

import h5py
import numpy as np
import pytest
from scipy.stats import chi2

from dem.diagnosis.diagnose import diagnose
from dem.diagnosis.null_test import (NULL_BEDS_DEFAULT, NULL_SEED_OFFSET, null_evidence, null_seeds,
                                     scaled_chi2_pvalue)
from dem.diagnosis.simulators import CachedSimulator, SurrogateSimulator
from dem.diagnosis.twin import make_twin


class _ReliefSimulator:
    """The surrogate plus a relief drawn afresh for every bed *and* every parameter set, as a DEM
    bed's grains settle differently under every press: each grid value of a candidate carries
    its own relief (sd ``sd_mm`` per sampling point)."""

    name = "relief"

    def __init__(self, sd_mm):
        self.inner, self.sd = SurrogateSimulator(), sd_mm

    def __call__(self, condition, params, effect="none", effect_params=None, seed=0):
        p = dict(self.inner(condition, params, effect, effect_params, seed))
        key = zlib.crc32(json.dumps([int(seed), effect, sorted((effect_params or {}).items()),
                                     condition.depth_mm, condition.speed_mm_s]).encode())
        z = np.asarray(p["sample_depth_mm"], float)
        z = z + np.random.default_rng(key).normal(0.0, self.sd, z.size)
        p.update(sample_depth_mm=list(z), mean_depth_mm=float(z.mean()), centre_depth_mm=float(z[z.size // 2]),
                 end_depth_mm=float(0.5 * (z[0] + z[-1])))
        return p


@pytest.fixture(scope="module")
def relief():
    return CachedSimulator(_ReliefSimulator(0.4))


def test_scaled_chi_square_matches_a_chi_square_null():
    rng = np.random.default_rng(3)
    null = 2.5 * rng.chisquare(6, 4000)
    q = 2.5 * chi2.ppf(0.99, 6)
    assert scaled_chi2_pvalue(q, null) == pytest.approx(0.01, rel=0.25)
    assert scaled_chi2_pvalue(0.0, null) == 1.0
    # agreeing null beds do not narrow the null below a chi-square of the grid's size
    assert scaled_chi2_pvalue(1.5, [1.0, 1.2, 0.8, 1.1]) < 0.01
    assert scaled_chi2_pvalue(1.5, [1.0, 1.2, 0.8, 1.1], max_dof=5) == pytest.approx(chi2.sf(1.5 / (1.025 / 5), 5))
    assert scaled_chi2_pvalue(1e-6, [0.0, 0.0]) == 0.0        # beds that do not differ
    with pytest.raises(ValueError, match="at least two"):
        scaled_chi2_pvalue(1.0, [0.5])


def test_evidence_needs_every_null_beaten_and_the_bonferroni_level():
    null = [1.0, 1.2, 0.8, 1.1]
    assert not null_evidence(1.15, null, 1, 5)["passes"]                # one null bed fits better
    e = null_evidence(40.0, null, 6, 5)
    assert e["passes"] and e["monte_carlo_p"] == pytest.approx(0.2) and e["p_threshold"] == pytest.approx(0.05 / 6)
    assert not null_evidence(1.5, null, 6, 5)["passes"]                 # above all, but not far enough
    assert not null_evidence(-1.0, null, 1)["passes"]


def test_null_seeds_keep_clear_of_the_diagnosis_and_twin_beds():
    assert null_seeds(0, 3) == [NULL_SEED_OFFSET, NULL_SEED_OFFSET + 1, NULL_SEED_OFFSET + 2]
    assert all(16 <= s < 1000 for s in null_seeds(0, 32))
    assert null_seeds(0, 0) == []
    with pytest.raises(ValueError, match="null_beds = 33 .* 0 to 32"):
        null_seeds(0, 33)


def test_bed_relief_fools_delta_aicc_but_not_the_null_test(relief):
    """Twins of the baseline on other beds: with delta AICc alone candidates fit the grid's
    relief and are named; the null test calls both twins ``none``."""
    for seed in (1, 2):
        data = make_twin("none", None, 0.1, seed, relief)
        alone = diagnose(data, relief, null_beds=0, heldout_from="grid")
        assert alone["best_effect"] != "none"
        assert alone["bed_relief"] is None
        r = diagnose(data, relief, heldout_from="grid")
        assert r["best_effect"] == "none"
        fooled = [x for x in r["ranking"] if x["effect"] == alone["best_effect"]][0]["evidence"]
        assert fooled["delta_aicc_vs_none"] <= -10 and not fooled["null_test"]["passes"]
        assert r["bed_relief"]["beds"] == NULL_BEDS_DEFAULT and r["bed_relief"]["test_used"]
        assert 0.3 < r["bed_relief"]["rms_vs_baseline_mm"] < 0.8          # two reliefs of sd 0.4


def test_an_effect_above_the_relief_is_still_found(relief):
    data = make_twin("material_stiffness", 1.0, 0.1, 1, relief)
    r = diagnose(data, relief, effects=["material_stiffness", "wall_friction"], heldout_from="grid")
    assert r["best_effect"] == "material_stiffness"
    top = r["ranking"][0]["evidence"]["null_test"]
    assert top["passes"] and top["improvement_mm2"] > max(top["null_improvements_mm2"])


def test_null_beds_are_written_and_checked(tmp_path, capsys):
    from service.cli import main
    out = tmp_path / "d.h5"
    assert main(["diagnose", "--simulator", "surrogate", "--effects", "wall_friction", "--null-beds", "3",
                 "--heldout-from", "grid", "--out", str(out)]) == 0
    assert "bed relief: the baseline on 3 other beds" in capsys.readouterr().out
    pub = json.loads(out.with_suffix(".json").read_text())
    assert pub["bed_relief"]["seeds"] == null_seeds(0, 3)
    assert pub["ranking"][0]["evidence"]["null_test"]["null_improvements_mm2"].__len__() == 3
    with h5py.File(out) as f:
        assert f["null_beds/prediction_mm"].shape == (3, pub["n_observations"])
    assert main(["diagnose", "--simulator", "surrogate", "--null-beds", "40", "--out", str(out)]) != 0
    assert "null_beds = 40" in capsys.readouterr().err


def test_a_null_bed_that_faults_is_reported_and_the_rest_used():
    class Faulting(_ReliefSimulator):
        def __call__(self, condition, params, effect="none", effect_params=None, seed=0):
            from dem.diagnosis.simulators import RunFault
            if seed == NULL_SEED_OFFSET + 1:
                raise RunFault("exploding overlap")
            return super().__call__(condition, params, effect, effect_params, seed)
    sim = CachedSimulator(Faulting(0.4))
    r = diagnose(make_twin("none", None, 0.1, 1, sim), sim, effects=["wall_friction"], null_beds=3,
                 heldout_from="grid")
    rel = r["bed_relief"]
    assert rel["beds"] == 2 and rel["requested_beds"] == 3 and rel["test_used"]
    assert rel["faults"][0]["seed"] == NULL_SEED_OFFSET + 1
    assert len(r["ranking"][0]["evidence"]["null_test"]["null_improvements_mm2"]) == 2
