"""HTTP API with in-process (thread) workers."""
import json
import random
import sys
import types

import pytest
from fastapi.testclient import TestClient

import dibble_testkit as kit
from service.app import ServiceConfig, create_app
from worker.tasks import BUILTIN_RUNNERS, resolve_runner

FINAL = ("done", "failed", "cancelled")
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def make_client(tmp_path, **overrides):
    config = dict(data_dir=tmp_path / "data", workers=1, worker_mode="thread", token=None,
                  **kit.FAST)
    config.update(overrides)
    return TestClient(create_app(ServiceConfig(**config)))


@pytest.fixture
def client(tmp_path):
    with make_client(tmp_path) as c:
        yield c


@pytest.fixture
def idle(tmp_path):
    """A service without workers: jobs stay queued."""
    with make_client(tmp_path / "idle", workers=0) as c:
        yield c


def submit(client, **body):
    r = client.post("/jobs", json=body)
    assert r.status_code == 202, r.text
    return r.json()["id"]


def wait_state(client, job_id, states=FINAL, timeout=15):
    return kit.wait_for(lambda: (j := client.get(f"/jobs/{job_id}").json())["state"] in states
                        and j, timeout=timeout, what=f"job {job_id} to reach {states}")


def test_submit_run_and_fetch(client):
    r = client.post("/jobs", json={"kind": "count", "steps": 4})
    assert r.status_code == 202 and r.headers["location"] == f"/jobs/{r.json()['id']}"
    job_id = r.json()["id"]
    job = wait_state(client, job_id)
    assert job["state"] == "done" and job["progress"] == 1.0 and job["attempts"] == 1
    assert job["timings"]["run_time_s"] >= 0 and job["timings"]["finished_at"]
    result = client.get(f"/jobs/{job_id}/result").json()
    assert result["count"] == 4 and result["resumed_from"] == 0
    assert result["ratio"] is None  # NaN in the summary is served as null
    names = [f["name"] for f in client.get(f"/jobs/{job_id}/files").json()["files"]]
    assert names == ["count.json", "notes.txt"]  # no checkpoint folder, no temporaries
    r = client.get(f"/jobs/{job_id}/files/count.json")
    assert r.status_code == 200 and r.json() == {"count": 4}
    assert [j["id"] for j in client.get("/jobs", params={"state": "done"}).json()["jobs"]] \
        == [job_id]
    assert client.get("/jobs", params={"kind": "aor"}).json()["jobs"] == []


def test_progress_stage_and_eta_while_running(client):
    job_id = submit(client, kind="count", steps=60, delay_s=0.05)
    job = kit.wait_for(lambda: (j := client.get(f"/jobs/{job_id}").json())["progress"] > 0.1
                       and j, what="progress")
    assert job["state"] == "running" and job["stage"].startswith("step ")
    assert job["eta_s"] is not None and 0 < job["eta_s"] < 60
    assert job["worker"]
    client.post(f"/jobs/{job_id}/cancel")


def test_runner_exception_fails_the_job_with_its_message(client):
    job = wait_state(client, submit(client, kind="count", steps=5, fail_at=3))
    assert job["state"] == "failed"
    assert job["error"] == "blow-up at step 3: particle speed exceeded 1e3 m/s"
    r = client.get(f"/jobs/{job['id']}/result")
    assert r.status_code == 409 and "blow-up" in r.json()["detail"]


def test_missing_runner_module_fails_clearly(client):
    job = wait_state(client, submit(client, kind="ghost"))
    assert job["state"] == "failed"
    assert job["error"].startswith("kind ghost is not available in this installation")


def test_builtin_kinds_run_from_the_worker_runners():
    """Each built-in kind has its runner in worker/runners/, named after the kind, and it imports."""
    assert set(BUILTIN_RUNNERS) == {"aor", "press", "press-grid", "calibration", "diagnosis", "settle"}
    for kind, target in BUILTIN_RUNNERS.items():
        module, _, function = target.partition(":")
        assert module.startswith("worker.runners."), target
        assert function == f"run_{kind.replace('-', '_')}_job", target
        runner = resolve_runner(kind)
        assert callable(runner) and runner.__module__ == module, (kind, runner)


def test_runner_gets_the_executor(tmp_path):
    with make_client(tmp_path, executor="inline") as c:
        job = wait_state(c, submit(c, kind="fan", values=[1, 2, 3]))
        assert c.get(f"/jobs/{job['id']}/result").json() == {
            "squares": [1.0, 4.0, 9.0], "executor": "InlineExecutor"}


