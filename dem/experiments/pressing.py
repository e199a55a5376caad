"""The pressed-hole test in a plug-tray cell (Xia et al. 2025, Agronomy 15:971, Section 3,
Table 2, Figures 12-14).

Cell: a truncated square pyramid of four inclined stainless-steel planes and a flat bottom, the
axis vertical through (0, 0), bottom at z = 0.  Default (``standard`` and ``paper``): a 50-cell
tray cell, 47 x 47 mm at the top, 23 x 23 mm at the bottom, 45 mm deep (the paper gives no
numbers; holes reach +-16 mm at 15 mm depth, so the cell must be wider than 40 mm).  ``quick``
uses a 24/14 x 10 mm cell and allows at most 5 mm depth.

Bed, filled the way a tray is filled by hand: substrate (6 : 3 : 1 by mass) is generated at
random, non-overlapping positions inside the cell and the space above it (the planes extend
upwards), 20 % more than the preset's fill height holds; it rains down and settles until the rms
speed sqrt(2 KE / M) is below the preset's rest speed; then it is struck off level at the fill
height (``fill_fraction`` x depth: the spheres and clumps whose centre lies above it are removed;
the contact history of the rest is kept) and settles again.  The templates are inserted side by
side, each factory paced by the one of the largest particle, so that the mix stays 6 : 3 : 1 in
the struck bed (``mass_fraction`` in the bed's info).  Without the strike a
rained bed was a bowl (rain from above the rim slid down the inclined walls; the raining region
is now a vertical prism above the fill height): at ``standard`` it stood 5-10 mm higher at the
walls than at the axis, and the hole measurement read Z_S = 2.6-4.1 mm on the bed before any
pressing (docs/convergence.md).  The bed's info records its flatness (``surface_relief_mm``).  The settled bed is saved as a checkpoint
in ``<cache_dir>/beds/bed_<key>.h5``, ``key`` a hash of the preset, the simulated parameter set
and the seed; every pressing run at that fidelity, parameter set and seed starts from it.

Head: a 100 deg cone (``cone_head_triangles``, base radius ``head_radius_m``) or an STL mesh,
tip ``head_gap_m`` above the undisturbed surface (higher if a particle stands proud of it under
the head), driven down at the set speed (times the
preset's ``press_speedup``) to the set depth below the surface and back to its start; the run
continues until the bed is at rest after the head has left (or ``rest_max_s``).  The vertical
force on the head (``sim.wall_force``) is recorded against the tip depth.

Measurement: :func:`dem.experiments.hole_measure.measure_hole` on the final bed, the undisturbed
surface taken from the bed before pressing (its own slice contour within the hole radius,
:func:`dem.experiments.hole_measure.slab_surface_height`; the head's depth counts from the same
level): 2 mm slice on the XOZ plane, sampling points every 2 mm, Z_S, and Z_E / dZ from the
paper's Table 2 where measured.  The contour is probed with a rolling disc of the bed's median
grain radius (``MEASUREMENT_VERSION``; :func:`dem.experiments.hole_measure.probe_contour`): the
measured holes are 3D scans with a fitted edge, which cannot enter the gaps between grains, and
the coarse-grained bed's gaps are as coarse as its grains (at ``standard`` the raw contour read a
0.6 mm wide gap at the axis 7 mm below its neighbours).  The raw contour's samples are kept
(``contour_sample_depth_mm``).  The head's start and depth still count from the raw contour's
level; the probed level is higher by the few tenths of a millimetre the disc bridges on the
flat surface, and both hole and surface are read with the same probe.

Simulation options (``simulation_options=``, a :class:`dem.experiments.options.SimulationOptions`
or a dict of its fields, e.g. from a candidate effect of the gap diagnosis): the run is built
with :func:`dem.experiments.options.interaction_table` (one material per template: "peat",
"perlite", "vermiculite"; "steel" for the head; "tray" for the cell walls),
:func:`dem.experiments.options.templates` (per-template materials, clumped peat) and
:func:`dem.experiments.options.wall_material`, from the same coarse-grained parameter set as the
default run.  The options that change the bed (materials, tray walls, shape, EEPA contact law)
are part of the bed's cache key; ``bonds`` are formed between the touching particles of the
settled bed just before the head moves (their values are not part of the bed's key).
Options that ask for nothing beyond the parameter set, and ``None``, give the default run.  The
options are recorded in the result's metadata (``spec.simulation_options``) with the interaction
table simulated.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import substrate
from ..engine.simulation import Simulation
from ..factory import Factory
from ..geometry.motion import VelocityProfile
from ..geometry.stl import cone_head_triangles, read_stl
from ..geometry.walls import Plane, TriangleMesh
from ..io import ResultWriter, is_complete, read_checkpoint, read_group, read_metadata, read_snapshot
from .common import (Collector, cache_key, default_cache_dir, load_checkpoint, particle_count,
                     run_stage, save_checkpoint, scaled_parameters, to_jsonable, translational_rms_speed)
from .fidelity import get_fidelity
from .angle_of_repose import _seed
from .hole_measure import (DEFAULT_HEAD_ANGLE_DEG, measure_hole, plot_force_displacement,
                           plot_hole_profiles, slab_surface_height, surface_height, two_way_anova)

__all__ = ["PyramidRegion", "cell_walls", "settled_bed", "run_press", "run_press_grid", "measure_press_file",
           "PRESS_FIELDS", "validate_press_input"]

PRESS_FIELDS = ("sample_x_mm", "sample_depth_mm", "mean_depth_mm", "centre_depth_mm",
                "measured_mean_depth_mm", "deviation_mm", "probe_radius_mm", "contour_sample_depth_mm",
                "measurement_version", "max_force_N", "particles", "wall_time_s", "png")
GRID_DEPTHS_MM = (5.0, 10.0, 15.0)
GRID_SPEEDS_MM_S = (4.0, 6.0, 8.0)
SOLID_FRACTION_GUESS = 0.45     # bulk solid fraction assumed to size the fill (result measured)
OVERFILL = 0.2                  # rain 20 % more than the struck-off height holds
STRIKE_SETTLE_MAX_S = 0.1       # settling after the strike-off, at most
BED_OUTPUT_DT_S = 0.01


@dataclass
class PyramidRegion:
    """Random points inside the (upward-extended) truncated pyramid between z_lo and z_hi, its
    half-width capped at ``max_half_m``: above the height where the cell is that wide the region
    is a vertical prism, so what falls from there lands evenly over the surface instead of on the
    inclined walls (rain from the wider, extended pyramid slid down the walls and heaped the
    substrate there: a bowl 5-10 mm deep at ``standard``)."""

    bottom_half_m: float
    slope: float                 # half-width growth per metre of height
    z_lo: float
    z_hi: float
    max_half_m: float = math.inf

    def sample(self, rng, margin):
        if self.z_hi - self.z_lo <= 2 * margin:
            return None
        z = rng.uniform(self.z_lo + margin, self.z_hi - margin)
        # distance to an inclined face = (half(z) - |x|) cos(alpha); keep it above margin
        cos_a = 1.0 / math.sqrt(1.0 + self.slope ** 2)
        half = min(self.bottom_half_m + self.slope * z, self.max_half_m) - margin / cos_a
        if z < margin or half <= 0:
            return None
        return np.array([rng.uniform(-half, half), rng.uniform(-half, half), z])


def cell_walls(p) -> list:
    """Bottom plane and the four inclined planes of the cell (normals point inwards)."""
    a, b, D = p.cell_top_m / 2, p.cell_bottom_m / 2, p.cell_depth_m
    walls = [Plane(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), name="cell_bottom")]
    for axis in (0, 1):
        for side in (-1, 1):
            point = [0.0, 0.0, 0.0]
            point[axis] = side * b
            n = [0.0, 0.0, a - b]
            n[axis] = -side * D
            walls.append(Plane(point=tuple(point), normal=tuple(n),
                               name=f"cell_{'xy'[axis]}{'lo' if side < 0 else 'hi'}"))
    return walls


def _pyramid_volume(p, height):
    b = p.cell_bottom_m
    top = b + (p.cell_top_m - b) * height / p.cell_depth_m
    return height / 3.0 * (b * b + top * top + b * top)


def _form_bonds(sim, opts, size_scale) -> int:
    """Parallel bonds between the touching particles of the settled bed (``opts.bonds``)."""
    if opts is None:
        return 0
    from .options import bond_law
    law = bond_law(opts, size_scale)
    return sim.form_bonds(law) if law is not None else 0


def _engine_options(simulation_options, ps):
    """None (default run) or the checked options (:func:`dem.experiments.options.engine_options`)."""
    if simulation_options is None:
        return None
    from .options import engine_options
    return engine_options(simulation_options, ps)


def _new_sim(sim_ps, p, threads, opts=None):
    """The cell with the substrate's table, or with the options' table and tray walls."""
    walls = cell_walls(p)
    if opts is None:
        table = substrate.interaction_table(sim_ps)
    else:
        from .options import interaction_table, wall_material
        table = interaction_table(opts, sim_ps)
        for w in walls:
            w.material = wall_material(w.name)
    sim = Simulation(table, threads=threads)
    sim.add_walls(walls)
    return sim


def _bed_templates(p, opts=None):
    if opts is None:
        return substrate.templates("mass", size_scale=p.size_scale)
    from .options import templates
    return templates(opts, "mass", size_scale=p.size_scale)


def validate_press_input(depth_mm, speed_mm_s, fid):
    """One-line ValueErrors naming the field and its allowed range."""
    p = fid.press
    cell_mm = p.cell_depth_m * 1e3
    lim = p.depth_limit_mm
    if not (isinstance(depth_mm, (int, float)) and math.isfinite(depth_mm) and 0 < depth_mm <= lim):
        raise ValueError(f"depth_mm = {depth_mm!r} is outside the allowed range (0, {lim:g}] mm for fidelity "
                         f"{fid.name} (its cell is {p.cell_top_m * 1e3:g} mm wide, {cell_mm:g} mm deep)")
    if not (isinstance(speed_mm_s, (int, float)) and math.isfinite(speed_mm_s) and 0 < speed_mm_s <= 100):
        raise ValueError(f"speed_mm_s = {speed_mm_s!r} is outside the allowed range (0, 100] mm/s")


MEASUREMENT_VERSION = "probe-median-grain"   # the hole contour probed with the bed's median grain radius


def probe_radius_m(bed_radii) -> float:
    """The measuring probe's radius [m]: the median grain radius of the bed before pressing."""
    return float(np.median(np.asarray(bed_radii, float)))


