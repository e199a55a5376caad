"""A job's log (worker/joblog.py, log.txt in the job's folder) and GET /jobs/{id}/log: its
lines from the service, the worker and the store, the rate of progress lines, the tail, and
the answers against the OpenAPI description."""
import re
import threading

import pytest
import schemathesis
from fastapi.testclient import TestClient

import dibble_testkit as kit
from service.app import ServiceConfig, create_app
from worker import joblog
from worker.store import JobStore

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")
LINE = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z (.+)$")
FINAL = ("done", "failed", "cancelled")


def make_client(tmp_path, **overrides):
    config = dict(data_dir=tmp_path / "data", workers=1, worker_mode="thread", token=None,
                  **kit.FAST)
    return TestClient(create_app(ServiceConfig(**{**config, **overrides})))


def wait_state(client, job_id, timeout=20):
    return kit.wait_for(lambda: (j := client.get(f"/jobs/{job_id}").json())["state"] in FINAL
                        and j, timeout=timeout, what=f"job {job_id} to end")


def texts(body: str) -> list[str]:
    """The lines' texts, each line checked for its timestamp."""
    assert body == "" or body.endswith("\n")
    out = []
    for line in body.splitlines():
        m = LINE.match(line)
        assert m, line
        out.append(m.group(1))
    return out


def validated(app, path, status=200, query=None, **params):
    """One call of a documented route, checked against the description."""
    schema = schemathesis.openapi.from_asgi(
        "/openapi.json", app, config=schemathesis.Config.from_dict({"generation": {"database": "none"}}))
    case = schema[path]["GET"].Case(path_parameters=params, query=query or {})
    response = case.call_and_validate()
    assert response.status_code == status, (path, params, response.text)
    return response


def test_a_count_job_logs_its_stages_and_tail_limits_the_lines(tmp_path):
    with make_client(tmp_path) as c:
        job_id = c.post("/jobs", json={"kind": "count", "steps": 30, "delay_s": 0.1}).json()["id"]
        assert wait_state(c, job_id)["state"] == "done"
        r = c.get(f"/jobs/{job_id}/log")
        assert r.status_code == 200 and r.headers["content-type"] == "text/plain; charset=utf-8"
        lines = texts(r.text)
        assert lines[0] == "queued: a count job"
        assert re.fullmatch(r"running: claimed by worker \S+ \(attempt 1 of 3\)", lines[1]), lines[1]
        progress = lines[2:-1]
        assert progress[0] == "3 % step 1/30" and progress[-1] == "100 % step 30/30"
        assert all(re.fullmatch(r"\d+ % step \d+/30", p) for p in progress), progress
        # 3 s of counting: about one progress line a second, not one per step
        assert 3 <= len(progress) <= 12, progress
        assert lines[-1] == "done"
        tail = texts(c.get(f"/jobs/{job_id}/log", params={"tail": 2}).text)
        assert tail == lines[-2:]
        assert texts(c.get(f"/jobs/{job_id}/log", params={"tail": 10000}).text) == lines
        # the log is not a result file
        names = [f["name"] for f in c.get(f"/jobs/{job_id}/files").json()["files"]]
        assert names == ["count.json", "notes.txt"]
        r = c.get(f"/jobs/{job_id}/files/log.txt")
        assert r.status_code == 404 and f"GET /jobs/{job_id}/log" in r.json()["detail"]
        assert (c.app.state.store.job_dir(job_id) / "log.txt").is_file()


@pytest.mark.parametrize("tail", ["0", "10001", "-3", "many"])
def test_tail_out_of_range_is_a_422_naming_it_and_the_range(tmp_path, tail):
    with make_client(tmp_path, workers=0) as c:
        job_id = c.post("/jobs", json={"kind": "count"}).json()["id"]
        r = c.get(f"/jobs/{job_id}/log", params={"tail": tail})
        assert r.status_code == 422
        (problem,) = r.json()["detail"]
        assert problem["field"] == "tail" and problem["allowed"] == "an integer in [1, 10000]"
        assert r.json()["message"].startswith("tail: ") and "[1, 10000]" in r.json()["message"]


def test_a_failed_and_a_cancelled_job_log_how_they_ended(tmp_path):
    with make_client(tmp_path) as c:
        failed = c.post("/jobs", json={"kind": "count", "steps": 5, "fail_at": 2}).json()["id"]
        assert wait_state(c, failed)["state"] == "failed"
        lines = texts(c.get(f"/jobs/{failed}/log").text)
        assert lines[-1] == "failed: blow-up at step 2: particle speed exceeded 1e3 m/s"
        assert "40 % step 2/5" in lines  # the last message before the failure is kept
        running = c.post("/jobs", json={"kind": "count", "steps": 400, "delay_s": 0.05}).json()["id"]
        kit.wait_for(lambda: c.get(f"/jobs/{running}").json()["progress"] > 0, what="progress")
        queued = c.post("/jobs", json={"kind": "count"}).json()["id"]
        c.post(f"/jobs/{queued}/cancel")
        c.post(f"/jobs/{running}/cancel")
        assert wait_state(c, running)["state"] == "cancelled"
        lines = texts(c.get(f"/jobs/{running}/log").text)
        assert "cancel requested; the worker stops the job at its next heartbeat" in lines
        assert lines[-1] == "cancelled"
        assert texts(c.get(f"/jobs/{queued}/log").text) == ["queued: a count job",
                                                             "cancelled while queued"]


