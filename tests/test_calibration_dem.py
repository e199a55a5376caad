"""The DEM angle-of-repose response of the calibration campaign and the service runner of
the ``calibration`` job kind (worker.tasks contract): files, progress, cancel, resume."""
import json
import math
import pickle
from pathlib import Path
from typing import ClassVar

import h5py
import numpy as np
import pytest

from dem.calibration import commands
from dem.calibration.campaign import (BudgetExceeded, Campaign, CampaignRunError,
                                      InProcessExecutor,
                                      SyntheticResponse, config_for_fidelity, estimated_runs,
                                      execute_run)
from worker.runners.calibration import job_config, run_calibration_job
from dem.calibration.responses import AorResponse, dem_available, run_file_name, runs_dir_for
from dem.parameter_sets import get_parameter_set
from worker.tasks import Cancelled, call_runner

PAPER_FACTORS = {"A": 0.62, "B": 0.0349, "C": 0.5448, "D": 0.25, "E": 0.0233, "F": 0.16,
                 "G": 0.4279}
PLOTS = {"pb_pareto.png", "steepest_path.png", "surrogate_fit.png", "ga_convergence.png",
         "parameters.png"}


# ---------------------------------------------------------------- the aor response

def test_aor_is_registered_and_the_default():
    assert dem_available()
    assert {"aor", "synthetic"} <= set(commands.RESPONSES)
    assert commands.default_response() == "aor"
    response = commands.RESPONSES["aor"]("quick")
    assert isinstance(response, AorResponse) and response.fidelity == "quick"


def test_aor_response_pickles_without_its_stop_callback(tmp_path):
    response = AorResponse("quick", should_stop=lambda: False).for_campaign(tmp_path / "c.h5")
    assert response.runs_dir == str(tmp_path / "c.runs")
    assert runs_dir_for(tmp_path / "c.h5") == tmp_path / "c.runs"
    clone = pickle.loads(pickle.dumps(response))
    assert clone.fidelity == "quick" and clone.runs_dir == response.runs_dir
    assert clone.should_stop is None and response.should_stop is not None
    assert run_file_name("pb:003-r0") == "pb_003-r0"
    assert AorResponse.parameters({"G": np.float64(0.5)}) == {"factors": {"G": 0.5}}


def _fake_run_aor(angle):
    """A stand-in for run_aor writing the files run_aor writes (h5, xdmf, png)."""
    calls = []

    def run_aor(params, fidelity, seed, out, progress=None, should_stop=None,
                checkpoint_dir=None, threads=1):
        calls.append({"params": params, "fidelity": fidelity, "seed": seed, "out": Path(out),
                      "checkpoint_dir": checkpoint_dir})
        out = Path(out)
        for suffix in (".h5", ".xdmf", ".png"):
            out.with_suffix(suffix).write_text(suffix)
        return {"angle_of_repose_deg": angle, "png": str(out.with_suffix(".png"))}

    return run_aor, calls


def test_aor_response_keeps_each_run_file_and_raises_on_nan(tmp_path, monkeypatch):
    import dem.experiments.angle_of_repose as aor

    fake, calls = _fake_run_aor(31.5)
    monkeypatch.setattr(aor, "run_aor", fake)
    response = AorResponse("quick").for_campaign(tmp_path / "camp.h5")
    spec = {"run_id": "pb:004-r1", "factors": dict(PAPER_FACTORS), "seed": 7}
    result = execute_run(response, spec)
    assert result["error"] is None and result["value"] == 31.5
    runs = tmp_path / "camp.runs"
    assert sorted(p.name for p in runs.iterdir()) == ["pb_004-r1.h5", "pb_004-r1.png",
                                                      "pb_004-r1.xdmf"]
    assert calls[0]["params"] == {"factors": PAPER_FACTORS}
    assert calls[0]["fidelity"] == "quick" and calls[0]["seed"] == 7

    nan_run, _ = _fake_run_aor(float("nan"))
    monkeypatch.setattr(aor, "run_aor", nan_run)
    failed = execute_run(response, dict(spec, run_id="pb:005-r0"))
    assert failed["value"] is None and "no finite angle" in failed["error"]
    assert not list(runs.glob("pb_005*")) and not list(runs.glob(".*"))  # nothing half-kept


