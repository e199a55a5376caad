"""The side-by-side benchmark table: medians of alternating runs, per-state steps."""
import numpy as np
import pytest

from dem import bench
from grid_states import grid_state_file


def test_compare_reports_medians_of_alternating_runs(monkeypatch):
    calls = []
    ours = iter([7e6, 9e6, 8e6])
    theirs = iter([5e6, 4e6, 6e6])

    def fake_ours(state, steps, threads=None):
        calls.append(("dibble", steps, threads))
        return {"particle_steps_per_s": next(ours), "bed_height_m": 8e-3, "kinetic_energy_J": 1e-8,
                "pair_pass": "batched"}

    def fake_theirs(state, steps, threads=1):
        calls.append(("liggghts", steps, threads))
        return {"particle_steps_per_s": next(theirs), "bed_height_m": 8e-3, "kinetic_energy_J": 1e-8}

    monkeypatch.setattr(bench, "run_bench", fake_ours)
    monkeypatch.setattr(bench, "run_liggghts", fake_theirs)
    lines = []
    rows = bench.compare(["x/bed100ms_40000.txt"], threads_list=(2,), repeats=3, progress=lines.append)
    assert lines[1] == "bed100ms_40000.txt, 2 thread(s), run 2/3: Dibble 9.00, LIGGGHTS 4.00 M particle-steps/s"
    assert len(lines) == 3
    assert [c[0] for c in calls] == ["dibble", "liggghts"] * 3
    assert all(c[1] == 5000 and c[2] == 2 for c in calls)
    (row,) = rows
    assert row["dibble_psps"] == 8e6 and row["liggghts_psps"] == 5e6
    assert row["speed_ratio"] == pytest.approx(1.6)
    assert row["dibble_psps_all"] == [7e6, 9e6, 8e6] and row["dibble_pair_pass"] == "batched"
    # neighbouring runs: 7/5, 9/4, 8/6 -> median 1.4 (the drift-robust reading)
    assert row["paired_ratios"] == pytest.approx([1.4, 2.25, 4 / 3])
    assert row["paired_ratio"] == pytest.approx(1.4)
    # the raw rows say when they ran and which engine ran them
    assert row["started_utc"] <= row["finished_utc"] and row["started_utc"].endswith("+00:00")
    assert row["versions"]["dibble"] and row["versions"]["numba"]
    table = bench.markdown_table(rows)
    assert "**1.60**" in table and "| 1.40 (1.40, 2.25, 1.33) |" in table


def test_compare_rejects_zero_repeats():
    with pytest.raises(ValueError, match="repeats"):
        bench.compare(["bed100ms_10000.txt"], repeats=0)


def test_default_steps_per_anchor():
    assert bench.default_compare_steps("../shared/anchors/bed100ms_10000.txt") == 20000
    assert bench.default_compare_steps("init_40000.txt") == 5000


def test_compare_command_names_a_missing_state(tmp_path, capsys):
    from service.cli import main
    assert main(["bench", "--compare-liggghts", "--states", str(tmp_path / "nope.txt")]) == 2
    err = capsys.readouterr().err
    assert "--states" in err and "nope.txt" in err


