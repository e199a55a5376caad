"""Executors: how a job fans its DEM runs out (e.g. the runs of a calibration stage).

All executors share one small interface, modelled on ``concurrent.futures``:

- ``submit(fn, *args, **kwargs)`` returns a future with ``result()``, ``done()``
  and ``cancel()``;
- ``map(fn, iterable)`` returns the results in input order;
- ``as_completed(futures)`` yields futures as they finish (store each finished
  run as it comes, so a crash loses none);
- ``shutdown()``; executors are also context managers;
- ``run(specs, response)``: the calibration campaign's protocol
  (:mod:`dem.calibration.campaign`): one result dict per run spec, yielded in
  completion order, so a campaign can use any executor here.

``fn`` must be a module-level function and its arguments picklable (the
process and Dask executors send them to other processes).

Choose one with :func:`make_executor`:

=====================  ==========================================================
``"inline"``           runs each call at once in the calling process (tests)
``"local"`` (default)  a ``concurrent.futures`` process pool on this machine
``"dask://HOST:PORT"`` a Dask distributed cluster; ``distributed`` is imported
                       only then (``pip install 'dibble[cluster]'``)
=====================  ==========================================================

Running on a Dask cluster
-------------------------
Install the same Dibble version with the ``cluster`` extra on every machine, then::

    dask scheduler --host 10.0.0.1 --port 8786               # one machine
    dask worker tcp://10.0.0.1:8786 --nworkers 8 --nthreads 1  # each compute machine
    dibble serve --executor dask://10.0.0.1:8786             # the service

Dask moves pickled calls between its scheduler and workers, so keep the
scheduler port on a private network; Dibble's HTTP API itself never accepts
pickles or code.
"""
from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
from typing import Any, Callable, Iterable, Iterator


class Executor:
    """Base class: subclasses implement :meth:`submit` (and may override the rest)."""

    #: How many calls may run at once (a hint for batch sizes).
    max_workers: int = 1

    def submit(self, fn: Callable, /, *args: Any, **kwargs: Any) -> Any:
        raise NotImplementedError

    def map(self, fn: Callable, iterable: Iterable) -> list:
        """Results of ``fn(item)`` for every item, in input order."""
        futures = [self.submit(fn, item) for item in iterable]
        return [f.result() for f in futures]

    def as_completed(self, futures: Iterable) -> Iterator:
        """Yield futures as they finish."""
        return cf.as_completed(list(futures))

    def run(self, specs: list[dict], response: Callable) -> Iterator[dict]:
        """Run campaign specs, yielding ``{"run_id", "value", "error", "elapsed_s"}``
        as runs complete (each run is ``campaign.execute_run(response, spec)``).

        A run lost with its process comes back as an error, which a resumed
        campaign retries.
        """
        from dem.calibration.campaign import execute_run

        futures = {self.submit(execute_run, response, spec): spec for spec in specs}
        try:
            for future in self.as_completed(futures):
                spec = futures[future]
                try:
                    yield future.result()
                except Exception as exc:
                    yield {"run_id": spec["run_id"], "value": None, "elapsed_s": float("nan"),
                           "error": f"run lost by the executor: {type(exc).__name__}: {exc}"}
        finally:
            for future in futures:
                future.cancel()

    def shutdown(self, cancel: bool = False) -> None:
        """Release the workers (``cancel=True`` drops calls not yet started)."""

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.shutdown(cancel=exc[0] is not None)


class InlineExecutor(Executor):
    """Runs every call immediately in this process; for tests and debugging."""

    max_workers = 1

    def submit(self, fn: Callable, /, *args: Any, **kwargs: Any) -> cf.Future:
        future: cf.Future = cf.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # delivered through result(), like a pool
            future.set_exception(exc)
        return future


class ProcessExecutor(Executor):
    """A process pool on this machine, started on first use.

    Parameters
    ----------
    max_workers : int, optional
        Pool size; default one per core.
    start_method : str
        ``"spawn"`` (default, safe in threaded processes), ``"forkserver"`` or ``"fork"``.
    """

    def __init__(self, max_workers: int | None = None, start_method: str = "spawn"):
        self.max_workers = max(1, int(max_workers or os.cpu_count() or 1))
        self.start_method = start_method
        self._pool: cf.ProcessPoolExecutor | None = None

    def submit(self, fn: Callable, /, *args: Any, **kwargs: Any) -> cf.Future:
        if self._pool is None:
            ctx = multiprocessing.get_context(self.start_method)
            self._pool = cf.ProcessPoolExecutor(self.max_workers, mp_context=ctx)
        return self._pool.submit(fn, *args, **kwargs)

    def shutdown(self, cancel: bool = False) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=cancel)
            self._pool = None


class DaskExecutor(Executor):
    """Runs calls on a Dask distributed cluster at ``tcp://HOST:PORT``.

    ``distributed`` is imported here, not at module import, so Dibble works
    without it; the connection is opened on first use.
    """

    def __init__(self, address: str, **client_kwargs: Any):
        self.address = address
        self.client_kwargs = client_kwargs
        self._client = None

    @property
    def client(self):
        """The ``distributed.Client`` (connects on first access)."""
        if self._client is None:
            try:
                from distributed import Client
            except ImportError as exc:
                raise RuntimeError(
                    "the dask executor needs the 'distributed' package: "
                    "pip install 'dibble[cluster]'") from exc
            self._client = Client(self.address, **self.client_kwargs)
        return self._client

    @property
    def max_workers(self) -> int:  # type: ignore[override]
        try:
            return max(1, sum(w.get("nthreads", 1) for w in
                              self.client.scheduler_info()["workers"].values()))
        except Exception:
            return 1

    def submit(self, fn: Callable, /, *args: Any, **kwargs: Any):
        # pure=False: two identical DEM calls with different intent must both run
        return self.client.submit(fn, *args, pure=False, **kwargs)

    def as_completed(self, futures: Iterable) -> Iterator:
        from distributed import as_completed

        return iter(as_completed(list(futures)))

    def shutdown(self, cancel: bool = False) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None


def make_executor(url: str | None = None, max_workers: int | None = None) -> Executor:
    """Build an executor from its name: ``inline``, ``local`` or ``dask://HOST:PORT``.

    Nothing starts here: the process pool starts, and the Dask client connects,
    on the first ``submit``.
    """
    url = (url or "local").strip()
    if url == "inline":
        return InlineExecutor()
    if url in ("local", "process"):
        return ProcessExecutor(max_workers)
    if url.startswith("dask://"):
        hostport = url[len("dask://"):]
        host, sep, port = hostport.rpartition(":")
        if not sep or not host or not port.isdigit():
            raise ValueError(f"--executor {url!r}: expected dask://HOST:PORT")
        return DaskExecutor(f"tcp://{hostport}")
    raise ValueError(f"--executor {url!r}: expected one of local, inline, dask://HOST:PORT")

