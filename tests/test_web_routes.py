"""The routes of the browser UI (service/web) without a browser: the pages and their static
files, and the three JSON routes it adds (/jobs/{id}/profiles, /jobs/{id}/campaign,
/jobs/{id}/repose), checked against the OpenAPI description."""
import json
import tomllib
from pathlib import Path

import pytest
import schemathesis
from fastapi.testclient import TestClient

import dibble_testkit as kit
import web_kit
from service.app import ServiceConfig, create_app
from service.web import router as web

TOKEN = "s3cret"
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")
PAGES = ["/", "/submit", "/job/0123456789ab", "/campaign/0123456789ab", "/compare"]


def make_app(tmp_path, token=None, **overrides):
    config = dict(data_dir=tmp_path / "data", workers=0, token=token, **kit.FAST)
    return create_app(ServiceConfig(**{**config, **overrides}))


@pytest.fixture
def app(tmp_path):
    return make_app(tmp_path)


@pytest.fixture
def client(app):
    with TestClient(app) as c:
        yield c


def validated(app, token=None):
    """Call a documented route and check the answer against the description."""
    config = {"generation": {"database": "none"}}
    schema = schemathesis.openapi.from_asgi(
        "/openapi.json", app, config=schemathesis.Config.from_dict(config))
    headers = {"Authorization": f"Bearer {token}"} if token else {}

    def call(path, status=200, **params):
        case = schema[path]["GET"].Case(path_parameters=params, headers=headers)
        response = case.call_and_validate()
        assert response.status_code == status, (path, params, response.text)
        return response.json()
    return call


@pytest.mark.parametrize("path", PAGES)
def test_pages_are_static_html_without_a_token(tmp_path, path):
    with TestClient(make_app(tmp_path, token=TOKEN)) as c:
        r = c.get(path)
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
        assert "script-src 'self'" in r.headers["content-security-policy"]
        assert '<script type="module" src="/web/static/' in r.text
        assert "http://" not in r.text and "https://" not in r.text  # nothing from elsewhere
        assert c.get("/jobs").status_code == 401  # the data stays behind the token


def test_every_script_and_style_a_page_names_is_served(client):
    names = set()
    for path in PAGES:
        text = client.get(path).text
        names |= {part.split('"')[0] for part in text.split('/web/static/')[1:]}
    for js in [n for n in names if n.endswith(".js")]:
        body = client.get(f"/web/static/{js}").text
        names |= {line.split('"./')[1].split('"')[0] for line in body.splitlines()
                  if 'from "./' in line}
    assert {"uPlot.iife.min.js", "uPlot.min.css", "common.js", "charts.js", "form.js"} <= names
    for name in sorted(names):
        r = client.get(f"/web/static/{name}")
        assert r.status_code == 200, name
        assert r.headers["content-type"].split(";")[0] in {"text/javascript", "text/css"}, name
        if not name.startswith("uPlot"):  # our own files load nothing from elsewhere
            assert "http://" not in r.text and "https://" not in r.text, name


def test_static_files_cannot_leave_their_folder(client):
    for name in ["..%2Frouter.py", "../router.py", "router.py", ".hidden.js", "nope.js",
                 "%2e%2e%2f__init__.py"]:
        r = client.get(f"/web/static/{name}")
        assert r.status_code == 404, name
        assert r.headers["content-type"] == "application/json"


def test_the_pages_are_not_in_the_description_but_the_json_routes_are(client):
    paths = client.get("/openapi.json").json()["paths"]
    assert not [p for p in paths if p in PAGES or p.startswith(("/web", "/job/", "/campaign"))]
    assert {"/jobs/{job_id}/profiles", "/jobs/{job_id}/campaign", "/jobs/{job_id}/repose",
            "/jobs/{job_id}/log"} <= set(paths)


def test_the_static_files_are_package_data():
    """Every file the pages use is matched by the package-data globs, so an installed
    package serves them."""
    conf = tomllib.loads((web_kit.ROOT / "pyproject.toml").read_text())
    globs = conf["tool"]["setuptools"]["package-data"]["service.web"]
    base = Path(web.__file__).parent
    files = {p.relative_to(base) for p in web.STATIC.iterdir() if p.is_file()}
    matched = {p.relative_to(base) for g in globs for p in base.glob(g)}
    assert files and files == matched, files ^ matched
    assert (web.STATIC / "uPlot-LICENSE.txt").read_text().startswith("The MIT License")


