"""The Dibble HTTP API (FastAPI).

Start it with ``dibble serve`` or build it in code::

    from service.app import ServiceConfig, create_app
    app = create_app(ServiceConfig(data_dir="runs/service", workers=2))

Endpoints (interactive docs at ``/docs``):

==========================================  =============================================
``POST /jobs``                              queue a job (body: a job spec) -> 202 + job
``GET /jobs?state=&kind=&limit=``           list jobs, newest first
``GET /jobs/{id}``                          state, progress, stage, ETA, timings, error
``POST /jobs/{id}/cancel``                  cancel a queued or running job
``GET /jobs/{id}/result``                   the JSON summary of a finished job
``GET /jobs/{id}/log?tail=``                the last lines of the job's log (text)
``GET /jobs/{id}/files``                    the job's result files
``GET /jobs/{id}/files/{name}``             download one file
``GET /parameter-sets``                     the named parameter sets
``GET /reference-data[/{name}]``            the measured reference data (CSV)
``GET /health``                             liveness; the only endpoint without a token
==========================================  =============================================

``/docs`` (Swagger UI) and ``/redoc`` load their scripts from the app itself (the
``fastapi-offline`` package), so they work without internet access; like
``/openapi.json`` they need no token. The OpenAPI description states what the server
checks: a bearer token only when one is configured, the allowed values and ranges of
every field, and the media type of every answer.

Client mistakes get 4xx answers with a message naming the problem: 401 (token),
404 (unknown job or file), 409 (wrong state), 413 (body too large), 422 (bad spec:
names the field and its allowed range; also a body that is not JSON or is nested
deeper than :data:`MAX_JSON_DEPTH`), 429 (queue full).
"""
from __future__ import annotations

import csv
import dataclasses
import importlib
import json
import logging
import math
import re
from contextlib import asynccontextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Literal

from fastapi import APIRouter, Depends, FastAPI, HTTPException, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import FileResponse, JSONResponse, PlainTextResponse
from fastapi_offline import FastAPIOffline
from pydantic import BaseModel, Field, ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from service import specs
from service.auth import require_token, token_from_env
from service.web import web_router
from worker import joblog
from worker.store import STATES, JobNotFound, JobStore

log = logging.getLogger("dibble.service")

VERSION = "0.1.0"
SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,254}$")
MEDIA_TYPES = {".h5": "application/x-hdf5", ".hdf5": "application/x-hdf5",
               ".xdmf": "application/xml", ".xmf": "application/xml", ".png": "image/png",
               ".json": "application/json", ".csv": "text/csv", ".txt": "text/plain",
               ".svg": "image/svg+xml", ".pdf": "application/pdf"}
_UNSET: Any = object()
#: Deepest nesting of arrays and objects a job body may have (the deepest spec needs 3).
MAX_JSON_DEPTH = 32


@dataclasses.dataclass
class ServiceConfig:
    """Settings of one service instance.

    ``workers=None`` starts one worker per core, ``0`` none (external
    ``dibble worker`` processes then do the work). ``token`` defaults to
    ``DIBBLE_TOKEN``; ``None`` leaves the API open.
    """

    data_dir: str | Path = "runs/service"
    workers: int | None = None
    worker_mode: Literal["process", "thread"] = "process"
    executor: str = "local"
    token: str | None = _UNSET
    max_queued: int = 100
    max_particles: int = 200_000
    max_sim_time_s: float = 2.0
    max_body_bytes: int = 64 * 1024
    lease_s: float = 30.0
    heartbeat_s: float = 1.0
    poll_s: float = 0.5
    cancel_grace_s: float = 5.0
    plugins: tuple[str, ...] = ()
    reference_dir: str | Path | None = None
    threads_per_job: int = 1  # engine threads of each job (worker.pool.WorkerConfig)

    def __post_init__(self) -> None:
        if self.token is _UNSET:
            self.token = token_from_env()


# -- response models (for the OpenAPI schema) -----------------------------------------
class Timings(BaseModel):
    created_at: str
    started_at: str | None = None
    finished_at: str | None = None
    queue_wait_s: float | None = Field(None, description="first claim minus submission")
    run_time_s: float | None = Field(None, description="end (or now) minus first claim")


class JobView(BaseModel):
    """A job as the API shows it."""

    id: str
    kind: str
    state: Literal["queued", "running", "done", "failed", "cancelled"]
    progress: float = Field(..., ge=0, le=1)
    stage: str
    eta_s: float | None = Field(None, description="estimated seconds left while running")
    error: str | None = None
    attempts: int = Field(..., description="times a worker claimed the job")
    cancel_requested: bool
    worker: str | None = Field(None, description="lease owner while running")
    spec: dict[str, Any]
    timings: Timings
    links: dict[str, str]


