"""Workers: processes that claim jobs from the store and run them.

:class:`JobWorker` runs one job at a time: it claims the oldest queued job with
a lease, calls the kind's runner (see :mod:`worker.tasks`) and, in a heartbeat
thread, renews the lease, records progress and ETA, and watches for a cancel.

:class:`WorkerPool` keeps N workers alive: separate processes (the default,
started with ``spawn``) or threads of the calling process (for tests). A worker
process that dies is replaced and its lease ended, so its job is re-queued and
resumes from its checkpoint folder. A runner that ignores a cancel for
``cancel_grace_s`` is stopped by ending its worker process.

The worker writes the job's log (``log.txt`` in its folder, :mod:`worker.joblog`) while it
holds the job: its claim and end come from the store, its progress messages from here, at
most about one line a second (:class:`worker.joblog.ProgressLog`, flushed by the heartbeat).

A job that ends cancelled or failed keeps no HDF5 result marked complete: files
its runner wrote before the cancel came (or before it failed) are marked
``complete=False`` in place (:func:`unmark_results`).

The heartbeat is a thread beside the runner, so a runner must not hold the GIL
for longer than a lease (``lease_s``, 30 s by default) in one call; Numba
kernels called step by step, or compiled with ``nogil=True``, are fine.
"""
from __future__ import annotations

import dataclasses
import logging
import multiprocessing
import os
import shutil
import signal
import socket
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from worker.joblog import ProgressLog
from worker.store import JobStore
from worker.executors import make_executor
from worker.tasks import Cancelled, RunnerUnavailable, call_runner, load_plugins, resolve_runner

log = logging.getLogger("dibble.worker")

#: Exit code of a worker process that ended itself to stop a runner.
EXIT_RUNNER_STOPPED = 75


def max_threads_per_job() -> int:
    """The most threads a job may run on: the cores of this machine."""
    return os.cpu_count() or 1


def check_threads_per_job(value, name: str = "threads_per_job") -> int:
    """``value`` if it is an integer in [1, the cores of this machine]; a ValueError naming
    ``name`` and the allowed range otherwise."""
    top = max_threads_per_job()
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= top:
        shown = f"{name} {value!r}" if name.startswith("--") else f"{name} = {value!r}"
        raise ValueError(f"{shown} is outside the allowed range [1, {top}] "
                         f"(an integer, at most the {top} cores of this machine)")
    return value


@dataclass
class WorkerConfig:
    """Settings shared by every worker of a pool (picklable, for spawned processes)."""

    data_dir: str
    lease_s: float = 30.0          # a lease not renewed for this long expires
    heartbeat_s: float = 1.0       # how often the lease is renewed and progress saved
    poll_s: float = 0.5            # idle wait between claims
    cancel_grace_s: float = 5.0    # time a runner gets to honour should_stop()
    executor: str = "local"        # inline | local | dask://HOST:PORT
    executor_workers: int | None = None
    plugins: tuple[str, ...] = ()  # modules that register extra runners
    max_attempts: int = 3
    threads_per_job: int = 1       # engine (Numba) threads of each job; not a field of its spec

    def __post_init__(self) -> None:
        check_threads_per_job(self.threads_per_job)


class _Run:
    """Shared state of the job being run (runner thread <-> heartbeat thread)."""

    def __init__(self, progress: float, stage: str, log: ProgressLog | None = None):
        self.progress, self.stage = progress, stage
        self.log = log or ProgressLog(lambda line: None)
        self.start_progress, self.started = progress, time.monotonic()
        self.cancel = self.lost = self.shutdown = False
        self.stop_since: float | None = None
        self.ended = threading.Event()
        self.abandoned = False

    @property
    def stop(self) -> bool:
        return self.cancel or self.lost or self.shutdown

    def eta(self) -> float | None:
        done = self.progress - self.start_progress
        if done <= 1e-6:
            return None
        return max(0.0, (1.0 - self.progress) * (time.monotonic() - self.started) / done)