BED_VERSION = "bed-v4"   # v2: rained from a prism, struck off level; v3: dt from the critical material;
#                          v4: templates paced by the largest, clumps struck by their centre
RESULT_VERSION = f"{BED_VERSION}/{MEASUREMENT_VERSION}"   # what a stored press result depends on
BED_FIELDS = ("size_scale", "cell_top_m", "cell_bottom_m", "cell_depth_m", "fill_fraction", "rest_speed_m_s",
              "settle_max_s")


def bed_key(fid, sim_ps, seed, opts=None) -> str:
    """Cache key of a settled bed: the preset's bed fields, the simulated set, the seed and the
    simulation options that change the bed (not the head or press settings, so e.g. another
    press speed-up reuses the bed).  ``opts = None`` gives the key of the default bed."""
    bed = {k: getattr(fid.press, k) for k in BED_FIELDS}
    if opts is None:
        return cache_key(BED_VERSION, bed, fid.cohesion_scaling, sim_ps.to_dict(), int(seed))
    from .options import bed_options
    return cache_key(BED_VERSION, bed, fid.cohesion_scaling, sim_ps.to_dict(), int(seed),
                     {"simulation_options": bed_options(opts)})


def settled_bed(params="xia2025", fidelity="standard", seed: int = 0, cache_dir=None, threads: int = 1,
                progress=None, should_stop=None, simulation_options=None) -> tuple[Path, dict]:
    """The settled bed for (preset, parameter set, seed, simulation options): build it once, then
    reuse the cached checkpoint.  Returns (checkpoint path, bed info)."""
    fid = get_fidelity(fidelity)
    p = fid.press
    ps, sim_ps = scaled_parameters(params, p.size_scale, fid.cohesion_scaling)
    opts = _engine_options(simulation_options, ps)
    key = bed_key(fid, sim_ps, seed, opts)
    beds = Path(cache_dir or default_cache_dir()) / "beds"
    path = beds / f"bed_{fid.name}_{key}.h5"
    if path.exists():
        _, scalars = read_checkpoint(path)
        return path, json.loads(scalars["extra"])
    t0 = time.perf_counter()
    sim = _new_sim(sim_ps, p, threads, opts)
    strike_h = p.fill_fraction * p.cell_depth_m
    rain_h = (1.0 + OVERFILL) * strike_h
    mass = SOLID_FRACTION_GUESS * _pyramid_volume(p, rain_h) * sim.pair["density"][0]
    slope = (p.cell_top_m - p.cell_bottom_m) / (2 * p.cell_depth_m)
    region = PyramidRegion(p.cell_bottom_m / 2, slope, 0.0, 2.2 * rain_h,
                           max_half_m=p.cell_bottom_m / 2 + slope * strike_h)
    # one factory per template (largest first), so the 6 : 3 : 1 mass ratio holds exactly; the
    # others are paced by the largest (a long flake finds room in the crowded region slowly, and
    # without pacing it rained in last and lay on top, where the strike took 70-90 % of it)
    tpls = _bed_templates(p, opts)
    wsum = sum(t.fraction for t in tpls)
    facs = []
    for k, tpl in enumerate(sorted(tpls, key=lambda t: -t.bounding_radius(1.0))):
        m = mass * tpl.fraction / wsum
        facs.append(Factory([tpl], region, total=m, by="mass", rate_per_s=m / 0.03, interval_s=0.01,
                            seed=_seed(seed, k), paced_by=facs[0] if facs else None))
        sim.add_factory(facs[-1])
    col = Collector()
    partial = beds / f"bed_{fid.name}_{key}.filling.h5"
    stage, extra = ("fill", {})
    if partial.exists():
        stage, extra = load_checkpoint(partial, sim, col)
    for f in facs:
        f.prime(sim)
    sim._check_dt()
    every = max(1, int(round(BED_OUTPUT_DT_S / sim.dt)))
    fall = math.sqrt(2 * 2.2 * rain_h / 9.81)
    if stage == "fill":
        def filling_speed(s):       # never at rest while a factory still has material to insert
            return translational_rms_speed(s) if all(f.done for f in facs) else math.inf
        run_stage(sim, p.settle_max_s - sim.time, every, progress=progress, stage="fill cell", frac0=0.0,
                  frac1=0.8, should_stop=should_stop, rest_speed=p.rest_speed_m_s, speed_fn=filling_speed, rest_after_s=0.04 + fall,
                  rest_checks=3, checkpoint=lambda: save_checkpoint(partial, sim, col, "fill"))
        got = sum(f.inserted_mass for f in facs)
        if got < 0.99 * mass:
            raise RuntimeError(f"bed: only {got / mass:.0%} of the fill mass fitted into the insertion region")
        rained = surface_height(sim.a["pos"], sim.a["radius"], (0.0, 0.0))
        extra = {"rained_surface_z_m": rained, "removed_spheres": sim.remove_particles(_above(sim, strike_h)),
                 "struck_at_s": sim.time}
        save_checkpoint(partial, sim, col, "struck", extra)
    # after the strike-off: settle again (what stood on the removed material relaxes)
    run_stage(sim, STRIKE_SETTLE_MAX_S - (sim.time - extra["struck_at_s"]), every, progress=progress,
              stage="strike off", frac0=0.8, frac1=1.0, should_stop=should_stop,
              rest_speed=p.rest_speed_m_s, speed_fn=translational_rms_speed, rest_after_s=extra["struck_at_s"] + 0.01, rest_checks=3,
              checkpoint=lambda: save_checkpoint(partial, sim, col, "struck", extra))
    pos, rad = sim.a["pos"], sim.a["radius"]
    surf = surface_height(pos, rad, (0.0, 0.0))
    info = {"surface_z_m": surf, "struck_off_at_m": strike_h, "particles": particle_count(sim),
            "spheres": sim.n, "clumps": sim.n_clumps,
            "fill_sim_time_s": sim.time, "fill_wall_time_s": time.perf_counter() - t0, "dt_s": sim.dt,
            "rms_speed_m_s": translational_rms_speed(sim),
            "rms_speed_with_rotation_m_s": math.sqrt(2 * sim.kinetic_energy() / max(1e-30, _total_mass(sim))),
            "inserted": {f.templates[0].name: f.inserted_count for f in facs},
            "inserted_mass_kg": {f.templates[0].name: f.inserted_mass for f in facs},
            "mass_fraction": _mass_fractions(sim, facs),
            "removed_spheres": extra["removed_spheres"], "rained_surface_z_m": extra["rained_surface_z_m"],
            "surface_relief_mm": surface_relief_mm(pos, rad, p, surf),
            "params": ps.name, "fidelity": fid.name, "seed": int(seed)}
    if opts is not None:
        from .options import bed_options
        info["simulation_options"] = bed_options(opts)
    if surf > p.cell_depth_m:
        raise RuntimeError(f"bed: surface {surf * 1e3:.1f} mm is above the cell rim "
                           f"({p.cell_depth_m * 1e3:g} mm); lower fill_fraction")
    save_checkpoint(path, sim, Collector(), "bed", info)
    if partial.exists():
        partial.unlink()
    return path, info