def test_aor_response_keeps_the_file_of_a_run_without_a_pile(tmp_path, monkeypatch):
    import dem.experiments.angle_of_repose as aor
    from dem.calibration.campaign import UndefinedResponse

    def clogged(params, fidelity, seed, out, progress=None, should_stop=None,
                checkpoint_dir=None, threads=1):
        out = Path(out)
        for suffix in (".h5", ".xdmf"):
            out.with_suffix(suffix).write_text(suffix)
        raise aor.NoPile(f"98 % of the material is still in the funnel (run file: {out})")

    monkeypatch.setattr(aor, "run_aor", clogged)
    response = AorResponse("quick").for_campaign(tmp_path / "camp.h5")
    with pytest.raises(UndefinedResponse, match="still in the funnel") as err:
        response(dict(PAPER_FACTORS), 3, "steepest:002-r0")
    runs = tmp_path / "camp.runs"
    assert sorted(p.name for p in runs.iterdir()) == ["steepest_002-r0.h5", "steepest_002-r0.xdmf"]
    assert str(runs / "steepest_002-r0.h5") in str(err.value)


def test_aor_response_quick_dem_run(tmp_path):
    """One real quick-fidelity funnel run (measured on one core: 23 s with the compiled
    kernels cached, 43 s when it compiles them; up to 110 s on a shared, loaded machine)."""
    assert get_parameter_set("xia2025").factors["G"] == pytest.approx(PAPER_FACTORS["G"])
    response = AorResponse("quick").for_campaign(tmp_path / "camp.h5")
    result = execute_run(response, {"run_id": "verify:000-r0", "factors": PAPER_FACTORS,
                                    "seed": 0})
    assert result["error"] is None, result["error"]
    assert math.isfinite(result["value"]) and 5.0 < result["value"] < 80.0
    run_file = tmp_path / "camp.runs" / "verify_000-r0.h5"
    assert run_file.exists() and run_file.with_suffix(".xdmf").exists()
    with h5py.File(run_file, "r") as h5:
        assert h5["measurement"].attrs["angle_deg"] == pytest.approx(result["value"])
    assert not list((tmp_path / "camp.runs").glob(".*"))  # staging and checkpoint removed


# ---------------------------------------------------------------- the job runner

class CountingResponse:
    """Synthetic response counting its calls in a class attribute (in-process runs)."""

    calls: list = []
    kill_after: int | None = None

    def __call__(self, factors, seed):
        if CountingResponse.kill_after is not None and len(CountingResponse.calls) >= \
                CountingResponse.kill_after:
            raise SystemExit("simulated kill of the worker process")  # not a run failure
        CountingResponse.calls.append((tuple(sorted(factors.items())), seed))
        return SyntheticResponse()(factors, seed)


@pytest.fixture
def counting_response(monkeypatch):
    """The ``synthetic`` response, counting its calls (a job's response is a name its spec
    allows: the runner validates the spec with CalibrationSpec)."""
    CountingResponse.calls = []
    CountingResponse.kill_after = None
    monkeypatch.setitem(commands.RESPONSES, "synthetic", lambda fidelity: CountingResponse())
    yield CountingResponse


SPEC = {"kind": "calibration", "target": 32.86, "fidelity": "quick", "seed": 1}


def test_job_config_and_run_estimate():
    config = job_config(dict(SPEC, max_runs=80), "synthetic")
    assert config.pb_replicates == 1 and config.max_runs == 80 and config.fidelity == "quick"
    assert estimated_runs(config) == {"pb": 12, "steepest": 6, "bbd": 27, "verify": 1}
    paper = job_config({"fidelity": "paper"}, "aor")
    assert paper.fidelity == "paper" and paper.pb_replicates == 3  # the standard budget


def test_calibration_job_through_the_runner_contract(tmp_path):
    job_dir, ck = tmp_path / "job", tmp_path / "job" / "checkpoint"
    events = []
    result = call_runner(run_calibration_job, dict(SPEC, response="synthetic"), job_dir,
                         lambda f, s: events.append((f, s)), lambda: False,
                         checkpoint_dir=ck, executor=None)
    assert abs(result["verified_angle_deg"] - 32.86) < 2.0
    assert set(result["optimum_factors"]) == set("ABCDEFG")
    for key in ("predicted_deg", "prediction_spread_deg", "runs_done", "wall_time_s",
                "job_wall_time_s", "target_deg"):
        assert result[key] is not None
    assert result["runs_done"] == result["runs_total"] and result["runs_failed"] == 0
    assert result["response"] == "synthetic" and result["fidelity"] == "quick"
    names = {p.name for p in job_dir.iterdir() if p.is_file()}
    assert names == PLOTS | {"campaign.h5", "summary.json"}
    assert set(result["files"]) == names
    assert json.loads((job_dir / "summary.json").read_text()) == json.loads(json.dumps(result))
    assert (ck / "campaign.h5").exists()
    fractions = [f for f, _ in events]
    assert all(0.0 <= f <= 1.0 for f in fractions) and fractions[-1] == 1.0
    assert all(b >= a for a, b in zip(fractions[1:], fractions[2:]))
    assert any(s.startswith("bbd ") and "runs" in s for _, s in events)


