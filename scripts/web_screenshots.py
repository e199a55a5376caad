"""Screenshots of the browser UI (docs/web_*.png), reproducibly.

    python scripts/web_screenshots.py --out docs            # real quick DEM jobs (minutes)
    python scripts/web_screenshots.py --fixtures --out docs # lattice fixtures (seconds)
    python scripts/web_screenshots.py --url http://127.0.0.1:8000 --out docs  # a running service

By default the service is started in this process (uvicorn in a thread, as
tests/test_web_ui.py does) on a store in ``--data`` (runs/web_screenshots), with one worker
process running one job at a time on one engine thread, and filled with:

* a surrogate diagnosis on the reference data (seconds);
* a real ``quick`` press job, 5 mm at 6 mm/s;
* two real ``quick`` aor jobs, parameter sets xia2025 and wang;
* a real ``quick`` press-grid job, 3 and 5 mm x 4 and 8 mm/s;
* a calibration job holding the stored standard campaign (docs/stored/campaign_standard),
  put into the store as tests/web_kit.py does.

With the engine compiled and the quick bed and pile settled in ~/.cache/dibble the DEM jobs
took 12-54 s each on one core (2026-12-22); on a first run compiling and settling take
minutes. Finished jobs already in ``--data`` are reused, so a second run only shoots.
With ``--fixtures`` the press and aor jobs are tests/web_kit.py's lattice results (real
result files measured by the library, but no DEM run) and there is no press-grid job. With
``--url`` it shoots the newest finished job of each kind of a running service. The token
prompt is always shot from a second, empty app with a token, served in this process.
Drives Debian's /usr/bin/chromium through Playwright (the test extra).

Each PNG is 1280 px wide (viewport 1280x900, device scale 1): the page from its top down to
at most MAX_HEIGHT px (compare: the whole page), the diagnosis only its profiles and
diagnosis cards; re-encoded with a 256-colour palette when it would be over 300 kB.
"""
from __future__ import annotations

import argparse
import io
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
from playwright.sync_api import sync_playwright

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
MAX_HEIGHT = 2600  # px of a page shot from its top (a job's plots go on below)
MAX_BYTES = 300_000
PRESS = {"kind": "press", "depth_mm": 5.0, "speed_mm_s": 6.0, "params": "xia2025",
         "fidelity": "quick", "seed": 0}
PRESS_GRID = {"kind": "press-grid", "depths_mm": [3.0, 5.0], "speeds_mm_s": [4.0, 8.0],
              "params": "xia2025", "fidelity": "quick", "seed": 0}
AORS = [{"kind": "aor", "params": name, "fidelity": "quick", "seed": 0} for name in ("xia2025", "wang")]
DIAGNOSIS = {"kind": "diagnosis", "simulator": "surrogate", "fidelity": "quick", "null_beds": 0}


def newest(url: str, kind: str, state: str = "done", n: int = 1) -> list[str]:
    jobs = httpx.get(f"{url}/jobs", params={"kind": kind, "state": state, "limit": 10}).json()["jobs"]
    return [j["id"] for j in jobs[:n]]


def serve(data_dir, **config):
    """``create_app`` on ``data_dir`` under uvicorn on a free port; returns (app, url, stop)."""
    import uvicorn

    from service.app import ServiceConfig, create_app

    app = create_app(ServiceConfig(data_dir=data_dir, **config))
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    while not server.started:
        if not thread.is_alive():
            raise SystemExit("the service did not start")
        time.sleep(0.05)

    def stop():
        server.should_exit = True
        thread.join(30)
    return app, f"http://127.0.0.1:{sock.getsockname()[1]}", stop