class JobList(BaseModel):
    jobs: list[JobView]


class FileInfo(BaseModel):
    name: str
    size: int
    media_type: str
    url: str


class FileList(BaseModel):
    job_id: str
    files: list[FileInfo]


class Health(BaseModel):
    status: str
    version: str
    auth_required: bool
    workers: dict[str, Any]
    jobs: dict[str, int]


class Problem(BaseModel):
    detail: Any


class FieldError(BaseModel):
    field: str = Field(..., description="the field, dotted (e.g. measured.0.ZE_mm), or body")
    loc: list[str]
    msg: str = Field(..., description="the problem, with the allowed values")
    allowed: str | None
    type: str


class Invalid(BaseModel):
    """A 422 answer: every problem of the request, each naming its field."""

    message: str = Field(..., description="all problems in one line")
    detail: list[FieldError]


class CsvResponse(PlainTextResponse):
    media_type = "text/csv"


def _iso(t: float | None) -> str | None:
    return datetime.fromtimestamp(t, timezone.utc).isoformat() if t else None


def job_view(job: dict) -> dict:
    """A store record as the API's :class:`JobView` dict."""
    import time

    now = time.time()
    started, finished = job["started_at"], job["finished_at"]
    return {
        "id": job["id"], "kind": job["kind"], "state": job["state"],
        "progress": job["progress"], "stage": job["stage"], "eta_s": job["eta_s"],
        "error": job["error"], "attempts": job["attempts"],
        "cancel_requested": job["cancel_requested"],
        "worker": job["lease_owner"] if job["state"] == "running" else None,
        "spec": job["spec"],
        "timings": {
            "created_at": _iso(job["created_at"]), "started_at": _iso(started),
            "finished_at": _iso(finished),
            "queue_wait_s": round(started - job["created_at"], 3) if started else None,
            "run_time_s": round((finished or now) - started, 3) if started else None,
        },
        "links": {"self": f"/jobs/{job['id']}", "result": f"/jobs/{job['id']}/result",
                  "files": f"/jobs/{job['id']}/files", "cancel": f"/jobs/{job['id']}/cancel"},
    }


