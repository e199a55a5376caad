"""The runs of a calibration campaign (:mod:`dem.calibration.campaign`): what a response
is, the executors that run the run specs, and the bookkeeping of each run's record.

Runs go through an executor (:class:`InProcessExecutor`, :class:`PoolExecutor`): it takes
run specs, plain dicts ``{"run_id", "stage", "run", "replicate", "factors", "seed"}``,
and yields one result dict ``{"run_id", "value", "error", "elapsed_s"}`` per run as runs
complete (:func:`execute_run`).  The response is any picklable callable
``response(factors: dict, seed: int) -> float``
(:class:`dem.calibration.responses.AorResponse`, the DEM angle of repose, in production;
:class:`SyntheticResponse` in tests).

A run's record (:func:`record_result`) counts its attempts and, in ``repeats``, the
identical failures in a row: a run repeats its seed, so one that failed ``max_attempts``
times in a row with the same error has given up (:func:`gave_up`).  A dead worker process
is the machine's fault and a run stopped on request was interrupted: neither counts.
:func:`check_failures` decides, once a stage's runs are through, whether it can go on.
"""
from __future__ import annotations

import math
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Callable, Iterator, Mapping, Protocol

import numpy as np

from ..stopping import Stopped
from .campaign_file import utc_now
from .factors import reference_factors

__all__ = ["Response", "SyntheticResponse", "UndefinedResponse", "execute_run", "Executor",
           "InProcessExecutor", "PoolExecutor", "CampaignRunError", "RunsGaveUp",
           "record_result", "gave_up", "stage_values", "point_means", "check_failures"]

Response = Callable[[dict, int], float]


# --------------------------------------------------------------------------- responses

@dataclass
class SyntheticResponse:
    """A smooth analytic stand-in for the angle of repose (degrees), for tests and demos.

    In coded units u of the reference factors (Table 1 levels, missing factors at their
    midpoint): y = 35 + 0.05 uA + 2.0 uB - 1.5 uC + 0.03 uD + 1.2 uE - 0.02 uF + 5.0 uG
    - 1.5 uG^2 + 0.15 uB uG, plus Gaussian noise of ``noise_sd`` drawn from ``seed``.
    B, C, E and G dominate, as in the reference's screening; the G^2 and B*G terms give
    the surrogate something to learn. Not a physical model.
    """

    noise_sd: float = 0.3
    intercept: float = 35.0
    linear: dict = field(default_factory=lambda: {
        "A": 0.05, "B": 2.0, "C": -1.5, "D": 0.03, "E": 1.2, "F": -0.02, "G": 5.0})
    quadratic: dict = field(default_factory=lambda: {"G": -1.5})
    interactions: dict = field(default_factory=lambda: {"B*G": 0.15})

    def coded(self, factors: Mapping[str, float]) -> dict[str, float]:
        space = reference_factors()
        return {f.name: float(f.encode(factors.get(f.name, f.midpoint))) for f in space}

    def mean(self, factors: Mapping[str, float]) -> float:
        """The noise-free response."""
        u = self.coded(factors)
        y = self.intercept + sum(c * u[n] for n, c in self.linear.items())
        y += sum(c * u[n] ** 2 for n, c in self.quadratic.items())
        for term, c in self.interactions.items():
            a, b = term.split("*")
            y += c * u[a] * u[b]
        return float(y)

    def __call__(self, factors: Mapping[str, float], seed: int) -> float:
        noise = np.random.default_rng(int(seed)).normal(0.0, self.noise_sd) if self.noise_sd else 0.0
        return self.mean(factors) + float(noise)


# --------------------------------------------------------------------------- executors

class UndefinedResponse(ValueError):
    """A run that finished but has no response value (e.g. the material did not flow out of
    the funnel, so there is no pile and no angle).  Such a run is recorded as ``undefined``:
    the steepest-ascent stage ranks its levels without it; in every other stage it stops the
    campaign like a failed run."""


