"""The job runners: one module per job kind, each turning a validated job spec into a call of
the library (:mod:`dem`) and the library's :class:`dem.stopping.Stopped` into the worker's
:class:`worker.tasks.Cancelled`.  The registry of kinds is :data:`worker.tasks.BUILTIN_RUNNERS`:
``aor`` (:mod:`.aor`), ``press`` and ``press-grid`` (:mod:`.press`), ``calibration``
(:mod:`.calibration`), ``diagnosis`` (:mod:`.diagnosis`), ``settle`` (:mod:`.settle`).
"""