def _jsonable(obj: Any) -> Any:
    """Plain JSON data from dataclasses, pydantic models, numpy values, paths."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        obj = dataclasses.asdict(obj)
    elif hasattr(obj, "model_dump"):
        obj = obj.model_dump()
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (str, int, bool)) or obj is None:
        return obj
    if hasattr(obj, "tolist"):
        return _jsonable(obj.tolist())
    return str(obj)


def _nesting(data: Any) -> int:
    """Depth of nested lists and dicts in parsed JSON, without recursion."""
    deepest, stack = 0, [(data, 1)]
    while stack:
        value, depth = stack.pop()
        if isinstance(value, (list, dict)):
            deepest = max(deepest, depth)
            if depth > MAX_JSON_DEPTH:
                break
            items = value.values() if isinstance(value, dict) else value
            stack.extend((item, depth + 1) for item in items if isinstance(item, (list, dict)))
    return deepest


def _too_deep() -> JSONResponse:
    return _unprocessable([{"loc": ("body",), "type": "json_too_deep",
                            "msg": f"body is nested too deeply (at most {MAX_JSON_DEPTH} levels "
                                   "of arrays and objects)"}])


def _unprocessable(errors: list[dict]) -> JSONResponse:
    described = specs.describe_errors(errors, extra_allowed=_QUERY_ALLOWED)
    return JSONResponse(status_code=422, content={
        "message": "; ".join(e["msg"] for e in described), "detail": described})


#: most lines GET /jobs/{id}/log returns
MAX_LOG_TAIL = 10_000
_QUERY_ALLOWED = {"state": "one of " + ", ".join(STATES), "limit": "an integer in [1, 1000]",
                  "tail": f"an integer in [1, {MAX_LOG_TAIL}]"}


# -- the app --------------------------------------------------------------------------
def create_app(config: ServiceConfig | None = None) -> FastAPI:
    """Build the FastAPI app; its lifespan starts and stops the worker pool."""
    config = config or ServiceConfig()
    store = JobStore(config.data_dir)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        pool = None
        if config.workers != 0:
            from worker.pool import WorkerConfig, WorkerPool

            wconf = WorkerConfig(
                data_dir=str(store.data_dir), lease_s=config.lease_s,
                heartbeat_s=config.heartbeat_s, poll_s=config.poll_s,
                cancel_grace_s=config.cancel_grace_s, executor=config.executor,
                plugins=tuple(config.plugins), threads_per_job=config.threads_per_job)
            pool = WorkerPool(wconf, n=config.workers, mode=config.worker_mode).start()
        app.state.pool = pool
        try:
            yield
        finally:
            if pool is not None:
                await run_in_threadpool(pool.stop)
            app.state.pool = None

    # Swagger UI and ReDoc with their scripts served by the app (no CDN: works offline)
    app = FastAPIOffline(
        title="Dibble", version=VERSION, lifespan=lifespan,
        description="Calibration service for discrete element models of sowing substrate. "
                    "Submit experiments and calibration campaigns as jobs, follow their "
                    "progress, fetch their HDF5 files and plots.",
        swagger_ui_parameters={"validatorUrl": None},  # no call to validator.swagger.io
    )
    app.state.config, app.state.store, app.state.pool = config, store, None

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError):
        return _unprocessable(list(exc.errors()))

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException):
        if exc.status_code == 405:  # Starlette names only the first route of the path
            exc.headers = {**(exc.headers or {}),
                           "Allow": ", ".join(_allowed_methods(routes, request.scope))}
        return await http_exception_handler(request, exc)

    @app.get("/health", response_model=Health, tags=["service"])
    def health() -> dict:
        """Liveness, worker count and job counts; needs no token."""
        pool = app.state.pool
        return {
            "status": "ok", "version": VERSION, "auth_required": config.token is not None,
            "workers": {"configured": pool.n if pool else 0,
                        "alive": pool.alive() if pool else 0,
                        "mode": pool.mode if pool else None, "executor": config.executor},
            "jobs": store.counts(),
        }

    # the token check, and with it the security scheme and the 401s, only when a token is set
    guarded = config.token is not None
    api = APIRouter(
        dependencies=[Depends(require_token)] if guarded else [],
        responses={401: {"model": Problem, "description": "missing or wrong token",
                         "headers": {"WWW-Authenticate": {"schema": {"type": "string"},
                                                          "description": "Bearer"}}}}
        if guarded else {})
    _job_routes(api, config, store)
    _data_routes(api, config)
    app.include_router(api)
    app.include_router(web_router(config, store))  # the browser UI (service/web)
    routes = [r for r in app.routes if hasattr(r, "methods")] + list(api.routes)
    _document(app, config)
    return app


def _allowed_methods(routes: list, scope: dict) -> list[str]:
    """The methods of every route at the request's path (for a 405's ``Allow``)."""
    methods: set[str] = set()
    for route in routes:
        if route.matches(scope)[0] is not Match.NONE:
            methods |= set(route.methods or ())
    return sorted(methods)


def _get_job(store: JobStore, job_id: str) -> dict:
    try:
        return store.get(job_id)
    except JobNotFound:
        raise HTTPException(404, detail=f"no job with id {job_id!r}") from None


def _check_limits(config: ServiceConfig, spec: dict) -> list[dict]:
    """Errors for specs within the contract but beyond this service's limits."""
    errors = []
    n = spec.get("n_particles")
    if isinstance(n, int) and n > config.max_particles:
        errors.append({"loc": ("body", "n_particles"), "type": "service_limit",
                       "msg": f"{n} exceeds this service's limit of {config.max_particles} "
                              "particles"})
    t = spec.get("sim_time_s")
    if isinstance(t, (int, float)) and t > config.max_sim_time_s:
        errors.append({"loc": ("body", "sim_time_s"), "type": "service_limit",
                       "msg": f"{t} s exceeds this service's limit of {config.max_sim_time_s} s "
                              "of simulated time"})
    return errors