def test_calibration_job_resumes_after_a_kill_without_recomputing(tmp_path, counting_response):
    spec = dict(SPEC, response="synthetic")
    job_dir, ck = tmp_path / "job", tmp_path / "job" / "checkpoint"
    counting_response.kill_after = 15  # dies mid-way through the steepest-ascent stage
    with pytest.raises(SystemExit):
        run_calibration_job(spec, job_dir, lambda f, s: None, lambda: False, checkpoint_dir=ck)
    first = list(counting_response.calls)
    assert len(first) == 15
    with h5py.File(ck / "campaign.h5", "r") as h5:
        assert h5.attrs["status"] == "running"
    # The re-queued job: same folders, a fresh worker.
    counting_response.kill_after = None
    result = run_calibration_job(spec, job_dir, lambda f, s: None, lambda: False,
                                 checkpoint_dir=ck)
    second = counting_response.calls[15:]
    assert len(first) + len(second) == result["runs_total"] == result["runs_done"]
    assert not set(first) & set(second)  # no finished run computed twice
    assert (job_dir / "summary.json").exists()


def test_calibration_job_cancel_between_runs_and_resume(tmp_path, counting_response):
    from worker.executors import InlineExecutor

    spec = dict(SPEC, response="synthetic")
    job_dir = tmp_path / "job"
    stop = {"now": False}

    def progress(fraction, stage):
        if stage.startswith("pb 5/"):
            stop["now"] = True

    with pytest.raises(Cancelled):
        run_calibration_job(spec, job_dir, progress, lambda: stop["now"],
                            executor=InlineExecutor())
    assert len(counting_response.calls) == 5
    assert not (job_dir / "summary.json").exists()
    assert (job_dir / ".campaign" / "campaign.h5").exists()  # no checkpoint_dir: hidden folder
    stop["now"] = False
    result = run_calibration_job(spec, job_dir, lambda f, s: None, lambda: False,
                                 executor=InlineExecutor())
    assert result["runs_done"] == len(counting_response.calls)
    assert len(set(counting_response.calls)) == len(counting_response.calls)


def test_calibration_job_rejects_an_unknown_response(tmp_path):
    with pytest.raises(ValueError, match="response\n  Input should be 'aor' or 'synthetic'"):
        run_calibration_job(dict(SPEC, response="nope"), tmp_path, lambda f, s: None,
                            lambda: False)
    assert not any(tmp_path.iterdir())  # refused before anything is written


# ---------------------------------------------------------------- DEM campaigns (slow)

class CountingAor(AorResponse):
    """The DEM response, counting its calls (in-process runs only)."""

    calls: ClassVar[list] = []

    def __call__(self, factors, seed, run_id=None):
        CountingAor.calls.append(run_id)
        return super().__call__(factors, seed, run_id=run_id)


@pytest.mark.slow
def test_dem_campaign_tiny_budget_keeps_every_run(tmp_path):
    """The PB stage of a quick DEM campaign (12 funnel runs, 7-12 min on one core), held to
    it by its run budget: every finished run's file is kept, and a resume recomputes no
    finished run. At quick fidelity some PB corners give piles the measurement cannot fit
    (measured: 2 of 12 with the Table 1 levels, all six G-high rows with G in 0.1-1.46);
    those are recorded as failed, retried on resume, and leave no run file."""
    path = tmp_path / "dem.h5"
    config = config_for_fidelity("quick", seed=0, max_runs=12, response_name="aor")
    CountingAor.calls = []
    with pytest.raises((BudgetExceeded, CampaignRunError)):
        Campaign(path, config, CountingAor("quick"), InProcessExecutor()).run()
    assert len(CountingAor.calls) == 12

    def statuses():
        with h5py.File(path, "r") as h5:
            runs = h5["stages/pb/runs"]
            return {k: (runs[k].attrs["status"], float(runs[k].attrs.get("value", np.nan)))
                    for k in runs}

    first = statuses()
    done = {k for k, (s, _) in first.items() if s == "done"}
    failed = set(first) - done
    assert len(first) == 12 and len(done) >= 6
    assert all(math.isfinite(first[k][1]) and 0.0 < first[k][1] < 90.0 for k in done)
    assert {p.stem for p in (tmp_path / "dem.runs").glob("*.h5")} == {f"pb_{k}" for k in done}
    with pytest.raises((BudgetExceeded, CampaignRunError)):
        Campaign(path, None, CountingAor("quick"), InProcessExecutor(), resume=True).run()
    retried = CountingAor.calls[12:]
    assert sorted(retried) == sorted(f"pb:{k}" for k in failed)  # finished runs kept
    assert all(statuses()[k] == first[k] for k in done)