def wait_done(url: str, job_id: str, timeout_s: float) -> None:
    start, last = time.monotonic(), None
    while True:
        job = httpx.get(f"{url}/jobs/{job_id}").json()
        if job["state"] == "done":
            print(f"  {job['kind']} {job_id} done in {time.monotonic() - start:.0f} s", flush=True)
            return
        if job["state"] in ("failed", "cancelled"):
            raise SystemExit(f"{job['kind']} {job_id} {job['state']}: {job.get('error')}")
        if job.get("stage") != last:
            last = job.get("stage")
            print(f"  {job['kind']} {job_id}: {job['state']} {last or ''}", flush=True)
        if time.monotonic() - start > timeout_s:
            raise SystemExit(f"{job['kind']} {job_id} not done after {timeout_s:.0f} s")
        time.sleep(2)


def have(store, spec: dict) -> str | None:
    """A finished job with ``spec``'s keys and values already in the store."""
    for job in store.list_jobs(state="done", kind=spec["kind"], limit=100):
        if all(job["spec"].get(k) == v for k, v in spec.items()):
            return job["id"]
    return None


def fill_store(data_dir: str, fixtures: bool) -> dict:
    """The jobs put into the store directly, before any worker runs (web_kit claims and
    finishes them itself): the stored campaign, and with ``fixtures`` lattice press and aor
    results. Reused when already there; returns {name: id or [ids]}."""
    sys.path.insert(0, str(ROOT / "tests"))
    import web_kit  # the tests' real-result fixtures and the stored campaign

    from worker.store import JobStore

    store = JobStore(data_dir)
    if store.list_jobs(state="queued", limit=1):
        raise SystemExit(f"{data_dir} has queued jobs: use another --data")
    jobs = {"calibration": have(store, {"kind": "calibration", "target": 32.86})
            or web_kit.campaign_job(store)}
    if fixtures:
        jobs["press"] = have(store, PRESS) or web_kit.press_job(store, 5.0, 6.0, png=True)
        jobs["aor"] = [have(store, spec) or web_kit.aor_job(store, angle, spec["params"], base_m=base)
                       for spec, angle, base in zip(AORS, (30.0, 40.0), (15e-3, 12e-3))]
    return jobs


def run_jobs(app, url: str, jobs: dict, fixtures: bool, timeout_s: float) -> dict:
    """The real jobs, reused or submitted one by one (one worker, one engine thread) and waited
    for: the surrogate diagnosis first, then (without ``fixtures``) the press, aor and
    press-grid jobs."""
    wanted = [("diagnosis", DIAGNOSIS)] + ([] if fixtures else [("press", PRESS)] +
                                           [("aor", a) for a in AORS] + [("press-grid", PRESS_GRID)])
    for name, spec in wanted:
        job_id = have(app.state.store, spec)
        if job_id is None:
            r = httpx.post(f"{url}/jobs", json=spec)
            if r.status_code != 202:
                raise SystemExit(f"{spec} refused: {r.status_code} {r.text}")
            job_id = r.json()["id"]
            print(f"submitted {name} {job_id}", flush=True)
            wait_done(url, job_id, timeout_s)
        if name == "aor":
            jobs.setdefault("aor", []).append(job_id)
        else:
            jobs[name] = job_id
    return jobs


def save(page, target: Path, region: tuple[str, str] | None = None, max_height: int = MAX_HEIGHT,
         full: bool = True) -> None:
    """The page from its top, or ``region`` (from the top of its first element to the bottom
    of its second, with a margin), at most
    ``max_height`` px tall; palette-encoded when it would be over MAX_BYTES."""
    if not full:
        png = page.screenshot()
    else:
        top, bottom = 0, page.evaluate("document.documentElement.scrollHeight")
        if region:
            top, bottom = page.evaluate(
                "([a, b]) => [document.querySelector(a).getBoundingClientRect().top + scrollY,"
                " document.querySelector(b).getBoundingClientRect().bottom + scrollY]", list(region))
            top, bottom = max(0, top - 12), bottom + 12
        png = page.screenshot(full_page=True, clip={"x": 0, "y": top, "width": 1280,
                                                     "height": min(bottom - top, max_height)})
    if len(png) > MAX_BYTES:
        from PIL import Image

        buf = io.BytesIO()
        Image.open(io.BytesIO(png)).convert("RGB").quantize(256).save(buf, "PNG", optimize=True)
        png = buf.getvalue()
    target.write_bytes(png)
    print(f"wrote {target} ({len(png) // 1000} kB)", flush=True)


