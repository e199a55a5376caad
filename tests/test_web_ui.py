"""The browser UI (service/web) in a real headless Chromium: Debian's /usr/bin/chromium,
driven by Playwright (no browser download). The apps run under uvicorn in a thread on a
free port; jobs of the test kind ``count`` run on in-process workers."""
import json
import os
import re
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest
from playwright.sync_api import expect, sync_playwright

import dibble_testkit as kit
import web_kit
from service.app import ServiceConfig, create_app

CHROMIUM = os.environ.get("DIBBLE_CHROMIUM", "/usr/bin/chromium")
TOKEN = "s3cret"
pytestmark = [
    pytest.mark.filterwarnings("ignore::DeprecationWarning"),
    pytest.mark.skipif(not Path(CHROMIUM).is_file(), reason=f"no browser: {CHROMIUM} is not "
                       "installed (apt-get install chromium; .ci/run installs it)"),
]
ID = re.compile(r"/job/([0-9a-f]{12})$")


def serve(tmp, **overrides):
    config = dict(data_dir=tmp / "data", workers=0, worker_mode="thread", token=None, **kit.FAST)
    app = create_app(ServiceConfig(**{**config, **overrides}))
    return app, kit.serve_in_thread(app)


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True)
        yield b
        b.close()


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """Two in-process workers; a surrogate diagnosis starts at once (it takes seconds)."""
    app, server = serve(tmp_path_factory.mktemp("live"), workers=2)
    with server as url:
        r = httpx.post(url + "/jobs", json={"kind": "diagnosis", "simulator": "surrogate",
                                            "fidelity": "quick", "null_beds": 0})
        app.state.diagnosis = r.json()["id"]
        yield url, app


@pytest.fixture(scope="module")
def still(tmp_path_factory):
    """No workers: finished jobs with real result files are put in its store directly."""
    app, server = serve(tmp_path_factory.mktemp("still"))
    with server as url:
        yield url, app


@pytest.fixture
def page(browser):
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    p = context.new_page()
    p.errors = []
    p.on("pageerror", lambda e: p.errors.append(str(e)))
    p.set_default_timeout(15000)
    yield p
    context.close()
    assert not p.errors, p.errors  # no script of the page threw


def submit(url, headers=None, **body):
    r = httpx.post(url + "/jobs", json=body, headers=headers or {})
    assert r.status_code == 202, r.text
    return r.json()["id"]


def row(page, job_id, state=None):
    return page.locator(f"tr[data-id='{job_id}']" + (f"[data-state='{state}']" if state else ""))


