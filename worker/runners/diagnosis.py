"""Runner of the ``diagnosis`` job kind: the sim-to-real gap diagnosis (:mod:`dem.diagnosis`)."""
from __future__ import annotations

import json
from pathlib import Path

from dem.diagnosis.commands import _check_dem
from dem.diagnosis.data import from_rows, reference_measured
from dem.diagnosis.diagnose import diagnose as _diagnose
from dem.diagnosis.report import write_outputs
from dem.diagnosis.simulators import CachedSimulator, SimulatorUnavailable, make_simulator, wrap_simulator
from dem.specs import DiagnosisSpec
from worker.runners import cancellable


@cancellable
def run_diagnosis_job(spec: dict | DiagnosisSpec, job_dir, progress, should_stop, *,
                      checkpoint_dir=None, threads: int = 1) -> dict:
    """Service runner of the ``diagnosis`` kind (:class:`dem.specs.DiagnosisSpec`).

    spec: ``measured`` ("reference" or rows {depth_mm, speed_mm_s, ZE_mm}), ``params``,
    ``fidelity``, ``seed``, ``effects`` (None = all), ``holdout_depth_mm`` (None = each depth in
    turn), ``simulator`` ("dem" or "surrogate"), ``beds`` (profiles averaged over that many
    beds), ``null_beds`` (beds of the bed-replicate null test), ``pool_speeds_mm_s`` and
    ``heldout_from`` (as ``dibble diagnose``).  The DEM runs on ``threads``, the worker's
    threads per job.
    Writes ``diagnosis.h5``, its PNGs and ``diagnosis.json`` in ``job_dir``; returns the JSON
    summary.  Each finished DEM
    run is kept in ``checkpoint_dir``/results, so a re-queued job reuses it instead of
    recomputing.
    """
    s = DiagnosisSpec.model_validate(spec)
    job_dir = Path(job_dir)
    data = reference_measured() if s.measured == "reference" else \
        from_rows([row.model_dump() for row in s.measured])
    dem = s.simulator == "dem"
    kw = {"work_dir": job_dir / "runs", "threads": threads, "should_stop": should_stop} if dem else {}
    store = Path(checkpoint_dir) / "results" if (checkpoint_dir and dem) else None
    sim = wrap_simulator(CachedSimulator(make_simulator(s.simulator, s.fidelity, **kw), store=store),
                         s.pool_speeds_mm_s, s.beds)
    holdout = None if s.holdout_depth_mm is None else [("depth", s.holdout_depth_mm)]
    try:
        # the conditions too, as dibble diagnose checks them: a depth the preset cannot press
        # fails here, before any run (the spec refuses it already)
        effects, skipped = _check_dem(sim, s.effects, s.params, data.keys())
        result = _diagnose(data, sim, s.params, effects, holdout, s.seed, progress=progress,
                           should_stop=should_stop, heldout_from=s.heldout_from,
                           null_beds=s.null_beds)
        result["skipped_effects"] = skipped
    except SimulatorUnavailable as exc:
        raise RuntimeError(str(exc)) from None
    pub = write_outputs(result, job_dir / "diagnosis.h5")
    (job_dir / "diagnosis.json").write_text(json.dumps(pub, indent=2))
    return pub