def execute_run(response: Response, spec: Mapping) -> dict:
    """Run one spec, never raising: a failure comes back as ``error`` text (and
    ``undefined`` True when the response raised :class:`UndefinedResponse`, ``interrupted``
    True when it was stopped on request)."""
    start = time.perf_counter()
    try:
        if getattr(response, "accepts_run_id", False):
            value = float(response(dict(spec["factors"]), int(spec["seed"]), run_id=spec["run_id"]))
        else:
            value = float(response(dict(spec["factors"]), int(spec["seed"])))
        if not math.isfinite(value):
            raise ValueError(f"response returned a non-finite value {value!r}")
        return {"run_id": spec["run_id"], "value": value, "error": None, "undefined": False,
                "elapsed_s": time.perf_counter() - start}
    except Exception as exc:  # a crashed run is recorded and retried on resume
        # a run stopped on request was interrupted: no fault of the run's
        return {"run_id": spec["run_id"], "value": None, "undefined": isinstance(exc, UndefinedResponse),
                "interrupted": isinstance(exc, Stopped),
                "error": f"{type(exc).__name__}: {exc}", "elapsed_s": time.perf_counter() - start}


class Executor(Protocol):
    """Runs specs and yields one result dict per spec, in completion order."""

    max_workers: int

    def run(self, specs: list[dict], response: Response) -> Iterator[dict]: ...


class InProcessExecutor:
    """Runs every spec in this process, one after the other (tests, debugging)."""

    max_workers = 1

    def run(self, specs: list[dict], response: Response) -> Iterator[dict]:
        for spec in specs:
            yield execute_run(response, spec)


class PoolExecutor:
    """Runs specs on a ``concurrent.futures.ProcessPoolExecutor`` (the default).

    ``response`` must be picklable (a module-level function or an instance of a
    module-level class). Worker processes are started with ``spawn`` so they do not
    inherit threads or open HDF5 handles. A worker that dies (e.g. killed by the OS)
    turns its runs into errors flagged ``interrupted``, which a resumed campaign retries
    however often they happen.
    """

    def __init__(self, max_workers: int | None = None, start_method: str = "spawn"):
        self.max_workers = int(max_workers or max(1, (os.cpu_count() or 2) - 1))
        if self.max_workers < 1:
            raise ValueError(f"max_workers must be >= 1, got {max_workers}")
        self.start_method = start_method

    def run(self, specs: list[dict], response: Response) -> Iterator[dict]:
        import multiprocessing

        if not specs:
            return
        context = multiprocessing.get_context(self.start_method)
        pool = ProcessPoolExecutor(max_workers=min(self.max_workers, len(specs)), mp_context=context)
        try:
            futures = {pool.submit(execute_run, response, spec): spec for spec in specs}
            for future in as_completed(futures):
                spec = futures[future]
                try:
                    yield future.result()
                except BrokenProcessPool as exc:
                    yield {"run_id": spec["run_id"], "value": None, "interrupted": True,
                           "error": f"worker process died: {exc}", "elapsed_s": float("nan")}
        except BaseException:
            # stopped from outside (SIGTERM, Ctrl-C): end the running runs now rather than
            # wait for them; each resumes from its own checkpoint next time
            for process in list(getattr(pool, "_processes", {}).values()):
                process.terminate()
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True, cancel_futures=True)


# --------------------------------------------------------------------------- errors

class CampaignRunError(RuntimeError):
    """Some runs of a stage failed; the finished ones are saved and a resume retries."""


class RunsGaveUp(CampaignRunError):
    """Runs of a stage failed ``max_attempts`` times in a row with the same error, so a
    plain resume does not retry them (``retry_failed``, ``drop_failed``)."""


# --------------------------------------------------------------------------- run records