class JobWorker:
    """Claims jobs one at a time and runs them.

    Parameters
    ----------
    config : WorkerConfig
    owner : str, optional
        The lease owner id; default ``host:pid:random``.
    can_exit : bool
        True in a worker process of its own: a runner that ignores a cancel is
        stopped by ending the process. False for a thread worker, which can
        only abandon such a runner.
    """

    def __init__(self, config: WorkerConfig, owner: str | None = None, can_exit: bool = False):
        self.config = config
        self.store = JobStore(config.data_dir, max_attempts=config.max_attempts)
        self.owner = owner or f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:6]}"
        self.can_exit = can_exit
        self.shutdown = threading.Event()
        self._current: _Run | None = None

    def run_forever(self, stop: Callable[[], bool] = lambda: False) -> None:
        """Claim and run jobs until ``stop()`` or :meth:`request_shutdown`."""
        while not self.shutdown.is_set() and not stop():
            try:
                ran = self.run_one()
            except (KeyboardInterrupt, SystemExit):
                raise
            except Exception:  # a store hiccup must not kill the worker
                log.exception("worker %s: unexpected error", self.owner)
                ran = False
            if not ran:
                self.shutdown.wait(self.config.poll_s)

    def request_shutdown(self) -> None:
        """Stop after the current job; a running job is asked to stop and re-queued."""
        self.shutdown.set()
        if self._current is not None:
            self._current.shutdown = True

    def run_one(self) -> bool:
        """Claim one job and run it to an end; False if the queue was empty."""
        job = self.store.claim(self.owner, self.config.lease_s)
        if job is None:
            return False
        self._run(job)
        return True

    # -- one job ----------------------------------------------------------------
    def _run(self, job: dict) -> None:
        job_id, store = job["id"], self.store
        job_dir = store.job_dir(job_id)
        checkpoint_dir = job_dir / "checkpoint"
        checkpoint_dir.mkdir(parents=True, exist_ok=True)
        run = _Run(job["progress"], job["stage"],
                   ProgressLog(lambda line: store.log(job_id, line)))
        self._current = run
        beat = threading.Thread(target=self._heartbeat, args=(job_id, run),
                                name=f"heartbeat-{job_id}", daemon=True)
        beat.start()

        def progress(fraction: float, stage: str | None = None) -> None:
            try:
                run.progress = min(1.0, max(0.0, float(fraction)))
            except (TypeError, ValueError):
                return
            if stage is not None:
                run.stage = str(stage)
                run.log.report(run.progress, run.stage)

        executor = None
        outcome, payload = "failed", "runner did not return"
        try:
            executor = make_executor(self.config.executor, self.config.executor_workers)
            runner = resolve_runner(job["kind"])
            result = call_runner(runner, job["spec"], job_dir, progress, lambda: run.stop,
                                 checkpoint_dir=checkpoint_dir, executor=executor,
                                 threads=self.config.threads_per_job)
            outcome, payload = "done", result
        except RunnerUnavailable as exc:
            outcome, payload = "failed", str(exc)
        except (KeyboardInterrupt, SystemExit):
            run.shutdown = True
            outcome = "stopped"
            raise
        except Cancelled:
            outcome, payload = "stopped", None
        except Exception as exc:
            if run.stop:
                outcome = "stopped"
            else:
                log.exception("job %s (%s) failed", job_id, job["kind"])
                outcome, payload = "failed", str(exc) or type(exc).__name__
        finally:
            run.ended.set()
            beat.join(timeout=max(1.0, self.config.heartbeat_s * 2))
            if not (run.abandoned or run.lost):
                run.log.flush(force=True)  # the last message, before the end's line
            if executor is not None:
                executor.shutdown(cancel=True)
            self._current = None
            self._record(job_id, run, outcome, payload, checkpoint_dir)
            self._unmark_if_ended_badly(job_id)

    def _record(self, job_id: str, run: _Run, outcome: str, payload, checkpoint_dir: Path) -> None:
        store = self.store
        if run.abandoned or run.lost:
            return  # the job is no longer ours
        if run.cancel:
            store.mark_cancelled(job_id, self.owner)
        elif run.shutdown:
            store.release(job_id, self.owner)
        elif outcome == "done":
            if not isinstance(payload, dict):
                store.fail(job_id, self.owner,
                           f"runner returned {type(payload).__name__}, expected a dict summary")
                return
            try:
                ok = store.finish(job_id, self.owner, payload)
            except (TypeError, ValueError) as exc:
                store.fail(job_id, self.owner, f"runner returned a summary that is not JSON: {exc}")
                return
            if ok:
                shutil.rmtree(checkpoint_dir, ignore_errors=True)
        elif outcome == "failed":
            store.fail(job_id, self.owner, payload)
        else:  # stopped without a cancel, shutdown or lost lease: treat as a failure
            store.fail(job_id, self.owner, "runner stopped without a cancel request")

    def _unmark_if_ended_badly(self, job_id: str) -> None:
        """If the job ended cancelled or failed, mark its result files incomplete."""
        try:
            if self.store.get(job_id)["state"] in ("cancelled", "failed"):
                unmark_results(self.store.job_dir(job_id))
        except Exception:  # never let this take the worker down
            log.exception("job %s: marking its result files incomplete failed", job_id)

    def _heartbeat(self, job_id: str, run: _Run) -> None:
        cfg = self.config
        while not run.ended.wait(cfg.heartbeat_s):
            try:
                beat = self.store.heartbeat(job_id, self.owner, cfg.lease_s,
                                            run.progress, run.stage, run.eta())
            except Exception:
                log.exception("heartbeat of job %s failed", job_id)
                continue
            if not beat["owned"]:
                run.lost = True
            elif beat["cancel"]:
                run.cancel = True
            if not run.lost:
                run.log.flush()  # a held progress message that is due now
            if run.stop and run.stop_since is None:
                run.stop_since = time.monotonic()
            if run.stop_since is not None and not run.shutdown \
                    and time.monotonic() - run.stop_since > cfg.cancel_grace_s:
                self._stop_runner(job_id, run)
                return

    def _stop_runner(self, job_id: str, run: _Run) -> None:
        """The runner ignored should_stop(): end the job, and the process if we may."""
        if run.cancel:
            self.store.mark_cancelled(job_id, self.owner)
            self._unmark_if_ended_badly(job_id)
        run.abandoned = True
        log.warning("job %s: runner ignored the stop request for %.0f s; %s", job_id,
                    self.config.cancel_grace_s,
                    "ending worker process" if self.can_exit else "abandoning it")
        if self.can_exit:
            os._exit(EXIT_RUNNER_STOPPED)


