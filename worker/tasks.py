"""The runner registry: which function runs each job kind.

A runner is a plain function::

    def run(spec: dict, job_dir: Path,
            progress: Callable[[float, str], None],
            should_stop: Callable[[], bool],
            *, checkpoint_dir: Path = None, executor: Executor = None,
            threads: int = 1) -> dict

- ``spec`` is the validated job spec as the store keeps it, a dict. A built-in runner
  validates it with its kind's model of :mod:`dem.specs` (``PressSpec.model_validate``) and
  reads the fields, defaults included, from the model only; a caller may pass the model.
- ``job_dir`` receives the result files (HDF5, XDMF, PNG, ...). Write each one
  to a temporary name and rename it when complete (:func:`atomic_path` does
  this); names ending in ``.partial`` or starting with ``.`` are never served.
- ``progress(fraction, stage)`` reports a fraction in [0, 1] and a short stage
  text; it is cheap, call it as often as you like.
- ``should_stop()`` turns True when the job is cancelled or its lease was
  lost; return (or raise :class:`Cancelled`) within a few seconds. A runner that
  does not is terminated with its worker process.
- Optional keyword arguments, passed only when the runner's signature names
  them: ``checkpoint_dir`` (a folder that survives a worker crash, so a re-queued
  job resumes from what is there; removed when the job succeeds),
  ``executor`` (a :class:`worker.executors.Executor` to fan DEM runs out over) and
  ``threads`` (the engine threads the job runs on: the worker's
  :attr:`worker.pool.WorkerConfig.threads_per_job`, ``dibble serve/worker
  --threads-per-job``; never a field of the spec).
- The return value is the JSON summary (numpy values are converted; NaN
  becomes null). An exception fails the job with its message.

Runners are registered by server-side code only: the built-in kinds point at
``module:function`` paths imported on first use, and :func:`register_runner`
adds more (tests add kinds this way). Clients can name a kind, never code.
"""
from __future__ import annotations

import importlib
import inspect
import os
from pathlib import Path
from typing import Any, Callable, ContextManager

from dem.atomic import atomic_path as _atomic_path

Runner = Callable[..., dict]

#: The built-in kinds and where their runners live.
BUILTIN_RUNNERS: dict[str, str] = {
    "aor": "worker.runners.aor:run_aor_job",
    "press": "worker.runners.press:run_press_job",
    "press-grid": "worker.runners.press:run_press_grid_job",
    "calibration": "worker.runners.calibration:run_calibration_job",
    "diagnosis": "worker.runners.diagnosis:run_diagnosis_job",
    "settle": "worker.runners.settle:run_settle_job",
}


class RunnerUnavailable(RuntimeError):
    """The kind has no runner that can be imported in this installation."""


class Cancelled(Exception):
    """Raised by a runner that stops because ``should_stop()`` turned True."""


class LazyRunner:
    """A runner named by ``"module:function"``, imported on first use."""

    def __init__(self, kind: str, target: str):
        self.kind, self.target = kind, target
        self._func: Runner | None = None

    def resolve(self) -> Runner:
        """Import and return the function; raises :class:`RunnerUnavailable`."""
        if self._func is None:
            module_name, _, attr = self.target.partition(":")
            try:
                module = importlib.import_module(module_name)
                self._func = getattr(module, attr)
            except (ImportError, AttributeError) as exc:
                raise RunnerUnavailable(
                    f"kind {self.kind} is not available in this installation "
                    f"({self.target} cannot be imported: {exc})") from None
        return self._func

    def __call__(self, *args: Any, **kwargs: Any) -> dict:
        return self.resolve()(*args, **kwargs)

    def __repr__(self) -> str:
        return f"LazyRunner({self.kind!r}, {self.target!r})"


#: kind -> runner; built-in kinds are lazy, imported when a job first needs them.
RUNNERS: dict[str, Runner] = {k: LazyRunner(k, t) for k, t in BUILTIN_RUNNERS.items()}


def register_runner(kind: str, runner: Runner | str) -> None:
    """Register (or replace) the runner of ``kind``: a callable or ``"module:function"``."""
    RUNNERS[kind] = LazyRunner(kind, runner) if isinstance(runner, str) else runner


def unregister_runner(kind: str) -> None:
    """Remove a kind, restoring the built-in runner if there is one."""
    RUNNERS.pop(kind, None)
    if kind in BUILTIN_RUNNERS:
        RUNNERS[kind] = LazyRunner(kind, BUILTIN_RUNNERS[kind])


def resolve_runner(kind: str) -> Runner:
    """The callable for ``kind``; raises :class:`RunnerUnavailable` with a clear message."""
    runner = RUNNERS.get(kind)
    if runner is None:
        raise RunnerUnavailable(f"kind {kind} is not available in this installation")
    return runner.resolve() if isinstance(runner, LazyRunner) else runner


def available_kinds() -> dict[str, bool]:
    """kind -> whether its runner imports here (imports the modules)."""
    out = {}
    for kind in RUNNERS:
        try:
            resolve_runner(kind)
            out[kind] = True
        except RunnerUnavailable:
            out[kind] = False
    return out


def load_plugins(names: list[str] | str | None = None) -> None:
    """Import modules that register extra runners (server-side configuration).

    ``names`` is a list or a comma-separated string; ``DIBBLE_PLUGINS`` adds more.
    """
    if isinstance(names, str):
        names = names.split(",")
    names = list(names or []) + os.environ.get("DIBBLE_PLUGINS", "").split(",")
    for name in dict.fromkeys(n.strip() for n in names if n.strip()):
        importlib.import_module(name)


def call_runner(runner: Runner, spec: dict, job_dir: Path, progress: Callable[[float, str], None],
                should_stop: Callable[[], bool], **extras: Any) -> dict:
    """Call a runner, passing those ``extras`` its signature accepts."""
    try:
        params = inspect.signature(runner).parameters
    except (TypeError, ValueError):
        params = {}
    takes_any = any(p.kind is p.VAR_KEYWORD for p in params.values())
    kwargs = {k: v for k, v in extras.items() if takes_any or k in params}
    return runner(spec, job_dir, progress, should_stop, **kwargs)


def atomic_path(path: str | os.PathLike) -> ContextManager[Path]:
    """Yield a temporary path next to ``path``; rename it to ``path`` on success.

    :func:`dem.atomic.atomic_path` with mode 0600 (as ``tempfile.mkstemp`` made it here).

    >>> with atomic_path(job_dir / "run.h5") as tmp:   # doctest: +SKIP
    ...     write_hdf5(tmp)
    """
    return _atomic_path(path, mode=0o600)
