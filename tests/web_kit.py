"""Finished jobs with real result files, for the tests of the browser UI (service/web).

A pressing result here is written the way ``run_press`` writes one (``dem.io.ResultWriter``
with its ``measurement`` and ``summary`` groups), from a hole that the library's own
``measure_hole`` measures, but in a synthetic bed: a block of spheres on a cubic lattice
with a conical hole cut into it, so no DEM run (minutes of compilation) is needed. The
campaign is the stored standard campaign of the repository (docs/stored/campaign_standard).
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STORED_CAMPAIGN = ROOT / "docs" / "stored" / "campaign_standard" / "standard.h5"
OWNER = "web-test"


def lattice_bed(depth_mm: float | None, radius_m: float = 0.5e-3, half_m: float = 15e-3,
                height_m: float = 15e-3, angle_deg: float = 100.0, widen: float = 1.0):
    """Sphere centres on a cubic lattice; with ``depth_mm`` a cone (tip ``depth_mm`` below the
    top, ``widen`` times the head's opening) is cut out. Returns (positions, radii)."""
    step = 2 * radius_m
    xs = np.arange(-half_m, half_m + 1e-12, step)
    zs = np.arange(radius_m, height_m, step)
    x, y, z = np.meshgrid(xs, xs, zs, indexing="ij")
    pos = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    if depth_mm is not None:
        rho = np.hypot(pos[:, 0], pos[:, 1])
        cone = height_m - depth_mm * 1e-3 + rho / (widen * np.tan(np.radians(angle_deg / 2)))
        pos = pos[pos[:, 2] < cone]
    return pos, np.full(len(pos), radius_m)


def write_press_result(job_dir: Path, depth_mm: float, speed_mm_s: float, name: str = "press.h5",
                       widen: float = 1.0, png: bool = False) -> dict:
    """A pressing result file in ``job_dir`` (with ``png`` also the library's profile plot
    beside it); returns the summary ``run_press`` would return."""
    from dem.experiments.common import to_jsonable
    from dem.experiments.hole_measure import measure_hole, plot_hole_profiles
    from dem.io import ResultWriter

    before, r_before = lattice_bed(None)
    after, r_after = lattice_bed(depth_mm, widen=widen)
    hole = measure_hole(after, r_after, depth_mm, (0.0, 0.0), speed_mm_s=speed_mm_s,
                        positions_before=before, radii_before=r_before,
                        label=f"{speed_mm_s:g} mm/s")
    summary = {"sample_x_mm": hole.sample_x_mm, "sample_depth_mm": hole.sample_depth_mm,
               "mean_depth_mm": hole.mean_depth_mm, "centre_depth_mm": hole.centre_depth_mm,
               "measured_mean_depth_mm": hole.measured_mean_depth_mm,
               "deviation_mm": hole.deviation_mm, "probe_radius_mm": hole.probe_radius_mm,
               "max_force_N": None, "particles": int(len(after)), "wall_time_s": 0.0}
    job_dir.mkdir(parents=True, exist_ok=True)
    if png:
        plot_hole_profiles([hole], job_dir / Path(name).with_suffix(".png").name,
                           title=f"lattice bed: {depth_mm:g} mm at {speed_mm_s:g} mm/s")
    with ResultWriter(job_dir / name, {"kind": "press", "spec": {"depth_mm": depth_mm,
                                                                 "speed_mm_s": speed_mm_s}}) as w:
        w.add_snapshot(0.0, 0, {"position": after, "radius": r_after})
        w.set_group("measurement", {"json": json.dumps(to_jsonable(hole.to_dict())),
                                    "mean_depth_mm": hole.mean_depth_mm})
        w.set_group("summary", {"json": json.dumps(to_jsonable(summary))})
    return to_jsonable(summary)


def press_job(store, depth_mm: float, speed_mm_s: float, widen: float = 1.0,
              png: bool = False) -> str:
    """A finished press job (claimed and finished here: the store must have no workers)."""
    spec = {"kind": "press", "depth_mm": depth_mm, "speed_mm_s": speed_mm_s,
            "params": "xia2025", "fidelity": "quick", "seed": 0}
    job_id = store.submit("press", spec)
    assert store.claim(OWNER, 30.0)["id"] == job_id, "the store had other queued jobs"
    summary = write_press_result(store.job_dir(job_id), depth_mm, speed_mm_s, widen=widen, png=png)
    assert store.finish(job_id, OWNER, summary)
    return job_id


def campaign_job(store, running: bool = False) -> str:
    """A calibration job holding the stored standard campaign, as its result (done) or as its
    live checkpoint (``running=True``: left running, the file in ``checkpoint/``)."""
    spec = {"kind": "calibration", "target": 32.86, "fidelity": "standard", "seed": 0,
            "response": "aor", "max_runs": None, "max_refinements": None, "max_attempts": 2,
            "drop_failed": False, "steepest_patience": 0}
    job_id = store.submit("calibration", spec)
    assert store.claim(OWNER, 3600.0)["id"] == job_id
    folder = store.job_dir(job_id) / ("checkpoint" if running else "")
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(STORED_CAMPAIGN, folder / "campaign.h5")
    if not running:
        assert store.finish(job_id, OWNER, {"target_deg": 32.86, "files": ["campaign.h5"]})
    return job_id


def many_jobs(store, n: int, seed: int = 0) -> None:
    """``n`` count jobs in every state, written in one transaction (``store.submit`` opens a
    connection per job: about 18 ms each). Rows as the store writes them: running jobs hold a
    lease, finished ones have timings, failed ones an error."""
    import random
    import sqlite3
    import time
    import uuid

    from worker.store import dumps

    rng = random.Random(seed)
    now = time.time()
    rows = []
    for i in range(n):
        state = ("done", "done", "failed", "cancelled", "queued", "running")[i % 6]
        created = now - (n - i) * 60
        started = None if state == "queued" else created + rng.uniform(0, 30)
        finished = started + rng.uniform(5, 3000) if state in ("done", "failed", "cancelled") else None
        progress = {"done": 1.0, "queued": 0.0}.get(state, rng.uniform(0.05, 0.95))
        steps = rng.randint(10, 5000)
        stage = {"done": "done", "failed": "failed", "cancelled": "cancelled", "queued": "",
                 "running": f"step {int(progress * steps)}/{steps}"}[state]
        rows.append((uuid.uuid4().hex[:12], "count", dumps({
            "kind": "count", "steps": steps, "delay_s": 0.01, "fail_at": None, "ignore_stop": False}),
            state, progress, stage, rng.uniform(1, 900) if state == "running" else None,
            "blow-up at step 3: particle speed exceeded 1e3 m/s" if state == "failed" else None,
            dumps({"count": steps}) if state == "done" else None, 0 if state == "queued" else 1,
            OWNER if state == "running" else None, now + 3600 if state == "running" else None,
            created, started, finished, finished or now))
    db = sqlite3.connect(store.path, timeout=30, isolation_level=None)
    try:
        db.execute("BEGIN IMMEDIATE")
        db.executemany("INSERT INTO jobs (id, kind, spec, state, progress, stage, eta_s, error, "
                       "result, attempts, lease_owner, lease_expires, created_at, started_at, "
                       "finished_at, updated_at) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)", rows)
        db.execute("COMMIT")
    finally:
        db.close()


def cone_pile(angle_deg: float, radius_m: float = 0.5e-3, base_m: float = 15e-3):
    """Sphere centres on a cubic lattice inside a cone of ``angle_deg`` on the table (z = 0)
    with base radius ``base_m``: a settled pile without a DEM run. Returns (positions, radii)."""
    import math

    step = 2 * radius_m
    xs = np.arange(-base_m, base_m + 1e-12, step)
    zs = np.arange(radius_m, base_m * math.tan(math.radians(angle_deg)), step)
    x, y, z = np.meshgrid(xs, xs, zs, indexing="ij")
    pos = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    rho = np.hypot(pos[:, 0], pos[:, 1])
    pos = pos[pos[:, 2] + radius_m <= (base_m - rho) * math.tan(math.radians(angle_deg))]
    return pos, np.full(len(pos), radius_m)


def write_aor_result(job_dir: Path, angle_deg: float, params: str = "xia2025",
                     base_m: float = 15e-3, name: str = "aor.h5") -> dict:
    """A repose result file in ``job_dir`` as ``run_aor`` writes one (its ``geometry``,
    ``measurement`` and ``summary`` groups), the pile a lattice cone measured by the library's
    own ``measure_repose``; returns the summary ``run_aor`` would return."""
    from dem.experiments.common import to_jsonable
    from dem.experiments.repose_measure import measure_repose, simulated_angle
    from dem.io import ResultWriter

    pos, rad = cone_pile(angle_deg, base_m=base_m)
    res = measure_repose(pos, rad, axis_xy=(0.0, 0.0), n_views=8)
    summary = {"angle_of_repose_deg": simulated_angle(res), "front_view_deg": res.angle_deg,
               "left_deg": res.left_deg, "right_deg": res.right_deg,
               "views_sd_deg": res.angle_sd_over_views_deg, "particles": int(len(pos)),
               "sim_time_s": 1.5, "wall_time_s": 0.0, "png": None}
    details = {"at_rest": True, "rms_speed_m_s": 0.001, "pile_particles": res.n_particles,
               "measured_paper_deg": 32.86, "held_in_funnel_fraction": 0.0, "no_pile": None}
    geometry = {"table_z_m": 0.0, "axis_xy_m": [0.0, 0.0], "outlet_z_m": 0.05}
    job_dir.mkdir(parents=True, exist_ok=True)
    with ResultWriter(job_dir / name, {"kind": "aor", "spec": {"params": params, "seed": 0}}) as w:
        w.add_snapshot(0.0, 0, {"position": pos, "radius": rad})
        w.set_group("geometry", {"json": json.dumps(geometry)})
        w.set_group("measurement", {"json": json.dumps(to_jsonable(res.to_dict())),
                                    "angle_deg": summary["angle_of_repose_deg"],
                                    "left_deg": res.left_deg, "right_deg": res.right_deg})
        w.set_group("summary", {"json": json.dumps(to_jsonable(summary)),
                                "details_json": json.dumps(to_jsonable(details))})
    return to_jsonable(summary)


def aor_job(store, angle_deg: float, params: str = "xia2025", base_m: float = 15e-3) -> str:
    """A finished aor job whose pile is a lattice cone of ``angle_deg`` (the store must have
    no workers)."""
    spec = {"kind": "aor", "params": params, "fidelity": "quick", "seed": 0}
    job_id = store.submit("aor", spec)
    assert store.claim(OWNER, 30.0)["id"] == job_id, "the store had other queued jobs"
    summary = write_aor_result(store.job_dir(job_id), angle_deg, params, base_m=base_m)
    assert store.finish(job_id, OWNER, summary)
    return job_id