def test_bench_names_its_pair_pass_and_the_two_passes_agree(tmp_path):
    """The anchor deck is plain Hertz–Mindlin: the batched pair pass by default, the
    contact-by-contact one on request, and the same bed either way (a 400-sphere state of
    close-packed, jostling spheres, so that contacts open and close)."""
    state = grid_state_file(tmp_path / "bed_400.txt", 0.66e-3, seed=0)
    auto = bench.run_bench(state, 300, threads=1, warmup=50)
    general = bench.run_bench(state, 300, threads=1, warmup=50, pair_pass="general")
    assert auto["pair_pass"] == "batched" and general["pair_pass"] == "general"
    assert auto["bed_height_m"] == pytest.approx(general["bed_height_m"], rel=1e-9)
    assert auto["kinetic_energy_J"] == pytest.approx(general["kinetic_energy_J"], rel=1e-6)
    # with JKR cohesion on the deck: the batched JKR pass, and again the same bed
    jkr = bench.run_bench(state, 300, threads=1, warmup=50, surface_energy=0.05)
    jkr_general = bench.run_bench(state, 300, threads=1, warmup=50, surface_energy=0.05, pair_pass="general")
    assert jkr["pair_pass"] == "batched-jkr" and jkr_general["pair_pass"] == "general"
    assert jkr["surface_energy_J_m2"] == 0.05
    assert jkr["bed_height_m"] == pytest.approx(jkr_general["bed_height_m"], rel=1e-9)
    assert jkr["kinetic_energy_J"] == pytest.approx(jkr_general["kinetic_energy_J"], rel=1e-6)
    assert jkr["kinetic_energy_J"] != pytest.approx(auto["kinetic_energy_J"], rel=1e-3)   # cohesion acts
    with pytest.raises(ValueError, match=r"surface_energy = -1.0 J/m2 is outside the allowed range \[0, 100\]"):
        bench.run_bench(state, 10, threads=1, warmup=5, surface_energy=-1.0)


def test_tiling_repeats_the_bed_side_by_side():
    st = {"n": 2, "box": 1e-2, "pos": np.array([[1e-3, 2e-3, 5e-4], [6e-3, 7e-3, 5e-4]]),
          "radius": np.array([4e-4, 5e-4]), "vel": np.array([[1.0, 0, 0], [0, 2.0, 0]])}
    t = bench.tile_state(st, 3)
    assert t["n"] == 18 and t["box"] == pytest.approx(3e-2) and t["pos"].shape == (18, 3)
    assert t["radius"].tolist() == [4e-4, 5e-4] * 9 and t["vel"].shape == (18, 3)
    # each copy is the original shifted by whole boxes in x and y, never in z
    shift = t["pos"].reshape(9, 2, 3) - st["pos"][None]
    assert np.allclose(shift[..., 2], 0.0)
    assert sorted({(round(a / 1e-2), round(b / 1e-2)) for a, b in shift[:, 0, :2]}) == \
        [(a, b) for a in range(3) for b in range(3)]
    assert bench.tile_state(st, 1)["pos"].tolist() == st["pos"].tolist()
    with pytest.raises(ValueError, match="tile = 0 must be an integer >= 1"):
        bench.tile_state(st, 0)


def test_scaling_alternates_the_sizes_and_reports_paired_ratios(tmp_path, capsys):
    """``dibble bench --scaling``: the sizes built in one process, one timed run of each per
    round in turn, each size's cost against the first's round by round (a 400-sphere state
    and the same tiled 2 x 2)."""
    state = grid_state_file(tmp_path / "bed_400.txt", 0.66e-3, seed=1, velocity_sd=0.0)
    lines = []
    out = bench.scaling([(state, 1), (state, 2)], repeats=3, particle_steps=1e5, warmup=10, progress=lines.append)
    small, big = out["sizes"]
    assert (small["particles"], big["particles"]) == (400, 1600)
    assert (small["steps_per_run"], big["steps_per_run"]) == (250, 62)     # ~1e5 particle-steps each
    assert len(lines) == 3 and lines[2].startswith("round 3/3: 400 particles")
    assert small["paired_ratios"] == [1.0, 1.0, 1.0] and small["cost_ratio"] == 1.0
    assert big["paired_ratios"] == pytest.approx([b / a for a, b in zip(small["ns_per_particle_step"],
                                                                       big["ns_per_particle_step"])])
    assert big["cost_ratio"] == pytest.approx(np.median(big["paired_ratios"]))
    assert out["max_cost_ratio"] == max(1.0, big["cost_ratio"])
    assert all(x > 0 for x in big["ns_per_particle_step"]) and out["started_utc"] <= out["finished_utc"]
    with pytest.raises(ValueError, match=r"particle_steps = 10 is outside the allowed range \[1e5, 1e10\]"):
        bench.scaling([(state, 1)], particle_steps=10)
    from service.cli import main
    assert main(["bench", "--scaling", "--states", f"{state}:0"]) == 2
    assert "tile 0" in capsys.readouterr().err
