"""The job runners read a spec through its model (dem.specs): the model's defaults, the
model's checks, before any run; the library calls are recorded, nothing is simulated."""
import pytest
from pydantic import ValidationError

from worker.runners import aor, diagnosis, press, settle


@pytest.fixture
def calls(monkeypatch):
    """Record the library calls of the runners instead of simulating."""
    seen = []

    def record(name):
        def run(*args, **kwargs):
            seen.append((name, args, kwargs))
            return {"ran": name}
        return run

    monkeypatch.setattr(press, "run_press", record("press"))
    monkeypatch.setattr(press, "run_press_grid", record("press-grid"))
    monkeypatch.setattr(aor, "run_aor", record("aor"))
    monkeypatch.setattr(settle, "run_settle", record("settle"))
    return seen


def run(runner, spec, tmp_path, **extras):
    return runner(spec, tmp_path, lambda f, s: None, lambda: False, **extras)


def test_a_press_job_takes_the_models_defaults(calls, tmp_path):
    run(press.run_press_job, {"kind": "press", "depth_mm": 5, "speed_mm_s": 6}, tmp_path)
    ((name, args, _),) = calls
    assert name == "press" and args[:5] == (5.0, 6.0, "xia2025", "standard", 0)


def test_a_grid_job_takes_the_models_grid(calls, tmp_path):
    run(press.run_press_grid_job, {"kind": "press-grid", "fidelity": "paper"}, tmp_path)
    ((_, args, kwargs),) = calls
    assert args[:3] == ("xia2025", "paper", 0)
    assert (kwargs["depths_mm"], kwargs["speeds_mm_s"]) == ([5.0, 10.0, 15.0], [4.0, 6.0, 8.0])


def test_a_settle_job_takes_the_models_defaults(calls, tmp_path):
    run(settle.run_settle_job, {"kind": "settle"}, tmp_path)
    ((_, _, kwargs),) = calls
    assert (kwargs["n_particles"], kwargs["sim_time_s"], kwargs["seed"]) == (1000, 0.3, 0)


@pytest.mark.parametrize("runner, spec, field", [
    (press.run_press_job, {"depth_mm": 10, "speed_mm_s": 6, "fidelity": "quick"}, "depth_mm"),
    (press.run_press_job, {"depth_mm": 5, "speed_mm_s": 6, "threads": 2}, "threads"),
    (press.run_press_grid_job, {"fidelity": "quick"}, "depths_mm"),
    (aor.run_aor_job, {"fidelity": "fast"}, "fidelity"),
    (settle.run_settle_job, {"n_particles": 5}, "n_particles"),
    (diagnosis.run_diagnosis_job, {"simulator": "fem"}, "simulator"),
    (diagnosis.run_diagnosis_job, {"fidelity": "quick"}, "measured"),   # the reference's 10, 15 mm
    (aor.run_aor_job, {"params": "cui"}, "params"),
])
def test_a_spec_the_model_refuses_runs_nothing(calls, tmp_path, runner, spec, field):
    with pytest.raises(ValidationError) as info:
        run(runner, spec, tmp_path)
    assert field in {str(e["loc"][0]) for e in info.value.errors()}
    assert calls == [] and not any(tmp_path.iterdir())


def test_the_diagnosis_runner_checks_the_conditions_before_any_run(monkeypatch, tmp_path):
    """As ``dibble diagnose`` does: a depth the DEM preset cannot press fails before any run,
    even in a spec that got past its model (the model refuses it too)."""
    import types

    from dem.specs import DiagnosisSpec, MeasuredPoint

    ran = []
    monkeypatch.setattr(diagnosis, "_diagnose", lambda *a, **k: ran.append(a))
    monkeypatch.setattr(diagnosis, "DiagnosisSpec", types.SimpleNamespace(model_validate=lambda s: s))
    rows = [MeasuredPoint(depth_mm=d, speed_mm_s=6.0, ZE_mm=1.0) for d in (3.0, 4.0, 10.0)]
    spec = DiagnosisSpec.model_construct(**{**DiagnosisSpec().model_dump(), "measured": rows,
                                            "fidelity": "quick", "effects": ["none"]})
    with pytest.raises(ValueError, match=r"depth_mm = 10.0 is outside the allowed range \(0, 5\] mm "
                                         r"for fidelity quick"):
        run(diagnosis.run_diagnosis_job, spec, tmp_path)
    assert ran == []


def test_a_runner_takes_the_model_itself(calls, tmp_path):
    from dem.specs import AorSpec
    run(aor.run_aor_job, AorSpec(fidelity="quick", seed=7), tmp_path)
    ((_, args, _),) = calls
    assert args[:3] == ("xia2025", "quick", 7)