def _above(sim, z):
    """What a level strike at height z scrapes off: the free spheres whose centre lies above z
    and the clumps whose centre of mass does (all their members).  Judging a clump by its
    centre, as a sphere, keeps the strike blind to particle size: by "any member above" a 13 mm
    flake was taken whenever its tip reached the line."""
    a = sim.a
    above = a["pos"][:, 2] > z
    member = a["clump"] >= 0
    if member.any():
        above[member] = a["body_pos"][a["clump"][member], 2] > z
    return above


def _mass_fractions(sim, facs) -> dict:
    """Mass fraction of each template in the bed as it is now (after the strike)."""
    present = {f.templates[0].name: f.mass_present(sim) for f in facs}
    total = sum(present.values())
    return {k: v / total for k, v in present.items()} if total > 0 else present


def surface_relief_mm(pos, rad, p, surface_z: float) -> float:
    """Flatness of a bed [mm]: the mean height of its slice contour (8 orientations about the
    axis) in the central third of the cell minus that in the outer band (up to 2 mm from the
    walls); 0 for a level surface, negative for a bowl."""
    a = p.cell_bottom_m / 2 + (p.cell_top_m - p.cell_bottom_m) / (2 * p.cell_depth_m) * surface_z
    centre = slab_surface_height(pos, rad, (0.0, 0.0), a / 3)
    whole = slab_surface_height(pos, rad, (0.0, 0.0), a - 2e-3)
    # the contour is sampled evenly in x, so the outer band's mean follows from the two means
    w_c, w_all = a / 3, a - 2e-3
    outer = (whole * w_all - centre * w_c) / (w_all - w_c)
    return (centre - outer) * 1e3


