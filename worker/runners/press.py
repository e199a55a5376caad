"""Runners of the ``press`` and ``press-grid`` job kinds
(:func:`dem.experiments.pressing.run_press`, :func:`dem.experiments.pressing.run_press_grid`)."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

from dem.experiments.pressing import GRID_DEPTHS_MM, GRID_SPEEDS_MM_S, run_press, run_press_grid
from dem.stopping import Stopped
from worker.tasks import Cancelled


def run_press_job(spec: dict, job_dir: Path, progress, should_stop, *, checkpoint_dir: Path = None) -> dict:
    """Service runner of the ``press`` kind (spec: depth_mm, speed_mm_s, params, fidelity, seed)."""
    try:
        return run_press(float(spec["depth_mm"]), float(spec["speed_mm_s"]), spec.get("params", "xia2025"),
                         spec.get("fidelity", "standard"), int(spec.get("seed", 0)), Path(job_dir) / "press.h5",
                         progress=progress, should_stop=should_stop, checkpoint_dir=checkpoint_dir,
                         threads=int(spec.get("threads", 1)))
    except Stopped:
        raise Cancelled() from None


def run_press_grid_job(spec: dict, job_dir: Path, progress, should_stop, *, checkpoint_dir: Path = None) -> dict:
    """Service runner of the ``press-grid`` kind; finished runs are kept in ``checkpoint_dir``."""
    work = Path(checkpoint_dir) / "grid" if checkpoint_dir else Path(job_dir)
    try:
        s = run_press_grid(spec.get("params", "xia2025"), spec.get("fidelity", "standard"),
                           int(spec.get("seed", 0)), work, progress=progress, should_stop=should_stop,
                           threads=int(spec.get("threads", 1)),
                           depths_mm=spec.get("depths_mm", GRID_DEPTHS_MM),
                           speeds_mm_s=spec.get("speeds_mm_s", GRID_SPEEDS_MM_S))
    except Stopped:
        raise Cancelled() from None
    if work != Path(job_dir):
        for f in work.iterdir():
            if f.is_file():
                shutil.copy2(f, Path(job_dir) / f.name)
        s = json.loads(json.dumps(s).replace(str(work), str(job_dir)))
    return s
