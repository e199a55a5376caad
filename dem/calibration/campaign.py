"""The calibration campaign: PB -> steepest ascent -> BBD -> surrogate -> GA -> verification.

One campaign is one HDF5 file holding the configuration, every stage's design, every
run's spec, seed and result, every fitted model's metrics and the final answer.

Resuming: re-running a campaign on its file reuses the stored designs and results, so a
finished run is never recomputed; runs that failed are retried. A run repeats its seed, so a
run that failed ``max_attempts`` times in a row with the same error (default 2) has given up:
it is not retried (``retry_failed`` runs it again) and its stage stops, naming it, unless
``drop_failed`` lets the stage go on without it (the mean over each point's other replicates;
the dropped runs are listed in the stage's outputs). A dead worker process is the
machine's fault and a run stopped on request was interrupted: neither counts towards
giving up. Each finished run is written to the file as soon as it arrives, by
copy-on-write: the file is copied to a temporary name, updated, flushed to disk and
renamed over the original (an atomic replace), so a campaign killed at any moment leaves
the last complete file behind and loses no finished run. Campaign files are small (a few
kB per run), so the copy is cheap next to a DEM run.

Runs go through an executor (:class:`InProcessExecutor`, :class:`PoolExecutor`): it takes
run specs, plain dicts ``{"run_id", "stage", "run", "replicate", "factors", "seed"}``,
and yields one result dict ``{"run_id", "value", "error", "elapsed_s"}`` per run as runs
complete. The response is any picklable callable ``response(factors: dict, seed: int) ->
float`` (:class:`dem.calibration.responses.AorResponse`, the DEM angle of repose, in
production; :class:`SyntheticResponse` in tests). Two optional hooks: a response with
``accepts_run_id = True`` is called with ``run_id=`` as well, and one with a
``for_campaign(path)`` method is replaced by what that returns (e.g. bound to a folder
beside the campaign file for its run files).

The service runner of the ``calibration`` job kind lives in :mod:`worker.runners.calibration`.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, fields
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Iterator, Mapping, Protocol

import numpy as np

from ..atomic import atomic_path, temporary_path
from ..experiments.common import Stopped, to_jsonable
from .designs import Design, bbd_edge_runs, box_behnken, derive_seed, plackett_burman, replicate_runs, \
    path_moved_away, select_next_range, steepest_ascent, STEEPEST_MODES
from .factors import FactorSpace, reference_factors

FORMAT_NAME = "dibble-calibration-campaign"
FORMAT_VERSION = 1

# Stage keys feed the seed derivation, so each stage's replicates get their own seeds.
_STAGE_KEYS = {"pb": 1, "steepest": 2, "bbd": 3, "verify": 4}

ProgressCallback = Callable[[str, int, int, "float | None"], None]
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


# --------------------------------------------------------------------------- configuration

@dataclass
class CampaignConfig:
    """Every setting of a campaign; defaults follow the reference (Xia et al. 2025).

    ``factors``: the factor space as a list of :meth:`Factor.to_dict` (default A-G).
    Screening: ``pb_replicates`` runs per PB row (averaged), significance by
    ``p_threshold`` or ``top_k``; if fewer than ``min_factors`` (>= 3, what a Box-Behnken
    design needs) are significant, the next-ranked factors are carried on too (recorded
    as ``padded``). The others are fixed at their midpoints. Steepest ascent:
    ``steepest_mode``, ``steepest_levels``, ``steepest_replicates``. Box-Behnken:
    ``bbd_center`` centre points, ``bbd_replicates``. Surrogate: ``test_fraction``,
    ``ensemble_members``, ``cv_folds``, ``hidden_candidates`` (None: the sqrt(n + l) + c
    rule). GA: ``ga_*`` (``ga_tolerance`` counts distinct near-target solutions).
    Verification: ``verify_replicates`` runs at the optimum, accepted within
    ``verify_tolerance`` of ``target``; up to ``max_refinements`` further rounds add the
    verified point to the surrogate's data. ``max_runs`` caps the total number of runs.
    ``fidelity`` and ``response_name`` record what the response was.
    """

    target: float = 32.86
    factors: list = field(default_factory=lambda: reference_factors().to_list())
    seed: int = 0
    pb_replicates: int = 3
    p_threshold: float = 0.1
    top_k: int | None = None
    min_factors: int = 3
    steepest_mode: str = "equal-steps"
    steepest_levels: int = 6
    steepest_replicates: int = 3
    bbd_center: int = 5
    bbd_replicates: int = 1
    test_fraction: float = 0.3
    ensemble_members: int = 8
    cv_folds: int = 5
    hidden_candidates: list | None = None
    ga_population: int = 20
    ga_generations: int = 100
    ga_selection: float = 0.8
    ga_crossover: float = 0.4
    ga_mutation: float = 0.2
    ga_tolerance: float = 0.1
    ga_restarts: int = 5
    verify_replicates: int = 3
    verify_tolerance: float = 0.5
    max_refinements: int = 0
    max_runs: int | None = None
    fidelity: str = "standard"
    response_name: str = ""

    def __post_init__(self) -> None:
        self.validate()

    @property
    def space(self) -> FactorSpace:
        return FactorSpace.from_list(self.factors)

    def validate(self) -> None:
        def check(name, ok, allowed):
            if not ok:
                raise ValueError(f"{name} must be {allowed}, got {getattr(self, name)!r}")
        if isinstance(self.factors, FactorSpace):
            self.factors = self.factors.to_list()
        check("target", isinstance(self.target, (int, float)) and math.isfinite(self.target),
              "a finite number")
        space = self.space
        for name in ("pb_replicates", "steepest_replicates", "bbd_replicates", "verify_replicates"):
            check(name, int(getattr(self, name)) >= 1, ">= 1")
        check("p_threshold", 0 < float(self.p_threshold) < 1, "in (0, 1)")
        if self.top_k is not None:
            check("top_k", 1 <= int(self.top_k) <= len(space), f"between 1 and {len(space)}")
        check("min_factors", 3 <= int(self.min_factors) <= len(space),
              f"between 3 and {len(space)} (Box-Behnken needs 3 factors)")
        check("steepest_mode", self.steepest_mode in STEEPEST_MODES, " or ".join(STEEPEST_MODES))
        check("steepest_levels", int(self.steepest_levels) >= 3, ">= 3")
        check("bbd_center", int(self.bbd_center) >= 0, ">= 0")
        check("test_fraction", 0 < float(self.test_fraction) < 1, "in (0, 1)")
        check("ensemble_members", int(self.ensemble_members) >= 1, ">= 1")
        check("cv_folds", int(self.cv_folds) >= 2, ">= 2")
        check("ga_population", int(self.ga_population) >= 4, ">= 4")
        check("ga_generations", int(self.ga_generations) >= 1, ">= 1")
        for name in ("ga_selection", "ga_crossover", "ga_mutation"):
            check(name, 0 <= float(getattr(self, name)) <= 1, "in [0, 1]")
        check("ga_tolerance", float(self.ga_tolerance) > 0, "> 0")
        check("ga_restarts", int(self.ga_restarts) >= 1, ">= 1")
        check("verify_tolerance", float(self.verify_tolerance) > 0, "> 0")
        check("max_refinements", int(self.max_refinements) >= 0, ">= 0")
        if self.max_runs is not None:
            check("max_runs", int(self.max_runs) >= 1, ">= 1")

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "CampaignConfig":
        data = json.loads(text)
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})


# Budget presets per fidelity. `quick` is for smoke tests; `standard` is the reference.
FIDELITY_PRESETS: dict[str, dict] = {
    "quick": dict(pb_replicates=1, steepest_replicates=1, bbd_center=3, ensemble_members=4,
                  cv_folds=3, hidden_candidates=[3, 6, 9], ga_generations=40,
                  verify_replicates=1),
    "standard": {},
}


def config_for_fidelity(fidelity: str, **overrides) -> CampaignConfig:
    """A :class:`CampaignConfig` with the preset of ``fidelity`` and ``overrides``."""
    if fidelity not in FIDELITY_PRESETS:
        raise ValueError(f"fidelity must be one of {', '.join(FIDELITY_PRESETS)}, got {fidelity!r}")
    settings = dict(FIDELITY_PRESETS[fidelity])
    settings.update({k: v for k, v in overrides.items() if v is not None})
    return CampaignConfig(fidelity=fidelity, **settings)


# --------------------------------------------------------------------------- storage

def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def dumps(value) -> str:
    return json.dumps(to_jsonable(value), sort_keys=True)


class CampaignStore:
    """The campaign HDF5 file, updated by atomic copy-on-write transactions."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        # One writer (the lock below): a fixed temporary name, so the copy a killed
        # update left behind is replaced by the next one.
        self.tmp_path = temporary_path(self.path, unique=False)

    def exists(self) -> bool:
        return self.path.exists()

    @contextmanager
    def read(self):
        import h5py

        with h5py.File(self.path, "r") as handle:
            yield handle

    @contextmanager
    def write(self):
        """Open a copy for writing; on success it atomically replaces the file."""
        import h5py

        with atomic_path(self.path, unique=False, durable=True) as tmp:
            # Persistent free-space tracking lets later updates reuse the space freed by
            # rewritten attributes, instead of growing the file on every run.
            if self.path.exists():
                shutil.copyfile(self.path, tmp)
                mode, options = "a", {}
            else:
                mode, options = "w", {"fs_strategy": "fsm", "fs_persist": True}
            with h5py.File(tmp, mode, **options) as handle:
                yield handle
                handle.flush()

    def compact(self) -> None:
        """Rewrite the file without the free space left by updated attributes (atomic)."""
        import h5py

        with atomic_path(self.path, unique=False, durable=True) as tmp:
            with h5py.File(self.path, "r") as src, h5py.File(tmp, "w") as dst:
                for key, value in src.attrs.items():
                    dst.attrs[key] = value
                for key in src:
                    src.copy(src[key], dst, name=key)

    @contextmanager
    def lock(self):
        """Hold an exclusive lock so two processes never drive the same campaign.

        The lock is an ``flock`` on a ``<file>.lock`` sidecar (the HDF5 file itself is
        replaced on every update, so it cannot carry the lock); the sidecar is left behind.
        """
        import fcntl

        lock_path = self.path.with_name(self.path.name + ".lock")
        with open(lock_path, "a+") as fh:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise RuntimeError(f"campaign {self.path} is being run by another process") from None
            try:
                yield
            finally:
                fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def _first_difference(old, new, prefix=""):
    """(dotted key, old value, new value) of the first entry where two JSON trees differ."""
    if isinstance(old, dict) and isinstance(new, dict):
        for key in sorted(set(old) | set(new)):
            if old.get(key) != new.get(key):
                return _first_difference(old.get(key), new.get(key), f"{prefix}{key}.")
    return prefix.rstrip(".") or "setup", old, new