def _total_mass(sim):
    a = sim.a
    return float(a["mass"][a["clump"] < 0].sum() + a["body_mass"].sum())


def _clear_tip_z(pos, rad, angle_deg, head_radius):
    """Lowest tip height at which the cone (half-angle a) touches no particle: a sphere at
    horizontal distance rho is clear when rho cos a - (z - z_tip) sin a >= r."""
    a = math.radians(angle_deg) / 2
    rho = np.hypot(pos[:, 0], pos[:, 1])
    near = rho < head_radius + rad
    if not near.any():
        return -math.inf
    return float(np.max(pos[near, 2] - (rho[near] * math.cos(a) - rad[near]) / math.sin(a)))


def _head_triangles(p, angle_deg, head_stl, tip_z):
    if head_stl:
        tri = read_stl(head_stl)
        lo = tri.reshape(-1, 3).min(0)
        hi = tri.reshape(-1, 3).max(0)
        shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, tip_z - lo[2]])
        return tri + shift
    return cone_head_triangles(angle_deg, radius_m=p.head_radius_m, n_segments=48) + np.array([0, 0, tip_z])


def run_press(depth_mm: float, speed_mm_s: float, params="xia2025", fidelity="standard", seed: int = 0,
              out="press.h5", progress=None, should_stop=None, checkpoint_dir=None, threads: int = 1,
              cache_dir=None, head_angle_deg: float = DEFAULT_HEAD_ANGLE_DEG, head_stl=None,
              simulation_options=None) -> dict:
    """Press one hole; writes ``out`` (.h5 + .xdmf), a profile PNG and a force PNG.

    ``simulation_options``: see the module docstring (``None``: the default substrate model).
    Returns exactly the fields of :data:`PRESS_FIELDS`; everything else is in the HDF5 file.
    """
    t_wall = time.perf_counter()
    fid = get_fidelity(fidelity)
    validate_press_input(depth_mm, speed_mm_s, fid)
    if not 0 < head_angle_deg < 180:
        raise ValueError(f"head_angle_deg = {head_angle_deg!r} is outside the allowed range (0, 180) deg")
    p = fid.press
    ps, sim_ps = scaled_parameters(params, p.size_scale, fid.cohesion_scaling)
    opts = _engine_options(simulation_options, ps)
    out = Path(out)
    if out.suffix.lower() == ".xdmf":
        raise ValueError(f"out = {out}: must be an .h5 file (the .xdmf sidecar is written beside it)")

    def sub(a, b):
        return (lambda f, s: progress(a + (b - a) * f, s)) if progress else None

    bed_path, bed = settled_bed(ps, fid, seed, cache_dir, threads, sub(0.0, 0.4), should_stop, opts)
    sim = _new_sim(sim_ps, p, threads, opts)
    state, scalars = read_checkpoint(bed_path)
    load_checkpoint(bed_path, sim, Collector())
    sim._check_dt()          # a bed built with too long a time step for its materials is refused
    sim.threads = int(threads)
    t_bed = sim.time
    bed_pos, bed_rad = sim.a["pos"].copy(), sim.a["radius"].copy()
    # the surface the depth is counted from: the one the hole measurement reads (hole_measure)
    hole_r = depth_mm * 1e-3 * math.tan(math.radians(head_angle_deg) / 2)
    surf = slab_surface_height(bed_pos, bed_rad, (0.0, 0.0), hole_r)
    tip0 = max(surf + p.head_gap_m, _clear_tip_z(bed_pos, bed_rad, head_angle_deg, p.head_radius_m) + 1e-4)
    v = speed_mm_s * 1e-3 * p.press_speedup
    travel = tip0 - (surf - depth_mm * 1e-3)
    T = travel / v
    motion = VelocityProfile.steps([(T, (0.0, 0.0, -v)), (T, (0.0, 0.0, v))], start_s=t_bed)
    tri = _head_triangles(p, head_angle_deg, head_stl, tip0)
    if tri.reshape(-1, 3)[:, 2].max() - tip0 < depth_mm * 1e-3:
        raise ValueError(f"depth_mm = {depth_mm:g} is deeper than the head is tall "
                         f"({(tri.reshape(-1, 3)[:, 2].max() - tip0) * 1e3:.1f} mm)")
    head = sim.add_wall(TriangleMesh(triangles=tri, motion=motion, name="head"))
    bonds_formed = _form_bonds(sim, opts, p.size_scale)
    col = Collector()
    ck = Path(checkpoint_dir) / "press_checkpoint.h5" if checkpoint_dir else None
    if ck is not None and ck.exists():
        load_checkpoint(ck, sim, col)
    else:
        col.snapshot(sim, "bed before pressing")
    every = max(1, int(round(2 * T / 400 / sim.dt)))
    at_depth = {"done": any(lbl == "head at depth" for _, _, lbl, _ in col.snapshots)}

    def on_output(s):
        off = s._wall_arrays["wall_off"][head, 2]
        col.row("head", time_s=s.time, offset_m=off, tip_depth_mm=(surf - (tip0 + off)) * 1e3,
                force_N=s.wall_force[head, :3])
        col.row("energy", time_s=s.time, kinetic_energy_J=s.kinetic_energy())
        if not at_depth["done"] and s.time >= t_bed + T:
            col.snapshot(s, "head at depth")
            at_depth["done"] = True

    def checkpoint():
        if ck is not None:
            save_checkpoint(ck, sim, col, "press")

    t_back = t_bed + 2 * T
    if sim.time < t_back:
        run_stage(sim, t_back - sim.time, every, on_output, progress=sub(0.4, 0.9), stage="press",
                  should_stop=should_stop, checkpoint=checkpoint)
    rest_every = max(1, int(round(0.005 / sim.dt)))
    rest = run_stage(sim, max(0.0, t_back + p.rest_max_s - sim.time), rest_every, on_output,
                     progress=sub(0.9, 0.97), stage="rest after pressing", should_stop=should_stop,
                     rest_speed=p.rest_speed_m_s, speed_fn=translational_rms_speed, rest_after_s=t_back + 0.01, rest_checks=2,
                     checkpoint=checkpoint)
    col.snapshot(sim, "final")
    if progress:
        progress(0.97, "measure")
    hole = measure_hole(sim.a["pos"], sim.a["radius"], depth_mm, (0.0, 0.0), speed_mm_s=speed_mm_s,
                        positions_before=bed_pos, radii_before=bed_rad, head_angle_deg=head_angle_deg,
                        probe_radius=probe_radius_m(bed_rad),
                        label=f"{speed_mm_s:g} mm/s (simulated {speed_mm_s * p.press_speedup:g} mm/s)")
    fz = col.column("head", "force_N")[:, 2]
    tipd = col.column("head", "tip_depth_mm")
    out.parent.mkdir(parents=True, exist_ok=True)
    png = out.with_suffix(".png")
    force_png = out.with_name(out.stem + "_force.png")
    plot_hole_profiles([hole], png, title=f"{ps.name}, fidelity {fid.name}: {depth_mm:g} mm at {speed_mm_s:g} mm/s")
    plot_force_displacement(tipd, fz, force_png, label=f"{depth_mm:g} mm, {speed_mm_s:g} mm/s",
                            title="force on the head vs tip depth below the surface")
    summary = {"sample_x_mm": hole.sample_x_mm, "sample_depth_mm": hole.sample_depth_mm,
               "mean_depth_mm": hole.mean_depth_mm, "centre_depth_mm": hole.centre_depth_mm,
               "measured_mean_depth_mm": hole.measured_mean_depth_mm, "deviation_mm": hole.deviation_mm,
               "probe_radius_mm": hole.probe_radius_mm, "contour_sample_depth_mm": hole.contour_sample_depth_mm,
               "measurement_version": MEASUREMENT_VERSION,
               "max_force_N": float(np.max(fz)) if fz.size else None, "particles": particle_count(sim),
               "wall_time_s": time.perf_counter() - t_wall, "png": str(png)}
    details = {"at_rest": bool(rest["at_rest"]), "rms_speed_m_s": rest["rms_speed_m_s"], "bed": bed,
               "bed_checkpoint": str(bed_path), "simulated_speed_mm_s": speed_mm_s * p.press_speedup,
               "stroke_s": 2 * T, "sim_time_s": sim.time - t_bed, "dt_s": sim.dt,
               "compute_s": sim.compute_seconds, "force_png": str(force_png),
               "bonds": {"formed": bonds_formed, "intact_at_end": sim.n_bonds},
               "head": {"kind": "stl" if head_stl else "cone", "stl": str(head_stl) if head_stl else None,
                        "angle_deg": head_angle_deg, "radius_m": p.head_radius_m, "tip_start_z_m": tip0,
                        "gap_m": p.head_gap_m}}
    given = simulation_options
    if given is not None and not isinstance(given, dict):
        given = given.to_dict()
    meta = {"kind": "press", "spec": {"depth_mm": depth_mm, "speed_mm_s": speed_mm_s, "params": ps.to_dict(),
                                      "fidelity": fid.name, "seed": int(seed), "simulation_options": given},
            "seed": int(seed), "threads": int(threads), "fidelity": fid.to_dict(),
            "simulated_params": sim_ps.to_dict(), "interaction_table": sim.table.to_dict(), "engine": sim.engine_info()}
    with ResultWriter(out, meta) as w:
        col.write(w)
        w.set_group("measurement", {"json": json.dumps(to_jsonable(hole.to_dict())),
                                    "mean_depth_mm": hole.mean_depth_mm})
        w.set_group("summary", {"json": json.dumps(to_jsonable(summary)),
                                "details_json": json.dumps(to_jsonable(details))})
    if ck is not None and ck.exists():
        ck.unlink()
    return to_jsonable(summary)


