"""Runners of the ``press`` and ``press-grid`` job kinds
(:func:`dem.experiments.pressing.run_press`, :func:`dem.experiments.pressing.run_press_grid`)."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

from dem.experiments.pressing import run_press, run_press_grid
from dem.specs import PressGridSpec, PressSpec
from worker.runners import cancellable


@cancellable
def run_press_job(spec: dict | PressSpec, job_dir: Path, progress, should_stop, *,
                  checkpoint_dir: Path = None, threads: int = 1) -> dict:
    """Service runner of the ``press`` kind (:class:`dem.specs.PressSpec`: depth_mm, speed_mm_s,
    params, fidelity, seed), on the worker's ``threads`` per job."""
    s = PressSpec.model_validate(spec)
    return run_press(s.depth_mm, s.speed_mm_s, s.params, s.fidelity, s.seed, Path(job_dir) / "press.h5",
                     progress=progress, should_stop=should_stop, checkpoint_dir=checkpoint_dir,
                     threads=threads)


@cancellable
def run_press_grid_job(spec: dict | PressGridSpec, job_dir: Path, progress, should_stop, *,
                       checkpoint_dir: Path = None, threads: int = 1) -> dict:
    """Service runner of the ``press-grid`` kind (:class:`dem.specs.PressGridSpec`), on the
    worker's ``threads`` per job; finished runs are kept in ``checkpoint_dir``."""
    s = PressGridSpec.model_validate(spec)
    work = Path(checkpoint_dir) / "grid" if checkpoint_dir else Path(job_dir)
    summary = run_press_grid(s.params, s.fidelity, s.seed, work, progress=progress,
                             should_stop=should_stop, threads=threads,
                             depths_mm=s.depths_mm, speeds_mm_s=s.speeds_mm_s)
    if work != Path(job_dir):
        for f in work.iterdir():
            if f.is_file():
                shutil.copy2(f, Path(job_dir) / f.name)
        summary = json.loads(json.dumps(summary).replace(str(work), str(job_dir)))
    return summary