def _json_attr(group, name, default=None):
    if name not in group.attrs:
        return default
    value = group.attrs[name]
    if isinstance(value, bytes):
        value = value.decode()
    return json.loads(value)


class CampaignRunError(RuntimeError):
    """Some runs of a stage failed; the finished ones are saved and a resume retries."""


class RunsGaveUp(CampaignRunError):
    """Runs of a stage failed ``max_attempts`` times in a row with the same error, so a
    plain resume does not retry them (``retry_failed``, ``drop_failed``)."""


class BudgetExceeded(RuntimeError):
    """The run budget (``max_runs``) does not allow a required stage."""


# --------------------------------------------------------------------------- the campaign

@dataclass
class _Stage:
    name: str
    kind: str
    space: FactorSpace
    coded: np.ndarray
    fixed: dict
    replicates: int
    seed_key: int
    dummy_coded: np.ndarray | None = None

    def specs(self, base_seed: int) -> list[dict]:
        design = Design(self.kind, self.space, self.coded)
        rows = replicate_runs(design, self.replicates, base_seed, self.seed_key)
        specs = []
        for row in rows:
            factors = dict(self.fixed)
            factors.update(row["factors"])
            specs.append({"run_id": f"{self.name}:{row['run']:03d}-r{row['replicate']}",
                          "stage": self.name, "run": row["run"], "replicate": row["replicate"],
                          "seed": row["seed"], "factors": factors})
        return specs


