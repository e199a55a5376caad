"""The OpenAPI description is the server (schemathesis against the live ASGI app), and
/docs and /redoc work offline."""
import math
import re
import tempfile
from pathlib import Path

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings

import dibble_testkit as kit
from schemathesis.openapi.checks import RejectedPositiveData
from schemathesis.specs.openapi.checks import positive_data_acceptance
from service import specs
from service.app import ServiceConfig, create_app

TOKEN = "s3cret"
BEARER = {"Authorization": f"Bearer {TOKEN}"}
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")
# schemathesis's fixture loader (schemathesis.pytest.from_fixture) fails on pytest 9.2
# ('Function' object has no attribute '_nodeid'), so the fuzzed apps are built at import,
# each in a temporary data folder that is removed when the process ends.
_DATA = tempfile.TemporaryDirectory(prefix="dibble-openapi-")
APPS = {}


def make_app(data_dir, token, **overrides):
    """An app without workers: submitted jobs stay queued, nothing runs."""
    return create_app(ServiceConfig(data_dir=data_dir, workers=0, token=token, **kit.FAST,
                                    **overrides))


def load(app, token):
    """The app's description as schemathesis loads it: every check, no stateful phase."""
    config = {"seed": 32, "generation": {"mode": "all", "database": "none"},
              "phases": {"stateful": {"enabled": False}}}
    if token is not None:
        config["auth"] = {"openapi": {"HTTPBearer": {"bearer": token}}}
    return schemathesis.openapi.from_asgi("/openapi.json", app,
                                          config=schemathesis.Config.from_dict(config))


def fuzzed(token):
    APPS[token] = app = make_app(Path(_DATA.name) / ("token" if token else "open"), token)
    return load(app, token)


def _breaks_a_cross_field_rule(field, body) -> bool:
    """Whether ``body`` breaks the rule that the description's ``x-cross-field-rules`` states
    for ``field`` (checked here, not taken from the server's answer)."""
    rows = body.get("measured", "reference")
    if not isinstance(rows, list):
        return False
    depths = {row["depth_mm"] for row in rows}
    if field == "measured":
        return len(depths) < 2
    holdout = body.get("holdout_depth_mm")
    return field == "holdout_depth_mm" and holdout is not None and \
        not any(math.isclose(holdout, d) for d in depths)


def positive_data_accepted_but_for_cross_field_rules(ctx, response, case):
    """schemathesis' positive_data_acceptance, except a 422 whose every error is a rule the
    description states outside the JSON schema (``x-cross-field-rules`` of the body's kind:
    a JSON schema cannot compare one value with another) and that the body breaks."""
    try:
        return positive_data_acceptance(ctx, response, case)
    except RejectedPositiveData:
        body = case.body if isinstance(case.body, dict) else {}
        schema = case.operation.schema.raw_schema["components"]["schemas"]
        model = specs.SPEC_MODELS.get(body.get("kind"))
        rules = schema.get(model.__name__, {}).get("x-cross-field-rules", {}) if model else {}
        detail = response.json().get("detail", []) if response.status_code == 422 else []
        if not detail or not all(d["type"] == specs.RUN_LIMIT and d["field"] in rules
                                 and _breaks_a_cross_field_rule(d["field"], body) for d in detail):
            raise


@schemathesis.pytest.parametrize(open=fuzzed(None), token=fuzzed(TOKEN))
@settings(max_examples=6, deadline=None, database=None, suppress_health_check=list(HealthCheck))
def test_the_server_matches_its_description(case):
    """Examples, coverage and fuzzing phases, positive and negative data, all checks (valid
    data is accepted but where it breaks a rule the description states beside its schema)."""
    case.call_and_validate(excluded_checks=[positive_data_acceptance],
                           additional_checks=[positive_data_accepted_but_for_cross_field_rules])