def shoot(url: str, out: Path, jobs: dict) -> None:
    press, diagnosis, calibration = jobs.get("press"), jobs.get("diagnosis"), jobs.get("calibration")
    aors = jobs.get("aor") or []
    compare = ",".join(([press] if press else []) + aors)
    # (name, path, ready when, region shot or None for the page from its top, max height)
    shots = [("jobs", "/", "#jobs[data-ready]", None, MAX_HEIGHT),
             ("submit", "/submit?kind=press", "#f-press-depth_mm", None, MAX_HEIGHT),
             ("job_press", f"/job/{press}", "body[data-loaded]", None, MAX_HEIGHT),
             ("job_press_grid", f"/job/{jobs.get('press-grid')}", "body[data-loaded]", None, MAX_HEIGHT),
             ("job_diagnosis", f"/job/{diagnosis}", "body[data-loaded]",
              ("#profiles-card", "#diagnosis-card"), MAX_HEIGHT),
             ("campaign", f"/campaign/{calibration}", "#campaign-stages[data-ready]", None, MAX_HEIGHT),
             ("compare", f"/compare?ids={compare}&sets=xia2025,wang", "#compare-out[data-ready]",
              None, 5200)]
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True)
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        for name, path, ready, region, max_height in shots:
            if "/None" in path or "ids=&" in path:
                print(f"skipped {name}: no finished job for it")
                continue
            page.goto(url + path)
            page.wait_for_selector(ready, timeout=60000)
            if name == "submit":   # a depth the quick bed cannot press: the server's 422 at it
                page.fill("#f-press-depth_mm", "1000")
                page.fill("#f-press-speed_mm_s", "6")
                page.select_option("#f-press-fidelity", '"quick"')
                page.click("#submit-job")
                page.wait_for_selector(".field[data-field='depth_mm'].invalid")
            if name.startswith("job_"):
                page.wait_for_function("[...document.querySelectorAll('figure.png img')]"
                                       ".every(i => i.dataset.loaded !== undefined)", timeout=30000)
            page.wait_for_timeout(1000)  # images and charts settle
            save(page, out / f"web_{name}.png", region, max_height)
        _, token_url, stop = serve(tempfile.mkdtemp(prefix="dibble-shot-"), workers=0,
                                   token="not-shown")
        try:
            page.goto(token_url + "/")
            page.wait_for_selector("#token-bar.shown")
            save(page, out / "web_token.png", full=False)
        finally:
            stop()
        browser.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default=None, help="shoot a running service instead")
    ap.add_argument("--data", default=str(ROOT / "runs" / "web_screenshots"),
                    help="the in-process service's store (finished jobs in it are reused)")
    ap.add_argument("--fixtures", action="store_true",
                    help="lattice press and aor results (tests/web_kit.py), no DEM run")
    ap.add_argument("--job-timeout", type=float, default=1800.0, help="seconds per DEM job")
    ap.add_argument("--out", default=str(ROOT / "docs"))
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.url:
        url = args.url.rstrip("/")
        jobs = {k: (newest(url, k) or [None])[0] for k in
                ("press", "press-grid", "diagnosis", "calibration")}
        jobs["aor"] = newest(url, "aor", n=2)
        shoot(url, out, jobs)
        return
    # one worker process, one engine thread: the jobs run one at a time
    jobs = fill_store(args.data, args.fixtures)
    app, url, stop = serve(args.data, workers=1, worker_mode="process", token=None,
                           threads_per_job=1)
    try:
        shoot(url, out, run_jobs(app, url, jobs, args.fixtures, args.job_timeout))
    finally:
        stop()


if __name__ == "__main__":
    main()