def test_calibration_job_fans_runs_out_over_the_service_pool(tmp_path):
    from worker.executors import ProcessExecutor

    with ProcessExecutor(max_workers=2) as pool:
        result = run_calibration_job(dict(SPEC, response="synthetic"), tmp_path / "job",
                                     lambda f, s: None, lambda: False,
                                     checkpoint_dir=tmp_path / "ck", executor=pool)
    assert result["runs_done"] == result["runs_total"] and abs(result["abs_error_deg"]) < 2.0


def test_calibration_job_in_a_service_worker(tmp_path):
    """A worker claims a calibration job, runs it through the registry and keeps its files."""
    from worker.store import JobStore
    from worker.pool import JobWorker, WorkerConfig

    store = JobStore(tmp_path / "data")
    job_id = store.submit("calibration", dict(SPEC, response="synthetic"))
    worker = JobWorker(WorkerConfig(data_dir=str(tmp_path / "data"), executor="inline",
                                 heartbeat_s=0.2))
    assert worker.run_one()
    job = store.get(job_id)
    assert job["state"] == "done", job.get("error")
    assert job["progress"] == 1.0 and abs(job["result"]["abs_error_deg"]) < 2.0
    job_dir = store.job_dir(job_id)
    assert {"summary.json", "campaign.h5"} | PLOTS <= {p.name for p in job_dir.iterdir()}
    assert not (job_dir / "checkpoint").exists()  # removed once the job is done


class FailsOneRun:
    """Synthetic response whose run ``FailsOneRun.run_id`` always fails the same way."""

    accepts_run_id = True
    run_id = "pb:004-r0"
    calls: list = []

    def __call__(self, factors, seed, run_id=None):
        FailsOneRun.calls.append(run_id)
        if run_id == FailsOneRun.run_id:
            raise RuntimeError("overlap beyond half a radius at t = 0.41 s")
        return SyntheticResponse()(factors, seed)


@pytest.fixture
def failing_response(monkeypatch):
    """The ``synthetic`` response, failing one run (see ``counting_response``)."""
    FailsOneRun.calls = []
    monkeypatch.setitem(commands.RESPONSES, "synthetic", lambda fidelity: FailsOneRun())
    yield FailsOneRun


def test_calibration_job_retries_a_failed_run_then_names_it(tmp_path, failing_response):
    from dem.calibration.campaign import RunsGaveUp

    spec = dict(SPEC, response="synthetic", max_attempts=3)
    with pytest.raises(RunsGaveUp, match="pb:004-r0: RuntimeError: overlap beyond half a radius"):
        run_calibration_job(spec, tmp_path / "job", lambda f, s: None, lambda: False)
    assert failing_response.calls.count("pb:004-r0") == 3
    assert len(failing_response.calls) == 12 + 2  # the other runs once


def test_calibration_job_can_go_on_without_a_run_that_gave_up(tmp_path, failing_response):
    failing_response.run_id = "bbd:010-r0"
    try:
        spec = dict(SPEC, response="synthetic", drop_failed=True)
        result = run_calibration_job(spec, tmp_path / "job", lambda f, s: None, lambda: False)
    finally:
        failing_response.run_id = "pb:004-r0"
    assert failing_response.calls.count("bbd:010-r0") == 2
    assert result["dropped_runs"] == ["bbd:010-r0"] and result["runs_failed"] == 1
    assert abs(result["verified_angle_deg"] - 32.86) < 2.0


def test_a_calibration_job_passes_steepest_patience_to_the_campaign(tmp_path):
    from dem.calibration.campaign import load_summary
    job_dir = tmp_path / "job"
    call_runner(run_calibration_job, dict(SPEC, response="synthetic", steepest_patience=1), job_dir,
                lambda f, s: None, lambda: False, checkpoint_dir=job_dir / "checkpoint", executor=None)
    steep = load_summary(job_dir / "campaign.h5")["stages"]["steepest"]
    assert steep["outputs"]["patience"] == 1 and steep["runs_skipped"] == len(steep["outputs"]["skipped_levels"]) > 0
