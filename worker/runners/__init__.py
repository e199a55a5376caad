"""The job runners: one module per job kind, each turning a validated job spec into a call of
the library (:mod:`dem`).  The registry of kinds is :data:`worker.tasks.BUILTIN_RUNNERS`:
``aor`` (:mod:`.aor`), ``press`` and ``press-grid`` (:mod:`.press`), ``calibration``
(:mod:`.calibration`), ``diagnosis`` (:mod:`.diagnosis`), ``settle`` (:mod:`.settle`).

Each runner is decorated with :func:`cancellable`, the one place where the library's
:class:`dem.stopping.Stopped` becomes the worker's :class:`worker.tasks.Cancelled`.
"""
from __future__ import annotations

import functools

from dem.stopping import Stopped
from worker.tasks import Cancelled, Runner


def cancellable(runner: Runner) -> Runner:
    """``runner`` with a :class:`dem.stopping.Stopped` from anywhere inside it raised as
    :class:`worker.tasks.Cancelled` (the run stopped because ``should_stop()`` turned true;
    what it finished is saved).  The signature is kept, so
    :func:`worker.tasks.call_runner` passes the same optional keywords."""
    @functools.wraps(runner)
    def run(*args, **kwargs):
        try:
            return runner(*args, **kwargs)
        except Stopped:
            raise Cancelled() from None
    return run
