"""The SQLite job store: durability, atomic claims, leases, cancel."""
import threading
import time

import numpy as np
import pytest

from worker.store import JobNotFound, JobStore


@pytest.fixture
def store(tmp_path):
    return JobStore(tmp_path / "data")


def test_wal_mode_and_jobs_survive_reopening(tmp_path):
    first = JobStore(tmp_path)
    assert first.journal_mode() == "wal"
    job_id = first.submit("press", {"kind": "press", "depth_mm": 5.0})
    again = JobStore(tmp_path)
    job = again.get(job_id)
    assert job["state"] == "queued" and job["spec"] == {"kind": "press", "depth_mm": 5.0}
    with pytest.raises(JobNotFound):
        again.get("missing")


def test_list_filters_and_counts(store):
    a = store.submit("aor", {"kind": "aor"})
    b = store.submit("press", {"kind": "press"})
    store.cancel(b)
    assert [j["id"] for j in store.list_jobs()] == [b, a]
    assert [j["id"] for j in store.list_jobs(state="queued")] == [a]
    assert [j["id"] for j in store.list_jobs(kind="press")] == [b]
    assert store.counts()["cancelled"] == 1 and store.counts()["queued"] == 1


def test_queue_limit(store):
    assert store.submit("aor", {}, max_queued=1)
    assert store.submit("aor", {}, max_queued=1) is None


def test_concurrent_claims_take_each_job_once(store):
    ids = {store.submit("aor", {"n": i}) for i in range(30)}
    claimed, lock = [], threading.Lock()

    def claimer(k):
        while True:
            job = store.claim(f"w{k}", lease_s=60)
            if job is None:
                return
            with lock:
                claimed.append(job["id"])

    threads = [threading.Thread(target=claimer, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(claimed) == sorted(ids)


def test_expired_lease_requeues_and_old_owner_loses_the_job(store):
    job_id = store.submit("aor", {})
    assert store.claim("a", lease_s=0.2)["id"] == job_id
    assert store.claim("b", lease_s=60) is None  # lease still valid
    time.sleep(0.3)
    job = store.claim("b", lease_s=60)
    assert job["id"] == job_id and job["attempts"] == 2 and job["lease_owner"] == "b"
    assert store.heartbeat(job_id, "a", 60) == {"owned": False, "cancel": False}
    assert store.finish(job_id, "a", {"x": 1}) is False
    assert store.finish(job_id, "b", {"x": 2}) is True
    assert store.get(job_id)["result"] == {"x": 2}


def test_job_fails_after_max_attempts(tmp_path):
    store = JobStore(tmp_path, max_attempts=2)
    job_id = store.submit("aor", {})
    for owner in ("a", "b"):
        store.claim(owner, lease_s=0.05)
        time.sleep(0.1)
    assert store.claim("c", lease_s=60) is None
    job = store.get(job_id)
    assert job["state"] == "failed" and "lost 2 times" in job["error"]


def test_expire_owner_requeues_at_once(store):
    job_id = store.submit("aor", {})
    store.claim("dead", lease_s=600)
    store.expire_owner("dead")
    assert store.get(job_id)["state"] == "queued"


def test_cancel_queued_and_running(store):
    queued = store.submit("aor", {})
    assert store.cancel(queued)["state"] == "cancelled"
    running = store.submit("aor", {})
    store.claim("w", lease_s=60)
    job = store.cancel(running)
    assert job["state"] == "running" and job["cancel_requested"]
    assert store.heartbeat(running, "w", 60, 0.5, "half") == {"owned": True, "cancel": True}
    assert store.mark_cancelled(running, "w")
    assert store.get(running)["state"] == "cancelled"


def test_release_puts_the_job_back_without_using_an_attempt(store):
    job_id = store.submit("aor", {})
    store.claim("w", lease_s=60)
    store.heartbeat(job_id, "w", 60, progress=0.4, stage="halfway")
    assert store.release(job_id, "w")
    job = store.get(job_id)
    assert (job["state"], job["attempts"], job["progress"]) == ("queued", 0, 0.4)


def test_summary_is_strict_json(store):
    job_id = store.submit("aor", {})
    store.claim("w", lease_s=60)
    store.finish(job_id, "w", {"nan": float("nan"), "arr": np.arange(3), "f": np.float64(2.5)})
    assert store.get(job_id)["result"] == {"nan": None, "arr": [0, 1, 2], "f": 2.5}
    other = store.submit("aor", {})
    store.claim("w", lease_s=60)
    with pytest.raises(TypeError):
        store.finish(other, "w", {"obj": object()})