def test_the_jobs_table_follows_a_job_live(live, page):
    url, _ = live
    job_id = submit(url, kind="count", steps=150, delay_s=0.1)
    page.goto(url + "/")
    page.wait_for_selector("#jobs[data-ready]")
    row(page, job_id, "running").wait_for(timeout=30000)  # the poll picks the state up
    # the first poll may see the job before its first step ("starting"); a later one has it
    expect(row(page, job_id)).to_contain_text(re.compile(r"step \d+/150 · ETA"), timeout=15000)
    assert "count" in row(page, job_id).inner_text()
    row(page, job_id, "done").wait_for(timeout=45000)
    cells = row(page, job_id).locator("td").all_inner_texts()
    assert cells[0] == job_id and cells[1] == "count" and cells[2] == "done"
    assert "100 %" in cells[3] and re.match(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d$", cells[4])
    assert cells[5].endswith("s") and cells[6] == "1" and cells[7] == ""  # no cancel when done
    assert page.locator(f"tr[data-id='{job_id}'] a").get_attribute("href") == f"/job/{job_id}"


def test_cancel_from_the_table(live, page):
    url, _ = live
    job_id = submit(url, kind="count", steps=3000, delay_s=0.05)
    page.goto(url + "/")
    row(page, job_id, "running").wait_for(timeout=20000)
    row(page, job_id).get_by_role("button", name="Cancel").click()
    row(page, job_id, "cancelled").wait_for(timeout=10000)
    assert httpx.get(f"{url}/jobs/{job_id}").json()["state"] == "cancelled"


def test_a_job_submitted_through_the_form_runs_to_done(live, page):
    url, _ = live
    page.goto(url + "/submit?kind=count")
    page.fill("#f-count-steps", "12")
    page.fill("#f-count-delay_s", "0.05")
    page.click("#submit-job")
    page.wait_for_url(re.compile(r"/job/[0-9a-f]{12}$"))
    job_id = ID.search(page.url).group(1)
    page.wait_for_selector("body[data-loaded]", timeout=20000)
    assert page.inner_text("#job-state") == "done"
    assert httpx.get(f"{url}/jobs/{job_id}").json()["spec"] == {
        "kind": "count", "steps": 12, "delay_s": 0.05, "fail_at": None, "ignore_stop": False}
    result = dict(r.split("\t") for r in page.locator("#job-result tr").all_inner_texts())
    assert result["count"] == "12" and result["resumed_from"] == "0"
    files = page.locator("#file-list a")
    assert files.all_inner_texts() == ["count.json", "notes.txt"]
    assert files.first.get_attribute("href") == f"/jobs/{job_id}/files/count.json"
    log = page.locator("#job-log .log-line").all_inner_texts()
    assert log[0].endswith(" queued: a count job") and log[-1].endswith(" done")
    assert any(line.endswith(" step 12/12") for line in log)
    spec = dict(r.split("\t") for r in page.locator("#job-spec tr").all_inner_texts())
    assert spec["steps"] == "12" and spec["kind"] == "count"
    page.click("text=submit again…")                      # the form, filled with this spec
    page.wait_for_selector("#f-count-steps")
    assert page.input_value("#f-count-steps") == "12"
    assert page.input_value("#f-count-delay_s") == "0.05"


def test_the_form_is_the_schema_of_the_kind(live, page):
    url, _ = live
    press = httpx.get(url + "/openapi.json").json()["components"]["schemas"]["PressSpec"]
    page.goto(url + "/submit?kind=press")
    page.wait_for_selector("#f-press-depth_mm")
    names = page.locator("#spec-form .field").evaluate_all("els => els.map(e => e.dataset.field)")
    assert names == [n for n in press["properties"] if n != "kind"]
    depth = page.locator(".field[data-field='depth_mm']")
    assert press["properties"]["depth_mm"]["description"] in depth.inner_text()
    assert depth.locator(".unit").inner_text() == "mm" and depth.locator(".required").count() == 1
    params = page.locator("#f-press-params option").all_inner_texts()
    assert params[:-1] == press["properties"]["params"]["anyOf"][0]["enum"]
    assert params[-1] == "object (JSON)…"   # a parameter-set object, as JSON text
    assert page.locator("#f-press-params").input_value() == 'v"xia2025"'
    assert page.locator("#f-press-fidelity").input_value() == '"standard"'
    page.click("button[data-kind='press-grid']")
    assert page.input_value("#f-press-grid-depths_mm") == "5, 10, 15"


def test_a_bad_value_shows_the_servers_message_next_to_its_field(live, page):
    url, _ = live
    page.goto(url + "/submit?kind=press")
    page.fill("#f-press-depth_mm", "1000")
    page.fill("#f-press-speed_mm_s", "6")
    page.click("#submit-job")
    page.wait_for_selector(".field[data-field='depth_mm'].invalid")
    sent = json.loads(page.text_content("#body-preview"))
    assert sent["depth_mm"] == 1000 and sent["speed_mm_s"] == 6
    server = httpx.post(url + "/jobs", json=sent)
    assert server.status_code == 422
    (problem,) = server.json()["detail"]
    assert problem["field"] == "depth_mm" and problem["allowed"] in problem["msg"]
    assert page.inner_text("[data-error-for='depth_mm']") == problem["msg"]
    assert page.inner_text("[data-error-for='speed_mm_s']") == ""
    assert server.json()["message"] in page.inner_text("#form-message")
    assert "/submit" in page.url                          # nothing was queued
    page.fill("#f-press-depth_mm", "")
    page.click("#submit-job")
    expect(page.locator("[data-error-for='depth_mm']")).to_contain_text("Field required")
    assert page.locator(".field.invalid").count() == 1


def test_the_job_page_shows_the_log_while_the_job_runs(live, page):
    url, _ = live
    job_id = submit(url, kind="count", steps=60, delay_s=0.1)
    page.goto(f"{url}/job/{job_id}")
    # while it runs: the claim and the progress lines, refreshed with every poll
    expect(page.locator("#job-log")).to_contain_text(re.compile(r"\d+ % step \d+/60"), timeout=20000)
    assert page.inner_text("#job-state") == "running"
    lines = page.locator("#job-log .log-line").all_inner_texts()
    assert re.fullmatch(r"\d\d:\d\d:\d\d queued: a count job", lines[0]), lines
    assert "running: claimed by worker" in lines[1]
    page.wait_for_selector("body[data-loaded]", timeout=30000)
    served = httpx.get(f"{url}/jobs/{job_id}/log").text.splitlines()
    shown = page.locator("#job-log .log-line").all_inner_texts()
    assert len(shown) == len(served) and shown[-1].endswith(" done") and "step 60/60" in shown[-2]
    assert "lines" in page.inner_text("#log-note")
    page.select_option("#log-tail", "1000")               # another tail: the same short log
    expect(page.locator("#job-log .log-line")).to_have_count(len(served))


def test_a_service_with_a_token_asks_for_it(tmp_path, page):
    app, server = serve(tmp_path, token=TOKEN)
    with server as url:
        job_id = submit(url, headers={"Authorization": f"Bearer {TOKEN}"}, kind="count")
        sent = []
        page.on("request", lambda r: sent.append((r.url, r.headers.get("authorization")))
                if urlsplit(r.url).path.startswith("/jobs") else None)
        page.goto(url + "/")
        expect(page.locator("#token-bar.shown")).to_be_visible()   # waits for the page's /health check
        assert "needs a token" in page.inner_text("#token-bar")
        assert page.locator("#needs-token").is_visible() and page.locator("#jobs").count() == 0
        assert sent == []                                 # nothing asked without a token
        page.fill("#token-input", "wrong")
        page.click("#token-form button[type=submit]")
        page.wait_for_selector("#token-bar.shown .why:text('The token was not accepted.')")
        page.fill("#token-input", TOKEN)
        page.click("#token-form button[type=submit]")
        page.wait_for_selector("#jobs[data-ready]")
        assert row(page, job_id).count() == 1
        assert page.evaluate("sessionStorage.getItem('dibble.token')") == TOKEN
        assert sent[-1] == (f"{url}/jobs?limit=100", f"Bearer {TOKEN}")
        page.goto(f"{url}/job/{job_id}")
        page.wait_for_selector("#job-spec tr")
        assert page.inner_text("#job-state") == "queued"


def test_a_press_job_page_draws_its_profile_and_shows_its_files(still, page):
    url, app = still
    job_id = web_kit.press_job(app.state.store, 5.0, 6.0, png=True)
    page.goto(f"{url}/job/{job_id}")
    page.wait_for_selector("body[data-loaded]")
    chart = page.locator("#job-profiles .chart")
    assert chart.count() == 1 and chart.locator("canvas").count() == 1
    legend = chart.locator(".u-legend").inner_text()
    assert "simulated contour" in legend and "measured Z_E 2.365 mm" in legend
    hole = httpx.get(f"{url}/jobs/{job_id}/profiles").json()["holes"][0]
    cells = page.locator("#hole-table tbody td").all_inner_texts()
    assert cells[0] == "press.h5" and float(cells[3]) == pytest.approx(hole["mean_depth_mm"], 1e-3)
    links = {a.inner_text(): a.get_attribute("href") for a in page.locator("#file-list a").all()}
    assert links["press.h5"] == f"/jobs/{job_id}/files/press.h5"
    assert links["press.xdmf"] == f"/jobs/{job_id}/files/press.xdmf"
    page.wait_for_selector("img[data-name='press.png'][data-loaded]")
    assert page.evaluate("document.querySelector(\"img[data-name='press.png']\").naturalWidth") > 0


def test_a_diagnosis_job_page_draws_measured_against_simulated(live, page):
    url, app = live
    job_id = app.state.diagnosis
    job = kit.wait_for(lambda: (j := httpx.get(f"{url}/jobs/{job_id}").json())["state"]
                       in ("done", "failed") and j, timeout=120, what="the diagnosis")
    assert job["state"] == "done", job["error"]
    page.goto(f"{url}/job/{job_id}")
    page.wait_for_selector("body[data-loaded]")
    titles = page.locator("#job-profiles .chart h3").all_inner_texts()
    assert titles == [f"pressing depth {d} mm: mean hole depth Z_E" for d in (5, 10, 15)]
    assert "measured" in page.locator("#job-profiles .u-legend").first.inner_text()
    pngs = page.locator("figure.png img")
    assert pngs.count() == 3
    expect(page.locator("figure.png img[data-loaded]")).to_have_count(pngs.count())
    assert page.evaluate("[...document.querySelectorAll('figure.png img')].every(i => i.naturalWidth > 0)")


def test_a_diagnosis_job_page_draws_its_residual_map_and_gap_closure(live, page):
    url, app = live
    job_id = app.state.diagnosis
    job = kit.wait_for(lambda: (j := httpx.get(f"{url}/jobs/{job_id}").json())["state"]
                       in ("done", "failed") and j, timeout=120, what="the diagnosis")
    assert job["state"] == "done", job["error"]
    result = httpx.get(f"{url}/jobs/{job_id}/result").json()
    effects = [r["effect"] for r in result["ranking"] if r["effect"] != "none"]
    page.goto(f"{url}/job/{job_id}")
    page.wait_for_selector("body[data-loaded]")
    # the residual map: depths by where it was measured, simulated - measured
    maps = page.locator("#residual-map .cellmap")
    assert maps.count() == (1 if result["best_effect"] == "none" else 2)
    first = maps.first
    assert first.locator("canvas").count() == 1
    assert first.get_attribute("data-rows") == "3" and first.get_attribute("data-cols") == "5"
    assert page.evaluate("document.querySelector('#residual-map canvas').width") > 300
    legend = first.locator(".map-legend").inner_text()
    assert "mm" in legend and "simulated deeper" in legend
    # the gap closure: one bar per candidate effect, named in its legend and its table
    bars = page.locator("#gap-closure .bars")
    assert bars.locator("canvas").count() == 1 and bars.get_attribute("data-bars") == str(len(effects))
    named = bars.locator(".bar-legend li").evaluate_all("els => els.map(e => e.dataset.label)")
    assert named == effects
    closed = {r["effect"]: r["gap_closed_fraction"] for r in result["ranking"]}
    top = bars.locator(".bar-legend li").first.inner_text()
    assert top.startswith(f"{effects[0]}: {round(closed[effects[0]] * 100)} %"), top
    rows = page.locator("#gap-table tbody tr").evaluate_all("els => els.map(e => e.dataset.effect)")
    assert rows == effects
    assert f"Best: {result['best_effect']}" in page.inner_text("#gap-closure")


def test_the_campaign_page_goes_stage_by_stage(still, page):
    from dem.calibration.campaign import load_summary

    url, app = still
    job_id = web_kit.campaign_job(app.state.store)
    stored = load_summary(web_kit.STORED_CAMPAIGN)
    page.goto(f"{url}/campaign/{job_id}")
    page.wait_for_selector("#campaign-stages[data-ready]")
    cards = page.locator(".stage-card").evaluate_all("els => els.map(e => e.dataset.stage)")
    assert cards == list(stored["stages"])
    assert page.locator("#factor-table tbody tr").count() == len(stored["config"]["factors"])
    pb = page.locator("#stage-pb")
    assert "runs 36/36" in pb.inner_text() and pb.locator("canvas").count() == 1
    assert page.locator("#stage-ga canvas").count() == 1         # best objective per generation
    assert page.locator("#stage-surrogate canvas").count() == 1  # predicted vs simulated
    assert f"{stored['final']['measured_mean']:.4g}"[:5] in page.inner_text("#campaign-head")


def test_compare_puts_press_results_side_by_side(still, page):
    url, app = still
    store = app.state.store
    a = web_kit.press_job(store, 10.0, 6.0)
    b = web_kit.press_job(store, 10.0, 4.0, widen=1.3)
    page.goto(f"{url}/compare")
    page.wait_for_selector(f"#pick-{b}")
    assert page.locator(f"#pick-{a}").count() == 1 and page.locator(f"#pick-{b}").count() == 1
    page.check(f"#pick-{a}")
    page.check(f"#pick-{b}")
    page.click("#compare-go")
    page.wait_for_selector("#compare-out[data-ready]")
    ids = page.url.split("?ids=")[1].split(",")
    assert sorted(ids) == sorted([a, b])
    rows = {r.locator("th").inner_text(): r.locator("td").all_inner_texts()
            for r in page.locator("#compare-table tr").all()}
    assert rows["job"] == ids
    assert rows["speed [mm/s]"] == ["6" if i == a else "4" for i in ids]
    zs = [httpx.get(f"{url}/jobs/{j}/result").json()["mean_depth_mm"] for j in ids]
    assert [float(v) for v in rows["Z_S simulated [mm]"]] == pytest.approx(zs, rel=1e-3)
    assert zs[0] != pytest.approx(zs[1], rel=1e-3)  # the wider hole is another result
    assert page.locator("#compare-charts .chart").count() == 1   # one pressing depth
    legend = page.locator("#compare-charts .u-legend").inner_text()
    assert f"{a}: simulated contour" in legend and f"{b}: simulated contour" in legend


def test_compare_puts_repose_results_and_parameter_sets_side_by_side(still, page):
    url, app = still
    store = app.state.store
    low, high = web_kit.aor_job(store, 30.0), web_kit.aor_job(store, 40.0, params="wang", base_m=12e-3)
    page.goto(f"{url}/compare")
    page.wait_for_selector(f"#pick-{high}")
    for box in (f"#pick-{low}", f"#pick-{high}", "#pick-set-xia2025", "#pick-set-wang"):
        page.check(box)
    page.click("#compare-go")
    page.wait_for_selector("#compare-out[data-ready]")
    query = dict(part.split("=") for part in page.url.split("?")[1].split("&"))
    ids = query["ids"].split(",")
    assert sorted(ids) == sorted([low, high]) and query["sets"].split(",") == ["xia2025", "wang"]
    assert page.locator("#compare-table").count() == 0          # no press job was chosen
    # the piles: angle, front view, height and base, from /result and /jobs/{id}/repose
    rows = {r.locator("th").inner_text(): r.locator("td").all_inner_texts()
            for r in page.locator("#repose-table tr").all()}
    assert rows["job"] == ids and rows["parameter set"] == ["xia2025" if i == low else "wang" for i in ids]
    results = [httpx.get(f"{url}/jobs/{i}/result").json() for i in ids]
    piles = [httpx.get(f"{url}/jobs/{i}/repose").json()["piles"][0] for i in ids]
    assert [float(v) for v in rows["angle of repose [deg]"]] == pytest.approx(
        [r["angle_of_repose_deg"] for r in results], rel=1e-3)
    assert [float(v) for v in rows["front view [deg]"]] == pytest.approx(
        [r["front_view_deg"] for r in results], rel=1e-3)
    assert [float(v) for v in rows["pile height [mm]"]] == pytest.approx([p["pile_height_mm"] for p in piles])
    assert [float(v) for v in rows["base width [mm]"]] == pytest.approx(
        [p["base_width_mm"] for p in piles], rel=1e-3)
    assert rows["measured [deg]"] == ["32.86", "32.86"]
    angles = dict(zip(ids, (r["angle_of_repose_deg"] for r in results)))
    assert 28 < angles[low] < 31 and 38 < angles[high] < 41          # the two cones
    assert page.locator("#repose-table tr.differs th").all_inner_texts() == ["parameter set"]
    front = page.locator("#repose-front")
    assert front.locator("canvas").count() == 1
    legend = front.locator(".u-legend").inner_text()
    assert all(f"{i}: " in legend for i in ids) and "height" in legend and "base" in legend
    views = page.locator("#repose-views .u-legend").inner_text()
    assert "measured 32.86 deg" in views and all(f"{i}: mean" in views for i in ids)
    # the parameter sets: factors A-G, the rows where they differ highlighted
    factors = page.locator("#sets-table tr[data-factor]")
    assert factors.evaluate_all("els => els.map(e => e.dataset.factor)") == list("ABCDEFG")
    assert "particle-particle sliding friction [0, 2]" in factors.first.locator("th").inner_text()
    differs = page.locator("#sets-table tr[data-factor].differs").evaluate_all(
        "els => els.map(e => e.dataset.factor)")
    sets = {s["name"]: s["factors"] for s in httpx.get(f"{url}/parameter-sets").json()}
    assert differs == [k for k in "ABCDEFG" if sets["xia2025"][k] != sets["wang"][k]] == list("ABCG")
    cells = page.locator("#sets-table tr[data-factor='G'] td")
    assert cells.nth(0).get_attribute("class") == "num" and "differs" in cells.nth(1).get_attribute("class")
    assert cells.nth(1).inner_text() == "2.325"
    assert page.locator("#sets-table tr[data-factor='D'] td").nth(1).inner_text() == "0.25 *"  # from xia2025
    page.click("#compare-their-sets")                      # the sets of the two aor jobs
    page.wait_for_selector("#compare-out[data-ready]")
    assert page.url.endswith("&sets=xia2025,wang") or page.url.endswith("&sets=wang,xia2025")


def test_the_jobs_page_renders_1000_jobs(tmp_path, page):
    """Time from navigation to the first render of the table, in the browser."""
    app, server = serve(tmp_path)
    web_kit.many_jobs(app.state.store, 1000)
    assert sum(app.state.store.counts().values()) == 1000
    with server as url:
        times = {}
        for limit in (1000, 100):
            page.goto(f"{url}/?limit={limit}")
            page.wait_for_selector("#jobs[data-ready]")
            assert page.locator("#jobs tbody tr[data-id]").count() == limit
            times[limit] = page.evaluate("""() => {
                const at = (name) => performance.getEntriesByName(name)[0].startTime;
                return [at('jobs-table-rendered'), at('jobs-table-rendered') - at('jobs-data-received')];
            }""")
        print("\njobs page, time to first render of the table (of which building the rows): "
              + ", ".join(f"{limit} jobs {t:.0f} ms ({r:.0f} ms)" for limit, (t, r) in times.items()))
        assert times[1000][0] < 10000, times
        # the next poll updates the rows in place: the same rows, not re-created
        page.evaluate("document.querySelector('#jobs tbody tr').dataset.marked = '1'")
        before = page.inner_text("#jobs-summary")
        expect(page.locator("#jobs-summary")).not_to_have_text(before, timeout=10000)
        assert page.locator("#jobs tbody tr[data-marked]").count() == 1


@pytest.mark.slow
def test_a_real_press_job_from_the_form_to_its_profile(tmp_path, browser):
    """A quick DEM pressing run (the first one compiles the engine: minutes)."""
    app, server = serve(tmp_path, workers=1)
    with server as url:
        page = browser.new_page()
        page.goto(url + "/submit?kind=press")
        page.fill("#f-press-depth_mm", "5")
        page.fill("#f-press-speed_mm_s", "6")
        page.select_option("#f-press-fidelity", '"quick"')
        page.click("#submit-job")
        page.wait_for_url(re.compile(r"/job/[0-9a-f]{12}$"))
        page.wait_for_selector("body[data-loaded]", timeout=1800_000)
        assert page.inner_text("#job-state") == "done"
        legend = page.locator("#job-profiles .u-legend").inner_text()
        assert "simulated contour" in legend and "measured Z_E 2.365 mm" in legend
        names = page.locator("#file-list a").all_inner_texts()
        assert {"press.h5", "press.xdmf", "press.png", "press_force.png"} <= set(names)
        pngs = page.locator("figure.png img")
        assert pngs.count() == 2
        expect(page.locator("figure.png img[data-loaded]")).to_have_count(pngs.count())
        assert page.evaluate("[...document.querySelectorAll('figure.png img')].every(i => i.naturalWidth > 0)")
        page.close()