class Campaign:
    """Drives a calibration campaign stored in one HDF5 file.

    ``Campaign(path, config, response).run()`` starts a new campaign (the file must not
    exist) or, with ``resume=True``, continues the stored one (its stored configuration
    wins; a different ``config`` is an error). Returns the final answer as a dict.

    Failed runs (module docstring): ``max_attempts`` identical failures in a row give a run
    up; ``retry_failed`` retries given-up runs anyway; ``drop_failed`` lets a stage go on
    without its given-up runs (every PB row and verification point still needs one finished
    replicate; a Box-Behnken point may go altogether; a steepest-ascent level then has no
    mean). ``steepest_patience`` K > 0 ends the steepest-ascent path once K levels in a row
    after the one nearest the target moved farther away (:func:`path_moved_away`); the runs
    of the levels beyond are recorded as ``skipped`` and the stage's outputs name them. These
    are choices of how to run, not part of the stored configuration.
    """

    def __init__(self, path, config: CampaignConfig | None = None,
                 response: Response | None = None, executor: Executor | None = None,
                 progress: ProgressCallback | None = None, resume: bool = False,
                 max_attempts: int = 2, retry_failed: bool = False, drop_failed: bool = False,
                 steepest_patience: int = 0):
        if response is None:
            raise ValueError("a campaign needs a response(factors, seed) callable")
        if int(max_attempts) < 1:
            raise ValueError(f"max_attempts must be >= 1, got {max_attempts!r}")
        self.max_attempts = int(max_attempts)
        self.retry_failed = bool(retry_failed)
        self.drop_failed = bool(drop_failed)
        if int(steepest_patience) < 0:
            raise ValueError(f"steepest_patience must be >= 0 (0 = every level), got {steepest_patience!r}")
        self.steepest_patience = int(steepest_patience)
        #: per stage, the run ids left out of its means (drop_failed)
        self.dropped_runs: dict[str, list[str]] = {}
        self.store = CampaignStore(path)
        bind = getattr(response, "for_campaign", None)
        self.response = bind(self.store.path) if callable(bind) else response
        self.executor = executor if executor is not None else PoolExecutor()
        self.progress = progress or (lambda stage, done, total, eta_s: None)
        self.resume = resume
        if self.store.exists():
            if not resume:
                raise FileExistsError(
                    f"campaign file {self.store.path} exists; resume it or choose another --out")
            with self.store.read() as h5:
                if h5.attrs.get("format") != FORMAT_NAME:
                    raise ValueError(f"{self.store.path} is not a Dibble calibration campaign file")
                stored = CampaignConfig.from_json(h5.attrs["config"])
                stored_setup = _json_attr(h5, "response_setup")
            if config is not None and config.to_json() != stored.to_json():
                raise ValueError(
                    f"campaign {self.store.path} was started with a different configuration; "
                    "resume it without changing settings")
            self.config = stored
            self._check_response_setup(stored_setup)
        else:
            if config is None:
                raise ValueError("a new campaign needs a configuration")
            config.validate()
            self.config = config
        self.space = self.config.space

    def _response_setup(self):
        """What the response runs (e.g. the repose preset's geometry and particle counts), or
        None where the response does not say (``setup()``)."""
        setup = getattr(self.response, "setup", None)
        return json.loads(dumps(setup())) if callable(setup) else None

    def _check_response_setup(self, stored) -> None:
        """A resumed campaign's response must run what its finished runs ran: a preset changed
        since (e.g. a new ``standard``) would mix two experiments in one design."""
        current = self._response_setup()
        if current is None:
            return
        if stored is None:
            # a file from before the setup was recorded: record it now, and say so
            warnings.warn(f"campaign {self.store.path} does not record its response's setup; "
                          "recording the present one, which its finished runs are assumed to share")
            with self.store.write() as h5:
                h5.attrs["response_setup"] = dumps(current)
            return
        if stored != current:
            changed = _first_difference(stored, current)
            raise ValueError(
                f"campaign {self.store.path} was run with {changed[0]} = {changed[1]!r}, but the "
                f"response now runs {changed[0]} = {changed[2]!r} (the preset has changed since); "
                "its finished runs cannot be mixed with new ones: start a new campaign")

    # -- file helpers
    def _init_file(self) -> None:
        if self.store.exists():
            return
        setup = self._response_setup()
        with self.store.write() as h5:
            h5.attrs["format"] = FORMAT_NAME
            h5.attrs["format_version"] = FORMAT_VERSION
            h5.attrs["config"] = self.config.to_json()
            if setup is not None:
                h5.attrs["response_setup"] = dumps(setup)
            h5.attrs["created_utc"] = _now()
            h5.attrs["status"] = "running"
            h5.attrs["wall_time_s"] = 0.0
            h5.create_group("stages")

    def _stage_outputs(self, name: str):
        with self.store.read() as h5:
            group = h5.get(f"stages/{name}")
            if group is None or not group.attrs.get("complete", False):
                return None
            return _json_attr(group, "outputs")

    def _load_stage(self, name: str) -> _Stage | None:
        with self.store.read() as h5:
            group = h5.get(f"stages/{name}")
            if group is None or "design_coded" not in group:
                return None
            space = FactorSpace.from_list(_json_attr(group, "factor_space"))
            dummy = group["dummy_coded"][()] if "dummy_coded" in group else None
            return _Stage(name, group.attrs["kind"], space, group["design_coded"][()],
                          _json_attr(group, "fixed", {}), int(group.attrs["replicates"]),
                          int(group.attrs["seed_key"]), dummy)

    def _save_stage(self, stage: _Stage) -> None:
        with self.store.write() as h5:
            group = h5.require_group(f"stages/{stage.name}")
            group.attrs["kind"] = stage.kind
            group.attrs["factor_names"] = dumps(stage.space.names)
            group.attrs["factor_space"] = dumps(stage.space.to_list())
            group.attrs["fixed"] = dumps(stage.fixed)
            group.attrs["replicates"] = stage.replicates
            group.attrs["seed_key"] = stage.seed_key
            group.attrs["complete"] = False
            group.create_dataset("design_coded", data=stage.coded)
            group.create_dataset("design_real", data=stage.space.decode(stage.coded))
            if stage.dummy_coded is not None and stage.dummy_coded.size:
                group.create_dataset("dummy_coded", data=stage.dummy_coded)
            runs = group.create_group("runs")
            for spec in stage.specs(self.config.seed):
                run = runs.create_group(spec["run_id"].split(":", 1)[1])
                run.attrs["spec"] = dumps(spec)
                run.attrs["seed"] = spec["seed"]
                run.attrs["status"] = "pending"
                run.attrs["attempts"] = 0

    def _save_outputs(self, name: str, outputs: dict, arrays: Mapping[str, np.ndarray] | None = None,
                      kind: str | None = None) -> None:
        with self.store.write() as h5:
            group = h5.require_group(f"stages/{name}")
            if kind is not None:
                group.attrs["kind"] = kind
            for key, value in (arrays or {}).items():
                if key in group:
                    del group[key]
                group.create_dataset(key, data=np.asarray(value))
            group.attrs["outputs"] = dumps(outputs)
            group.attrs["complete"] = True
            group.attrs["completed_utc"] = _now()

    def _run_values(self, name: str) -> dict[str, dict]:
        with self.store.read() as h5:
            runs = h5[f"stages/{name}/runs"]
            return {key: {"status": runs[key].attrs["status"],
                          "value": float(runs[key].attrs.get("value", np.nan)),
                          "attempts": int(runs[key].attrs.get("attempts", 0)),
                          "error": str(runs[key].attrs.get("error", "")),
                          # identical failures in a row (files from before it was kept: 1)
                          "repeats": int(runs[key].attrs.get("repeats", 1)),
                          "spec": _json_attr(runs[key], "spec")} for key in runs}

    def _count_runs(self) -> int:
        if not self.store.exists():
            return 0
        with self.store.read() as h5:
            return int(sum(len(h5[f"stages/{s}/runs"]) for s in h5["stages"]
                           if "runs" in h5[f"stages/{s}"]))

    # -- running
    def _gave_up(self, record: dict) -> bool:
        """A failed run that repeated the same error ``max_attempts`` times in a row."""
        return record["status"] == "error" and record["repeats"] >= self.max_attempts

    def _execute(self, stage: _Stage, allow_undefined: bool = False, whole_points: bool = False,
                 stop_when: Callable[[dict], bool] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Run the stage's pending runs; return the (n_runs, replicates) result matrix and
        the mask of the runs it keeps (False: dropped, see :meth:`_values`).

        With ``allow_undefined``, runs whose response is undefined are final (NaN in the
        matrix, never re-run); otherwise they fail the stage like any error. Runs that gave
        up are not run again (unless ``retry_failed``); with ``drop_failed`` the stage goes
        on without them (NaN in the matrix, listed in ``self.dropped_runs[stage.name]``),
        as long as every point keeps a finished replicate or ``whole_points`` allows a
        point to go. ``stop_when(records)``, asked after each finished run, ends the stage
        early: the runs not finished by then are recorded as ``skipped`` (final, NaN)."""
        records = self._run_values(stage.name)
        finished = self._stage_outputs(stage.name)
        if finished is not None:  # its results are stored: nothing to run or decide again
            self.dropped_runs[stage.name] = list(finished.get("dropped_runs", []))
            return self._values(stage, records)
        specs = [r["spec"] for r in sorted(records.values(), key=lambda r: r["spec"]["run_id"])]
        total = len(specs)
        final = ("done", "undefined", "skipped") if allow_undefined else ("done", "skipped")
        pending = [s for s in specs if records[s["run_id"].split(":", 1)[1]]["status"] not in final]
        given_up = [s["run_id"] for s in pending
                    if not self.retry_failed and self._gave_up(records[s["run_id"].split(":", 1)[1]])]
        pending = [s for s in pending if s["run_id"] not in given_up]
        done = total - len(pending) - len(given_up)
        # a resumed stage may have enough levels already
        stopped = stop_when is not None and bool(pending) and stop_when(records)
        for spec in [] if stopped else pending:
            record = records[spec["run_id"].split(":", 1)[1]]
            if record["status"] in ("error", "undefined"):
                warnings.warn(
                    f"retrying {spec['run_id']} (attempt {record['attempts'] + 1}); it failed with: "
                    f"{record['error']}. A run repeats its seed, so it fails the same way unless the "
                    "code changed or the failure was the machine's (a killed worker)")
        self.progress(stage.name, done, total, 0.0 if not (pending or given_up) else None)
        errors = []
        started = time.perf_counter()
        finished_now = 0
        results = self.executor.run([] if stopped else pending, self.response)
        for result in results:
            key = result["run_id"].split(":", 1)[1]
            with self.store.write() as h5:
                run = h5[f"stages/{stage.name}/runs/{key}"]
                self._record_time(h5, finished_run=True)
                run.attrs["attempts"] = int(run.attrs["attempts"]) + 1
                run.attrs["elapsed_s"] = float(result["elapsed_s"])
                run.attrs["finished_utc"] = _now()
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
            if result["error"] is None or undefined:
                done += 1
            else:
                errors.append(f"{result['run_id']}: {result['error']}")
            finished_now += 1
            elapsed = time.perf_counter() - started
            remaining = total - done - len(errors) - len(given_up)
            eta = elapsed / finished_now * max(remaining, 0) if finished_now else None
            self.progress(stage.name, done, total, eta)
            if stop_when is not None and stop_when(self._run_values(stage.name)):
                stopped = True
                break
        if stopped:
            close = getattr(results, "close", None)
            if callable(close):
                close()  # a pool ends its running runs; they are not needed
            with self.store.write() as h5:
                for spec in pending:
                    run = h5[f"stages/{stage.name}/runs/{spec['run_id'].split(':', 1)[1]}"]
                    if run.attrs["status"] not in ("done", "undefined"):
                        run.attrs["status"] = "skipped"
                        run.attrs["skipped_utc"] = _now()
            done = total
            self.progress(stage.name, done, total, 0.0)
        records = self._run_values(stage.name)
        failed = {r["spec"]["run_id"]: r for r in records.values() if r["status"] == "error"}
        retry = [rid for rid, r in failed.items() if not self._gave_up(r)]
        if retry:
            first = next(e for e in errors if e.split(": ", 1)[0] in retry) if errors else retry[0]
            raise CampaignRunError(
                f"{len(retry)} run(s) of stage {stage.name} failed (first: {first}); "
                "finished runs are saved, resume the campaign to retry the failed ones")
        if failed and not self.drop_failed:
            rid, r = next(iter(sorted(failed.items())))
            raise RunsGaveUp(
                f"{len(failed)} run(s) of stage {stage.name} failed {self.max_attempts} times in a "
                f"row with the same error and are not retried (first: {rid}: {r['error']}); "
                "resume with --retry-failed to run them again, or with --drop-failed to go on "
                "without them (each point's mean over its other replicates)")
        values, kept = self._values(stage, records)
        empty = [i for i in range(values.shape[0]) if not kept[i].any()]
        if empty and not whole_points:
            raise RunsGaveUp(
                f"point {empty[0]:03d} of stage {stage.name} has no finished replicate (its runs: "
                + "; ".join(f"{rid}: {r['error']}" for rid, r in sorted(failed.items())
                            if r["spec"]["run"] == empty[0])
                + "); the stage cannot go on without it: change the factor ranges or the code "
                "and resume with --retry-failed")
        self.dropped_runs[stage.name] = sorted(failed)
        if failed:
            warnings.warn(f"stage {stage.name} goes on without {len(failed)} run(s) that failed "
                          f"{self.max_attempts} times: {', '.join(sorted(failed))}")
        return values, kept

    @staticmethod
    def _values(stage: _Stage, records: dict) -> tuple[np.ndarray, np.ndarray]:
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

    @staticmethod
    def _point_means(values: np.ndarray, kept: np.ndarray) -> np.ndarray:
        """Mean of each point over its kept replicates (``kept`` False: a dropped run); a
        point with an undefined replicate, or with none left, has no mean (NaN)."""
        means = np.full(values.shape[0], np.nan)
        for i in range(values.shape[0]):
            row = values[i][kept[i]]
            if row.size:
                means[i] = row.mean()
        return means

    def _dropped_outputs(self, name: str) -> dict:
        dropped = self.dropped_runs.get(name, [])
        return {"dropped_runs": dropped} if dropped else {}

    def _check_budget(self, extra_runs: int, what: str, required: bool) -> bool:
        if self.config.max_runs is None:
            return True
        used = self._count_runs()
        if used + extra_runs <= int(self.config.max_runs):
            return True
        if required:
            raise BudgetExceeded(
                f"max_runs={self.config.max_runs} leaves {int(self.config.max_runs) - used} run(s), "
                f"but {what} needs {extra_runs}")
        return False

    def _stage(self, name: str, build: Callable[[], _Stage], required: bool = True) -> _Stage | None:
        stage = self._load_stage(name)
        if stage is None:
            stage = build()
            n = stage.coded.shape[0] * stage.replicates
            if not self._check_budget(n, f"stage {name}", required):
                return None
            self._save_stage(stage)
        return stage

    # -- stages
    def _pb(self) -> dict:
        from .analysis import analyze_pb

        def build():
            design = plackett_burman(self.space)
            return _Stage("pb", "pb", self.space, design.coded, {}, self.config.pb_replicates,
                          _STAGE_KEYS["pb"], design.dummy_coded)

        stage = self._stage("pb", build)
        values, kept = self._execute(stage)
        outputs = self._stage_outputs("pb")
        if outputs is None:
            means = self._point_means(values, kept)
            result = analyze_pb(stage.coded, means, self.space.names,
                                p_threshold=self.config.p_threshold, top_k=self.config.top_k,
                                average=False)
            selected = list(result.significant)
            padded = [n for n in result.ranking if n not in selected][
                :max(0, int(self.config.min_factors) - len(selected))]
            selected_in_order = [n for n in self.space.names if n in set(selected + padded)]
            outputs = result.to_dict()
            outputs.update({
                "selected": selected_in_order, "padded": padded,
                "fixed": {n: self.space[n].midpoint for n in self.space.names
                          if n not in selected_in_order},
                "t_critical": result.t_critical(self.config.p_threshold),
                **self._dropped_outputs("pb"),
            })
            self._save_outputs("pb", outputs, {"response_mean": means, "response": values})
        return outputs

    def _steepest(self, pb: dict) -> dict:
        sub = self.space.subset(pb["selected"])

        def build():
            path = steepest_ascent(sub, n_levels=self.config.steepest_levels,
                                   mode=self.config.steepest_mode,
                                   coefficients={n: pb["coefficients"][n] for n in sub.names})
            return _Stage("steepest", f"steepest-{self.config.steepest_mode}", sub, path.coded,
                          pb["fixed"], self.config.steepest_replicates, _STAGE_KEYS["steepest"])

        stage = self._stage("steepest", build)
        patience = self.steepest_patience

        def moved_away(records: dict) -> bool:
            # a level is known once every replicate is done (NaN in the mean otherwise)
            values, _ = self._values(stage, records)
            return path_moved_away(values.mean(axis=1), self.config.target, patience)

        values, kept = self._execute(stage, allow_undefined=True, whole_points=True,
                                     stop_when=moved_away if patience else None)
        outputs = self._stage_outputs("steepest")
        if outputs is None:
            from .designs import SteepestPath

            path = SteepestPath(stage.space, self.config.steepest_mode, stage.coded, {}, {})
            # a level with an undefined replicate (no pile) has no mean and is never the best;
            # nor is a level skipped after the path moved away from the target
            means = self._point_means(values, kept)
            skipped = sorted({r["spec"]["run"] for r in self._run_values("steepest").values()
                              if r["status"] == "skipped"})
            nxt = select_next_range(path, means, self.config.target)
            outputs = {"best_index": nxt.best_index, "window": list(nxt.window),
                       "ranges": {k: list(v) for k, v in nxt.ranges.items()},
                       "at_edge": nxt.at_edge, "level_means": means.tolist(),
                       "target": self.config.target, "factors": stage.space.names,
                       **self._dropped_outputs("steepest")}
            if skipped:
                outputs.update({"skipped_levels": skipped, "patience": patience})
            self._save_outputs("steepest", outputs, {"response_mean": means, "response": values})
        return outputs

    def _bbd(self, pb: dict, steep: dict) -> dict:
        from .analysis import fit_quadratic

        sub = self.space.subset(pb["selected"]).with_ranges(
            {k: tuple(v) for k, v in steep["ranges"].items()})

        def build():
            design = box_behnken(sub, center=self.config.bbd_center)
            return _Stage("bbd", "bbd", sub, design.coded, pb["fixed"],
                          self.config.bbd_replicates, _STAGE_KEYS["bbd"])

        stage = self._stage("bbd", build)
        values, kept = self._execute(stage, whole_points=True)
        outputs = self._stage_outputs("bbd")
        if outputs is None:
            coded = np.repeat(stage.coded, stage.replicates, axis=0)
            # a dropped run leaves the fit (and a point without runs, the surrogate's data)
            used = np.isfinite(values.ravel())
            quad = fit_quadratic(coded[used], values.ravel()[used], stage.space.names)
            outputs = {"quadratic": quad.to_dict(), "box": stage.space.to_list(),
                       **self._dropped_outputs("bbd")}
            self._save_outputs("bbd", outputs, {"response_mean": self._point_means(values, kept),
                                                "response": values})
        return outputs

    def _optimise(self, round_index: int, fixed: dict, box: FactorSpace,
                  X: np.ndarray, y: np.ndarray) -> dict:
        """Fit the surrogate on (X, y), run the GA, and store both stages of this round."""
        from .genetic import optimise_to_target
        from .surrogate import fit_surrogate

        suffix = "" if round_index == 0 else f"-{round_index}"
        done = self._stage_outputs(f"ga{suffix}")
        if done is not None:
            return done
        cfg = self.config
        seed = derive_seed(cfg.seed, 5, round_index)
        self.progress(f"surrogate{suffix}", 0, 1, None)
        extra = {} if cfg.hidden_candidates is None else {"hidden_candidates": cfg.hidden_candidates}
        report = fit_surrogate(X, y, test_fraction=cfg.test_fraction, seed=seed,
                               n_members=cfg.ensemble_members, input_bounds=box.bounds,
                               cv_folds=cfg.cv_folds, **extra)
        metrics = report.metrics()
        self._save_outputs(f"surrogate{suffix}", metrics, {
            "X": X, "y": y, "train_index": report.train_index, "test_index": report.test_index,
            "predicted_train": report.predicted_train, "predicted_test": report.predicted_test,
        }, kind="surrogate")
        self.progress(f"surrogate{suffix}", 1, 1, 0.0)
        self.progress(f"ga{suffix}", 0, 1, None)
        ensemble = report.ensemble
        ga = optimise_to_target(
            ensemble.predict, box.bounds, cfg.target, names=box.names,
            spread=lambda Z: ensemble.predict(Z, return_std=True)[1],
            population=cfg.ga_population, generations=cfg.ga_generations,
            selection=cfg.ga_selection, crossover=cfg.ga_crossover, mutation=cfg.ga_mutation,
            tolerance=cfg.ga_tolerance, restarts=cfg.ga_restarts, seed=seed + 1)
        outputs = ga.to_dict()
        outputs["fixed"] = fixed
        self._save_outputs(f"ga{suffix}", outputs, {
            "best_per_generation": ga.best_per_generation,
            "mean_per_generation": ga.mean_per_generation,
            "solutions": ga.solutions, "solution_predictions": ga.solution_predictions,
        }, kind="ga")
        self.progress(f"ga{suffix}", 1, 1, 0.0)
        return outputs

    def _verify(self, round_index: int, ga: dict, box: FactorSpace) -> dict | None:
        name = "verify" if round_index == 0 else f"verify-{round_index}"
        point = np.array([[ga["optimum"][n] for n in box.names]])

        def build():
            return _Stage(name, "verify", box, box.encode(point), ga["fixed"],
                          self.config.verify_replicates,
                          _STAGE_KEYS["verify"] * 100 + round_index)

        stage = self._stage(name, build, required=(round_index == 0))
        if stage is None:
            return None
        values = self._execute(stage)[0].ravel()
        values = values[np.isfinite(values)]  # without dropped runs (one at least is left)
        outputs = self._stage_outputs(name)
        if outputs is None:
            # The factors exactly as simulated (coded round trip included).
            merged = stage.specs(self.config.seed)[0]["factors"]
            measured = float(values.mean())
            outputs = {
                "round": round_index,
                "factors": {n: merged[n] for n in self.space.names if n in merged},
                "measured_mean": measured,
                "measured_sd": float(values.std(ddof=1)) if values.size > 1 else None,
                "measured": values.tolist(),
                "predicted": ga["predicted"], "prediction_spread": ga["prediction_spread"],
                "target": self.config.target,
                "abs_error": abs(measured - self.config.target),
                "within_tolerance": abs(measured - self.config.target) <= self.config.verify_tolerance,
                **self._dropped_outputs(name),
            }
            self._save_outputs(name, outputs, {"response": values})
        return outputs

    def _record_time(self, h5, finished_run: bool = False) -> None:
        """Bring ``wall_time_s`` and this session's entry of ``sessions`` (started, last
        update, wall seconds, runs finished, workers) up to date in the open file ``h5``."""
        session_s = time.perf_counter() - self._wall_started
        h5.attrs["wall_time_s"] = self._wall_base + session_s
        sessions = _json_attr(h5, "sessions", [])
        entry = {"started_utc": self._session_started_utc, "updated_utc": _now(),
                 "wall_s": session_s,
                 "runs_finished": self._session_runs + int(finished_run),
                 "workers": getattr(self.executor, "max_workers", None)}
        self._session_runs = entry["runs_finished"]
        sessions = sessions[:self._session_index] + [entry]
        h5.attrs["sessions"] = dumps(sessions)

    def run(self) -> dict:
        """Run (or resume) every stage; return the final answer.

        The wall time of the file (``wall_time_s``) and this session's entry in
        ``sessions`` are brought up to date with every finished run and at the end, so a
        session killed mid-run loses at most the time since its last finished run."""
        with self.store.lock():
            self._wall_started = time.perf_counter()
            self._session_started_utc = _now()
            self._session_runs = 0
            self._init_file()
            with self.store.read() as h5:
                self._wall_base = float(h5.attrs.get("wall_time_s", 0.0))
                self._session_index = len(_json_attr(h5, "sessions", []))
            try:
                final = self._run_stages()
            finally:
                with self.store.write() as h5:
                    self._record_time(h5)
                    h5.attrs["last_executor"] = dumps({
                        "type": type(self.executor).__name__,
                        "max_workers": getattr(self.executor, "max_workers", None),
                        "cpu_count": os.cpu_count()})
            self.store.compact()
            return final

    def _run_stages(self) -> dict:
        with self.store.read() as h5:
            if h5.attrs.get("status") == "complete" and "final" in h5.attrs:
                return _json_attr(h5, "final")
        pb = self._pb()
        steep = self._steepest(pb)
        bbd = self._bbd(pb, steep)
        box = FactorSpace.from_list(bbd["box"])
        bbd_stage = self._load_stage("bbd")
        with self.store.read() as h5:
            bbd_values = h5["stages/bbd/response_mean"][()]
        X = bbd_stage.space.decode(bbd_stage.coded)
        y = np.asarray(bbd_values, dtype=float)
        X, y = X[np.isfinite(y)], y[np.isfinite(y)]  # points whose runs were all dropped
        verified = []
        round_index = 0
        while True:
            ga = self._optimise(round_index, pb["fixed"], box, X, y)
            check = self._verify(round_index, ga, box)
            if check is None:  # budget spent
                break
            verified.append(check)
            if check["within_tolerance"] or round_index >= int(self.config.max_refinements):
                break
            X = np.vstack([X, [[check["factors"][n] for n in box.names]]])
            y = np.append(y, check["measured_mean"])
            round_index += 1
        best = min(verified, key=lambda v: v["abs_error"])
        final = dict(best)
        final.update({"n_rounds": len(verified), "n_runs": self._count_runs(),
                      "selected_factors": pb["selected"], "fixed_factors": pb["fixed"]})
        with self.store.write() as h5:
            h5.attrs["final"] = dumps(final)
            h5.attrs["status"] = "complete"
            h5.attrs["completed_utc"] = _now()
        return final


# --------------------------------------------------------------------------- reading

_STAGE_ORDER = ("pb", "steepest", "bbd", "surrogate", "ga", "verify")


def stage_order(name: str) -> tuple[int, int]:
    """Sort key: campaign order, refinement rounds (``ga-2``) after the first round."""
    base, _, round_text = name.partition("-")
    position = _STAGE_ORDER.index(base) if base in _STAGE_ORDER else len(_STAGE_ORDER)
    return (int(round_text) if round_text.isdigit() else 0, position)


def _run_record(key, attrs) -> dict:
    """One run of a stage as plain data: id, status, factors, replicate, value, error, timing."""
    spec = json.loads(attrs["spec"]) if "spec" in attrs else {}
    value = attrs.get("value")
    return {"run_id": spec.get("run_id", key), "status": str(attrs.get("status", "")),
            "factors": spec.get("factors", {}), "replicate": spec.get("replicate"),
            "value": float(value) if value is not None else None,
            "error": str(attrs["error"]) if "error" in attrs else None,
            "elapsed_s": float(attrs["elapsed_s"]) if "elapsed_s" in attrs else None,
            "attempts": int(attrs.get("attempts", 0)),
            "same_error_repeats": int(attrs["repeats"]) if "repeats" in attrs else None,
            "finished_utc": str(attrs.get("finished_utc", "")) or None}


def load_summary(path) -> dict:
    """Everything :func:`dem.calibration.plots` and ``dibble report`` need, as plain data."""
    import h5py

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"campaign file {path} does not exist")
    with h5py.File(path, "r") as h5:
        if h5.attrs.get("format") != FORMAT_NAME:
            raise ValueError(f"{path} is not a Dibble calibration campaign file")
        summary = {"config": json.loads(h5.attrs["config"]),
                   "response_setup": _json_attr(h5, "response_setup"),
                   "status": str(h5.attrs.get("status", "")),
                   "wall_time_s": float(h5.attrs.get("wall_time_s", 0.0)),
                   "created_utc": str(h5.attrs.get("created_utc", "")) or None,
                   "final": _json_attr(h5, "final"), "stages": {},
                   "sessions": _json_attr(h5, "sessions", []),
                   "last_executor": _json_attr(h5, "last_executor")}
        n_done = n_total = 0
        last_finished = ""
        for name in sorted(h5["stages"], key=stage_order):
            group = h5["stages"][name]
            entry = {"kind": str(group.attrs.get("kind", "")),
                     "complete": bool(group.attrs.get("complete", False)),
                     "outputs": _json_attr(group, "outputs"),
                     "arrays": {k: group[k][()] for k in group if isinstance(group[k], h5py.Dataset)}}
            if "runs" in group:
                entry["runs"] = [_run_record(k, group["runs"][k].attrs) for k in sorted(group["runs"])]
                statuses = [r["status"] for r in entry["runs"]]
                finished = [r["finished_utc"] or "" for r in entry["runs"]]
                last_finished = max([last_finished, *finished])
                entry["runs_done"] = sum(s in ("done", "undefined") for s in statuses)
                entry["runs_total"] = len(statuses)
                entry["runs_failed"] = sum(s == "error" for s in statuses)
                entry["runs_undefined"] = sum(s == "undefined" for s in statuses)
                entry["runs_skipped"] = sum(s == "skipped" for s in statuses)
                n_done += entry["runs_done"]
                n_total += entry["runs_total"]
            summary["stages"][name] = entry
        summary["runs_done"], summary["runs_total"] = n_done, n_total
        summary["last_run_finished_utc"] = last_finished or None
    return summary


def estimated_runs(config: CampaignConfig) -> dict[str, int]:
    """Runs per stage before the stages are built (Box-Behnken on ``max(min_factors, 4)``
    factors, the reference's four, until screening says how many)."""
    k = max(int(config.min_factors), 4)
    return {"pb": 12 * config.pb_replicates,
            "steepest": config.steepest_levels * config.steepest_replicates,
            "bbd": (bbd_edge_runs(k) + config.bbd_center) * config.bbd_replicates,
            "verify": config.verify_replicates}
