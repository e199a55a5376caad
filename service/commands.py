"""Service sub-commands of ``dibble``: serve, worker, submit, jobs, status, cancel, fetch.

The ``submit`` options are generated from the job specs of :mod:`service.specs`
(``depth_mm`` -> ``--depth-mm``, :func:`dem.specs.add_spec_options`, as for the direct
``dibble aor``/``press``/``press-grid``), so the CLI and the API cannot drift apart.
Client commands find the server from ``--url`` / ``DIBBLE_URL`` (default
http://127.0.0.1:8000) and the token from ``DIBBLE_TOKEN``; read commands take
``--json``.
"""
from __future__ import annotations

import argparse
import errno
import ipaddress
import json
import os
import signal
import socket
import sys
import threading
from pathlib import Path
from typing import Any

from dem.specs import add_spec_options, spec_values
from service import specs

#: CLI word -> job kind, where they differ.
CLI_KINDS = {"calibrate": "calibration", "diagnose": "diagnosis"}
DEFAULT_DATA = "runs/service"
PORT_MIN, PORT_MAX = 0, 65535
JOB_ID_HELP = "job id (12 hex digits, as `dibble jobs` and `dibble submit` print it)"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the service commands to the ``dibble`` parser."""
    serve = subparsers.add_parser("serve", help="run the HTTP service and its workers",
                                  description="Run the Dibble HTTP API with its worker pool.")
    serve.add_argument("--host", default="127.0.0.1",
                       help="address to bind (default 127.0.0.1: this machine only)")
    serve.add_argument("--port", type=int, default=8000,
                       help=f"port, {PORT_MIN}-{PORT_MAX} (default 8000; 0: any free port, the one "
                            "taken is printed); checked free before anything starts")
    serve.add_argument("--workers", type=int, default=None, metavar="N",
                       help="worker processes (default one per core; 0: none, run `dibble "
                            "worker` separately)")
    _data_option(serve)
    _executor_option(serve)
    _threads_option(serve)
    serve.add_argument("--max-queued", type=int, default=100, metavar="N",
                       help="queued jobs accepted before answering 429 (default 100)")
    serve.add_argument("--insecure", action="store_true",
                       help="allow a non-loopback --host without DIBBLE_TOKEN")
    serve.add_argument("--log-level", default="info",
                       choices=["critical", "error", "warning", "info", "debug"],
                       help="uvicorn's log level (default info)")
    serve.set_defaults(func=cmd_serve)

    worker = subparsers.add_parser("worker", help="run job workers without the HTTP service",
                                   description="Claim and run jobs from a data directory "
                                               "shared with `dibble serve --workers 0`.")
    _data_option(worker)
    _executor_option(worker)
    _threads_option(worker)
    worker.add_argument("--processes", type=int, default=1, metavar="N",
                        help="worker processes (default 1)")
    worker.set_defaults(func=cmd_worker)

    submit = subparsers.add_parser("submit", help="submit a job to the service",
                                   description="Submit a job; --wait follows it to the end.")
    kinds = submit.add_subparsers(dest="submit_kind", metavar="KIND")
    for kind, model in specs.SPEC_MODELS.items():
        word = next((w for w, k in CLI_KINDS.items() if k == kind), kind)
        doc = (model.__doc__ or kind).strip().splitlines()[0]
        sub = kinds.add_parser(word, help=doc, description=doc)
        add_spec_options(sub, model)
        sub.add_argument("--wait", action="store_true",
                         help="follow the job with a progress bar and print its summary")
        _client_options(sub, json_flag=True)
        sub.set_defaults(func=cmd_submit, kind=kind, model=model)

    jobs = subparsers.add_parser("jobs", help="list the service's jobs")
    jobs.add_argument("--state", choices=["queued", "running", "done", "failed", "cancelled"],
                      help="only jobs in this state")
    jobs.add_argument("--kind", help="only jobs of this kind (" + ", ".join(specs.SPEC_MODELS) + ")")
    jobs.add_argument("--limit", type=int, default=50, help="newest jobs listed (default 50)")
    _client_options(jobs, json_flag=True)
    jobs.set_defaults(func=cmd_jobs)

    status = subparsers.add_parser("status", help="show one job")
    status.add_argument("id", help=JOB_ID_HELP)
    _client_options(status, json_flag=True)
    status.set_defaults(func=cmd_status)

    cancel = subparsers.add_parser("cancel", help="cancel a queued or running job")
    cancel.add_argument("id", help=JOB_ID_HELP)
    _client_options(cancel, json_flag=True)
    cancel.set_defaults(func=cmd_cancel)

    fetch = subparsers.add_parser("fetch", help="download a job's files and summary")
    fetch.add_argument("id", help=JOB_ID_HELP)
    fetch.add_argument("--out", required=True, metavar="DIR",
                       help="destination folder: an existing writable one, or one that can be "
                            "created (checked before anything is downloaded)")
    _client_options(fetch, json_flag=True)
    fetch.set_defaults(func=cmd_fetch)


# -- option helpers -----------------------------------------------------------------
def _data_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", default=os.environ.get("DIBBLE_DATA", DEFAULT_DATA),
                        metavar="DIR", help="data directory: job database and result files "
                                            f"(default $DIBBLE_DATA or {DEFAULT_DATA})")


def _executor_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--executor", default="local", metavar="local|dask://HOST:PORT",
                        help="where a job fans out its DEM runs (default local: a process pool)")


def _threads_option(parser: argparse.ArgumentParser) -> None:
    from worker.pool import max_threads_per_job

    parser.add_argument("--threads-per-job", type=int, default=1, metavar="N",
                        help="engine (Numba) threads each job runs on, an integer in [1, "
                             f"{max_threads_per_job()}] (the cores of this machine; default 1); "
                             "a job's spec has no thread count, every job of these workers runs "
                             "on N threads, so workers x N should not exceed the cores")


def _client_options(parser: argparse.ArgumentParser, json_flag: bool) -> None:
    parser.add_argument("--url", default=None,
                        help="service URL (default $DIBBLE_URL or http://127.0.0.1:8000)")
    if json_flag:
        parser.add_argument("--json", action="store_true", help="print JSON")


def _client(args: argparse.Namespace):
    from service.client import DibbleClient

    return DibbleClient(url=args.url)


def _print_json(data: Any) -> None:
    print(json.dumps(data, indent=2))


def _fail(exc: Exception, command: str) -> int:
    print(f"dibble {command}: error: {exc}", file=sys.stderr)
    return 1


# -- client commands ----------------------------------------------------------------
def cmd_submit(args: argparse.Namespace) -> int:
    from service.client import ServiceError

    job = None
    spec = spec_values(args.model, args)  # the server validates it and fills the defaults
    try:
        with _client(args) as client:
            job = client.submit(spec)
            if not args.wait:
                if args.json:
                    _print_json(job)
                else:
                    print(job["id"])
                return 0
            print(f"job {job['id']} queued", file=sys.stderr)
            job = _follow(client, job["id"])
            result = client.result(job["id"]) if job["state"] == "done" else None
    except ServiceError as exc:
        return _fail(exc, "submit")
    except KeyboardInterrupt:
        if job is not None:
            print(f"\nstopped waiting; the job continues on the service "
                  f"(`dibble cancel {job['id']}` stops it)", file=sys.stderr)
        return 130
    if args.json:
        _print_json({"job": job, "result": result})
    elif job["state"] == "done":
        print(f"job {job['id']} done")
        for key, value in (result or {}).items():
            print(f"  {key}: {json.dumps(value) if isinstance(value, (dict, list)) else value}")
    else:
        print(f"job {job['id']} {job['state']}: {job['error'] or job['stage']}", file=sys.stderr)
    return 0 if job["state"] == "done" else 1


def _follow(client, job_id: str) -> dict:
    """Poll a job with a live tqdm progress bar (on stderr) until it ends; it redraws once a
    poll (every 0.5 s)."""
    from tqdm import tqdm

    with tqdm(total=100, unit="%", file=sys.stderr, dynamic_ncols=True, mininterval=0.25,
              bar_format="{desc} {percentage:3.0f}%|{bar}| {elapsed}{postfix}") as bar:
        def update(job: dict) -> None:
            bar.n = round(100 * job["progress"], 1)
            bar.set_description_str(f"{job['state']}: {job['stage'] or '...'}"[:50])
            eta = job.get("eta_s")
            bar.set_postfix_str(f"ETA {eta:.0f} s" if eta is not None else "")
            bar.refresh()

        return client.wait(job_id, poll_s=0.5, on_update=update)


def _job_line(job: dict) -> str:
    return (f"{job['id']:<12}  {job['kind']:<11}  {job['state']:<9}  "
            f"{100 * job['progress']:5.1f}%  {job['timings']['created_at'][:19]}  "
            f"{(job['error'] or job['stage'])[:60]}")


def cmd_jobs(args: argparse.Namespace) -> int:
    from service.client import ServiceError

    try:
        with _client(args) as client:
            jobs = client.jobs(state=args.state, kind=args.kind, limit=args.limit)
    except ServiceError as exc:
        return _fail(exc, "jobs")
    if args.json:
        _print_json(jobs)
    else:
        print(f"{'ID':<12}  {'KIND':<11}  {'STATE':<9}  {'PROG':>6}  {'CREATED (UTC)':<19}  "
              "STAGE / ERROR")
        for job in jobs:
            print(_job_line(job))
    return 0


def _show(job: dict) -> None:
    t = job["timings"]
    print(f"job {job['id']} ({job['kind']}): {job['state']}, {100 * job['progress']:.1f}%"
          f"{', ETA %.0f s' % job['eta_s'] if job.get('eta_s') is not None else ''}")
    print(f"  stage:    {job['stage']}")
    if job["error"]:
        print(f"  error:    {job['error']}")
    print(f"  spec:     {json.dumps(job['spec'])}")
    print(f"  created:  {t['created_at']}  started: {t['started_at']}  "
          f"finished: {t['finished_at']}")
    print(f"  attempts: {job['attempts']}  run time: {t['run_time_s']} s")


def cmd_status(args: argparse.Namespace) -> int:
    from service.client import ServiceError

    try:
        with _client(args) as client:
            job = client.job(args.id)
    except ServiceError as exc:
        return _fail(exc, "status")
    _print_json(job) if args.json else _show(job)
    return 0


def cmd_cancel(args: argparse.Namespace) -> int:
    from service.client import ServiceError

    try:
        with _client(args) as client:
            job = client.cancel(args.id)
    except ServiceError as exc:
        return _fail(exc, "cancel")
    if args.json:
        _print_json(job)
    else:
        print(f"job {job['id']}: {job['state']}"
              f"{' (stopping)' if job['state'] == 'running' else ''}")
    return 0


def cmd_fetch(args: argparse.Namespace) -> int:
    from dem.io import check_output_folder
    from service.client import ServiceError

    check_output_folder(args.out, "--out")  # before any request: writable, or can be made
    try:
        with _client(args) as client:
            paths = client.fetch(args.id, args.out)
    except ServiceError as exc:
        return _fail(exc, "fetch")
    except OSError as exc:  # the folder changed under us, or the disk is full
        return _fail(f"--out {args.out}: {exc.strerror or exc}", "fetch")
    if args.json:
        _print_json([str(p) for p in paths])
    else:
        for path in paths:
            print(path)
    return 0


# -- server commands ----------------------------------------------------------------
def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _listen_socket(host: str, port: int) -> socket.socket:
    """A socket bound to ``host:port`` as uvicorn binds one (SO_REUSEADDR), handed to it, so
    a port that is taken is found before the service says it serves. ValueError names the
    option."""
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            raise ValueError(f"--port {port}: port {port} is in use on {host}; stop what "
                             "listens there or choose another --port") from None
        if exc.errno == errno.EACCES:
            raise ValueError(f"--port {port}: not allowed to bind port {port} (ports below "
                             "1024 need privileges); choose another --port") from None
        raise ValueError(f"--host {host}: cannot listen on {host}:{port} "
                         f"({exc.strerror or exc})") from None
    sock.set_inheritable(True)
    return sock


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from dem.io import check_output_folder
    from service.app import ServiceConfig, create_app
    from service.auth import token_from_env
    from worker.executors import make_executor
    from worker.pool import check_threads_per_job

    make_executor(args.executor)  # raises ValueError on a malformed --executor
    if not _is_loopback(args.host) and token_from_env() is None and not args.insecure:
        raise ValueError(f"refusing to serve on {args.host} without DIBBLE_TOKEN: set it "
                         "(clients then send it) or pass --insecure")
    if args.workers is not None and args.workers < 0:
        raise ValueError("--workers must be >= 0")
    check_threads_per_job(args.threads_per_job, "--threads-per-job")
    if not PORT_MIN <= args.port <= PORT_MAX:
        raise ValueError(f"--port {args.port} is outside the allowed range {PORT_MIN}-{PORT_MAX} "
                         "(0: any free port)")
    check_output_folder(args.data, "--data")  # writable, or can be made: before the port
    sock = _listen_socket(args.host, args.port)
    try:
        config = ServiceConfig(data_dir=args.data, workers=args.workers, executor=args.executor,
                               max_queued=args.max_queued, threads_per_job=args.threads_per_job)
        app = create_app(config)
        port = sock.getsockname()[1]
        server = uvicorn.Server(uvicorn.Config(app, host=args.host, port=port,
                                               log_level=args.log_level))
        host = f"[{args.host}]" if ":" in args.host else args.host
        print(f"dibble: serving on http://{host}:{port} (docs at /docs), data in "
              f"{Path(args.data).resolve()}", file=sys.stderr, flush=True)
        try:
            server.run(sockets=[sock])
        except KeyboardInterrupt:  # uvicorn shut down on Ctrl-C, then passes it on
            pass
    finally:
        sock.close()
    return 0 if server.started else 1


def cmd_worker(args: argparse.Namespace) -> int:
    from worker.executors import make_executor
    from worker.pool import WorkerConfig, WorkerPool, check_threads_per_job

    from dem.io import check_output_folder

    make_executor(args.executor)
    if args.processes < 1:
        raise ValueError("--processes must be >= 1")
    check_threads_per_job(args.threads_per_job, "--threads-per-job")
    check_output_folder(args.data, "--data")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    pool = WorkerPool(WorkerConfig(data_dir=args.data, executor=args.executor,
                                   threads_per_job=args.threads_per_job),
                      n=args.processes, mode="process").start()
    print(f"dibble worker: {args.processes} process(es) on {Path(args.data).resolve()}; "
          "Ctrl-C stops (running jobs go back to the queue)", file=sys.stderr)
    try:
        while not stop.wait(1.0):
            pass
    finally:
        pool.stop()
    return 0