def _job_routes(api: APIRouter, config: ServiceConfig, store: JobStore) -> None:
    jobs_404 = {404: {"model": Problem, "description": "unknown job"}}

    @api.post("/jobs", status_code=202, response_model=JobView, tags=["jobs"],
              responses={202: {"headers": {"Location": {"schema": {"type": "string"},
                                                        "description": "the job's URL"}}},
                         413: {"model": Problem, "description": "body too large"},
                         422: {"model": Invalid, "description": "invalid job spec"},
                         429: {"model": Problem, "description": "too many queued jobs",
                               "headers": {"Retry-After": {"schema": {"type": "string"},
                                                           "description": "seconds"}}}})
    async def submit_job(request: Request) -> JSONResponse:
        """Queue a job. The body is a job spec with a ``kind``; see the schema below.

        Answers 202 with the job (its ``id`` and links); a full queue answers 429.
        """
        too_large = HTTPException(413, detail=f"request body over {config.max_body_bytes} bytes")
        declared = request.headers.get("content-length", "")
        if declared.isdigit() and int(declared) > config.max_body_bytes:
            raise too_large
        body = b""
        async for chunk in request.stream():
            body += chunk
            if len(body) > config.max_body_bytes:
                raise too_large
        try:
            data = json.loads(body)
        except (ValueError, UnicodeDecodeError) as exc:
            return _unprocessable([{"loc": ("body",), "type": "json_invalid",
                                    "msg": f"body is not valid JSON ({exc})"}])
        except RecursionError:  # deeper than the parser's own limit (about 1000 levels)
            return _too_deep()
        if _nesting(data) > MAX_JSON_DEPTH:
            return _too_deep()
        try:
            spec = await run_in_threadpool(specs.parse_spec, data)
        except ValidationError as exc:
            return _unprocessable([{**e, "loc": ("body", *e["loc"])} for e in
                                   exc.errors(include_url=False, include_context=False,
                                              include_input=False)])
        payload = spec.model_dump(mode="json")
        limit_errors = _check_limits(config, payload)
        if limit_errors:
            return _unprocessable(limit_errors)
        job_id = await run_in_threadpool(store.submit, payload["kind"], payload,
                                         config.max_queued)
        if job_id is None:
            return JSONResponse(status_code=429, headers={"Retry-After": "30"}, content={
                "detail": f"the queue is full ({config.max_queued} jobs waiting); "
                          "try again later or cancel queued jobs"})
        job = await run_in_threadpool(store.get, job_id)
        return JSONResponse(status_code=202, content=job_view(job),
                            headers={"Location": f"/jobs/{job_id}"})

    @api.get("/jobs", response_model=JobList, tags=["jobs"],
             responses={422: {"model": Invalid, "description": "invalid filter"}})
    def list_jobs(
        state: Literal["queued", "running", "done", "failed", "cancelled"] | None = Query(
            None, description="only jobs in this state"),
        kind: str | None = Query(None, max_length=64, description="only jobs of this kind"),
        limit: int = Query(100, ge=1, le=1000),
    ) -> dict:
        """Jobs, newest first."""
        if kind is not None and kind not in specs.SPEC_MODELS:
            return _unprocessable([{"loc": ("query", "kind"), "type": "enum",
                                    "msg": f"unknown kind {kind!r}"}])
        return {"jobs": [job_view(j) for j in store.list_jobs(state, kind, limit)]}

    @api.get("/jobs/{job_id}", response_model=JobView, tags=["jobs"], responses=jobs_404)
    def get_job(job_id: str) -> dict:
        """State, progress (0-1), stage, ETA, timings and error of one job."""
        return job_view(_get_job(store, job_id))

    @api.post("/jobs/{job_id}/cancel", response_model=JobView, tags=["jobs"],
              responses={**jobs_404, 409: {"model": Problem}})
    def cancel_job(job_id: str) -> dict:
        """Cancel a job. A queued job ends at once; a running one within seconds
        (``cancel_requested`` is true until its worker has stopped it)."""
        job = _get_job(store, job_id)
        if job["state"] in ("done", "failed", "cancelled"):
            raise HTTPException(409, detail=f"job {job_id} is already {job['state']}")
        return job_view(store.cancel(job_id))

    @api.get("/jobs/{job_id}/result", tags=["jobs"],
             responses={**jobs_404, 409: {"model": Problem}})
    def job_result(job_id: str) -> dict:
        """The JSON summary the job's runner returned (only once it is done)."""
        job = _get_job(store, job_id)
        if job["state"] != "done":
            why = f": {job['error']}" if job["error"] else ""
            raise HTTPException(409, detail=f"job {job_id} is {job['state']}, "
                                            f"it has no result{why}")
        return job["result"]

    @api.get("/jobs/{job_id}/log", tags=["jobs"], response_class=PlainTextResponse,
             responses={**jobs_404,
                        200: {"description": "the last lines of the log, oldest first, each "
                                             "ending in a newline; empty when it has none",
                              "content": {"text/plain": {"schema": {"type": "string"}}}},
                        422: {"model": Invalid, "description": "tail out of range"}})
    def job_log(job_id: str, tail: int = Query(
            200, ge=1, le=MAX_LOG_TAIL,
            description=f"how many of the last lines: an integer in [1, {MAX_LOG_TAIL}]")
    ) -> PlainTextResponse:
        """The last ``tail`` lines of the job's log: one timestamped line (UTC) per event:
        queued, claimed by a worker (with the attempt), progress messages and stage changes
        (about one line a second), cancel requests, re-queues after a lost worker (retries),
        and the end: done, failed with its error, or cancelled.

        The log grows while the job runs; it is ``log.txt`` in the job's folder, not one of
        its result files (``/files`` does not list it). A job queued before the service kept
        logs has an empty one.
        """
        _get_job(store, job_id)
        path = joblog.log_path(store.job_dir(job_id))
        lines = [] if path.is_symlink() else joblog.tail(path, tail)
        return PlainTextResponse("".join(line + "\n" for line in lines),
                                 headers={"Cache-Control": "no-cache"})

    @api.get("/jobs/{job_id}/files", response_model=FileList, tags=["files"],
             responses=jobs_404)
    def list_files(job_id: str) -> dict:
        """The job's complete result files (HDF5, XDMF, PNG, ...); not its log."""
        _get_job(store, job_id)
        folder = store.job_dir(job_id)
        files = []
        for path in sorted(folder.iterdir()) if folder.is_dir() else []:
            if _servable(path):
                files.append({"name": path.name, "size": path.stat().st_size,
                              "media_type": _media_type(path),
                              "url": f"/jobs/{job_id}/files/{path.name}"})
        return {"job_id": job_id, "files": files}

    files_200 = {t: {"schema": {} if t == "application/json" else
                     {"type": "string", "format": "binary"}}
                 for t in sorted({*MEDIA_TYPES.values(), "application/octet-stream"})}

    @api.get("/jobs/{job_id}/files/{name}", tags=["files"], response_class=FileResponse,
             responses={**jobs_404, 200: {"description": "the file, with its media type",
                                          "content": files_200}})
    def get_file(job_id: str, name: str) -> FileResponse:
        """Download one file of the job; names cannot leave the job's folder."""
        _get_job(store, job_id)
        folder = store.job_dir(job_id).resolve()
        missing = HTTPException(404, detail=f"job {job_id} has no file {name!r}")
        if name == joblog.LOG_NAME:
            raise HTTPException(404, detail=f"{name} is the job's log, not a result file: "
                                            f"GET /jobs/{job_id}/log")
        if not SAFE_NAME.match(name):
            raise missing
        path = folder / name
        if path.is_symlink() or path.resolve().parent != folder or not _servable(path):
            raise missing
        return FileResponse(path, media_type=_media_type(path), filename=name)


