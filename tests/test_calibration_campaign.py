"""The campaign runner: end to end on a synthetic response, resume after failures and kills,
executors, budget, and the calibrate/report CLI."""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from dem.calibration.campaign import (BudgetExceeded, Campaign, CampaignRunError,
                                      InProcessExecutor, PoolExecutor, SyntheticResponse,
                                      config_for_fidelity, load_summary)
from dem.calibration.factors import reference_factors
from service.cli import main as dibble

REPO = Path(__file__).resolve().parents[1]


def small_config(**overrides):
    """The quick preset with a smaller surrogate/GA search, to keep the suite fast."""
    settings = dict(seed=1, hidden_candidates=[3, 6], ensemble_members=2, cv_folds=3,
                    ga_generations=20, ga_restarts=2)
    settings.update(overrides)
    return config_for_fidelity("quick", **settings)


class CountingResponse:
    """Synthetic response that records every (factors, seed) it is asked for."""

    def __init__(self, fail_after=None):
        self.calls = []
        self.fail_after = fail_after
        self.inner = SyntheticResponse()

    def __call__(self, factors, seed):
        if self.fail_after is not None and len(self.calls) >= self.fail_after:
            raise RuntimeError("simulated DEM crash")
        self.calls.append((dict(factors), seed))
        return self.inner(factors, seed)


def _run_values(path):
    values = {}
    with h5py.File(path, "r") as h5:
        for stage in h5["stages"]:
            if "runs" in h5["stages"][stage]:
                for key, run in h5["stages"][stage]["runs"].items():
                    values[f"{stage}:{key}"] = (run.attrs["status"], run.attrs.get("value"))
    return values


def test_synthetic_campaign_end_to_end(tmp_path):
    path = tmp_path / "campaign.h5"
    events = []
    response = CountingResponse()
    start = time.perf_counter()
    final = Campaign(path, small_config(), response, InProcessExecutor(),
                     progress=lambda *e: events.append(e)).run()
    wall = time.perf_counter() - start
    summary = load_summary(path)
    stages = summary["stages"]
    assert list(stages)[:6] == ["pb", "steepest", "bbd", "surrogate", "ga", "verify"]
    # Screening finds the four strong synthetic effects; the rest are fixed at midpoints.
    pb = stages["pb"]["outputs"]
    assert {"B", "C", "E", "G"} <= set(pb["significant"]) and pb["ranking"][0] == "G"
    assert pb["effects"]["C"] < 0 < pb["effects"]["G"]
    selected = final["selected_factors"]
    for name, value in final["fixed_factors"].items():
        assert name not in selected and value == pytest.approx(reference_factors()[name].midpoint)
        assert final["factors"][name] == value
    # Design sizes: 12 PB runs, 6 steepest levels, Box-Behnken 2k(k-1) + 3 centre points.
    k = len(selected)
    assert stages["pb"]["runs_total"] == 12 and stages["steepest"]["runs_total"] == 6
    assert stages["bbd"]["runs_total"] == 2 * k * (k - 1) + 3
    assert summary["runs_done"] == summary["runs_total"] == final["n_runs"] == len(response.calls)
    # The optimum stays in the BBD box and truly (noise-free) hits the target.
    box = {f["name"]: (f["low"], f["high"]) for f in stages["bbd"]["outputs"]["box"]}
    for name, (lo, hi) in box.items():
        assert lo - 1e-12 <= final["factors"][name] <= hi + 1e-12
    assert abs(SyntheticResponse().mean(final["factors"]) - 32.86) < 0.6
    # The verification run simulated exactly the reported optimum.
    last_factors, last_seed = response.calls[-1]
    assert last_factors == final["factors"]
    assert final["measured"] == [pytest.approx(SyntheticResponse()(last_factors, last_seed))]
    # Every run's spec and seed is in the file; seeds differ between runs.
    with h5py.File(path, "r") as h5:
        run = h5["stages/pb/runs/000-r0"]
        spec = json.loads(run.attrs["spec"])
        assert set(spec["factors"]) == set("ABCDEFG") and spec["seed"] == run.attrs["seed"]
        assert h5.attrs["status"] == "complete" and json.loads(h5.attrs["final"])["round"] == 0
    assert len({seed for _, seed in response.calls}) == len(response.calls)
    # Progress: per stage, done counts rise to the total.
    pb_events = [e for e in events if e[0] == "pb"]
    assert pb_events[0][1] == 0 and pb_events[-1][1:3] == (12, 12)
    assert all(a[1] <= b[1] for a, b in zip(pb_events, pb_events[1:]))
    assert any(e[0] == "ga" and e[1] == e[2] == 1 for e in events)
    print(f"synthetic quick campaign: {wall:.1f} s wall, {final['n_runs']} runs, "
          f"verified {final['measured_mean']:.3f} vs predicted {final['predicted']:.3f}")
    # Re-running a finished campaign computes nothing.
    again = CountingResponse()
    assert Campaign(path, None, again, InProcessExecutor(), resume=True).run() == final
    assert again.calls == []