def record_result(run, result: Mapping, allow_undefined: bool) -> bool:
    """Write one executor result into its run's record (``run``: the run's HDF5 group, in an
    open transaction): attempts, elapsed time, finish time, status (``done``, ``error`` or,
    with ``allow_undefined``, ``undefined``), value or error, and ``repeats``, the identical
    failures in a row (an interrupted run's failure does not count one).  True if the run
    is final as undefined."""
    run.attrs["attempts"] = int(run.attrs["attempts"]) + 1
    run.attrs["elapsed_s"] = float(result["elapsed_s"])
    run.attrs["finished_utc"] = utc_now()
    undefined = bool(result.get("undefined")) and allow_undefined
    if result["error"] is None:
        run.attrs["status"] = "done"
        run.attrs["value"] = float(result["value"])
        for name in ("error", "repeats"):
            if name in run.attrs:
                del run.attrs[name]
    else:
        error = str(result["error"])
        if not result.get("interrupted"):
            # the first failure counts 1; a different error starts the count again
            same = run.attrs.get("status") == "error" and str(run.attrs.get("error")) == error
            run.attrs["repeats"] = int(run.attrs.get("repeats", 1)) + 1 if same else 1
        elif "repeats" not in run.attrs:
            run.attrs["repeats"] = 0
        run.attrs["status"] = "undefined" if undefined else "error"
        run.attrs["error"] = error
    return undefined


def gave_up(record: dict, max_attempts: int) -> bool:
    """A failed run that repeated the same error ``max_attempts`` times in a row."""
    return record["status"] == "error" and record["repeats"] >= max_attempts


def stage_values(stage, records: dict) -> tuple[np.ndarray, np.ndarray]:
    """The (points, replicates) matrix of finished values (NaN elsewhere) and the mask
    of runs that are not failed."""
    values = np.full((stage.coded.shape[0], stage.replicates), np.nan)
    kept = np.zeros(values.shape, dtype=bool)
    for record in records.values():
        spec = record["spec"]
        if record["status"] == "done":
            values[spec["run"], spec["replicate"]] = record["value"]
        if record["status"] != "error":
            kept[spec["run"], spec["replicate"]] = True
    return values, kept


def point_means(values: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """Mean of each point over its kept replicates (``kept`` False: a dropped run); a
    point with an undefined replicate, or with none left, has no mean (NaN)."""
    means = np.full(values.shape[0], np.nan)
    for i in range(values.shape[0]):
        row = values[i][kept[i]]
        if row.size:
            means[i] = row.mean()
    return means


def check_failures(stage, records: dict, errors: list[str], max_attempts: int,
                   drop_failed: bool, whole_points: bool) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """After a stage's runs: ``(values, kept, dropped run ids)`` if the stage can go on.

    Raises :class:`CampaignRunError` while a failed run may still be retried (``errors``:
    this session's ``"run_id: error"`` texts, the first named), :class:`RunsGaveUp` when
    runs gave up and ``drop_failed`` is off, or when a point is left without a finished
    replicate and ``whole_points`` does not let it go.  The dropped runs are those that gave
    up (with ``drop_failed``)."""
    failed = {r["spec"]["run_id"]: r for r in records.values() if r["status"] == "error"}
    retry = [rid for rid, r in failed.items() if not gave_up(r, max_attempts)]
    if retry:
        first = next(e for e in errors if e.split(": ", 1)[0] in retry) if errors else retry[0]
        raise CampaignRunError(
            f"{len(retry)} run(s) of stage {stage.name} failed (first: {first}); "
            "finished runs are saved, resume the campaign to retry the failed ones")
    if failed and not drop_failed:
        rid, r = next(iter(sorted(failed.items())))
        raise RunsGaveUp(
            f"{len(failed)} run(s) of stage {stage.name} failed {max_attempts} times in a "
            f"row with the same error and are not retried (first: {rid}: {r['error']}); "
            "resume with --retry-failed to run them again, or with --drop-failed to go on "
            "without them (each point's mean over its other replicates)")
    values, kept = stage_values(stage, records)
    empty = [i for i in range(values.shape[0]) if not kept[i].any()]
    if empty and not whole_points:
        raise RunsGaveUp(
            f"point {empty[0]:03d} of stage {stage.name} has no finished replicate (its runs: "
            + "; ".join(f"{rid}: {r['error']}" for rid, r in sorted(failed.items())
                        if r["spec"]["run"] == empty[0])
            + "); the stage cannot go on without it: change the factor ranges or the code "
            "and resume with --retry-failed")
    return values, kept, sorted(failed)