def _servable(path: Path) -> bool:
    """A complete result file of a job: not hidden, not being written, not its log."""
    name = path.name
    return (path.is_file() and not path.is_symlink() and not name.startswith(".")
            and not name.endswith((".partial", ".tmp")) and name != joblog.LOG_NAME)


def _media_type(path: Path) -> str:
    return MEDIA_TYPES.get(path.suffix.lower(), "application/octet-stream")


def _reference_dir(config: ServiceConfig) -> Path | None:
    if config.reference_dir is not None:
        return Path(config.reference_dir)
    try:
        import dem
    except ImportError:
        return None
    return Path(dem.__file__).parent / "data"


def _read_csv(path: Path) -> dict:
    def value(text: str) -> Any:
        if text == "":
            return None
        try:
            number = float(text)
        except ValueError:
            return text
        return int(number) if number.is_integer() and "." not in text else number

    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        rows = [{k: value(v or "") for k, v in row.items()} for row in reader]
        return {"columns": list(reader.fieldnames or []), "rows": rows}


def _data_routes(api: APIRouter, config: ServiceConfig) -> None:
    unavailable = {503: {"model": Problem, "description": "not installed here"}}

    @api.get("/parameter-sets", tags=["data"], responses=unavailable)
    def parameter_sets() -> Any:
        """The named parameter sets a job's ``params`` may use."""
        try:
            module = importlib.import_module("dem.parameter_sets")
            lister = module.list_parameter_sets
        except (ImportError, AttributeError) as exc:
            raise HTTPException(503, detail="parameter sets are not available in this "
                                            f"installation (dem.parameter_sets: {exc})") from None
        try:
            return _jsonable(lister())
        except Exception as exc:
            log.exception("list_parameter_sets failed")
            raise HTTPException(503, detail=f"listing the parameter sets failed: {exc}") from None

    def csv_files() -> dict[str, Path]:
        folder = _reference_dir(config)
        files = {p.stem: p for p in sorted(folder.glob("*.csv"))} if folder and \
            folder.is_dir() else {}
        if not files:
            raise HTTPException(503, detail="reference data is not installed "
                                            "(expected CSV files in dem/data)")
        return files

    @api.get("/reference-data", tags=["data"], responses=unavailable)
    def reference_data() -> dict:
        """Every measured reference data set: ``{name: {"columns", "rows"}}``."""
        return {"datasets": {name: _read_csv(path) for name, path in csv_files().items()}}

    @api.get("/reference-data/{name}", tags=["data"], response_class=CsvResponse,
             responses={**unavailable, 404: {"model": Problem, "description": "no such data set"}})
    def reference_csv(name: str) -> CsvResponse:
        """One reference data set as CSV text."""
        files = csv_files()
        key = name.removesuffix(".csv")
        if key not in files:
            raise HTTPException(404, detail=f"no reference data set {name!r}; "
                                            f"known: {', '.join(files)}")
        return CsvResponse(files[key].read_text())


