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
])
def test_a_spec_the_model_refuses_runs_nothing(calls, tmp_path, runner, spec, field):
    with pytest.raises(ValidationError) as info:
        run(runner, spec, tmp_path)
    assert field in {str(e["loc"][0]) for e in info.value.errors()}
    assert calls == [] and not any(tmp_path.iterdir())


def test_a_runner_takes_the_model_itself(calls, tmp_path):
    from dem.specs import AorSpec
    run(aor.run_aor_job, AorSpec(fidelity="quick", seed=7), tmp_path)
    ((_, args, _),) = calls
    assert args[:3] == ("xia2025", "quick", 7)
