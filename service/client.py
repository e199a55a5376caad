"""A small Python client for the Dibble service (used by the CLI).

>>> from service.client import DibbleClient                       # doctest: +SKIP
>>> with DibbleClient() as dibble:                                # DIBBLE_URL, DIBBLE_TOKEN
...     job = dibble.submit({"kind": "aor", "fidelity": "quick"})
...     job = dibble.wait(job["id"])
...     dibble.fetch(job["id"], "runs/aor")

The server comes from ``url`` or ``DIBBLE_URL`` (default http://127.0.0.1:8000),
the token from ``token`` or ``DIBBLE_TOKEN``. Every error the service reports is
raised as :class:`ServiceError` carrying its status and message.
"""
from __future__ import annotations

import os
import re
import time
from pathlib import Path
from typing import Any, Callable
from urllib.parse import quote

import httpx

from dem.atomic import atomic_path

DEFAULT_URL = "http://127.0.0.1:8000"
FINAL_STATES = ("done", "failed", "cancelled")
#: What a job id looks like: the store's ``uuid.uuid4().hex[:12]`` (see JobStore.submit).
JOB_ID = re.compile(r"[0-9a-f]{12}")


class ServiceError(Exception):
    """An error answer from the service (or no answer at all: ``status`` None)."""

    def __init__(self, message: str, status: int | None = None):
        super().__init__(message)
        self.status = status


def _message(response: httpx.Response) -> str:
    try:
        body = response.json()
    except ValueError:
        return response.text.strip() or response.reason_phrase
    if isinstance(body, dict):
        if isinstance(body.get("message"), str):
            return body["message"]
        detail = body.get("detail")
        if isinstance(detail, str):
            return detail
        if isinstance(detail, list):
            return "; ".join(str(d.get("msg", d)) if isinstance(d, dict) else str(d)
                             for d in detail)
    return str(body)


class DibbleClient:
    """HTTP client of the Dibble API.

    Parameters
    ----------
    url : str, optional
        Base URL; default ``DIBBLE_URL`` or http://127.0.0.1:8000.
    token : str, optional
        Bearer token; default ``DIBBLE_TOKEN``.
    timeout : float
        Seconds per request.
    http : httpx.Client, optional
        A client to use instead of a new one (e.g. FastAPI's ``TestClient``).
    """

    def __init__(self, url: str | None = None, token: str | None = None, timeout: float = 30.0,
                 http: httpx.Client | None = None):
        self.url = (url or os.environ.get("DIBBLE_URL") or DEFAULT_URL).rstrip("/")
        token = token if token is not None else os.environ.get("DIBBLE_TOKEN") or None
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        if http is None:
            self.http = httpx.Client(base_url=self.url, timeout=timeout, headers=headers)
        else:
            self.http = http
            self.http.headers.update(headers)
        self._own = http is None

    def close(self) -> None:
        if self._own:
            self.http.close()

    def __enter__(self) -> "DibbleClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        try:
            response = self.http.request(method, path, **kwargs)
        except httpx.TransportError as exc:
            raise ServiceError(f"cannot reach the Dibble service at {self.url} ({exc}); "
                               "start it with `dibble serve` or set DIBBLE_URL") from None
        if response.status_code >= 400:
            raise ServiceError(f"{_message(response)} (HTTP {response.status_code})",
                               response.status_code)
        return response

    def _job_path(self, job_id: str, tail: str = "") -> str:
        """``/jobs/<id><tail>``; an id not of the store's form is no job (ServiceError 404), so
        no id reaches another endpoint (``../health``, ``x/files``)."""
        if not isinstance(job_id, str) or not JOB_ID.fullmatch(job_id):
            raise ServiceError(f"no job with id {job_id!r} (a job id is 12 hex digits, as "
                               "`dibble jobs` lists them)", 404)
        return f"/jobs/{quote(job_id, safe='')}{tail}"

    def _job_request(self, method: str, job_id: str, tail: str = "") -> httpx.Response:
        """A request on one job; a 404 says "no job"."""
        try:
            return self._request(method, self._job_path(job_id, tail))
        except ServiceError as exc:
            if exc.status == 404 and not str(exc).startswith("no job"):
                raise ServiceError(f"no job with id {job_id!r} at {self.url} (HTTP 404)",
                                   404) from None
            raise

    # -- endpoints ----------------------------------------------------------------
    def health(self) -> dict:
        return self._request("GET", "/health").json()

    def submit(self, spec: dict) -> dict:
        """Queue a job; returns the job (``id``, ``state``, ...)."""
        return self._request("POST", "/jobs", json=spec).json()

    def jobs(self, state: str | None = None, kind: str | None = None, limit: int = 100) -> list:
        params = {k: v for k, v in {"state": state, "kind": kind, "limit": limit}.items()
                  if v is not None}
        return self._request("GET", "/jobs", params=params).json()["jobs"]

    def job(self, job_id: str) -> dict:
        return self._job_request("GET", job_id).json()

    def cancel(self, job_id: str) -> dict:
        return self._job_request("POST", job_id, "/cancel").json()

    def result(self, job_id: str) -> dict:
        return self._job_request("GET", job_id, "/result").json()

    def files(self, job_id: str) -> list[dict]:
        return self._job_request("GET", job_id, "/files").json()["files"]

    def parameter_sets(self) -> Any:
        return self._request("GET", "/parameter-sets").json()

    def reference_data(self) -> dict:
        return self._request("GET", "/reference-data").json()

    def download(self, job_id: str, name: str, out_dir: str | os.PathLike) -> Path:
        """Download one file into ``out_dir`` (written to a temporary name, then renamed)."""
        path = self._job_path(job_id, "/files/" + quote(name, safe=""))
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        target = out / Path(name).name
        try:  # into .<name>.partial; on any error (a full disk, too) none is left behind
            with atomic_path(target, unique=False) as partial, \
                    self.http.stream("GET", path) as response:
                if response.status_code >= 400:
                    response.read()
                    raise ServiceError(f"{_message(response)} (HTTP {response.status_code})",
                                       response.status_code)
                with open(partial, "wb") as fh:
                    for chunk in response.iter_bytes():
                        fh.write(chunk)
        except httpx.TransportError as exc:
            raise ServiceError(f"download of {name} from {self.url} failed ({exc})") from None
        return target

    def fetch(self, job_id: str, out_dir: str | os.PathLike) -> list[Path]:
        """Download every file of a job, plus its summary as ``result.json`` when done."""
        import json

        paths = [self.download(job_id, f["name"], out_dir) for f in self.files(job_id)]
        if self.job(job_id)["state"] == "done":
            target = Path(out_dir) / "result.json"
            target.write_text(json.dumps(self.result(job_id), indent=2) + "\n")
            paths.append(target)
        return paths

    def wait(self, job_id: str, poll_s: float = 0.5, timeout: float | None = None,
             on_update: Callable[[dict], None] | None = None) -> dict:
        """Poll until the job ends; ``on_update(job)`` sees every poll. Returns the job."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            job = self.job(job_id)
            if on_update is not None:
                on_update(job)
            if job["state"] in FINAL_STATES:
                return job
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"job {job_id} still {job['state']} after {timeout} s")
            time.sleep(poll_s)