def test_a_lost_worker_is_logged_as_a_retry(tmp_path):
    store = JobStore(tmp_path / "data", max_attempts=2)
    job_id = store.submit("count", {"kind": "count"})
    assert store.claim("w1", lease_s=0.0)["id"] == job_id  # a lease that has run out at once
    assert store.claim("w2", lease_s=0.0)["id"] == job_id  # re-queued by this claim, taken again
    store.requeue_expired()                                 # lost again: the last attempt
    lines = texts("".join(line + "\n" for line in joblog.tail(joblog.log_path(store.job_dir(job_id)), 50)))
    assert lines == [
        "queued: a count job",
        "running: claimed by worker w1 (attempt 1 of 2)",
        "re-queued: the lease of worker w1 expired (attempt 1 of 2); it will be retried",
        "running: claimed by worker w2 (attempt 2 of 2)",
        "failed: its worker was lost 2 times (last: w2); giving up"]


def test_the_log_route_matches_the_description(tmp_path):
    app = create_app(ServiceConfig(data_dir=tmp_path / "data", workers=0, token=None, **kit.FAST))
    store = app.state.store
    job_id = store.submit("count", {"kind": "count"})
    body = validated(app, "/jobs/{job_id}/log", job_id=job_id, query={"tail": 5}).text
    assert texts(body) == ["queued: a count job"]
    validated(app, "/jobs/{job_id}/log", 404, job_id="0123456789ab")
    validated(app, "/jobs/{job_id}/log", 422, job_id=job_id, query={"tail": 0})
    with TestClient(app) as c:
        operation = c.get("/openapi.json").json()["paths"]["/jobs/{job_id}/log"]["get"]
    (tail,) = operation["parameters"][1:]
    assert tail["name"] == "tail" and tail["schema"]["minimum"] == 1 and \
        tail["schema"]["maximum"] == 10000 and tail["schema"]["default"] == 200
    assert list(operation["responses"]["200"]["content"]) == ["text/plain"]
    # a job without a log (one queued before the service kept logs) has an empty one
    joblog.log_path(store.job_dir(job_id)).unlink()
    assert validated(app, "/jobs/{job_id}/log", job_id=job_id).text == ""


def test_progress_lines_come_about_once_a_second_and_no_stage_is_lost():
    now = [0.0]
    lines = []
    log = joblog.ProgressLog(lines.append, interval_s=1.0, stage_gap_s=0.2, clock=lambda: now[0])
    for i in range(1, 101):          # 100 steps in 2 s
        log.report(i / 100, f"pb: run {i}/100")
        now[0] += 0.02
    assert lines == ["1 % pb: run 1/100", "51 % pb: run 51/100"]
    log.report(1.0, "steepest: level 1/5")     # a stage change: logged at once
    now[0] += 0.05
    log.report(1.0, "steepest: level 2/5")     # held back
    log.report(1.0, "bbd: run 1/15")           # a stage change within the gap: held, kept
    log.report(1.0, "bbd: run 2/15")           # does not replace the held stage change
    assert lines[-1] == "100 % steepest: level 1/5"
    log.flush()                                # not due yet
    now[0] += 0.2
    log.flush()                                # due: the heartbeat logs it
    assert lines[-1] == "100 % bbd: run 1/15"
    log.report(None, "writing results")
    log.flush(force=True)                      # the job ended
    assert lines[-1] == "writing results" and len(lines) == 5


def test_lines_of_several_writers_stay_whole(tmp_path):
    def write(k):
        for i in range(200):
            joblog.append(tmp_path, f"writer {k} line {i} " + "x" * 300)
    threads = [threading.Thread(target=write, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    lines = (tmp_path / "log.txt").read_text().splitlines()
    assert len(lines) == 800 and all(re.fullmatch(LINE.pattern[:-5] + r"writer \d line \d+ x{300}$", l)
                                      for l in lines)
    assert joblog.tail(tmp_path / "log.txt", 3) == lines[-3:]
    assert joblog.tail(tmp_path / "log.txt", 3, block=7) == lines[-3:]   # reads across blocks
    joblog.append(tmp_path, "an error\nwith a second line\n")
    assert joblog.tail(tmp_path / "log.txt", 1)[0].endswith(" an error | with a second line")
    assert joblog.tail(tmp_path / "missing.txt", 5) == []