def _labelled(path, label):
    from ..io import list_snapshots
    labels = list(read_group(path, "snapshot_labels")["labels"])
    idx = [i for i, lbl in enumerate(labels) if str(lbl) == label]
    if not idx:
        raise ValueError(f"{path}: no snapshot labelled {label!r}")
    return read_snapshot(path, idx[-1])[2]


def measure_press_file(path, png=None) -> dict:
    """Re-measure a pressing result file from its stored snapshots (no simulation)."""
    meta = read_metadata(path)
    if meta.get("kind") != "press":
        raise ValueError(f"{path}: not a pressing result (kind = {meta.get('kind')!r})")
    spec = meta["spec"]
    details = json.loads(read_group(path, "summary")["details_json"])
    before = _labelled(path, "bed before pressing")
    final = _labelled(path, "final")
    hole = measure_hole(final["position"], final["radius"], spec["depth_mm"], (0.0, 0.0),
                        speed_mm_s=spec["speed_mm_s"], positions_before=before["position"],
                        radii_before=before["radius"], head_angle_deg=details["head"]["angle_deg"],
                        probe_radius=probe_radius_m(before["radius"]))
    png = Path(png) if png else Path(path).with_suffix(".remeasured.png")
    plot_hole_profiles([hole], png, title="re-measured from " + Path(path).name)
    out = json.loads(read_group(path, "summary")["json"])
    out.update(sample_x_mm=hole.sample_x_mm, sample_depth_mm=hole.sample_depth_mm,
               mean_depth_mm=hole.mean_depth_mm, centre_depth_mm=hole.centre_depth_mm,
               measured_mean_depth_mm=hole.measured_mean_depth_mm, deviation_mm=hole.deviation_mm,
               probe_radius_mm=hole.probe_radius_mm, contour_sample_depth_mm=hole.contour_sample_depth_mm,
               measurement_version=MEASUREMENT_VERSION, png=str(png))
    return to_jsonable(out)


