"""Screenshots of the browser UI (docs/web_*.png) from a running service.

    dibble serve --data runs/service &        # with finished press, press-grid, diagnosis
                                              # and calibration jobs in it
    python scripts/web_screenshots.py --url http://127.0.0.1:8000 --out docs

Takes the newest finished job of each kind; the token prompt is shot from a second,
empty app with a token, served in this process. Drives Debian's /usr/bin/chromium
through Playwright (the test extra).
"""
from __future__ import annotations

import argparse
import socket
import tempfile
import threading
import time
from pathlib import Path

import httpx
from playwright.sync_api import sync_playwright

CHROMIUM = "/usr/bin/chromium"
MAX_HEIGHT = 2600  # px of a page shot from its top (a job's plots go on below)


def newest(url: str, kind: str, state: str = "done") -> str | None:
    jobs = httpx.get(f"{url}/jobs", params={"kind": kind, "state": state, "limit": 10}).json()["jobs"]
    return jobs[0]["id"] if jobs else None


def token_app():
    """An empty service with a token, served on a free port; returns (url, stop)."""
    import uvicorn

    from service.app import ServiceConfig, create_app

    app = create_app(ServiceConfig(data_dir=tempfile.mkdtemp(prefix="dibble-shot-"), workers=0,
                                   token="not-shown"))
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.05)

    def stop():
        server.should_exit = True
        thread.join(10)
    return f"http://127.0.0.1:{sock.getsockname()[1]}", stop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="http://127.0.0.1:8000")
    ap.add_argument("--out", default="docs")
    args = ap.parse_args()
    url, out = args.url.rstrip("/"), Path(args.out)
    press, grid = newest(url, "press"), newest(url, "press-grid")
    diagnosis, calibration = newest(url, "diagnosis"), newest(url, "calibration")
    presses = httpx.get(f"{url}/jobs", params={"kind": "press", "state": "done"}).json()["jobs"]
    shots = [("jobs", "/", "#jobs[data-ready]", None),
             ("submit", "/submit?kind=press", "#f-press-depth_mm", "bad-depth"),
             ("job_press", f"/job/{press}", "body[data-loaded]", None),
             ("job_press_grid", f"/job/{grid}", "body[data-loaded]", None),
             ("job_diagnosis", f"/job/{diagnosis}", "body[data-loaded]", None),
             ("campaign", f"/campaign/{calibration}", "#campaign-stages[data-ready]", None),
             ("compare", "/compare?ids=" + ",".join(j["id"] for j in presses[:2]),
              "#compare-out[data-ready]", None)]
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True)
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        for name, path, ready, action in shots:
            if "/None" in path or path.endswith("="):
                print(f"skipped {name}: no finished job for it")
                continue
            page.goto(url + path)
            page.wait_for_selector(ready, timeout=60000)
            if action == "bad-depth":
                page.fill("#f-press-depth_mm", "12")
                page.fill("#f-press-speed_mm_s", "6")
                page.select_option("#f-press-fidelity", '"quick"')
                page.click("#submit-job")
                page.wait_for_selector(".field.invalid")
            page.wait_for_timeout(1000)  # images and charts settle
            target = out / f"web_{name}.png"
            height = min(page.evaluate("document.documentElement.scrollHeight"), MAX_HEIGHT)
            page.screenshot(path=str(target), full_page=True,
                            clip={"x": 0, "y": 0, "width": 1280, "height": height})
            print(f"wrote {target}")
        token_url, stop = token_app()
        try:
            page.goto(token_url + "/")
            page.wait_for_selector("#token-bar.shown")
            page.screenshot(path=str(out / "web_token.png"))
            print(f"wrote {out / 'web_token.png'}")
        finally:
            stop()
        browser.close()


if __name__ == "__main__":
    main()