def test_resume_after_crashing_runs_recomputes_nothing(tmp_path):
    path = tmp_path / "campaign.h5"
    crashing = CountingResponse(fail_after=7)
    with pytest.raises(CampaignRunError, match="5 run\\(s\\) of stage pb failed"):
        Campaign(path, small_config(), crashing, InProcessExecutor()).run()
    first = _run_values(path)
    done = {k: v for k, v in first.items() if v[0] == "done"}
    assert len(done) == 7 and sum(v[0] == "error" for v in first.values()) == 5
    with h5py.File(path, "r") as h5:
        assert "simulated DEM crash" in h5["stages/pb/runs/011-r0"].attrs["error"]
    resumed = CountingResponse()
    # each retry is announced with the error it failed with (the same seed fails the same way)
    with pytest.warns(UserWarning, match=r"retrying pb:011-r0 \(attempt 2\); it failed with: .*simulated DEM crash"):
        final = Campaign(path, None, resumed, InProcessExecutor(), resume=True).run()
    after = _run_values(path)
    for key, value in done.items():          # finished runs kept, bit for bit
        assert after[key] == value
    assert len(resumed.calls) == final["n_runs"] - 7
    # The crashed runs were retried with their original seeds.
    with h5py.File(path, "r") as h5:
        retried = h5["stages/pb/runs/011-r0"]
        assert retried.attrs["status"] == "done" and retried.attrs["attempts"] == 2
        assert "error" not in retried.attrs
        sessions = json.loads(h5.attrs["sessions"])
        wall = float(h5.attrs["wall_time_s"])
    # each run of the campaign is one session: its runs (finished or failed) and wall time
    assert [e["runs_finished"] for e in sessions] == [12, final["n_runs"] - 7]
    assert sum(e["wall_s"] for e in sessions) == pytest.approx(wall)


class SetupResponse(CountingResponse):
    """A counting response that says what experiment it runs (as AorResponse.setup does)."""

    def __init__(self, size_scale, fail_after=None):
        super().__init__(fail_after)
        self.size_scale = size_scale

    def setup(self):
        return {"experiment": "synthetic", "aor_preset": {"size_scale": self.size_scale, "n_particles": 10}}


def test_resuming_with_a_changed_preset_is_refused_and_names_the_field(tmp_path):
    path = tmp_path / "campaign.h5"
    with pytest.raises(CampaignRunError):
        Campaign(path, small_config(), SetupResponse(2.0, fail_after=4), InProcessExecutor()).run()
    with h5py.File(path, "r") as h5:
        assert json.loads(h5.attrs["response_setup"])["aor_preset"]["size_scale"] == 2.0
    assert load_summary(path)["response_setup"] == SetupResponse(2.0).setup()   # what `dibble report` shows
    changed = SetupResponse(1.5)
    with pytest.raises(ValueError, match=r"aor_preset\.size_scale = 2\.0.*now runs aor_preset\.size_scale = 1\.5"):
        Campaign(path, None, changed, InProcessExecutor(), resume=True)
    assert changed.calls == []
    same = SetupResponse(2.0)                 # the same setup resumes
    final = Campaign(path, None, same, InProcessExecutor(), resume=True).run()
    assert len(same.calls) == final["n_runs"] - 4


def test_a_file_without_a_recorded_setup_records_the_present_one_with_a_warning(tmp_path):
    path = tmp_path / "campaign.h5"
    with pytest.raises(CampaignRunError):
        Campaign(path, small_config(), CountingResponse(fail_after=2), InProcessExecutor()).run()
    with h5py.File(path, "r") as h5:
        assert "response_setup" not in h5.attrs   # the response says nothing about its setup
    with pytest.warns(UserWarning, match="does not record its response's setup"):
        Campaign(path, None, SetupResponse(1.5), InProcessExecutor(), resume=True)
    with h5py.File(path, "r") as h5:
        assert json.loads(h5.attrs["response_setup"])["aor_preset"]["size_scale"] == 1.5
    with pytest.raises(ValueError, match="size_scale"):
        Campaign(path, None, SetupResponse(2.0), InProcessExecutor(), resume=True)


def test_the_repose_response_records_its_preset():
    from dem.calibration.responses import AorResponse
    from dem.experiments.fidelity import get_fidelity

    for name in ("quick", "standard"):
        setup = AorResponse(fidelity=name).setup()
        preset = get_fidelity(name).aor
        assert setup["fidelity"] == name and setup["aor_preset"]["size_scale"] == preset.size_scale
        assert setup["aor_preset"]["n_particles"] == preset.n_particles
    assert AorResponse(fidelity="quick").setup() != AorResponse(fidelity="standard").setup()

KILL_SCRIPT = textwrap.dedent("""
    import os, signal, sys
    from dem.calibration.campaign import Campaign, InProcessExecutor, SyntheticResponse, \\
        config_for_fidelity

    path, kill_after, delay = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    calls = 0
    synthetic = SyntheticResponse()

    def response(factors, seed):
        global calls
        if kill_after >= 0 and calls == kill_after:
            os.kill(os.getpid(), signal.SIGKILL)
        calls += 1
        if delay:
            import time; time.sleep(delay)
        return synthetic(factors, seed)

    config = config_for_fidelity("quick", seed=1, hidden_candidates=[3, 6], ensemble_members=2,
                                 cv_folds=3, ga_generations=20, ga_restarts=2)
    Campaign(path, config, response, InProcessExecutor(), resume=True).run()
""")