def run_press_grid(params="xia2025", fidelity="standard", seed: int = 0, out_dir="press_grid", progress=None,
                   should_stop=None, threads: int = 1, cache_dir=None, depths_mm=GRID_DEPTHS_MM,
                   speeds_mm_s=GRID_SPEEDS_MM_S, checkpoint_dir=None, simulation_options=None) -> dict:
    """The speed x depth grid of the paper's Table 2 (default 3 x 3), one run each from the same
    settled bed, with the two-way ANOVA of speed and depth on Z_S and the profile PNG.
    ``simulation_options`` as for :func:`run_press` (the same options for every run).

    A run whose result file is already complete in ``out_dir`` with the same simulation options
    is not repeated (resume)."""
    fid = get_fidelity(fidelity)
    _engine_options(simulation_options, scaled_parameters(params, fid.press.size_scale,
                                                          fid.cohesion_scaling)[0])
    given = simulation_options
    if given is not None and not isinstance(given, dict):
        given = given.to_dict()
    given = json.loads(json.dumps(to_jsonable(given)))
    depths, speeds = [float(d) for d in depths_mm], [float(v) for v in speeds_mm_s]
    for d in depths:
        for v in speeds:
            validate_press_input(d, v, fid)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results, holes = [], []
    n = len(depths) * len(speeds)
    k = 0
    for d in depths:
        for v in speeds:
            path = out_dir / f"press_d{d:g}_v{v:g}.h5"
            if path.exists() and is_complete(path) and \
                    read_metadata(path)["spec"].get("simulation_options") == given:
                r = json.loads(read_group(path, "summary")["json"])
            else:
                sp = (lambda f, s, k=k: progress((k + f) / n, f"{d:g} mm, {v:g} mm/s: {s}")) if progress else None
                r = run_press(d, v, params, fid, seed, path, sp, should_stop, checkpoint_dir, threads, cache_dir,
                              simulation_options=simulation_options)
            holes.append(json.loads(read_group(path, "measurement")["json"]))
            results.append({"depth_mm": d, "speed_mm_s": v, "h5": str(path), **r})
            k += 1
    anova = two_way_anova(results) if len(depths) > 1 and len(speeds) > 1 else None
    png = out_dir / "press_grid_profiles.png"
    plot_hole_profiles(holes, png, title=f"fidelity {fid.name}: simulated vs measured hole profiles")
    summary = {"results": results, "anova": anova, "png": str(png), "wall_time_s": time.perf_counter() - t0}
    (out_dir / "press_grid.json").write_text(json.dumps(to_jsonable(summary), indent=2))
    return to_jsonable(summary)