def unmark_results(job_dir: str | os.PathLike) -> list[Path]:
    """Mark the HDF5 result files in ``job_dir`` (not its checkpoint folder) ``complete=False``;
    the files that were marked complete. For a job that was cancelled or failed."""
    folder = Path(job_dir)
    files = [p for p in sorted(folder.glob("*.h5")) if p.is_file() and not p.is_symlink()]
    if not files:
        return []
    try:
        from dem.io import mark_incomplete
    except ImportError:  # a service without the DEM library writes no result files
        return []
    return [p for p in files if mark_incomplete(p)]


# -- processes ------------------------------------------------------------------
def _raise_exit(signum, frame):  # SIGTERM -> SystemExit: release the job, then exit
    raise SystemExit(0)


def _process_main(config: WorkerConfig, owner: str, parent_pid: int) -> None:
    """Entry point of a worker process started by :class:`WorkerPool`."""
    signal.signal(signal.SIGTERM, _raise_exit)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the pool decides when we stop
    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s {owner} %(levelname)s %(message)s")
    load_plugins(list(config.plugins))
    worker = JobWorker(config, owner=owner, can_exit=True)
    try:
        worker.run_forever(stop=lambda: os.getppid() != parent_pid)
    except (SystemExit, KeyboardInterrupt):
        pass