def test_profiles_of_a_press_job_come_from_its_hdf5(app, client):
    store = app.state.store
    job_id = web_kit.press_job(store, 5.0, 6.0)
    stored = json.loads(_measurement(store.job_dir(job_id) / "press.h5"))
    body = validated(app)("/jobs/{job_id}/profiles", job_id=job_id)
    assert body["kind"] == "press" and body["observations"] == [] and body["unreadable"] == []
    (hole,) = body["holes"]
    assert hole["file"] == "press.h5" and hole["complete"] is True
    assert hole["profile_x_mm"] == stored["profile_x_mm"] and len(hole["profile_x_mm"]) > 100
    assert hole["sample_depth_mm"] == pytest.approx(stored["sample_depth_mm"])
    assert hole["measured_mean_depth_mm"] == 2.365  # Z_E at 5 mm, 6 mm/s (dem/data)
    assert hole["deviation_mm"] == pytest.approx(hole["mean_depth_mm"] - 2.365)
    assert hole["measured_centre_range_mm"] == [3.166, 3.491]


def test_profiles_skip_links_and_report_damaged_files(app, client, tmp_path):
    store = app.state.store
    job_id = web_kit.press_job(store, 10.0, 4.0)
    folder = store.job_dir(job_id)
    outside = tmp_path / "outside.h5"
    web_kit.write_press_result(tmp_path, 5.0, 4.0, name="outside.h5")
    (folder / "linked.h5").symlink_to(outside)
    (folder / "broken.h5").write_bytes(b"not an HDF5 file")
    (folder / "half.h5.partial").write_bytes(b"")
    body = validated(app)("/jobs/{job_id}/profiles", job_id=job_id)
    assert [h["file"] for h in body["holes"]] == ["press.h5"]
    assert len(body["unreadable"]) == 1 and body["unreadable"][0].startswith("broken.h5: ")


def test_profiles_of_a_diagnosis(tmp_path):
    """A real (surrogate) diagnosis job: its observations, measured against simulated."""
    with TestClient(make_app(tmp_path, workers=1, worker_mode="thread")) as c:
        r = c.post("/jobs", json={"kind": "diagnosis", "simulator": "surrogate",
                                  "fidelity": "quick", "null_beds": 0})
        job_id = r.json()["id"]
        job = kit.wait_for(lambda: (j := c.get(f"/jobs/{job_id}").json())["state"] in
                           ("done", "failed") and j, timeout=120, what="the diagnosis")
        assert job["state"] == "done", job["error"]
        result = c.get(f"/jobs/{job_id}/result").json()
        body = validated(c.app)("/jobs/{job_id}/profiles", job_id=job_id)
    obs = body["observations"]
    assert body["holes"] == [] and body["best_effect"] == result["best_effect"]
    assert len(obs) == result["n_observations"]
    means = [o for o in obs if o["kind"] == "mean"]
    assert len(means) == 9 and {o["depth_mm"] for o in means} == {5.0, 10.0, 15.0}
    assert {(o["depth_mm"], o["speed_mm_s"], o["measured_mm"]) for o in means} >= {(5.0, 4.0, 2.412)}
    assert all(o["simulated_mm"] is not None for o in obs)
    # the best candidate's held-out predictions, where one explains the gap ("none": none does)
    assert all((o["best_mm"] is None) == (body["best_effect"] == "none") for o in obs)


def test_campaign_of_a_calibration_job(app, client):
    from dem.calibration.campaign import load_summary

    store = app.state.store
    done, running = web_kit.campaign_job(store), web_kit.campaign_job(store, running=True)
    stored = load_summary(web_kit.STORED_CAMPAIGN)
    call = validated(app)
    body = call("/jobs/{job_id}/campaign", job_id=done)
    assert body["source"] == "result" and call("/jobs/{job_id}/campaign",
                                               job_id=running)["source"] == "checkpoint"
    assert [s["name"] for s in body["stages"]] == list(stored["stages"])
    pb = body["stages"][0]
    assert pb["outputs"]["selected"] == stored["stages"]["pb"]["outputs"]["selected"]
    assert pb["runs_total"] == len(pb["runs"]) == 36
    assert pb["arrays"]["response_mean"] == pytest.approx(
        stored["stages"]["pb"]["arrays"]["response_mean"].tolist())
    assert body["final"]["measured_mean"] == stored["final"]["measured_mean"]


