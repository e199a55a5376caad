"""Real DEM jobs through the service: a settling run end to end, its HDF5 served."""
import h5py
import pytest

import dibble_testkit as kit
from service.app import ServiceConfig, create_app
from fastapi.testclient import TestClient

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def test_settle_job_runs_the_engine_and_serves_its_files(tmp_path):
    config = dict(data_dir=tmp_path / "data", workers=1, worker_mode="thread", token=None, **kit.FAST)
    with TestClient(create_app(ServiceConfig(**config))) as client:
        r = client.post("/jobs", json={"kind": "settle", "n_particles": 40, "sim_time_s": 0.004, "seed": 3})
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        job = kit.wait_for(lambda: (j := client.get(f"/jobs/{job_id}").json())["state"] in
                           ("done", "failed", "cancelled") and j, timeout=240, what="settle job")
        assert job["state"] == "done", job
        result = client.get(f"/jobs/{job_id}/result").json()
        assert result["particles"] == 40 and result["sim_time_s"] == pytest.approx(0.004, rel=1e-3)
        names = {f["name"] for f in client.get(f"/jobs/{job_id}/files").json()["files"]}
        assert {"settle.h5", "settle.xdmf"} <= names
        body = client.get(f"/jobs/{job_id}/files/settle.h5").content
        path = tmp_path / "got.h5"
        path.write_bytes(body)
        with h5py.File(path) as f:
            assert bool(f.attrs["complete"]) and len(f["snapshots"]) >= 2


def test_a_settle_run_stopped_early_writes_no_complete_result(tmp_path):
    from worker.runners.settle import run_settle_job
    from dem.io import is_complete
    from worker.tasks import Cancelled

    job_dir, checkpoint = tmp_path / "job", tmp_path / "job" / "checkpoint"
    checkpoint.mkdir(parents=True)
    spec = {"n_particles": 40, "sim_time_s": 0.004, "seed": 3}
    with pytest.raises(Cancelled):  # stopped at its first output, a tenth of the way
        run_settle_job(spec, job_dir, lambda f, s: None, lambda: True, checkpoint_dir=checkpoint)
    assert not is_complete(job_dir / "settle.h5")
    assert sorted(p.name for p in job_dir.iterdir()) == ["checkpoint"]
    # the re-queued job resumes from the checkpoint and finishes
    summary = run_settle_job(spec, job_dir, lambda f, s: None, lambda: False, checkpoint_dir=checkpoint)
    assert summary["resumed_from_s"] > 0 and summary["sim_time_s"] == pytest.approx(0.004, rel=1e-3)
    assert is_complete(job_dir / "settle.h5")