def test_the_rules_beside_the_schema_are_the_diagnosis_two_and_refused_as_stated(tmp_path):
    with TestClient(make_app(tmp_path / "data", None)) as c:
        parts = c.get("/openapi.json").json()["components"]["schemas"]
        assert {name for name, part in parts.items() if "x-cross-field-rules" in part} == {"DiagnosisSpec"}
        rules = parts["DiagnosisSpec"]["x-cross-field-rules"]
        assert set(rules) == {"measured", "holdout_depth_mm"}
        row = {"depth_mm": 5, "speed_mm_s": 4, "ZE_mm": 2.4}
        one_depth = [row, {**row, "speed_mm_s": 6}, {**row, "speed_mm_s": 8}]
        two = one_depth[:2] + [{**row, "depth_mm": 10}]
        for body, field in [({"measured": one_depth}, "measured"),
                            ({"measured": two, "holdout_depth_mm": 7.5}, "holdout_depth_mm")]:
            body = {"kind": "diagnosis", "simulator": "surrogate", **body}
            assert _breaks_a_cross_field_rule(field, body)
            r = c.post("/jobs", json=body)
            assert r.status_code == 422
            assert [(d["field"], d["type"]) for d in r.json()["detail"]] == [(field, "run_limit")]
        body = {"kind": "diagnosis", "simulator": "surrogate", "measured": two, "holdout_depth_mm": 10}
        assert not _breaks_a_cross_field_rule("holdout_depth_mm", body)
        assert c.post("/jobs", json=body).status_code == 202


@pytest.mark.parametrize("token", [None, TOKEN])
def test_the_fuzzed_jobs_did_not_run(token):
    store = APPS[token].state.store
    jobs = store.list_jobs(limit=1000)
    assert all(j["state"] in ("queued", "cancelled") and j["started_at"] is None
               for j in jobs), [(j["kind"], j["state"]) for j in jobs]


@pytest.mark.parametrize("token", [None, TOKEN])
def test_answers_about_an_existing_job_match_the_description(tmp_path, token):
    """What fuzzing cannot reach (it does not know a job id): files, results, conflicts."""
    app = make_app(tmp_path / "data", token)
    schema = load(app, token)
    headers = BEARER if token else {}
    store = app.state.store
    spec = {"kind": "count", "steps": 3, "delay_s": 0.0, "fail_at": None, "ignore_stop": False}
    done, queued = store.submit("count", spec), store.submit("count", spec)
    assert store.claim("test-worker", 30.0)["id"] == done
    folder = store.job_dir(done)
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in [("count.json", b'{"count": 3}'), ("notes.txt", b"counted\n"),
                       ("run.h5", b"\x89HDF\r\n\x1a\n"), ("run.xdmf", b"<Xdmf/>"),
                       ("plot.png", b"\x89PNG\r\n\x1a\n"), ("table.csv", b"a,b\n1,2\n"),
                       ("raw.bin", b"\x00\x01")]:
        (folder / name).write_bytes(data)
    assert store.finish(done, "test-worker", {"count": 3, "files": ["count.json"]})

    def check(path, method="GET", status=200, **params):
        case = schema[path][method].Case(path_parameters=params, headers=headers)
        response = case.call_and_validate()
        assert response.status_code == status, (path, params, response.text)
        return response

    listed = check("/jobs/{job_id}/files", job_id=done).json()["files"]
    assert len(listed) == 7
    for item in listed:
        r = check("/jobs/{job_id}/files/{name}", job_id=done, name=item["name"])
        assert r.headers["content-type"][0].split(";")[0] == item["media_type"]
    check("/jobs/{job_id}/files/{name}", status=404, job_id=done, name="missing.h5")
    check("/jobs/{job_id}/files", status=200, job_id=queued)
    check("/jobs/{job_id}", job_id=done)
    check("/jobs/{job_id}/result", job_id=done)
    check("/jobs/{job_id}/result", status=409, job_id=queued)
    check("/jobs/{job_id}/cancel", "POST", status=409, job_id=done)
    check("/jobs/{job_id}/cancel", "POST", status=200, job_id=queued)
    check("/reference-data/{name}", name="pressing_measured.csv")
    check("/reference-data/{name}", status=404, name="nope")


