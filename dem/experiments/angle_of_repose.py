"""The funnel angle-of-repose test (Xia et al. 2025, Agronomy 15:971, Section 2.3, Figure 4).

Set-up: a stainless-steel cone-frustum funnel (wall 30 deg from the vertical by default) with its
outlet ``drop_height_m`` above a stainless-steel table (paper: 150 mm).  Particles of the
substrate (peat, perlite flake, vermiculite in the paper's counts 75 000 : 2 500 : 12 500) are
generated in the upper part of the funnel over ``generation_s``, flow out and form a cone on the
table.  The run ends when the pile is at rest: all particles generated, the time since the end of
generation longer than the free fall from the outlet, and the rms speed sqrt(2 KE / M) below the
preset's ``rest_speed_m_s`` at three consecutive outputs 10 ms apart (kinetic-energy criterion),
or at ``max_sim_s`` (then ``at_rest`` is false in the result file).  KE and M are those of the
pile: particles below 80 % of the outlet height within 1.5 x the radius that holds 90 % of them,
so the odd particle that bounced off and rolls away on the (unbounded) table does not hold the
run open.  ``held_in_funnel_fraction`` in the result file's details says how much material is
still above that height at the end (a pile grown up to the outlet, or a clogged funnel).  Above
``HELD_IN_FUNNEL_MAX`` (25 %) the run has no angle: most of the pour never formed the pile, and
what lies under the outlet (a few particles, or a tower up to it) is not the paper's cone.  Such
a run, like one where fewer than 20 particles reach the table, raises :class:`NoPile` after its
result file is written (summary angle NaN, the reason in ``measurement/json``).

Measurement (:func:`dem.experiments.repose_measure.measure_repose`): front-view silhouette of the
particles below the funnel -> contour -> a line fitted to each flank between 15 % and 85 % of the
pile height -> angle from the mean slope, from 8 azimuths over 180 deg; the reported angle is
the mean over the 8 views (:func:`dem.experiments.repose_measure.simulated_angle`), the front
view alone ``front_view_deg``; left/right angles and fit quality are stored in the result file.  PNG like the paper's Figure 4f.

Geometry and sizes per fidelity preset: :mod:`dem.experiments.fidelity`.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from .. import substrate
from ..engine.simulation import Simulation
from ..factory import CylinderRegion, Factory
from ..geometry.walls import ConeFrustum, Plane
from ..io import ResultWriter, read_group, read_metadata, read_snapshot
from .common import (Collector, load_checkpoint, particle_count, run_stage, save_checkpoint,
                     scaled_parameters, to_jsonable)
from .fidelity import get_fidelity
from .repose_measure import measure_repose, plot_repose, simulated_angle

__all__ = ["build_funnel", "run_aor", "measure_aor_file", "AOR_FIELDS", "NoPile"]

AOR_FIELDS = ("angle_of_repose_deg", "front_view_deg", "left_deg", "right_deg", "views_sd_deg", "particles",
              "sim_time_s",
              "wall_time_s", "png")
OUTPUT_DT_S = 0.01       # energy series and rest check interval
PILE_TOP_FRACTION = 0.8  # the pile region ends (the funnel's begins) at this fraction of the outlet height
HELD_IN_FUNNEL_MAX = 0.25  # above this fraction held at the end, the run is "no pile" (clogged or backed up)
FRAME_DT_S = 0.1         # particle snapshots for ParaView


def build_funnel(sim_params, preset, seed: int = 0, threads: int = 1):
    """Simulation with table, funnel and particle factory; returns (sim, geometry dict)."""
    p = preset
    table = substrate.interaction_table(sim_params)
    sim = Simulation(table, threads=threads)
    H, hf, r0 = p.drop_height_m, p.funnel_height_m, p.outlet_radius_m
    t = math.tan(math.radians(p.funnel_half_angle_deg))
    r_top = r0 + hf * t
    table_material = substrate.TABLE_MATERIAL if any(m.name == substrate.TABLE_MATERIAL for m in table.materials) \
        else "steel"
    sim.add_wall(Plane(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), name="table", material=table_material))
    sim.add_wall(ConeFrustum(r0, H, r_top, H + hf, name="funnel"))
    z_lo = H + 0.45 * hf
    region = CylinderRegion((0.0, 0.0), r0 + 0.45 * hf * t, z_lo, H + hf)
    # one factory per template, the largest (perlite) first in every batch: a single factory
    # redraws the template after an overlap failure, which under-represents large particles
    tpls = substrate.templates("count", size_scale=p.size_scale)
    total = sum(t.fraction for t in tpls)
    counts = {}
    for k, tpl in enumerate(sorted(tpls, key=lambda t: -t.bounding_radius(1.0))):
        n = max(1, int(round(p.n_particles * tpl.fraction / total)))
        counts[tpl.name] = n
        sim.add_factory(Factory([tpl], region, total=n, by="count", rate_per_s=n / p.generation_s,
                                interval_s=min(0.01, p.generation_s / 5), seed=_seed(seed, k)))
    geom = {"table_z_m": 0.0, "axis_xy_m": [0.0, 0.0], "outlet_z_m": H, "outlet_radius_m": r0,
            "funnel_top_z_m": H + hf, "funnel_top_radius_m": r_top,
            "funnel_half_angle_deg": p.funnel_half_angle_deg,
            "counts": counts, "generation_region": {"radius_m": region.radius, "z_lo_m": z_lo, "z_hi_m": H + hf}}
    return sim, geom


def _seed(seed: int, k: int) -> int:
    return int(np.random.SeedSequence([int(seed), k]).generate_state(1)[0])


def _validate(seed, threads):
    if not (isinstance(seed, (int, np.integer)) and 0 <= int(seed) < 2 ** 32):
        raise ValueError(f"seed = {seed!r} is outside the allowed range: an integer in [0, 4294967295]")
    if not (isinstance(threads, (int, np.integer)) and 1 <= int(threads) <= 256):
        raise ValueError(f"threads = {threads!r} is outside the allowed range: an integer in [1, 256]")


def _pile_mask(positions, geom):
    """The pile: centres below 80 % of the outlet height (not in the funnel) and within 1.5 x
    the horizontal radius holding 90 % of those (not the odd particle rolling away)."""
    rho = np.hypot(positions[:, 0] - geom["axis_xy_m"][0], positions[:, 1] - geom["axis_xy_m"][1])
    low = positions[:, 2] < PILE_TOP_FRACTION * geom["outlet_z_m"]
    if low.sum() < 10:
        return low
    return low & (rho < 1.5 * np.percentile(rho[low], 90))


def _pile_particles(positions, radii, geom):
    keep = _pile_mask(positions, geom)
    return positions[keep], radii[keep]


def held_in_funnel_fraction(positions, geom) -> float:
    """Fraction of the spheres above 80 % of the outlet height at the end of a run.

    Well above zero, the pile grew up to the outlet (or the funnel clogged) and the material
    backed up into the funnel: the measured pile is then only the part below the outlet."""
    if len(positions) == 0:
        return 0.0
    return float(np.mean(np.asarray(positions)[:, 2] >= PILE_TOP_FRACTION * geom["outlet_z_m"]))


def pile_speed(sim, geom) -> float:
    """sqrt(2 KE / M) of the pile (module docstring) [m/s]."""
    a = sim.a
    free = a["clump"] < 0
    pos = np.concatenate([a["pos"][free], a["body_pos"]])
    vel = np.concatenate([a["vel"][free], a["body_vel"]])
    m = np.concatenate([a["mass"][free], a["body_mass"]])
    sel = _pile_mask(pos, geom)
    if sel.sum() < 10:
        return math.inf
    ke = 0.5 * np.sum(m[sel] * np.sum(vel[sel] ** 2, axis=1))     # translational part
    return math.sqrt(2.0 * ke / m[sel].sum())


class NoPile(ValueError):
    """The run ended without a pile on the table to measure (the funnel clogged, or the material
    stayed in it): an outcome of the test, not a fault of the run."""


def _measure(positions, radii, geom, pixel_size):
    held = held_in_funnel_fraction(positions, geom)
    if held > HELD_IN_FUNNEL_MAX:
        raise NoPile(f"{100 * held:.0f} % of the material is still in the funnel at the end (more than "
                     f"{100 * HELD_IN_FUNNEL_MAX:.0f} %): the funnel clogged or the pile grew up to the "
                     f"outlet, so there is no pile of the poured material to measure")
    pos, rad = _pile_particles(positions, radii, geom)
    if pos.shape[0] < 20:
        raise NoPile(f"only {pos.shape[0]} particles reached the table: no pile to measure "
                     f"(did the funnel clog?)")
    return measure_repose(pos, rad, z_table=geom["table_z_m"], pixel_size=pixel_size,
                          axis_xy=tuple(geom["axis_xy_m"]), n_views=8)


def run_aor(params="xia2025", fidelity="standard", seed: int = 0, out="aor.h5", progress=None,
            should_stop=None, checkpoint_dir=None, threads: int = 1) -> dict:
    """Run the funnel test, measure the pile, write ``out`` (.h5 + .xdmf) and a PNG.

    Returns exactly the fields of :data:`AOR_FIELDS`; everything else (fit quality, views,
    at-rest flag, energy series, snapshots, geometry, parameters) is in the HDF5 file.
    """
    t_wall = time.perf_counter()
    _validate(seed, threads)
    fid = get_fidelity(fidelity)
    p = fid.aor
    ps, sim_ps = scaled_parameters(params, p.size_scale, fid.cohesion_scaling)
    out = Path(out)
    if out.suffix.lower() == ".xdmf":
        raise ValueError(f"out = {out}: must be an .h5 file (the .xdmf sidecar is written beside it)")
    sim, geom = build_funnel(sim_ps, p, int(seed), int(threads))
    col = Collector()
    ck = Path(checkpoint_dir) / "aor_checkpoint.h5" if checkpoint_dir else None
    identity = to_jsonable({"params": sim_ps.to_dict(), "aor_preset": fid.to_dict()["aor"], "seed": int(seed)})
    resumed_from = 0.0
    if ck is not None and ck.exists():
        _, extra = load_checkpoint(ck, sim, col)
        if extra.get("run", identity) != identity:
            raise ValueError(f"checkpoint {ck} belongs to another run (parameters, preset or seed differ); "
                             "remove it or give another --checkpoint-dir")
        resumed_from = sim.time
    for f in sim.factories:
        f.prime(sim)
    sim._check_dt()
    every = max(1, int(round(OUTPUT_DT_S / sim.dt)))
    frame_every = max(1, int(round(FRAME_DT_S / OUTPUT_DT_S)))
    fall_s = math.sqrt(2.0 * p.drop_height_m / 9.81)

    def on_output(s):
        col.row("energy", time_s=s.time, kinetic_energy_J=s.kinetic_energy(),
                particles=particle_count(s))
        col.row("walls", time_s=s.time, force_N=s.wall_force[:, :3], torque_Nm=s.wall_force[:, 3:])
        if len(col.series["energy"]) % frame_every == 1:
            col.snapshot(s, "frame")

    def checkpoint():
        if ck is not None:
            save_checkpoint(ck, sim, col, "pour", extra={"run": identity})

    rest = run_stage(sim, p.max_sim_s - sim.time, every, on_output, progress=progress, stage="pour",
                     frac0=0.0, frac1=0.95, should_stop=should_stop, rest_speed=p.rest_speed_m_s,
                     rest_after_s=p.generation_s + fall_s + 0.05, rest_checks=3, checkpoint=checkpoint,
                     speed_fn=lambda s: pile_speed(s, geom))
    col.snapshot(sim, "final")
    if progress:
        progress(0.96, "measure")
    snap = col.snapshots[-1][3]
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        res, no_pile = _measure(snap["position"], snap["radius"], geom, p.pixel_size_m), None
    except NoPile as exc:    # an outcome: the run's file is still written, then NoPile is raised
        res, no_pile = None, str(exc)
    png = out.with_suffix(".png")
    if res is not None:
        plot_repose(res, png, title=f"{ps.name}, fidelity {fid.name}, seed {seed}: pile at t = {sim.time:.2f} s")
    nan = float("nan")
    summary = {"angle_of_repose_deg": simulated_angle(res) if res else nan,
               "front_view_deg": res.angle_deg if res else nan, "left_deg": res.left_deg if res else nan,
               "right_deg": res.right_deg if res else nan,
               "views_sd_deg": res.angle_sd_over_views_deg if res else nan, "particles": particle_count(sim),
               "sim_time_s": sim.time, "wall_time_s": time.perf_counter() - t_wall,
               "png": str(png) if res else None}
    details = {"at_rest": bool(rest["at_rest"]), "rms_speed_m_s": rest["rms_speed_m_s"],
               "spheres": sim.n, "clumps": sim.n_clumps, "dt_s": sim.dt, "steps": sim.step,
               "compute_s": sim.compute_seconds, "resumed_from_s": resumed_from,
               "pile_particles": res.n_particles if res else 0, "measured_paper_deg": 32.86,
               "held_in_funnel_fraction": held_in_funnel_fraction(snap["position"], geom),
               "no_pile": no_pile}
    measurement = (res.to_dict() if res else {"no_pile": no_pile})
    meta = {"kind": "aor", "spec": {"params": ps.to_dict(), "fidelity": fid.name, "seed": int(seed)},
            "seed": int(seed), "threads": int(threads), "fidelity": fid.to_dict(),
            "simulated_params": sim_ps.to_dict(), "engine": sim.engine_info()}
    with ResultWriter(out, meta) as w:
        col.write(w)
        w.set_group("geometry", {"json": json.dumps(to_jsonable(geom))})
        w.set_group("measurement", {"json": json.dumps(to_jsonable(measurement)),
                                    "angle_deg": summary["angle_of_repose_deg"],
                                    "left_deg": summary["left_deg"], "right_deg": summary["right_deg"]})
        w.set_group("summary", {"json": json.dumps(to_jsonable(summary)),
                                "details_json": json.dumps(to_jsonable(details))})
    if ck is not None and ck.exists():
        ck.unlink()
    if no_pile is not None:
        raise NoPile(f"{no_pile} (run file: {out})")
    return to_jsonable(summary)


def measure_aor_file(path, png=None) -> dict:
    """Re-measure a repose result file from its final snapshot (no simulation)."""
    meta = read_metadata(path)
    if meta.get("kind") != "aor":
        raise ValueError(f"{path}: not an angle-of-repose result (kind = {meta.get('kind')!r})")
    geom = json.loads(read_group(path, "geometry")["json"])
    stored = json.loads(read_group(path, "summary")["json"])
    _, _, snap = read_snapshot(path, -1)
    res = _measure(snap["position"], snap["radius"], geom, meta["fidelity"]["aor"]["pixel_size_m"])
    png = Path(png) if png else Path(path).with_suffix(".remeasured.png")
    plot_repose(res, png, title="re-measured from " + Path(path).name)
    out = dict(stored)
    out.update(angle_of_repose_deg=simulated_angle(res), front_view_deg=res.angle_deg, left_deg=res.left_deg,
               right_deg=res.right_deg, views_sd_deg=res.angle_sd_over_views_deg, png=str(png))
    return to_jsonable(out)