# -- cancellation: the library's Stopped is the worker's Cancelled, in one place ------------
@pytest.mark.parametrize("runner, spec, library_call", [
    (press.run_press_job, {"depth_mm": 5, "speed_mm_s": 6}, (press, "run_press")),
    (press.run_press_grid_job, {}, (press, "run_press_grid")),
    (aor.run_aor_job, {}, (aor, "run_aor")),
    (settle.run_settle_job, {}, (settle, "run_settle")),
    (diagnosis.run_diagnosis_job, {"simulator": "surrogate"}, (diagnosis, "_diagnose")),
])
def test_a_run_stopped_on_request_is_a_cancelled_job(monkeypatch, tmp_path, runner, spec,
                                                      library_call):
    from dem.stopping import Stopped
    from worker.tasks import Cancelled

    def stopped(*args, **kwargs):
        raise Stopped("stopped on request at t = 0.1 s")

    monkeypatch.setattr(*library_call, stopped)
    with pytest.raises(Cancelled) as info:
        run(runner, spec, tmp_path, threads=1, checkpoint_dir=None)
    assert info.value.__suppress_context__ and info.value.__cause__ is None  # `from None`


def test_every_built_in_runner_turns_stopped_into_cancelled():
    """By rule: each built-in kind's runner is wrapped by worker.runners.cancellable, and keeps
    its signature (call_runner passes the keywords it names)."""
    import inspect

    from worker.runners import cancellable
    from worker.tasks import BUILTIN_RUNNERS, resolve_runner

    for kind in BUILTIN_RUNNERS:
        func = resolve_runner(kind)
        assert func.__code__ is cancellable(len).__code__, kind
        assert "threads" in inspect.signature(func).parameters, kind


# -- threads: the worker's threads per job, never a spec field ------------------------------
def test_threads_per_job_is_an_integer_up_to_the_cores():
    from worker.pool import WorkerConfig, max_threads_per_job
    top = max_threads_per_job()
    assert WorkerConfig(data_dir="x").threads_per_job == 1
    assert WorkerConfig(data_dir="x", threads_per_job=top).threads_per_job == top
    for bad in (0, -1, top + 1, True, 1.5, "2"):
        with pytest.raises(ValueError) as info:
            WorkerConfig(data_dir="x", threads_per_job=bad)
        assert f"threads_per_job = {bad!r} is outside the allowed range [1, {top}]" in str(info.value)


def test_a_runner_that_names_threads_gets_the_workers_threads_per_job(tmp_path):
    from worker.pool import JobWorker, WorkerConfig, max_threads_per_job
    from worker.tasks import register_runner, unregister_runner

    def probe(spec, job_dir, progress, should_stop, *, threads):
        return {"threads": threads}

    def blind(spec, job_dir, progress, should_stop):  # names no extra: gets none
        return {"ok": True}

    n = min(2, max_threads_per_job())
    register_runner("threads-probe", probe)
    register_runner("threads-blind", blind)
    try:
        worker = JobWorker(WorkerConfig(data_dir=str(tmp_path), executor="inline", threads_per_job=n))
        probed = worker.store.submit("threads-probe", {})
        blinded = worker.store.submit("threads-blind", {})
        assert worker.run_one() and worker.run_one()
        assert worker.store.get(probed)["state"] == "done"
        assert worker.store.get(probed)["result"] == {"threads": n}
        assert worker.store.get(blinded)["result"] == {"ok": True}
    finally:
        unregister_runner("threads-probe")
        unregister_runner("threads-blind")


@pytest.mark.parametrize("runner, spec, name", [
    (press.run_press_job, {"depth_mm": 5, "speed_mm_s": 6}, "press"),
    (press.run_press_grid_job, {}, "press-grid"),
    (aor.run_aor_job, {}, "aor"),
    (settle.run_settle_job, {}, "settle"),
])
def test_the_built_in_runners_run_on_the_threads_they_are_given(calls, tmp_path, runner, spec, name):
    run(runner, spec, tmp_path, threads=2)
    ((called, _, kwargs),) = calls
    assert called == name and kwargs["threads"] == 2


@pytest.mark.parametrize("command", ["serve", "worker"])
def test_serve_and_worker_refuse_threads_per_job_out_of_range(command, tmp_path, capsys):
    from service.cli import main
    from worker.pool import max_threads_per_job
    top = max_threads_per_job()
    assert main([command, "--data", str(tmp_path), "--threads-per-job", str(top + 1)]) == 2
    err = capsys.readouterr().err
    assert f"--threads-per-job {top + 1} is outside the allowed range [1, {top}]" in err
    assert "serving on" not in err and "process(es)" not in err


def test_the_service_hands_its_threads_per_job_to_its_workers(tmp_path, monkeypatch):
    from fastapi.testclient import TestClient

    import service.app
    from service.cli import main
    from worker.pool import max_threads_per_job

    n = min(2, max_threads_per_job())
    app = service.app.create_app(service.app.ServiceConfig(
        data_dir=tmp_path / "a", workers=1, worker_mode="thread", threads_per_job=n))
    with TestClient(app):
        assert app.state.pool.config.threads_per_job == n
    seen = []

    class Stop(Exception):
        pass

    def create_app(config):
        seen.append(config)
        raise Stop()

    monkeypatch.setattr(service.app, "create_app", create_app)
    with pytest.raises(Stop):
        main(["serve", "--port", "0", "--data", str(tmp_path / "b"), "--threads-per-job", str(n)])
    assert seen[0].threads_per_job == n