def test_the_description_has_a_token_only_where_the_server_wants_one(tmp_path):
    with TestClient(make_app(tmp_path / "open", None)) as c:
        open_schema = c.get("/openapi.json").json()
    with TestClient(make_app(tmp_path / "token", TOKEN)) as c:
        guarded = c.get("/openapi.json").json()
    assert "securitySchemes" not in open_schema.get("components", {})
    assert guarded["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
    for schema, secured in [(open_schema, False), (guarded, True)]:
        for path, operations in schema["paths"].items():
            for method, op in operations.items():
                wants = secured and path != "/health"
                assert ("security" in op) == wants, (method, path)
                assert ("401" in op["responses"]) == wants, (method, path)


def test_the_description_lists_the_checked_values(tmp_path):
    app = make_app(tmp_path / "data", None, max_particles=5000, max_sim_time_s=0.5)
    with TestClient(app) as c:
        schema = c.get("/openapi.json").json()
        (kind,) = [p for p in schema["paths"]["/jobs"]["get"]["parameters"]
                   if p["name"] == "kind"]
        assert kind["schema"]["anyOf"][0]["enum"] == list(specs.SPEC_MODELS)
        assert "count" in specs.SPEC_MODELS  # a kind registered at run time is listed
        assert c.get("/jobs", params={"kind": "count"}).status_code == 200
        assert c.get("/jobs", params={"kind": "nope"}).status_code == 422
    parts = schema["components"]["schemas"]
    diagnosis = parts["DiagnosisSpec"]
    assert diagnosis["required"][0] == "kind"
    name, obj = diagnosis["properties"]["params"]["anyOf"]
    assert set(name["enum"]) == specs.known_parameter_set_names()
    assert obj["required"] == ["factors"] and obj["additionalProperties"] is False
    assert obj["properties"]["factors"]["properties"]["C"]["exclusiveMinimum"] == 0
    rows = diagnosis["properties"]["measured"]["anyOf"][1]
    assert (rows["minItems"], rows["maxItems"]) == (3, 1000)
    settle = parts["SettleSpec"]["properties"]
    assert settle["n_particles"]["maximum"] == 5000 and settle["sim_time_s"]["maximum"] == 0.5
    errors = schema["paths"]["/reference-data/{name}"]["get"]["responses"]
    assert list(errors["404"]["content"]) == ["application/json"]
    assert list(errors["200"]["content"]) == ["text/csv"]


def test_405_names_every_method_of_the_path(tmp_path):
    with TestClient(make_app(tmp_path / "data", None)) as c:
        r = c.request("OPTIONS", "/jobs")
        assert r.status_code == 405 and r.headers["allow"] == "GET, POST"
        r = c.delete("/jobs/abc")
        assert r.status_code == 405 and r.headers["allow"] == "GET"


LOCAL_TYPES = {".js": ("text/javascript", "application/javascript"), ".css": ("text/css",),
               ".png": ("image/png",), ".json": ("application/json",)}


@pytest.mark.parametrize("token", [None, TOKEN])
@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_docs_pages_load_only_local_assets(tmp_path, token, page):
    """No CDN: every script, style and icon, and the description, come from the app.
    Like /openapi.json, the pages and their assets need no token."""
    with TestClient(make_app(tmp_path / "data", token)) as c:
        r = c.get(page)
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
        urls = re.findall(r'(?:src|href|spec-url)="([^"]+)"|url: \'([^\']+)\'', r.text)
        urls = [a or b for a, b in urls]
        assert len(urls) >= 3, r.text
        assert not re.search(r"https?://|//cdn|googleapis", r.text), r.text
        for url in urls:
            assert url.startswith("/") and not url.startswith("//"), url
            asset = c.get(url)
            assert asset.status_code == 200, url
            media = asset.headers["content-type"].split(";")[0]
            assert media in LOCAL_TYPES[Path(url).suffix], (url, media)
            assert len(asset.content) > 1000, url
        if page == "/docs":
            assert c.get("/docs/oauth2-redirect").status_code == 200


def test_every_example_job_of_the_description_is_one_the_server_accepts(tmp_path):
    with TestClient(make_app(tmp_path / "data", None)) as c:
        body = c.get("/openapi.json").json()["paths"]["/jobs"]["post"]["requestBody"]
        examples = body["content"]["application/json"]["examples"]
        assert {"press", "aor", "settle"} <= set(examples)
        for name, example in examples.items():
            r = c.post("/jobs", json=example["value"])
            assert r.status_code == 202, (name, r.text)