def _spawn(tmp_path, path, kill_after, delay=0.0):
    script = tmp_path / "drive.py"
    script.write_text(KILL_SCRIPT)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, str(script), str(path), str(kill_after), str(delay)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def test_sigkill_mid_campaign_loses_no_finished_run(tmp_path):
    path = tmp_path / "campaign.h5"
    proc = _spawn(tmp_path, path, kill_after=15)     # dies inside the 16th run (steepest stage)
    proc.communicate(timeout=120)
    assert proc.returncode == -signal.SIGKILL
    values = _run_values(path)                        # the file is whole and readable
    done = {k: v for k, v in values.items() if v[0] == "done"}
    assert len(done) == 15
    assert sum(k.startswith("pb:") for k in done) == 12
    with h5py.File(path, "r") as h5:                  # its wall time up to the last finished run
        assert h5.attrs["wall_time_s"] > 0.0
    # A killed campaign can be reported on: the screening, the steepest-ascent levels finished
    # so far, no final answer yet.
    summary = load_summary(path)
    assert summary["status"] == "running" and summary["final"] is None
    assert summary["stages"]["pb"]["complete"] and not summary["stages"]["steepest"]["complete"]
    assert dibble(["report", str(path), "--plots", str(tmp_path / "partial")]) == 0
    assert sorted(p.name for p in (tmp_path / "partial").glob("*.png")) == ["pb_pareto.png", "steepest_path.png"]
    # what is left: 3 of the 6 steepest-ascent levels, the Box-Behnken design on the factors
    # screening carried on (+ 3 centre points at quick), 1 verification run
    from dem.calibration.commands import remaining_estimate
    from dem.calibration.designs import bbd_edge_runs
    left = remaining_estimate(load_summary(path))
    k = len(summary["stages"]["pb"]["outputs"]["selected"])
    assert left["runs"] == 3 + bbd_edge_runs(k) + 3 + 1
    assert left["workers"] == 1 and left["wall_s"] == pytest.approx(left["runs"] * left["median_run_s"])
    resumed = CountingResponse()
    final = Campaign(path, small_config(), resumed, InProcessExecutor(), resume=True).run()
    assert len(resumed.calls) == final["n_runs"] - 15
    after = _run_values(path)
    assert all(after[k] == v for k, v in done.items())


SLOW_MODULE = textwrap.dedent("""
    import os, time
    from dem.calibration.campaign import SyntheticResponse

    class Slow:
        \"\"\"Synthetic; every run takes 60 s once the marker file exists.\"\"\"

        def __init__(self, marker):
            self.marker = marker

        def __call__(self, factors, seed):
            if os.path.exists(self.marker):
                time.sleep(60)
            return SyntheticResponse()(factors, seed)
""")

SIGTERM_SCRIPT = textwrap.dedent("""
    import sys
    from dem.calibration import commands
    from slow_response import Slow
    from service.cli import main

    if __name__ == "__main__":  # the pool's spawned workers import this file too
        path, marker = sys.argv[1], sys.argv[2]
        commands.register_response("slow-test", lambda fidelity: Slow(marker))
        sys.exit(main(["calibrate", "--response", "slow-test", "--fidelity", "quick", "--out", path,
                       "--workers", "2", "--quiet", "--seed", "1"]))
""")