def _document(app: FastAPI, config: ServiceConfig) -> None:
    """Make the OpenAPI description say what the server checks and sends.

    The job body and the ``kind`` filter list the kinds registered when the description
    is built (it is built again when they change); the body's limits are this service's.
    Every error is JSON, as the server sends it, and every 422 has the shape of
    :class:`Invalid`.
    """
    cache: dict[tuple, dict] = {}

    def openapi() -> dict:
        key = tuple(specs.SPEC_MODELS)
        if key in cache:
            return cache[key]
        schema = get_openapi(title=app.title, version=app.version,
                             description=app.description, routes=app.routes)
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        body = specs.job_spec_json_schema(ref_template="#/components/schemas/{model}")
        defs = body.pop("$defs", {})
        _apply_limits(config, defs)
        components.update(defs)
        components["Invalid"] = Invalid.model_json_schema(
            ref_template="#/components/schemas/{model}")
        components["FieldError"] = components["Invalid"].pop("$defs")["FieldError"]
        post = schema["paths"]["/jobs"]["post"]
        post["requestBody"] = {"required": True, "content": {"application/json": {
            "schema": body,
            "examples": {
                "press": {"value": {"kind": "press", "depth_mm": 5, "speed_mm_s": 6,
                                    "params": "xia2025", "fidelity": "quick", "seed": 0}},
                "aor": {"value": {"kind": "aor", "params": "xia2025", "fidelity": "quick"}},
                "settle": {"value": {"kind": "settle", "n_particles": 2000,
                                     "sim_time_s": 0.2}},
            }}}}
        for param in schema["paths"]["/jobs"]["get"]["parameters"]:
            if param["name"] == "kind":
                param["schema"] = {"anyOf": [{"type": "string", "enum": list(key)},
                                             {"type": "null"}],
                                   "description": param["schema"].get("description", "")}
        _errors_as_sent(schema)
        cache.clear()
        cache[key] = app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def _apply_limits(config: ServiceConfig, defs: dict) -> None:
    """This service's particle and simulated-time limits (see :func:`_check_limits`)."""
    for model in defs.values():
        for name, limit in (("n_particles", config.max_particles),
                            ("sim_time_s", config.max_sim_time_s)):
            field = model.get("properties", {}).get(name)
            if field is not None and field.get("type") in ("integer", "number"):
                field["maximum"] = min(field.get("maximum", limit), limit)


def _errors_as_sent(schema: dict) -> None:
    """Every 4xx/5xx answer is JSON; a 422 is an :class:`Invalid`."""
    invalid = {"$ref": "#/components/schemas/Invalid"}
    for operations in schema["paths"].values():
        for operation in operations.values():
            for code, response in operation.get("responses", {}).items():
                if not code.isdigit() or int(code) < 400:
                    continue
                if code == "422":
                    if response.get("description") in (None, "", "Validation Error"):
                        response["description"] = "invalid request"
                    response["content"] = {"application/json": {"schema": invalid}}
                    continue
                content = response.get("content", {})
                first = next(iter(content.values()), {"schema": {"$ref":
                                                                 "#/components/schemas/Problem"}})
                response["content"] = {"application/json": first}
    components = schema["components"]["schemas"]
    text = json.dumps(schema["paths"])
    for name in ("HTTPValidationError", "ValidationError"):
        if f"/{name}\"" not in text:
            components.pop(name, None)