class WorkerPool:
    """Keeps ``n`` workers running against one data directory.

    Parameters
    ----------
    config : WorkerConfig
    n : int, optional
        Number of workers; default one per core. ``0`` runs none (external
        ``dibble worker`` processes then do the work).
    mode : {"process", "thread"}
        Worker processes (spawned; a crash or SIGKILL is survived) or threads
        of this process (fast to start; for tests and debugging).
    """

    def __init__(self, config: WorkerConfig, n: int | None = None, mode: str = "process"):
        if mode not in ("process", "thread"):
            raise ValueError(f"mode must be 'process' or 'thread', got {mode!r}")
        self.config = config
        self.n = (os.cpu_count() or 1) if n is None else int(n)
        self.mode = mode
        self.store = JobStore(config.data_dir, max_attempts=config.max_attempts)
        self._slots: list[dict] = []
        self._stopping = threading.Event()
        self._supervisor: threading.Thread | None = None
        self._ctx = multiprocessing.get_context("spawn")
        self._prefix = f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:4]}"
        self.restarts = 0

    # -- lifecycle --------------------------------------------------------------
    def start(self) -> "WorkerPool":
        """Start the workers and the supervisor thread that replaces dead ones."""
        if self.mode == "thread":
            load_plugins(list(self.config.plugins))
        for i in range(self.n):
            self._slots.append(self._start_slot(i, 0))
        self._supervisor = threading.Thread(target=self._supervise, name="dibble-pool",
                                            daemon=True)
        self._supervisor.start()
        return self

    def stop(self, timeout: float = 10.0) -> None:
        """Stop every worker; running jobs go back to the queue and resume later."""
        self._stopping.set()
        if self._supervisor is not None:
            self._supervisor.join(timeout=2)
        for slot in self._slots:
            if self.mode == "process":
                if slot["proc"].is_alive():
                    slot["proc"].terminate()  # SIGTERM: the worker releases its job
            else:
                slot["worker"].request_shutdown()
        deadline = time.monotonic() + timeout
        for slot in self._slots:
            handle = slot["proc"] if self.mode == "process" else slot["thread"]
            handle.join(timeout=max(0.1, deadline - time.monotonic()))
            if self.mode == "process" and handle.is_alive():
                handle.kill()
                handle.join(timeout=2)
                self.store.expire_owner(slot["owner"])
        self._slots.clear()

    def __enter__(self) -> "WorkerPool":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- introspection ----------------------------------------------------------
    def alive(self) -> int:
        """Number of workers currently running."""
        key = "proc" if self.mode == "process" else "thread"
        return sum(1 for s in self._slots if s[key].is_alive())

    def pids(self) -> dict[str, int]:
        """Lease owner id -> process id of each live worker process."""
        if self.mode != "process":
            return {}
        return {s["owner"]: s["proc"].pid for s in self._slots if s["proc"].is_alive()}

    # -- internals --------------------------------------------------------------
    def _start_slot(self, i: int, generation: int) -> dict:
        owner = f"{self._prefix}:w{i}.{generation}"
        slot = {"index": i, "generation": generation, "owner": owner, "started": time.monotonic()}
        if self.mode == "process":
            proc = self._ctx.Process(target=_process_main, name=f"dibble-worker-{i}",
                                     args=(self.config, owner, os.getpid()), daemon=False)
            proc.start()
            slot["proc"] = proc
        else:
            worker = JobWorker(self.config, owner=owner, can_exit=False)
            thread = threading.Thread(target=worker.run_forever, name=f"dibble-worker-{i}",
                                      kwargs={"stop": self._stopping.is_set}, daemon=True)
            thread.start()
            slot["worker"], slot["thread"] = worker, thread
        return slot

    def _supervise(self) -> None:
        while not self._stopping.wait(0.25):
            for k, slot in enumerate(self._slots):
                handle = slot.get("proc") or slot.get("thread")
                if handle.is_alive() or self._stopping.is_set():
                    continue
                # back off a worker that dies at once (e.g. a plugin that fails to import)
                if time.monotonic() - slot["started"] < 1.0:
                    continue
                code = getattr(handle, "exitcode", None)
                log.warning("worker %s ended (exit code %s); starting a new one", slot["owner"],
                            code)
                try:
                    self.store.expire_owner(slot["owner"])
                except Exception:
                    log.exception("could not re-queue the jobs of %s", slot["owner"])
                self._slots[k] = self._start_slot(slot["index"], slot["generation"] + 1)
                self.restarts += 1


def config_dict(config: WorkerConfig) -> dict:
    """The config as a plain dict (for logs and /health)."""
    return dataclasses.asdict(config)