def test_sigterm_ends_the_running_runs_and_records_the_wall_time(tmp_path):
    (tmp_path / "slow_response.py").write_text(SLOW_MODULE)
    script = tmp_path / "drive.py"
    script.write_text(SIGTERM_SCRIPT)
    path, marker = tmp_path / "c.h5", tmp_path / "slow"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), str(tmp_path)]))
    proc = subprocess.Popen([sys.executable, str(script), str(path), str(marker)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if path.exists() and sum(v[0] == "done" for v in _run_values(path).values()) >= 3:
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()[1].decode()[-2000:]
    marker.touch()                                    # the next runs take a minute each
    time.sleep(3.0)
    done = {k: v for k, v in _run_values(path).items() if v[0] == "done"}
    started = time.time()
    proc.send_signal(signal.SIGTERM)                  # to the campaign process only
    _, err = proc.communicate(timeout=30)
    assert time.time() - started < 20, "the campaign waited for its running runs"
    assert proc.returncode == 128 + signal.SIGTERM, err.decode()[-2000:]
    after = _run_values(path)
    assert all(after[k] == v for k, v in done.items())
    assert all(v[0] in ("done", "pending") for v in after.values())   # the ended runs: not failed
    with h5py.File(path, "r") as h5:
        assert h5.attrs["wall_time_s"] >= 3.0
        assert json.loads(h5.attrs["last_executor"])["type"] == "PoolExecutor"
        (session,) = json.loads(h5.attrs["sessions"])
        assert session["runs_finished"] == len(done) and session["workers"] == 2
        assert session["wall_s"] == pytest.approx(h5.attrs["wall_time_s"])


def test_sigkill_at_a_random_moment_leaves_a_readable_file(tmp_path):
    path = tmp_path / "campaign.h5"
    proc = _spawn(tmp_path, path, kill_after=-1, delay=0.01)
    deadline = time.time() + 60
    while time.time() < deadline:                    # wait until runs are being written
        if path.exists() and sum(v[0] == "done" for v in _run_values(path).values()) >= 3:
            break
        time.sleep(0.02)
    time.sleep(float(np.random.default_rng().uniform(0.0, 0.15)))
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    before = _run_values(path)
    n_done = sum(v[0] == "done" for v in before.values())
    assert n_done >= 3
    resumed = CountingResponse()
    final = Campaign(path, small_config(), resumed, InProcessExecutor(), resume=True).run()
    assert len(resumed.calls) == final["n_runs"] - n_done


def test_refinement_loop_and_run_budget(tmp_path):
    # An unreachable verification tolerance forces every refinement round to run.
    path = tmp_path / "refine.h5"
    final = Campaign(path, small_config(verify_tolerance=1e-9, max_refinements=2,
                                        hidden_candidates=[5]),
                     CountingResponse(), InProcessExecutor()).run()
    stages = load_summary(path)["stages"]
    assert {"verify", "verify-1", "verify-2", "surrogate-2", "ga-2"} <= set(stages)
    n_bbd = stages["bbd"]["runs_total"]
    assert stages["surrogate-1"]["arrays"]["X"].shape[0] == n_bbd + 1
    assert stages["surrogate-2"]["arrays"]["X"].shape[0] == n_bbd + 2
    assert final["n_rounds"] == 3
    best = min((stages[n]["outputs"] for n in ("verify", "verify-1", "verify-2")),
               key=lambda o: o["abs_error"])
    assert final["abs_error"] == best["abs_error"]
    # A budget that covers the main stages but no refinement stops after one round.
    budget = final["n_runs"] - 2
    capped = Campaign(tmp_path / "capped.h5",
                      small_config(verify_tolerance=1e-9, max_refinements=2, max_runs=budget,
                                   hidden_candidates=[5]),
                      CountingResponse(), InProcessExecutor()).run()
    assert capped["n_runs"] <= budget and capped["n_rounds"] == 1
    with pytest.raises(BudgetExceeded, match="max_runs=10"):
        Campaign(tmp_path / "tiny.h5", small_config(max_runs=10), CountingResponse(),
                 InProcessExecutor()).run()


def test_gradient_mode_campaign_follows_the_pb_coefficients(tmp_path):
    path = tmp_path / "gradient.h5"
    final = Campaign(path, small_config(steepest_mode="gradient"), CountingResponse(),
                     InProcessExecutor()).run()
    summary = load_summary(path)
    coefficients = summary["stages"]["pb"]["outputs"]["coefficients"]
    selected = summary["stages"]["pb"]["outputs"]["selected"]
    path_coded = summary["stages"]["steepest"]["arrays"]["design_coded"]
    beta = np.array([coefficients[n] for n in selected])
    # Every level lies on the line through the centre along the coefficient vector.
    expected_t = np.linspace(-1, 1, 6)
    np.testing.assert_allclose(path_coded, np.outer(expected_t, beta / np.abs(beta).max()),
                               atol=1e-12)
    assert abs(SyntheticResponse().mean(final["factors"]) - 32.86) < 1.0


def test_campaign_file_rules(tmp_path):
    path = tmp_path / "c.h5"
    Campaign(path, small_config(), CountingResponse(), InProcessExecutor()).run()
    with pytest.raises(FileExistsError):
        Campaign(path, small_config(), CountingResponse(), InProcessExecutor())
    with pytest.raises(ValueError, match="different configuration"):
        Campaign(path, small_config(target=30.0), CountingResponse(), InProcessExecutor(),
                 resume=True)
    with pytest.raises(ValueError, match="steepest_mode"):
        small_config(steepest_mode="sideways")
    with pytest.raises(ValueError, match="pb_replicates"):
        small_config(pb_replicates=0)


def die_in_worker(factors, seed):
    """A response whose worker process dies for one seed parity (module level: picklable)."""
    if seed % 2:
        os._exit(3)
    return 1.0


def test_pool_executor_runs_in_worker_processes():
    specs = [{"run_id": f"s:{i}", "factors": {"G": 0.1 + 0.3 * i}, "seed": i * 2} for i in range(6)]
    results = list(PoolExecutor(max_workers=2).run(specs, SyntheticResponse(noise_sd=0.0)))
    assert sorted(r["run_id"] for r in results) == sorted(s["run_id"] for s in specs)
    expected = {s["run_id"]: SyntheticResponse(noise_sd=0.0).mean(s["factors"]) for s in specs}
    for r in results:
        assert r["error"] is None and r["value"] == pytest.approx(expected[r["run_id"]])
    # A worker that dies turns into error results instead of hanging the campaign.
    dying = [{"run_id": f"d:{i}", "factors": {}, "seed": i} for i in range(4)]
    outcome = list(PoolExecutor(max_workers=2).run(dying, die_in_worker))
    assert len(outcome) == 4 and any(r["error"] for r in outcome)


# ---------------------------------------------------------------- CLI

def test_calibrate_and_report_cli(tmp_path, capsys):
    out = tmp_path / "cli.h5"
    rc = dibble(["calibrate", "--fidelity", "quick", "--out", str(out), "--workers", "0",
                 "--quiet", "--json", "--seed", "1", "--response", "synthetic"])
    assert rc == 0
    final = json.loads(capsys.readouterr().out)
    assert final["target"] == 32.86 and set(final["factors"]) == set("ABCDEFG")
    assert dibble(["calibrate", "--out", str(out), "--workers", "0", "--response", "synthetic"]) == 2
    assert "--resume" in capsys.readouterr().err
    assert dibble(["calibrate", "--out", str(out), "--resume", "--target", "30",
                   "--workers", "0"]) == 2
    assert "--target" in capsys.readouterr().err
    assert dibble(["calibrate", "--out", str(out), "--resume", "--workers", "0", "--quiet"]) == 0
    capsys.readouterr()
    plots = tmp_path / "plots"
    assert dibble(["report", str(out), "--plots", str(plots)]) == 0
    text = capsys.readouterr().out
    assert "complete" in text and "verified" in text
    names = {p.name for p in plots.glob("*.png")}
    assert names == {"pb_pareto.png", "steepest_path.png", "surrogate_fit.png",
                     "ga_convergence.png", "parameters.png"}
    assert all((plots / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for n in names)
    # --runs: every run of every stage, with its factors and response
    assert dibble(["report", str(out), "--plots", str(plots), "--runs", "--json"]) == 0
    brief = json.loads(capsys.readouterr().out)
    runs = brief["runs"]
    assert set(runs) == {n for n, st in brief["stages"].items() if st["runs_total"]}
    assert len(runs["pb"]) == brief["stages"]["pb"]["runs_total"] >= 12
    assert {r["status"] for r in runs["pb"]} == {"done"}
    assert all(set(r["factors"]) == set("ABCDEFG") and np.isfinite(r["value"]) for r in runs["pb"])
    assert runs["pb"][0]["run_id"] == "pb:000-r0" and runs["pb"][0]["elapsed_s"] >= 0
    assert dibble(["report", str(out), "--plots", str(plots), "--runs"]) == 0
    assert "runs of pb:" in capsys.readouterr().out
    assert dibble(["report", str(tmp_path / "missing.h5")]) == 2
    assert dibble(["calibrate", "--out", str(tmp_path / "x.h5"), "--response", "nope"]) == 2
    assert "--response must be one of synthetic" in capsys.readouterr().err
    assert dibble(["calibrate", "--out", str(tmp_path / "x.h5"), "--response", "synthetic",
                   "--max-attempts", "0"]) == 2
    assert "--max-attempts must be >= 1, got 0" in capsys.readouterr().err


def test_registered_response_drives_calibrate(tmp_path, capsys):
    from dem.calibration import commands

    asked = []

    def factory(fidelity):
        asked.append(fidelity)
        return SyntheticResponse(intercept=30.0)

    commands.register_response("shifted-test", factory)
    try:
        rc = dibble(["calibrate", "--fidelity", "quick", "--out", str(tmp_path / "r.h5"),
                     "--workers", "0", "--quiet", "--json", "--response", "shifted-test",
                     "--target", "28"])
        assert rc == 0 and asked == ["quick"]
        final = json.loads(capsys.readouterr().out)
        assert abs(SyntheticResponse(intercept=30.0).mean(final["factors"]) - 28.0) < 1.0
        with h5py.File(tmp_path / "r.h5", "r") as h5:
            assert json.loads(h5.attrs["config"])["response_name"] == "shifted-test"
    finally:
        commands.RESPONSES.pop("shifted-test", None)
    with pytest.raises(ValueError, match="response name"):
        commands.register_response("bad name", factory)


class NoPileAbove:
    """Synthetic response without a value (no pile) once G exceeds ``g_max`` in the stages
    named in ``stages`` (the run id says which stage asks)."""

    accepts_run_id = True

    def __init__(self, g_max, stages=("steepest",)):
        self.g_max, self.stages = g_max, stages
        self.inner = SyntheticResponse()
        self.calls = []

    def __call__(self, factors, seed, run_id=None):
        from dem.calibration.campaign import UndefinedResponse
        self.calls.append(run_id)
        if run_id.split(":")[0] in self.stages and factors["G"] > self.g_max:
            raise UndefinedResponse("only 3 particles reached the table: no pile to measure")
        return self.inner(factors, seed)


def test_steepest_levels_without_a_response_are_ranked_out_and_never_rerun(tmp_path):
    path = tmp_path / "campaign.h5"
    response = NoPileAbove(g_max=2.5)
    final = Campaign(path, small_config(), response, InProcessExecutor()).run()
    summary = load_summary(path)
    steep = summary["stages"]["steepest"]
    assert steep["runs_undefined"] >= 1 and steep["runs_failed"] == 0
    assert steep["runs_done"] == steep["runs_total"]
    means = steep["outputs"]["level_means"]
    assert means.count(None) == steep["runs_undefined"]
    best = steep["outputs"]["best_index"]
    assert means[best] is not None
    assert abs(SyntheticResponse().mean(final["factors"]) - 32.86) < 1.0
    # a resume recomputes nothing, the undefined levels included
    again = NoPileAbove(g_max=2.5)
    Campaign(path, None, again, InProcessExecutor(), resume=True).run()
    assert again.calls == []


def test_undefined_response_in_screening_stops_the_campaign(tmp_path):
    with pytest.raises(CampaignRunError, match="no pile to measure"):
        Campaign(tmp_path / "c.h5", small_config(), NoPileAbove(g_max=2.5, stages=("pb",)),
                 InProcessExecutor()).run()
    statuses = {k: v[0] for k, v in _run_values(tmp_path / "c.h5").items()}
    assert "error" in statuses.values() and "undefined" not in statuses.values()


# --------------------------------------------------------------------------- failed runs

class FailingRuns:
    """Synthetic response whose runs in ``failing`` raise ``errors[run_id]`` (or a fixed
    message) every time, as a run that repeats its seed does; ``calls`` lists the run ids."""

    accepts_run_id = True

    def __init__(self, failing=(), message="overlap beyond half a radius at t = 0.41 s"):
        self.failing, self.message = set(failing), message
        self.inner = SyntheticResponse()
        self.calls = []

    def __call__(self, factors, seed, run_id=None):
        self.calls.append(run_id)
        if run_id in self.failing:
            raise RuntimeError(self.message() if callable(self.message) else self.message)
        return self.inner(factors, seed)


def _fail_twice(path, failing, config=None, match=None):
    """Run a new campaign and resume it once, each time failing on the runs ``failing``: they
    have given up afterwards."""
    for _ in range(2):
        with pytest.raises(CampaignRunError, match=match):
            Campaign(path, config or small_config(), FailingRuns(failing), InProcessExecutor(),
                     resume=path.exists()).run()


def test_a_run_failing_twice_the_same_way_gives_up_and_can_be_dropped(tmp_path):
    path = tmp_path / "c.h5"
    config = small_config(pb_replicates=2)
    bad = "pb:011-r0"
    # first failure: the stage stops, the run will be retried
    with pytest.raises(CampaignRunError, match=r"1 run\(s\) of stage pb failed .*resume the campaign"):
        Campaign(path, config, FailingRuns([bad]), InProcessExecutor()).run()
    # second identical failure: it gives up, and the error says what to do
    second = FailingRuns([bad])
    with pytest.warns(UserWarning, match="retrying pb:011-r0 \\(attempt 2\\)"):
        with pytest.raises(CampaignRunError, match=r"failed 2 times in a row .*pb:011-r0: RuntimeError: "
                           r"overlap beyond .*--retry-failed.*--drop-failed"):
            Campaign(path, None, second, InProcessExecutor(), resume=True).run()
    assert second.calls == [bad]
    with h5py.File(path, "r") as h5:
        run = h5["stages/pb/runs/011-r0"]
        assert run.attrs["status"] == "error" and run.attrs["attempts"] == 2 and run.attrs["repeats"] == 2
    # a third resume does not run it again
    third = FailingRuns([bad])
    with pytest.raises(CampaignRunError, match="failed 2 times in a row"):
        Campaign(path, None, third, InProcessExecutor(), resume=True).run()
    assert third.calls == []
    # dropping it: the campaign goes on; row 11's mean is its other replicate
    dropping = FailingRuns([bad])
    with pytest.warns(UserWarning, match="stage pb goes on without 1 run\\(s\\).*pb:011-r0"):
        final = Campaign(path, None, dropping, InProcessExecutor(), resume=True, drop_failed=True).run()
    assert bad not in dropping.calls and final["n_runs"] > 24
    summary = load_summary(path)
    pb = summary["stages"]["pb"]
    assert pb["outputs"]["dropped_runs"] == [bad] and pb["runs_failed"] == 1
    response = pb["arrays"]["response"]
    assert np.isnan(response[11, 0]) and np.isfinite(response[11, 1])
    assert pb["arrays"]["response_mean"][11] == response[11, 1]
    np.testing.assert_allclose(pb["arrays"]["response_mean"][:11], response[:11].mean(axis=1))
    # a finished campaign resumed without the option is still finished
    assert Campaign(path, None, FailingRuns([bad]), InProcessExecutor(), resume=True).run() == final


def test_retry_failed_runs_a_given_up_run_again(tmp_path):
    path = tmp_path / "c.h5"
    bad = "pb:003-r0"
    _fail_twice(path, [bad])
    fixed = FailingRuns()  # "the code was fixed"
    with pytest.warns(UserWarning, match="retrying pb:003-r0 \\(attempt 3\\)"):
        Campaign(path, None, fixed, InProcessExecutor(), resume=True, retry_failed=True).run()
    assert fixed.calls[0] == bad
    run = {r["run_id"]: r for r in load_summary(path)["stages"]["pb"]["runs"]}[bad]
    assert run["status"] == "done" and run["attempts"] == 3 and run["same_error_repeats"] is None


def test_a_different_error_starts_the_count_again(tmp_path):
    path = tmp_path / "c.h5"
    bad = "pb:005-r0"
    errors = iter(["NaN in the velocities at step 1200", "list full at step 800",
                   "list full at step 800"])
    response = FailingRuns([bad], message=lambda: next(errors))
    with pytest.raises(CampaignRunError, match=r"1 run\(s\) of stage pb failed"):
        Campaign(path, small_config(), response, InProcessExecutor()).run()
    with pytest.raises(CampaignRunError, match=r"1 run\(s\) of stage pb failed \(first: pb:005-r0: "
                       "RuntimeError: list full"):
        Campaign(path, None, response, InProcessExecutor(), resume=True).run()   # repeats 1
    with pytest.raises(CampaignRunError, match="failed 2 times in a row"):
        Campaign(path, None, response, InProcessExecutor(), resume=True).run()   # repeats 2


class DyingWorkerExecutor(InProcessExecutor):
    """Reports the runs in ``dies`` as a dead worker process does (PoolExecutor)."""

    def __init__(self, dies):
        self.dies = set(dies)

    def run(self, specs, response):
        for spec in specs:
            if spec["run_id"] in self.dies:
                yield {"run_id": spec["run_id"], "value": None, "interrupted": True,
                       "error": "worker process died: A process in the process pool was "
                                "terminated abruptly", "elapsed_s": float("nan")}
            else:
                yield from super().run([spec], response)


def test_a_dead_worker_never_gives_a_run_up(tmp_path):
    path = tmp_path / "c.h5"
    bad = "pb:002-r0"
    for attempt in range(4):
        with pytest.raises(CampaignRunError, match=r"1 run\(s\) of stage pb failed .*worker process died"):
            Campaign(path, small_config(), FailingRuns(), DyingWorkerExecutor([bad]),
                     resume=path.exists()).run()
    with h5py.File(path, "r") as h5:
        assert h5["stages/pb/runs/002-r0"].attrs["attempts"] == 4
    response = FailingRuns()
    Campaign(path, None, response, InProcessExecutor(), resume=True).run()
    assert response.calls[0] == bad


def test_dropping_needs_a_finished_replicate_per_screening_row(tmp_path):
    path = tmp_path / "c.h5"
    row = ["pb:007-r0", "pb:007-r1"]
    _fail_twice(path, row, small_config(pb_replicates=2))
    with pytest.raises(CampaignRunError, match="point 007 of stage pb has no finished replicate "
                       r"\(its runs: pb:007-r0: RuntimeError: overlap"):
        Campaign(path, None, FailingRuns(row), InProcessExecutor(), resume=True, drop_failed=True).run()


def test_a_dropped_box_behnken_point_leaves_the_fit(tmp_path, capsys):
    path = tmp_path / "c.h5"
    bad = "bbd:004-r0"
    _fail_twice(path, [bad], match="stage bbd")
    with pytest.warns(UserWarning, match="stage bbd goes on without 1 run"):
        final = Campaign(path, None, FailingRuns([bad]), InProcessExecutor(), resume=True,
                         drop_failed=True).run()
    summary = load_summary(path)
    bbd = summary["stages"]["bbd"]
    n_points = bbd["arrays"]["design_coded"].shape[0]
    assert bbd["outputs"]["dropped_runs"] == [bad] and np.isnan(bbd["arrays"]["response_mean"][4])
    quad = bbd["outputs"]["quadratic"]
    assert quad["df_model"] + quad["df_resid"] + 1 == n_points - 1  # runs in the fit
    assert len(summary["stages"]["surrogate"]["arrays"]["y"]) == n_points - 1
    assert abs(final["measured_mean"] - 32.86) < 2.0
    assert dibble(["report", str(path), "--plots", str(tmp_path / "plots")]) == 0
    assert "1 failed (left out of its means: bbd:004-r0)" in capsys.readouterr().out


def test_a_dropped_steepest_ascent_level_has_no_mean(tmp_path):
    path = tmp_path / "c.h5"
    bad = "steepest:002-r0"
    _fail_twice(path, [bad], match="stage steepest")
    Campaign(path, None, FailingRuns([bad]), InProcessExecutor(), resume=True, drop_failed=True).run()
    steep = load_summary(path)["stages"]["steepest"]["outputs"]
    assert steep["dropped_runs"] == [bad]
    assert steep["level_means"][2] is None and steep["best_index"] != 2
    assert all(m is not None for i, m in enumerate(steep["level_means"]) if i != 2)


def test_steepest_patience_skips_the_levels_past_the_target_and_picks_the_same_box(tmp_path, capsys):
    full_response, short_response = CountingResponse(), CountingResponse()
    full = Campaign(tmp_path / "full.h5", small_config(), full_response, InProcessExecutor()).run()
    path = tmp_path / "short.h5"
    short = Campaign(path, small_config(), short_response, InProcessExecutor(), steepest_patience=2).run()
    a = load_summary(tmp_path / "full.h5")["stages"]["steepest"]
    b = load_summary(path)["stages"]["steepest"]
    # the synthetic path is nearest the target at level 3 (index 2); 2 levels farther end it
    assert a["outputs"]["best_index"] == b["outputs"]["best_index"] == 2
    assert b["outputs"]["skipped_levels"] == [5] and b["outputs"]["patience"] == 2
    assert b["runs_skipped"] == 1 and b["outputs"]["level_means"][5] is None
    assert a["outputs"]["ranges"] == b["outputs"]["ranges"] and a["outputs"]["window"] == b["outputs"]["window"]
    assert short["factors"] == full["factors"]
    asked = {json.dumps(f, sort_keys=True) for f, _ in short_response.calls}
    skipped = [r for r in b["runs"] if r["status"] == "skipped"]
    assert json.dumps(skipped[0]["factors"], sort_keys=True) not in asked
    assert len(full_response.calls) - len(short_response.calls) == 1
    # a resume, with or without the option, runs nothing: the stage's decision is stored
    again = CountingResponse()
    Campaign(path, None, again, InProcessExecutor(), resume=True).run()
    assert again.calls == []
    assert dibble(["report", str(path), "--plots", str(tmp_path / "plots")]) == 0
    out = capsys.readouterr().out
    assert "1 skipped" in out and "levels 6 not run" in out
    with pytest.raises(ValueError, match="steepest_patience"):
        Campaign(tmp_path / "x.h5", small_config(), CountingResponse(), InProcessExecutor(),
                 steepest_patience=-1)


def test_a_resumed_steepest_stage_whose_known_levels_already_moved_away_runs_nothing_more(tmp_path):
    path = tmp_path / "c.h5"
    with pytest.raises(CampaignRunError):  # level 5 crashed; the others finished
        Campaign(path, small_config(), FailingRuns(["steepest:004-r0"]), InProcessExecutor()).run()
    again = FailingRuns()
    Campaign(path, None, again, InProcessExecutor(), resume=True, steepest_patience=1).run()
    steep = load_summary(path)["stages"]["steepest"]
    # levels 1-4 known, level 3 nearest, level 4 farther: the crashed level 5 is not retried
    assert not any(c.startswith("steepest") for c in again.calls) and again.calls
    assert steep["outputs"]["best_index"] == 2
    assert steep["outputs"]["skipped_levels"] == [4] and steep["runs_skipped"] == 1
    assert steep["outputs"]["level_means"][5] is not None


def sleep_unless_first(factors, seed):
    """A response that answers at once for seed 0 and takes a minute otherwise (picklable)."""
    if seed:
        time.sleep(60.0)
    return 1.0


def test_closing_the_pool_executor_ends_its_running_runs():
    specs = [{"run_id": f"s:{i}", "factors": {}, "seed": i} for i in range(3)]
    results = PoolExecutor(max_workers=2).run(specs, sleep_unless_first)
    first = next(results)
    started = time.perf_counter()
    results.close()
    assert first["run_id"] == "s:0" and first["value"] == 1.0
    assert time.perf_counter() - started < 30.0  # not the minute a running run would take


def test_report_plots_the_steepest_ascent_levels_finished_so_far(tmp_path):
    from dem.calibration.plots import write_campaign_plots
    path = tmp_path / "c.h5"
    with pytest.raises(CampaignRunError):  # level 5 crashed: the stage has no outputs yet
        Campaign(path, small_config(), FailingRuns(["steepest:004-r0"]), InProcessExecutor()).run()
    summary = load_summary(path)
    assert summary["stages"]["steepest"]["outputs"] is None
    written = write_campaign_plots(summary, tmp_path / "plots")
    assert tmp_path / "plots" / "steepest_path.png" in written
    assert (tmp_path / "plots" / "steepest_path.png").stat().st_size > 10_000


def test_replicate_scatter_pools_the_within_point_variance():
    from dem.calibration.commands import replicate_scatter
    runs = [{"run_id": f"steepest:000-r{k}", "status": "done", "value": v} for k, v in enumerate([1.0, 3.0])]
    runs += [{"run_id": f"steepest:001-r{k}", "status": "done", "value": v} for k, v in enumerate([10.0, 16.0, 13.0])]
    runs += [{"run_id": "steepest:002-r0", "status": "done", "value": 50.0},         # one replicate: no scatter
             {"run_id": "steepest:002-r1", "status": "pending", "value": None},
             {"run_id": "steepest:003-r0", "status": "error", "value": None}]
    sc = replicate_scatter(runs)
    # (1-2)^2 + (3-2)^2 = 2 on 1 dof; (10-13)^2 + 0 + (16-13)^2 = 18 on 2 dof: sqrt(20 / 3)
    assert sc["pooled_sd"] == pytest.approx((20.0 / 3.0) ** 0.5)
    assert sc["points"] == 2 and sc["dof"] == 3
    assert sc["widest_point"] == "steepest:001" and sc["widest_range"] == 6.0
    assert replicate_scatter(runs[5:]) is None


def test_replicate_scatter_pools_design_points_at_the_same_factors():
    """Box-Behnken centre points are separate design points with one replicate each, at one
    set of factors: they form one group; an edge point at other factors stays alone."""
    from dem.calibration.commands import replicate_scatter
    centre = {"A": 0.5, "G": 2.0}
    runs = [{"run_id": f"bbd:{12 + k:03d}-r0", "status": "done", "value": v, "factors": dict(centre)}
            for k, v in enumerate([30.0, 40.0, 50.0])]
    runs.append({"run_id": "bbd:000-r0", "status": "done", "value": 90.0, "factors": {"A": 0.2, "G": 2.0}})
    sc = replicate_scatter(runs)
    assert sc["points"] == 1 and sc["dof"] == 2
    assert sc["pooled_sd"] == pytest.approx(10.0)          # sd of 30, 40, 50
    assert sc["widest_point"] == "bbd:012" and sc["widest_range"] == 20.0
    assert replicate_scatter(runs[2:]) is None             # one centre point and one edge point


def test_verification_noise_uses_the_latest_stage_with_scatter():
    from dem.calibration.commands import verification_noise
    stages = {"pb": {"replicate_scatter": {"pooled_sd": 10.0}},
              "steepest": {"replicate_scatter": {"pooled_sd": 2.0}},
              "bbd": {"replicate_scatter": None}, "surrogate": {}}
    noise = verification_noise(stages, {"verify_replicates": 4, "verify_tolerance": 0.5})
    assert noise["from_stage"] == "steepest" and noise["standard_error"] == pytest.approx(1.0)
    assert noise["replicates_for_tolerance"] == 16
    assert verification_noise({"pb": {}}, {}) is None
