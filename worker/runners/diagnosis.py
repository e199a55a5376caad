"""Runner of the ``diagnosis`` job kind: the sim-to-real gap diagnosis (:mod:`dem.diagnosis`)."""
from __future__ import annotations

import json
from pathlib import Path

from dem.diagnosis.commands import _check_dem
from dem.diagnosis.data import from_rows, reference_measured
from dem.diagnosis.diagnose import diagnose as _diagnose
from dem.diagnosis.null_test import NULL_BEDS_DEFAULT
from dem.diagnosis.report import write_outputs
from dem.diagnosis.simulators import CachedSimulator, SimulatorUnavailable, make_simulator, wrap_simulator
from dem.stopping import Stopped
from worker.tasks import Cancelled


def run_diagnosis_job(spec: dict, job_dir, progress, should_stop, *, checkpoint_dir=None) -> dict:
    """Service runner of the ``diagnosis`` kind.

    spec: ``measured`` ("reference" or rows {depth_mm, speed_mm_s, ZE_mm, ...}), ``params``,
    ``fidelity``, ``seed``, ``effects`` (None = all), ``holdout_depth_mm`` (None = each depth in
    turn), optional ``simulator`` ("dem", default, or "surrogate"), ``beds`` (profiles averaged
    over that many beds), ``null_beds`` (beds of the bed-replicate null test), ``pool_speeds_mm_s``
    and ``heldout_from`` (as ``dibble diagnose``).
    Writes ``diagnosis.h5``, its PNGs and ``diagnosis.json`` in ``job_dir``; returns the JSON
    summary.  Each finished DEM
    run is kept in ``checkpoint_dir``/results, so a re-queued job reuses it instead of
    recomputing.
    """
    job_dir = Path(job_dir)
    measured = spec.get("measured", "reference")
    data = reference_measured() if measured in (None, "reference") else from_rows(measured)
    name = spec.get("simulator", "dem")
    kw = {} if name == "surrogate" else {"work_dir": job_dir / "runs", "threads": int(spec.get("threads", 1)),
                                        "should_stop": should_stop}
    store = Path(checkpoint_dir) / "results" if (checkpoint_dir and name != "surrogate") else None
    pool = spec.get("pool_speeds_mm_s")
    sim = wrap_simulator(CachedSimulator(make_simulator(name, spec.get("fidelity", "standard"), **kw), store=store),
                         None if pool is None else float(pool), int(spec.get("beds", 1)))
    hd = spec.get("holdout_depth_mm")
    holdout = None if hd is None else [("depth", float(hd))]
    try:
        effects, skipped = _check_dem(sim, spec.get("effects"), spec.get("params", "xia2025"))
        result = _diagnose(data, sim, spec.get("params", "xia2025"), effects, holdout,
                           int(spec.get("seed", 0)), progress=progress, should_stop=should_stop,
                           heldout_from=spec.get("heldout_from", "runs"),
                           null_beds=int(spec.get("null_beds", NULL_BEDS_DEFAULT)))
        result["skipped_effects"] = skipped
    except Stopped:
        raise Cancelled() from None
    except SimulatorUnavailable as exc:
        raise RuntimeError(str(exc)) from None
    pub = write_outputs(result, job_dir / "diagnosis.h5")
    (job_dir / "diagnosis.json").write_text(json.dumps(pub, indent=2))
    return pub
