"""Test-only job kinds for the service tests (loaded as a worker plugin).

Importing this module registers, server-side, the kind ``count``: a runner that
counts to ``steps`` with progress, a checkpoint file to resume from, an optional
failure, and an option to ignore cancel requests. Worker processes import it
through ``WorkerConfig.plugins = ("dibble_testkit",)``.
"""
from __future__ import annotations

import json
import os
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from dem.specs import whole_floats_as_ints
from service.specs import register_spec
from worker.tasks import Cancelled, atomic_path, register_runner

PLUGIN = "dibble_testkit"


class CountSpec(BaseModel):
    """Count to ``steps``, sleeping ``delay_s`` per step."""

    model_config = ConfigDict(extra="forbid", strict=True)

    kind: Literal["count"] = "count"
    steps: int = Field(10, ge=1, le=10_000, description="an integer in [1, 10000]")
    delay_s: float = Field(0.01, ge=0, le=5, description="a number in [0, 5] s")
    fail_at: int | None = Field(None, ge=0, description="step at which to raise")
    ignore_stop: bool = False

    @model_validator(mode="before")
    @classmethod
    def _whole_floats(cls, data):
        return whole_floats_as_ints(cls, data)  # 3.0 steps is 3, as the schema's integer says


def _write_json(path: Path, data: dict) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data))


def run_count(spec: dict, job_dir: Path, progress, should_stop, checkpoint_dir: Path) -> dict:
    """Count with a checkpoint per step; resumes from the last checkpoint."""
    steps, checkpoint = spec["steps"], checkpoint_dir / "count.json"
    start = json.loads(checkpoint.read_text())["done"] if checkpoint.exists() else 0
    for i in range(start, steps):
        if should_stop() and not spec["ignore_stop"]:
            raise Cancelled()
        if spec["fail_at"] == i:
            raise RuntimeError(f"blow-up at step {i}: particle speed exceeded 1e3 m/s")
        time.sleep(spec["delay_s"])
        _write_json(checkpoint, {"done": i + 1})
        progress((i + 1) / steps, f"step {i + 1}/{steps}")
    _write_json(job_dir / "count.json", {"count": steps})
    (job_dir / "notes.txt").write_text("counted\n")
    return {"count": steps, "resumed_from": start, "pid": os.getpid(), "ratio": float("nan")}


register_spec(CountSpec)
register_runner("count", run_count)


class GhostSpec(BaseModel):
    """A kind whose runner module does not exist."""

    model_config = ConfigDict(extra="forbid", strict=True)
    kind: Literal["ghost"] = "ghost"


class FanSpec(BaseModel):
    """Fan ``values`` out over the job's executor, squaring each."""

    model_config = ConfigDict(extra="forbid", strict=True)
    kind: Literal["fan"] = "fan"
    values: list[float] = Field([1.0, 2.0, 3.0], max_length=50)


def square(x: float) -> float:
    """Module-level, so process and Dask executors can pickle it."""
    return x * x


def response(factors: dict, seed: int) -> float:
    """A campaign response: linear in factor G, plus the seed as an offset."""
    return 30.0 + factors.get("G", 0.0) + 0.001 * seed


def run_fan(spec: dict, job_dir: Path, progress, should_stop, executor) -> dict:
    """Uses the executor the worker hands to runners that ask for one."""
    return {"squares": executor.map(square, spec["values"]), "executor": type(executor).__name__}


register_spec(GhostSpec)
register_runner("ghost", "dem.no_such_module:run_ghost_job")
register_spec(FanSpec)
register_runner("fan", run_fan)


class WriteSpec(BaseModel):
    """Write a complete HDF5 result first, then wait for a stop request or fail."""

    model_config = ConfigDict(extra="forbid", strict=True)
    kind: Literal["write"] = "write"
    then: Literal["raise_cancelled", "return", "fail"] = "raise_cancelled"


def run_write(spec: dict, job_dir: Path, progress, should_stop) -> dict:
    """A runner whose result file is complete before the cancel comes (or before it fails),
    as a DEM run's is while it measures and plots."""
    from dem.io import ResultWriter

    with ResultWriter(job_dir / "run.h5", {"kind": "write"}) as w:
        w.add_snapshot(0.0, 0, {"position": [[0.0, 0.0, 0.0]], "radius": [1e-3]})
    progress(0.5, "written")
    if spec["then"] == "fail":
        raise RuntimeError("measurement failed after the result was written")
    while not should_stop():
        time.sleep(0.01)
    if spec["then"] == "raise_cancelled":
        raise Cancelled()
    return {"written": True}  # finished anyway: the cancel came during its last stage


register_spec(WriteSpec)
register_runner("write", run_write)


# -- helpers shared by the service tests ---------------------------------------------
def wait_for(predicate, timeout: float = 15.0, interval: float = 0.05, what: str = "condition"):
    """Poll ``predicate()`` until it returns something truthy; return that."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


FAST = dict(lease_s=1.5, heartbeat_s=0.1, poll_s=0.05, cancel_grace_s=0.8)


@contextmanager
def serve_in_thread(app):
    """Run ``app`` under uvicorn on a free loopback port; yields the base URL."""
    import socket
    import threading

    import uvicorn

    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    try:
        wait_for(lambda: server.started, timeout=30, what="uvicorn to start")
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=20)
        sock.close()
