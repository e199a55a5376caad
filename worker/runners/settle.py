"""Runner of the ``settle`` job kind: particles settling in a box (:func:`dem.demo.run_settle`)."""
from __future__ import annotations

from pathlib import Path

from dem.demo import run_settle
from dem.specs import SettleSpec
from worker.runners import cancellable


@cancellable
def run_settle_job(spec: dict | SettleSpec, job_dir: Path, progress, should_stop, *,
                   checkpoint_dir: Path = None, threads: int = 1) -> dict:
    """Service runner for the ``settle`` job kind (:class:`dem.specs.SettleSpec`), on the
    worker's ``threads`` per job."""
    s = SettleSpec.model_validate(spec)
    out = Path(job_dir) / "settle.h5"
    return run_settle(out, n_particles=s.n_particles, sim_time_s=s.sim_time_s, seed=s.seed,
                      params=s.params, threads=threads,
                      progress=progress, should_stop=should_stop, checkpoint_dir=checkpoint_dir)