def test_cancel_queued_running_and_finished(client, idle):
    queued = submit(idle, kind="count")
    r = idle.post(f"/jobs/{queued}/cancel")
    assert r.status_code == 200 and r.json()["state"] == "cancelled"
    assert idle.post(f"/jobs/{queued}/cancel").status_code == 409

    job_id = submit(client, kind="count", steps=500, delay_s=0.02)
    wait_state(client, job_id, states=("running",))
    r = client.post(f"/jobs/{job_id}/cancel")
    assert r.json()["cancel_requested"]
    job = wait_state(client, job_id, timeout=3)
    assert job["state"] == "cancelled" and job["progress"] < 1


def test_not_found(client):
    for method, path in [("get", "/jobs/nope"), ("post", "/jobs/nope/cancel"),
                         ("get", "/jobs/nope/result"), ("get", "/jobs/nope/files"),
                         ("get", "/jobs/nope/files/run.h5"), ("get", "/jobs/..%2F..%2Fetc")]:
        r = getattr(client, method)(path)
        assert r.status_code == 404, (path, r.text)


def test_result_of_unfinished_job_is_409(idle):
    job_id = submit(idle, kind="count")
    r = idle.get(f"/jobs/{job_id}/result")
    assert r.status_code == 409 and "queued" in r.json()["detail"]


@pytest.mark.parametrize("body, field", [
    ({"kind": "press", "depth_mm": 50, "speed_mm_s": 6}, "depth_mm"),
    ({"kind": "press", "depth_mm": 5, "speed_mm_s": -1}, "speed_mm_s"),
    ({"kind": "aor", "fidelity": "ultra"}, "fidelity"),
    ({"kind": "teleport"}, "kind"),
    ({"kind": "settle", "n_particles": 10**9}, "n_particles"),
    ([], "body"),
])
def test_invalid_spec_is_422_naming_the_field(idle, body, field):
    r = idle.post("/jobs", json=body)
    assert r.status_code == 422
    detail = r.json()["detail"]
    assert field in [d["field"] for d in detail]
    assert r.json()["message"].startswith(field)
    assert idle.get("/jobs").json()["jobs"] == []


