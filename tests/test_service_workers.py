"""Real worker processes behind a real HTTP server (uvicorn on loopback)."""
import json
import os
import signal
import socket
import time

import pytest

import dibble_testkit as kit
from service.app import ServiceConfig, create_app
from service.cli import main
from service.client import DibbleClient, ServiceError

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    """Two spawned worker processes that load the test kinds as a plugin."""
    data = tmp_path_factory.mktemp("service")
    config = ServiceConfig(data_dir=data, workers=2, worker_mode="process", token="tok",
                           plugins=(kit.PLUGIN,), **kit.FAST)
    app = create_app(config)
    with kit.serve_in_thread(app) as url:
        kit.wait_for(lambda: app.state.pool and app.state.pool.alive() == 2, timeout=30,
                     what="worker processes")
        yield {"app": app, "url": url, "data": data}


@pytest.fixture
def client(service, monkeypatch):
    monkeypatch.setenv("DIBBLE_TOKEN", "tok")
    with DibbleClient(service["url"]) as c:
        yield c


def running_with_progress(client, job_id, above):
    job = client.job(job_id)
    return job if job["state"] == "running" and job["progress"] > above else None


def test_job_runs_in_a_worker_process(service, client):
    job = client.wait(client.submit({"kind": "count", "steps": 3})["id"], poll_s=0.1, timeout=30)
    assert job["state"] == "done"
    assert client.result(job["id"])["pid"] in service["app"].state.pool.pids().values()
    assert client.result(job["id"])["pid"] != os.getpid()


def test_client_needs_the_token(service, monkeypatch):
    monkeypatch.delenv("DIBBLE_TOKEN", raising=False)
    with DibbleClient(service["url"]) as anonymous:
        assert anonymous.health()["status"] == "ok"
        with pytest.raises(ServiceError) as info:
            anonymous.jobs()
        assert info.value.status == 401


def test_sigkill_of_a_worker_requeues_the_job_which_resumes(service, client):
    pool = service["app"].state.pool
    job_id = client.submit({"kind": "count", "steps": 60, "delay_s": 0.05})["id"]
    job = kit.wait_for(lambda: running_with_progress(client, job_id, 0.2), timeout=30,
                       what="the job to make progress")
    victim = pool.pids()[job["worker"]]
    os.kill(victim, signal.SIGKILL)
    job = client.wait(job_id, poll_s=0.1, timeout=40)
    result = client.result(job_id)
    assert job["state"] == "done" and job["attempts"] == 2
    assert 0 < result["resumed_from"] < 60  # continued from its checkpoint
    assert result["pid"] != victim
    kit.wait_for(lambda: pool.alive() == 2, timeout=30, what="the pool to replace the worker")


def test_cancel_ends_a_runner_that_ignores_it(service, client):
    pool = service["app"].state.pool
    restarts = pool.restarts
    job_id = client.submit({"kind": "count", "steps": 5000, "delay_s": 0.02,
                            "ignore_stop": True})["id"]
    job = kit.wait_for(lambda: running_with_progress(client, job_id, 0), timeout=30,
                       what="the job to start")
    pid = pool.pids()[job["worker"]]
    start = time.monotonic()
    client.cancel(job_id)
    job = client.wait(job_id, poll_s=0.1, timeout=10)
    assert job["state"] == "cancelled"
    assert time.monotonic() - start < 5
    kit.wait_for(lambda: pool.restarts > restarts and pool.alive() == 2, timeout=30,
                 what="the stopped worker to be replaced")
    assert pid not in pool.pids().values()
    # the replacement works
    assert client.wait(client.submit({"kind": "count", "steps": 2})["id"], poll_s=0.1,
                       timeout=30)["state"] == "done"


def test_raw_traversal_paths_are_refused(service, client):
    job_id = client.submit({"kind": "count", "steps": 1})["id"]
    client.wait(job_id, poll_s=0.1, timeout=30)
    host, port = service["url"].removeprefix("http://").split(":")
    for path in [f"/jobs/{job_id}/files/../../dibble.sqlite3",
                 f"/jobs/{job_id}/files/%2e%2e%2f%2e%2e%2fdibble.sqlite3",
                 f"/jobs/{job_id}/files/..%2f..%2fdibble.sqlite3",
                 f"/jobs/../dibble.sqlite3/files/x"]:
        with socket.create_connection((host, int(port)), timeout=10) as s:
            s.sendall(f"GET {path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer tok\r\n"
                      "Connection: close\r\n\r\n".encode())
            reply = b""
            while chunk := s.recv(65536):
                reply += chunk
        status = int(reply.split(b" ", 2)[1])
        assert status in (400, 404), (path, reply[:200])
        assert b"SQLite format" not in reply


def test_cli_submit_wait_jobs_status_fetch(service, client, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("DIBBLE_URL", service["url"])
    assert main(["submit", "count", "--steps", "4", "--delay-s", "0.05", "--wait"]) == 0
    out = capsys.readouterr()
    assert "count: 4" in out.out and "%" in out.err  # summary and the progress bar
    assert main(["jobs", "--json", "--state", "done"]) == 0
    jobs = json.loads(capsys.readouterr().out)
    job_id = jobs[0]["id"]
    assert main(["status", job_id, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["state"] == "done"
    assert main(["fetch", job_id, "--out", str(tmp_path / "got"), "--json"]) == 0
    fetched = {os.path.basename(p) for p in json.loads(capsys.readouterr().out)}
    assert fetched == {"count.json", "notes.txt", "result.json"}
    assert json.loads((tmp_path / "got" / "result.json").read_text())["count"] == 4
    assert main(["submit", "press", "--depth-mm", "50", "--speed-mm-s", "4"]) == 1
    assert "depth_mm" in capsys.readouterr().err
    assert main(["status", "nope"]) == 1
    assert "no job with id" in capsys.readouterr().err
    assert main(["cancel", job_id]) == 1  # already done: 409