def test_campaign_answers_for_other_jobs(app, client):
    store = app.state.store
    call = validated(app)
    press = web_kit.press_job(store, 5.0, 4.0)
    assert "only calibration jobs" in call("/jobs/{job_id}/campaign", 404, job_id=press)["detail"]
    queued = store.submit("calibration", {"kind": "calibration"})
    assert "no campaign file yet" in call("/jobs/{job_id}/campaign", 409, job_id=queued)["detail"]
    assert call("/jobs/{job_id}/campaign", 404, job_id="0123456789ab")["detail"].startswith("no job")
    assert call("/jobs/{job_id}/profiles", 404, job_id="0123456789ab")["detail"].startswith("no job")


def test_repose_of_an_aor_job_comes_from_its_hdf5(app, client):
    store = app.state.store
    job_id = web_kit.aor_job(store, 35.0)
    stored = json.loads(_measurement(store.job_dir(job_id) / "aor.h5"))
    result = client.get(f"/jobs/{job_id}/result").json()
    body = validated(app)("/jobs/{job_id}/repose", job_id=job_id)
    assert body["kind"] == "aor" and body["unreadable"] == []
    (pile,) = body["piles"]
    assert pile["file"] == "aor.h5" and pile["complete"] is True and pile["no_pile"] is None
    for key in ("angle_of_repose_deg", "front_view_deg", "left_deg", "right_deg", "views_sd_deg"):
        assert pile[key] == pytest.approx(result[key]), key
    assert 33 < pile["angle_of_repose_deg"] < 36                  # the cone's 35 deg
    for key in ("pile_height_mm", "base_width_mm", "footprint_width_mm", "view_angles_deg"):
        assert pile[key] == pytest.approx(stored[key]), key
    assert len(pile["view_azimuths_deg"]) == 8 and pile["measured_deg"] == 32.86
    left, right = pile["left_fit"], pile["right_fit"]
    assert left["u_at_table_mm"] < 0 < right["u_at_table_mm"]
    assert right["u_at_table_mm"] - left["u_at_table_mm"] == pytest.approx(pile["base_width_mm"])
    assert left["angle_deg"] == pytest.approx(pile["left_deg"])


def test_repose_answers_for_other_jobs_and_damaged_files(app, client):
    store = app.state.store
    call = validated(app)
    press, aor = web_kit.press_job(store, 5.0, 4.0), web_kit.aor_job(store, 30.0)
    assert call("/jobs/{job_id}/repose", job_id=press)["piles"] == []     # another kind: none
    queued = store.submit("aor", {"kind": "aor"})
    assert call("/jobs/{job_id}/repose", job_id=queued)["piles"] == []    # nothing written yet
    assert call("/jobs/{job_id}/repose", 404, job_id="0123456789ab")["detail"].startswith("no job")
    (store.job_dir(aor) / "broken.h5").write_bytes(b"not an HDF5 file")
    body = call("/jobs/{job_id}/repose", job_id=aor)
    assert [p["file"] for p in body["piles"]] == ["aor.h5"]
    assert len(body["unreadable"]) == 1 and body["unreadable"][0].startswith("broken.h5: ")


def test_json_routes_need_the_token(tmp_path):
    app = make_app(tmp_path, token=TOKEN)
    job_id = web_kit.press_job(app.state.store, 5.0, 6.0)
    with TestClient(app) as c:
        for path in (f"/jobs/{job_id}/profiles", f"/jobs/{job_id}/campaign",
                     f"/jobs/{job_id}/repose", f"/jobs/{job_id}/log"):
            r = c.get(path)
            assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
        assert validated(app, TOKEN)("/jobs/{job_id}/profiles", job_id=job_id)["holes"]


def _measurement(path):
    import h5py

    with h5py.File(path, "r") as f:
        return f["measurement"].attrs["json"]