def test_malformed_requests_are_4xx(idle):
    r = idle.post("/jobs", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422 and "not valid JSON" in r.json()["message"]
    assert idle.post("/jobs", content=b"\xff\xfe").status_code == 422
    assert idle.post("/jobs", content=b"x" * 70_000).status_code == 413
    chunked = iter([b"x" * 40_000, b"x" * 40_000])  # no Content-Length
    assert idle.post("/jobs", content=chunked).status_code == 413
    r = idle.get("/jobs", params={"state": "sleeping"})
    assert r.status_code == 422 and "queued, running" in r.json()["message"]
    assert idle.get("/jobs", params={"kind": "nope"}).status_code == 422
    assert idle.get("/jobs", params={"limit": 0}).status_code == 422


def test_service_limits(tmp_path):
    with make_client(tmp_path, workers=0, max_particles=1000, max_sim_time_s=0.5,
                     max_queued=2) as c:
        r = c.post("/jobs", json={"kind": "settle", "n_particles": 2000})
        assert r.status_code == 422 and "limit of 1000 particles" in r.json()["message"]
        r = c.post("/jobs", json={"kind": "settle", "sim_time_s": 1.0})
        assert r.status_code == 422 and r.json()["detail"][0]["field"] == "sim_time_s"
        submit(c, kind="count")
        submit(c, kind="count")
        r = c.post("/jobs", json={"kind": "count"})
        assert r.status_code == 429 and "queue is full" in r.json()["detail"]
        assert r.headers["retry-after"]


def test_file_names_cannot_leave_the_job_folder(client, tmp_path):
    job_id = submit(client, kind="count", steps=1)
    wait_state(client, job_id)
    job_dir = tmp_path / "data" / "jobs" / job_id
    (job_dir / ".hidden").write_text("secret")
    (job_dir / "run.h5.partial").write_text("half")
    (tmp_path / "outside.txt").write_text("secret")
    (job_dir / "link.txt").symlink_to(tmp_path / "outside.txt")
    # (a bare ".." is resolved by the HTTP client itself, to /jobs/{id})
    for name in ["..%2F..%2Fdibble.sqlite3", "../../dibble.sqlite3", "%2e%2e",
                 ".hidden", "run.h5.partial", "link.txt", "%2Fetc%2Fpasswd", "checkpoint",
                 "..%5C..%5Cdibble.sqlite3", "count.json%00.png"]:
        r = client.get(f"/jobs/{job_id}/files/{name}")
        assert r.status_code == 404, (name, r.status_code)
        assert b"secret" not in r.content and b"SQLite" not in r.content
    names = [f["name"] for f in client.get(f"/jobs/{job_id}/files").json()["files"]]
    assert names == ["count.json", "notes.txt"]


def test_token_auth(tmp_path):
    with make_client(tmp_path, workers=0, token="s3cret") as c:
        assert c.get("/health").status_code == 200
        assert c.get("/health").json()["auth_required"] is True
        for path in ["/jobs", "/jobs/x", "/parameter-sets", "/reference-data"]:
            r = c.get(path)
            assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
        assert c.post("/jobs", json={"kind": "count"}).status_code == 401
        wrong = {"Authorization": "Bearer guess"}
        assert c.get("/jobs", headers=wrong).status_code == 401
        assert c.get("/jobs", headers={"Authorization": "Basic czNjcmV0"}).status_code == 401
        right = {"Authorization": "Bearer s3cret"}
        assert c.get("/jobs", headers=right).status_code == 200
        assert c.post("/jobs", json={"kind": "count"}, headers=right).status_code == 202


def test_token_from_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("DIBBLE_TOKEN", "env-token")
    config = ServiceConfig(data_dir=tmp_path, workers=0)
    with TestClient(create_app(config)) as c:
        assert c.get("/jobs").status_code == 401
        assert c.get("/jobs", headers={"Authorization": "Bearer env-token"}).status_code == 200


def test_parameter_sets(idle, monkeypatch):
    monkeypatch.setitem(sys.modules, "dem.parameter_sets", None)  # import fails
    r = idle.get("/parameter-sets")
    assert r.status_code == 503 and "not available" in r.json()["detail"]
    stub = types.ModuleType("dem.parameter_sets")
    stub.list_parameter_sets = lambda: [{"name": "xia2025", "factors": {"G": 0.4279}}]
    monkeypatch.setitem(sys.modules, "dem.parameter_sets", stub)
    assert idle.get("/parameter-sets").json() == [{"name": "xia2025", "factors": {"G": 0.4279}}]


def test_reference_data(tmp_path):
    empty = tmp_path / "none"
    with make_client(tmp_path, workers=0, reference_dir=empty) as c:
        r = c.get("/reference-data")
        assert r.status_code == 503 and "not installed" in r.json()["detail"]
    ref = tmp_path / "ref"
    ref.mkdir()
    (ref / "pressing_measured.csv").write_text("depth_mm,speed_mm_s,ZE_mm\n5,4,2.412\n")
    with make_client(tmp_path, workers=0, reference_dir=ref) as c:
        data = c.get("/reference-data").json()["datasets"]
        assert data["pressing_measured"]["rows"] == [
            {"depth_mm": 5, "speed_mm_s": 4, "ZE_mm": 2.412}]
        r = c.get("/reference-data/pressing_measured.csv")
        assert r.status_code == 200 and r.text.startswith("depth_mm,")
        assert c.get("/reference-data/..%2Fsecret").status_code == 404
        assert c.get("/reference-data/other").status_code == 404


def test_jobs_survive_a_restart(tmp_path):
    with make_client(tmp_path, workers=0) as c:
        keep = submit(c, kind="count", steps=3)
        dropped = submit(c, kind="count")
        c.post(f"/jobs/{dropped}/cancel")
    with make_client(tmp_path) as c:
        assert {j["id"] for j in c.get("/jobs").json()["jobs"]} == {keep, dropped}
        assert wait_state(c, keep)["state"] == "done"
        assert c.get(f"/jobs/{dropped}").json()["state"] == "cancelled"


def test_stopping_the_service_requeues_a_running_job_which_then_resumes(tmp_path):
    with make_client(tmp_path) as c:
        job_id = submit(c, kind="count", steps=80, delay_s=0.03)
        kit.wait_for(lambda: c.get(f"/jobs/{job_id}").json()["progress"] > 0.2,
                     what="progress")
    with make_client(tmp_path, workers=0) as c:
        job = c.get(f"/jobs/{job_id}").json()
        assert job["state"] == "queued" and job["stage"] == "re-queued: worker stopped"
    with make_client(tmp_path) as c:
        job = wait_state(c, job_id)
        result = c.get(f"/jobs/{job_id}/result").json()
        assert job["state"] == "done" and 0 < result["resumed_from"] < 80


def test_health_and_docs(client):
    health = client.get("/health").json()
    assert health["status"] == "ok" and health["workers"]["alive"] == 1
    assert client.get("/docs").status_code == 200
    schema = client.get("/openapi.json").json()
    body = schema["paths"]["/jobs"]["post"]["requestBody"]["content"]["application/json"]
    assert body["schema"]["discriminator"]["propertyName"] == "kind"
    assert "PressSpec" in schema["components"]["schemas"]


def test_random_bodies_never_cause_a_server_error(idle):
    rng = random.Random(7)
    junk = [None, True, -1, 0, 1e308, -1e-9, "", "x" * 300, "../../etc", [], {}, [1, "a"],
            {"factors": {"A": "high"}}, {"factors": {"G": 1e9}}, 2**70]
    fields = ["kind", "depth_mm", "speed_mm_s", "params", "fidelity", "seed", "n_particles",
              "sim_time_s", "depths_mm", "target", "measured", "effects", "steps"]
    kinds = ["aor", "press", "press-grid", "calibration", "diagnosis", "settle", "count", "?"]
    for _ in range(150):
        body = {"kind": rng.choice(kinds)}
        for name in rng.sample(fields, rng.randint(0, 4)):
            body[name] = rng.choice(junk)
        r = idle.post("/jobs", content=json.dumps(body))
        assert r.status_code in (202, 422, 429), (body, r.text)
        if r.status_code == 422:
            assert all(d["field"] and d["msg"] for d in r.json()["detail"])


def test_a_diagnosis_job_on_the_surrogate_runs_end_to_end(client):
    job_id = submit(client, kind="diagnosis", simulator="surrogate", fidelity="quick",
                    effects=["material_stiffness", "wall_friction"], holdout_depth_mm=15, beds=2,
                    pool_speeds_mm_s=6, heldout_from="grid")
    job = wait_state(client, job_id, timeout=120)
    assert job["state"] == "done", job
    result = client.get(f"/jobs/{job_id}/result").json()
    assert result["simulator"] == "surrogate"
    assert result["beds"] == 2 and result["pooled_speed_mm_s"] == 6 and result["heldout_from"] == "grid"
    assert {r["effect"] for r in result["ranking"]} >= {"material_stiffness", "wall_friction"}
    names = {f["name"] for f in client.get(f"/jobs/{job_id}/files").json()["files"]}
    assert {"diagnosis.h5", "diagnosis.json"} <= names


# -- issue 32: deep JSON, strict numbers, no complete file for a cancelled job ---------
DEEP = [b"[" * 2000 + b"]" * 2000,                                  # ~4 kB, depth 2000
        b'{"a":' * 2000 + b"1" + b"}" * 2000,
        b'{"kind": "aor", "params": ' + b"[" * 1500 + b"]" * 1500 + b"}",
        b'{"kind": "count", "steps": ' + b"[" * 900 + b"]" * 900 + b"}",   # under json's limit
        b'{"kind": "diagnosis", "measured": ' + b"[" * 40 + b"]" * 40 + b"}"]


@pytest.mark.parametrize("token", [None, "s3cret"])
def test_deeply_nested_json_is_4xx_not_500(tmp_path, token):
    headers = {"Authorization": f"Bearer {token}", "content-type": "application/json"}
    with make_client(tmp_path, workers=0, token=token) as c:
        for body in DEEP:
            r = c.post("/jobs", content=body, headers=headers)
            assert r.status_code == 422, (body[:40], r.status_code, r.text[:200])
            assert "nested too deeply" in r.json()["message"]
        # an endpoint that takes no body ignores one
        job_id = submit(c, kind="count") if token is None else c.post(
            "/jobs", json={"kind": "count"}, headers=headers).json()["id"]
        r = c.post(f"/jobs/{job_id}/cancel", content=DEEP[0], headers=headers)
        assert r.status_code == 200 and r.json()["state"] == "cancelled"
        assert [j["id"] for j in c.get("/jobs", headers=headers).json()["jobs"]] == [job_id]


def test_a_spec_of_ordinary_depth_is_still_accepted(idle):
    submit(idle, kind="diagnosis", simulator="surrogate",
           measured=[{"depth_mm": 5, "speed_mm_s": 4, "ZE_mm": 2.4},
                     {"depth_mm": 5, "speed_mm_s": 8, "ZE_mm": 2.6},
                     {"depth_mm": 10, "speed_mm_s": 4, "ZE_mm": 6.1}],
           params={"factors": {"A": 0.5, "G": 0.4}})


@pytest.mark.parametrize("body, field", [
    ({"kind": "press", "depth_mm": True, "speed_mm_s": 6}, "depth_mm"),
    ({"kind": "press", "depth_mm": "5", "speed_mm_s": 6}, "depth_mm"),
    ({"kind": "press", "depth_mm": 5, "speed_mm_s": "6.0"}, "speed_mm_s"),
    ({"kind": "aor", "seed": "5"}, "seed"),
    ({"kind": "aor", "seed": True}, "seed"),
    ({"kind": "aor", "seed": 5.5}, "seed"),
    ({"kind": "settle", "n_particles": "100"}, "n_particles"),
    ({"kind": "settle", "sim_time_s": False}, "sim_time_s"),
    ({"kind": "press-grid", "depths_mm": [5, "10"]}, "depths_mm.1"),
    ({"kind": "calibration", "target": "30"}, "target"),
    ({"kind": "calibration", "max_runs": True}, "max_runs"),
    ({"kind": "calibration", "drop_failed": 1}, "drop_failed"),
    ({"kind": "diagnosis", "beds": "2"}, "beds"),
    ({"kind": "diagnosis", "holdout_depth_mm": True}, "holdout_depth_mm"),
    ({"kind": "diagnosis", "measured": [{"depth_mm": 5, "speed_mm_s": 4, "ZE_mm": "2.4"}]},
     "measured.0.ZE_mm"),
])
def test_numeric_fields_are_strict(idle, body, field):
    r = idle.post("/jobs", json=body)
    assert r.status_code == 422, r.text
    assert field in [d["field"] for d in r.json()["detail"]], r.json()
    assert idle.get("/jobs").json()["jobs"] == []


def test_integers_are_numbers_and_stay_accepted(idle):
    job_id = submit(idle, kind="press", depth_mm=10, speed_mm_s=6, seed=3)
    assert idle.get(f"/jobs/{job_id}").json()["spec"] == {
        "kind": "press", "depth_mm": 10.0, "speed_mm_s": 6.0, "params": "xia2025",
        "fidelity": "standard", "seed": 3}


def test_a_whole_float_is_an_integer_as_the_schema_says(idle):
    """JSON Schema's ``integer`` admits 3.0 (schemathesis sends it as valid data)."""
    job_id = submit(idle, kind="calibration", seed=3.0, max_runs=80.0, max_attempts=2.0)
    spec = idle.get(f"/jobs/{job_id}").json()["spec"]
    assert (spec["seed"], spec["max_runs"], spec["max_attempts"]) == (3, 80, 2)
    assert all(type(spec[k]) is int for k in ("seed", "max_runs", "max_attempts"))
    submit(idle, kind="count", steps=3.0)


@pytest.mark.parametrize("then, state", [("raise_cancelled", "cancelled"),
                                         ("return", "cancelled"), ("fail", "failed")])
def test_a_cancelled_or_failed_job_has_no_complete_result_file(client, tmp_path, then, state):
    from dem.io import is_complete, read_snapshot

    job_id = submit(client, kind="write", then=then)
    path = tmp_path / "data" / "jobs" / job_id / "run.h5"
    if state == "cancelled":
        kit.wait_for(lambda: client.get(f"/jobs/{job_id}").json()["stage"] == "written",
                     what="the result file")
        assert is_complete(path)  # what a runner may leave behind while a cancel comes
        client.post(f"/jobs/{job_id}/cancel")
    job = wait_state(client, job_id)
    assert job["state"] == state
    assert path.exists() and not is_complete(path)
    assert read_snapshot(path, -1)[2]["radius"].tolist() == [1e-3]  # the data are kept
    names = [f["name"] for f in client.get(f"/jobs/{job_id}/files").json()["files"]]
    assert "run.h5" in names
