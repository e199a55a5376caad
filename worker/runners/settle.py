"""Runner of the ``settle`` job kind: particles settling in a box (:func:`dem.demo.run_settle`)."""
from __future__ import annotations

from pathlib import Path

from dem.demo import run_settle
from dem.stopping import Stopped
from worker.tasks import Cancelled


def run_settle_job(spec: dict, job_dir: Path, progress, should_stop, *, checkpoint_dir: Path = None) -> dict:
    """Service runner for the ``settle`` job kind."""
    out = Path(job_dir) / "settle.h5"
    try:
        return run_settle(out, n_particles=int(spec.get("n_particles", 1000)),
                          sim_time_s=float(spec.get("sim_time_s", 0.1)), seed=int(spec.get("seed", 0)),
                          params=spec.get("params", "xia2025"), threads=int(spec.get("threads", 1)),
                          progress=progress, should_stop=should_stop, checkpoint_dir=checkpoint_dir)
    except Stopped:
        raise Cancelled() from None
