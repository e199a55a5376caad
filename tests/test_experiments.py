"""Virtual experiments at the quick fidelity: funnel repose test and pressed hole
(Xia et al. 2025, Agronomy 15:971).  Each quick run takes well under a minute on one core."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dem.experiments.angle_of_repose import AOR_FIELDS, run_aor
from worker.runners.aor import run_aor_job
from dem.experiments.fidelity import PRESETS, get_fidelity
from dem.experiments.pressing import PRESS_FIELDS, cell_walls, run_press, run_press_grid
from dem.io import read_group, read_series
from service.cli import main as cli


def _cli_json(capsys, argv):
    capsys.readouterr()
    assert cli(argv) == 0
    return json.loads(capsys.readouterr().out)


# ----------------------------------------------------------------------------- input errors
@pytest.mark.parametrize("argv, field", [
    (["press", "--depth-mm", "-1", "--speed-mm-s", "6", "--fidelity", "quick"], "depth_mm"),
    (["press", "--depth-mm", "30", "--speed-mm-s", "6", "--fidelity", "quick"], "depth_mm"),
    (["press", "--depth-mm", "50", "--speed-mm-s", "6", "--fidelity", "standard"], "depth_mm"),
    (["press", "--depth-mm", "5", "--speed-mm-s", "0", "--fidelity", "quick"], "speed_mm_s"),
    (["aor", "--params", "no-such-set", "--fidelity", "quick"], "params"),
    (["aor", "--fidelity", "ultra"], "fidelity"),
    (["aor", "--params", "cui", "--fidelity", "quick"], "hertz_mindlin_bonding"),
])
def test_bad_input_names_the_field(capsys, argv, field):
    assert cli(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err
    assert "allowed" in err or "known" in err or "implement" in err


def test_bad_parameter_files(tmp_path, capsys):
    bad_e = tmp_path / "e.json"
    bad_e.write_text(json.dumps({"factors": {"C": 1.5}}))
    zero_e = tmp_path / "z.json"
    zero_e.write_text(json.dumps({"factors": {"F": 0.0}}))
    junk = tmp_path / "junk.json"
    junk.write_text("not json")
    for path, words in ((bad_e, ("factors.C", "(0, 1]")), (zero_e, ("factors.F", "(0, 1]")),
                        (junk, ("not a parameter set",))):
        assert cli(["press", "--depth-mm", "3", "--speed-mm-s", "6", "--fidelity", "quick",
                    "--params", str(path)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and all(w in err for w in words), err
    assert cli(["measure", str(junk)]) == 2
    assert "not an HDF5 result file" in capsys.readouterr().err


def test_presets_are_documented():
    for name, f in PRESETS.items():
        assert f.cost and f.changes and f.aor.size_scale >= 1 and f.press.press_speedup >= 1
    assert get_fidelity("paper").aor.n_particles == 90_000
    assert get_fidelity("paper").press.press_speedup == 1.0
    with pytest.raises(ValueError, match="fidelity"):
        get_fidelity("ultra")


def test_cell_is_a_truncated_pyramid():
    p = get_fidelity("standard").press
    walls = cell_walls(p)
    assert len(walls) == 5
    # each corner of the top and bottom squares lies on (or inside) every wall
    for z, half in ((0.0, p.cell_bottom_m / 2), (p.cell_depth_m, p.cell_top_m / 2)):
        for sx in (-1, 1):
            for sy in (-1, 1):
                x = np.array([sx * half, sy * half, z])
                for w in walls:
                    g = w.geometry()
                    assert np.dot(x - g[:3], g[3:]) > -1e-12


# ------------------------------------------------------------------------------- repose test
@pytest.fixture(scope="module")
def aor_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("aor") / "run.h5"
    stages = []
    r = run_aor("xia2025", "quick", 0, out, progress=lambda f, s: stages.append((f, s)), threads=1)
    return out, r, stages


def test_aor_pile_comes_to_rest_with_two_flanks(aor_run):
    out, r, stages = aor_run
    assert tuple(r) == AOR_FIELDS
    details = json.loads(read_group(out, "summary")["details_json"])
    assert details["at_rest"] and details["rms_speed_m_s"] < get_fidelity("quick").aor.rest_speed_m_s
    assert 0.0 <= details["held_in_funnel_fraction"] <= 1.0
    assert r["sim_time_s"] < get_fidelity("quick").aor.max_sim_s
    for key in ("angle_of_repose_deg", "left_deg", "right_deg"):
        assert math.isfinite(r[key]) and 0 < r[key] < 90
    m = json.loads(read_group(out, "measurement")["json"])
    assert m["left_fit"]["n_points"] >= 3 and m["right_fit"]["n_points"] >= 3
    assert len(m["view_angles_deg"]) == 8
    assert r["particles"] == get_fidelity("quick").aor.n_particles
    assert out.with_suffix(".png").stat().st_size > 1000 and out.with_suffix(".xdmf").exists()
    # the pile itself (not the odd grain still rolling away on the open table, which the rest
    # test leaves out by design) keeps under 1 % of the pour's peak kinetic energy
    from dem.experiments.angle_of_repose import _pile_mask
    from dem.io import read_snapshot
    from dem.materials import SUBSTRATE
    _, _, snap = read_snapshot(out, -1)
    geom = json.loads(read_group(out, "geometry")["json"])
    pile = _pile_mask(snap["position"], geom)
    mass = SUBSTRATE.density * 4.0 / 3.0 * math.pi * snap["radius"] ** 3
    ke_pile = 0.5 * np.sum(mass[pile] * np.sum(snap["velocity"][pile] ** 2, axis=1))
    e = read_series(out, "energy")
    assert pile.sum() > 0.5 * len(pile)
    assert ke_pile < 0.01 * e["kinetic_energy_J"].max()
    assert e["kinetic_energy_J"][-1] < e["kinetic_energy_J"].max()
    assert stages and all(0 <= f <= 1 for f, _ in stages)
    # the file names the engine that computed it: the repose table is cohesive (JKR) with
    # EDEM's standard rolling friction
    from dem.io import read_metadata
    meta = read_metadata(out)
    engine = meta["engine"]
    assert engine["pair_pass"] == "batched-jkr-standard" and engine["threads"] == 1 and meta["versions"]["dibble"]


def test_aor_is_remeasured_from_the_file(aor_run, capsys, tmp_path):
    out, r, _ = aor_run
    m = _cli_json(capsys, ["measure", str(out), "--json", "--png", str(tmp_path / "m.png")])
    assert m["angle_of_repose_deg"] == pytest.approx(r["angle_of_repose_deg"], abs=1e-9)
    assert m["left_deg"] == pytest.approx(r["left_deg"], abs=1e-9)
    assert (tmp_path / "m.png").exists()


def test_aor_job_stops_on_request(tmp_path):
    from worker.tasks import Cancelled
    ck = tmp_path / "ck"
    ck.mkdir()
    with pytest.raises(Cancelled):
        run_aor_job({"params": "xia2025", "fidelity": "quick", "seed": 0}, tmp_path, lambda f, s: None,
                    lambda: True, checkpoint_dir=ck)
    assert (ck / "aor_checkpoint.h5").exists()
    # the checkpoint names its run: another seed (or set, or preset) refuses it instead of going on
    with pytest.raises(ValueError, match="belongs to another run"):
        run_aor("xia2025", "quick", 1, tmp_path / "other.h5", checkpoint_dir=ck)


# ----------------------------------------------------------------------------- pressed hole
@pytest.fixture(scope="module")
def press_runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("press")
    cache = d / "cache"
    runs = {}
    for depth in (2.0, 5.0):
        out = d / f"press_{depth:g}.h5"
        runs[depth] = (out, run_press(depth, 6.0, "xia2025", "quick", 0, out, threads=1, cache_dir=cache))
    return runs, cache


def test_press_fields_and_force_curve(press_runs):
    runs, cache = press_runs
    out, r = runs[5.0]
    assert tuple(r) == PRESS_FIELDS
    assert len(r["sample_x_mm"]) == len(r["sample_depth_mm"]) == 5      # m = 5 at 5 mm
    assert r["measured_mean_depth_mm"] == pytest.approx(2.365)          # Table 2: 5 mm, 6 mm/s
    assert r["deviation_mm"] == pytest.approx(r["mean_depth_mm"] - 2.365)
    head = read_series(out, "head")
    assert head["time_s"].size > 100
    assert r["max_force_N"] > 0 and r["max_force_N"] == pytest.approx(head["force_N"][:, 2].max())
    deepest = np.argmax(head["tip_depth_mm"])
    assert head["tip_depth_mm"][deepest] == pytest.approx(5.0, abs=0.05)
    assert head["force_N"][deepest, 2] > 0
    assert head["tip_depth_mm"][-1] < 0                                 # back above the surface
    details = json.loads(read_group(out, "summary")["details_json"])
    assert details["at_rest"] and out.with_name(out.stem + "_force.png").exists()


def test_press_reuses_the_settled_bed(press_runs):
    runs, cache = press_runs
    beds = list((cache / "beds").glob("bed_quick_*.h5"))
    assert len(beds) == 1
    d2 = json.loads(read_group(runs[2.0][0], "summary")["details_json"])
    d5 = json.loads(read_group(runs[5.0][0], "summary")["details_json"])
    assert d2["bed_checkpoint"] == d5["bed_checkpoint"] == str(beds[0])
    assert d2["bed"] == d5["bed"]


def test_bed_is_struck_off_level_before_pressing(press_runs):
    # rained 20 % high from a prism (not from above the inclined walls), struck off at the fill
    # height: material was removed, no sphere centre is left above the strike, and the surface is
    # level (the rained bowls of the earlier filling had a relief of -0.7 to -1.5 mm at quick)
    from dem.experiments.common import read_checkpoint
    runs, cache = press_runs
    details = json.loads(read_group(runs[5.0][0], "summary")["details_json"])
    bed = details["bed"]
    p = get_fidelity("quick").press
    assert bed["struck_off_at_m"] == pytest.approx(p.fill_fraction * p.cell_depth_m)
    assert bed["removed_spheres"] > 0 and bed["rained_surface_z_m"] > bed["struck_off_at_m"]
    assert abs(bed["surface_z_m"] - bed["struck_off_at_m"]) < 1.5e-3
    state, _ = read_checkpoint(details["bed_checkpoint"])
    free = state["sim/clump"] < 0
    assert state["sim/pos"][free, 2].max() < bed["struck_off_at_m"] + 0.5e-3   # settled, not re-heaped
    assert abs(bed["surface_relief_mm"]) < 0.7
    # the struck bed keeps the 6 : 3 : 1 mix: perlite (the long flakes) is paced with the spheres
    # when raining and struck by its centre (unpaced, it rained in last and the strike took 17 of
    # its 19 flakes at quick, 75 of 105 at standard)
    frac = bed["mass_fraction"]
    assert sum(frac.values()) == pytest.approx(1.0)
    assert 0.2 < frac["perlite"] < 0.4 and 0.5 < frac["peat"] < 0.7


def test_hole_centre_depth_grows_with_pressing_depth(press_runs):
    runs, _ = press_runs
    c2, c5 = runs[2.0][1]["centre_depth_mm"], runs[5.0][1]["centre_depth_mm"]
    assert 0 < c2 < c5
    assert runs[2.0][1]["mean_depth_mm"] < runs[5.0][1]["mean_depth_mm"]


def test_press_is_remeasured_from_the_file(press_runs, capsys, tmp_path):
    out, r = press_runs[0][5.0]
    m = _cli_json(capsys, ["measure", str(out), "--json", "--png", str(tmp_path / "p.png")])
    assert m["mean_depth_mm"] == pytest.approx(r["mean_depth_mm"], abs=1e-9)
    assert m["sample_depth_mm"] == pytest.approx(r["sample_depth_mm"], abs=1e-9)


@pytest.mark.slow
def test_press_grid_quick(tmp_path):
    s = run_press_grid("xia2025", "quick", 0, tmp_path / "grid", cache_dir=tmp_path / "cache",
                       depths_mm=(2.0, 4.0), speeds_mm_s=(4.0, 8.0))
    assert len(s["results"]) == 4 and set(s["anova"]["sources"]) >= {"speed_mm_s", "depth_mm"}
    again = run_press_grid("xia2025", "quick", 0, tmp_path / "grid", cache_dir=tmp_path / "cache",
                           depths_mm=(2.0, 4.0), speeds_mm_s=(4.0, 8.0))
    assert [x["mean_depth_mm"] for x in again["results"]] == [x["mean_depth_mm"] for x in s["results"]]


def test_held_in_funnel_fraction_counts_material_above_the_outlet_band():
    from dem.experiments.angle_of_repose import held_in_funnel_fraction
    geom = {"outlet_z_m": 0.1}
    pos = np.zeros((10, 3))
    pos[:3, 2] = 0.09          # above 80 % of the outlet height
    pos[3:, 2] = 0.05
    assert held_in_funnel_fraction(pos, geom) == pytest.approx(0.3)
    assert held_in_funnel_fraction(np.zeros((0, 3)), geom) == 0.0


def test_a_funnel_still_holding_the_material_is_no_pile_and_its_file_is_kept(tmp_path):
    """Stopped while the material is still in the funnel (a stand-in for a clogged funnel):
    no angle, NoPile raised, and the run's file written with the reason and a NaN angle."""
    import dataclasses
    from dem.experiments.angle_of_repose import HELD_IN_FUNNEL_MAX, NoPile
    fid = get_fidelity("quick")
    fid = dataclasses.replace(fid, aor=dataclasses.replace(fid.aor, n_particles=60, max_sim_s=0.03))
    out = tmp_path / "held.h5"
    with pytest.raises(NoPile, match="still in the funnel"):
        run_aor("xia2025", fid, 0, out)
    details = json.loads(read_group(out, "summary")["details_json"])
    assert details["held_in_funnel_fraction"] > HELD_IN_FUNNEL_MAX and not details["at_rest"]
    assert "still in the funnel" in json.loads(read_group(out, "measurement")["json"])["no_pile"]
    assert math.isnan(json.loads(read_group(out, "summary")["json"])["angle_of_repose_deg"] or math.nan)
    assert not out.with_suffix(".png").exists() and out.with_suffix(".xdmf").exists()


def test_the_outlet_scales_with_the_coarse_graining():
    from dem.experiments.fidelity import PAPER_OUTLET_RADIUS_M
    for name in ("quick", "standard", "paper"):
        p = get_fidelity(name).aor
        assert p.outlet_radius_m == pytest.approx(PAPER_OUTLET_RADIUS_M * p.size_scale)


def test_a_service_aor_job_without_a_pile_finishes_with_the_reason(tmp_path, monkeypatch):
    import dataclasses
    from dem.experiments.fidelity import PRESETS
    fid = get_fidelity("quick")
    fid = dataclasses.replace(fid, aor=dataclasses.replace(fid.aor, n_particles=60, max_sim_s=0.03))
    monkeypatch.setitem(PRESETS, "quick", fid)  # a job names its preset; this one too short for a pile
    r = run_aor_job({"params": "xia2025", "fidelity": "quick", "seed": 0}, tmp_path, lambda f, s: None, lambda: False)
    assert r["angle_of_repose_deg"] is None and "still in the funnel" in r["no_pile"]
    assert set(AOR_FIELDS) <= set(r) and (tmp_path / "aor.h5").exists()
