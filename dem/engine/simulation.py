"""The simulation driver: state arrays, the step loop, events and faults.

Pipeline of one step (all in Numba, many steps per call, see :func:`advance`):

    half kick -> drift -> move walls -> forces (pairs, walls, meshes) -> half kick
    -> list validity check

Python regains control only to rebuild the neighbour list, to insert
particles, to write output, or to report a fault.
"""
from __future__ import annotations

import math
import time as _time

import numba
import numpy as np
from numba import njit

from ..geometry.motion import update_walls
from ..geometry.walls import MESH, TriangleMesh, Wall
from ..materials import InteractionTable, rayleigh_time
from ..particles import ClumpTemplate
from .integrator import (clump_block_flags, finish_and_start, integrate_clumps, max_displacement,
                         members_max_displacement, rotation_matrix, start_step)
from .bonding import BOND_STATE, ParallelBondLaw, bond_forces, touching_pairs
from .batched_pairs import GENERAL, PAIR_PASS_NAMES, batched_mode
from .kernel import (BLOCK_SHIFT, ERR_NAN, ERR_NONE, ERR_OVERLAP, HIST, MAX_OVERLAP_FRACTION, compute_forces, list_owners,
                     pair_history_width)
from .neighbours import (balanced_chunks, build_mesh_candidates, build_pair_list, build_wall_mask,
                         spatial_order)


class SimulationError(RuntimeError):
    """A fault that stopped the run (NaN, exploding overlap, unsafe time step)."""


#: particle-wall contact history is kept in single precision (it is stored for
#: every particle and wall; 1e-7 relative precision is far below the physics)
WALL_HIST_DTYPE = np.float32

#: below this many particles per thread the chunks run on fewer threads
MIN_PARTICLES_PER_THREAD = 4000

#: a user-given time step may be at most this fraction of the Rayleigh time
MAX_DT_FRACTION = 0.5


@njit(cache=True)
def _walls_moved(wall_off, wall_off_build, wall_vel, dt):
    """Largest wall displacement since the list build (plus one step of motion)."""
    m = 0.0
    for w in range(wall_off.shape[0]):
        dx = wall_off[w, 0] - wall_off_build[w, 0]
        dy = wall_off[w, 1] - wall_off_build[w, 1]
        dz = wall_off[w, 2] - wall_off_build[w, 2]
        v = math.sqrt(wall_vel[w, 0] ** 2 + wall_vel[w, 1] ** 2 + wall_vel[w, 2] ** 2)
        m = max(m, math.sqrt(dx * dx + dy * dy + dz * dz) + v * dt)
    return m


@njit(cache=True)
def _move_walls(motion_t, motion_v, motion_n, t, wall_off, wall_vel, wall_ref0, wall_ref):
    update_walls(motion_t, motion_v, motion_n, t, wall_off, wall_vel)
    for w in range(wall_off.shape[0]):
        for c in range(3):
            wall_ref[w, c] = wall_ref0[w, c] + wall_off[w, c]


@njit(cache=True)
def advance(nsteps, step0, dt, gx, gy, gz, drifted,
            pos, vel, omega, radius, mass, inertia, material, clump,
            nl_start, nl_nbr, hist, touch, pos_build, skin,
            wall_kind, wall_geom, wall_mat, wall_off, wall_vel, wall_ref0, wall_ref, wall_hist,
            motion_t, motion_v, motion_n, wall_off_build,
            tri, tri_wall, mc_start, mc_tri, wall_mask,
            body_pos, body_vel, body_angmom, body_quat, body_omega, body_mass, body_inertia,
            member_start, member_idx, member_offset,
            bond_i, bond_j, bond_state, bond_intact, bond_law,
            E, TR, BETA, MU, MUR, GAM, EPA, RMODEL, RDAMP, pair_mode, uniform_material,
            chunks, fbuf, tbuf, wbuf, dirty, force, torque, err):
    """Run up to ``nsteps`` velocity-Verlet steps, two parallel passes each:
    forces (pairs, walls, meshes; then the bonds, if any, serially), then one
    fused pass that finishes this step and starts the next (see
    :func:`finish_and_start`).

    On entry the state is at the end of step ``step0`` (``drifted`` False), or
    already drifted into step ``step0 + 1`` after a list rebuild (``drifted``
    True).  Returns (steps_completed, drifted): ``drifted`` True means the run
    stopped after a drift because the neighbour lists must be rebuilt before
    the next force pass.

    The list is rebuilt when some particle has moved more than skin/2 since the build (or a
    wall more than the rest of the skin).  From the second drift of a call on, that test reads
    a bound instead of every particle's build position: ``bound`` grows each step by
    dt times the largest speed (a particle moves dt |v| per drift), and only when the bound
    crosses the threshold are the true displacements taken (:func:`max_displacement`) and
    the bound reset to them.  The bound is never below the true largest displacement, so the
    lists are rebuilt at exactly the steps at which the per-particle test rebuilds them; each
    step reads no build positions (most steps of a falling gas)."""
    h = 0.5 * dt
    has_clumps = body_pos.shape[0] > 0
    moving = wall_kind.shape[0] > 0    # moving walls and meshes: lists are rebuilt when they move
    if drifted:
        bound = max_displacement(pos, pos_build)
    else:
        disp = start_step(pos, vel, omega, force, torque, mass, inertia, clump, gx, gy, gz, h, dt,
                          pos_build, err, step0)
        bound = disp
        if has_clumps:
            integrate_clumps(body_pos, body_vel, body_angmom, body_quat, body_omega, body_mass, body_inertia,
                             member_start, member_idx, member_offset, pos, vel, omega, force, torque,
                             gx, gy, gz, h, dt, 1, True)
            disp = max(disp, members_max_displacement(pos, pos_build, member_idx))
        _move_walls(motion_t, motion_v, motion_n, (step0 + 1) * dt, wall_off, wall_vel, wall_ref0, wall_ref)
        if err[0] != ERR_NONE:
            return 0, True
        if 2.0 * disp > skin or (moving and disp + _walls_moved(wall_off, wall_off_build, wall_vel, 0.0) > skin):
            return 0, True
    cand_k = np.empty(nl_nbr.shape[0], dtype=np.int32)    # scratch of the force pass
    cand_i = np.empty(nl_nbr.shape[0], dtype=np.int32)
    owner, wall_list = list_owners(nl_start, wall_mask)
    h_mass = h / mass
    h_inertia = h / inertia
    clump_blocks = clump_block_flags(clump, dirty.shape[1])
    for s in range(nsteps):
        step = step0 + s + 1
        compute_forces(pos, vel, omega, radius, mass, inertia, material, nl_start, nl_nbr, hist, touch,
                       wall_kind, wall_geom, wall_mat, wall_off, wall_vel, wall_ref, wall_hist,
                       tri, tri_wall, mc_start, mc_tri, wall_mask, E, TR, BETA, MU, MUR, GAM, EPA, RMODEL,
                       RDAMP, dt, chunks, fbuf, tbuf, wbuf, dirty, cand_k, cand_i, owner, wall_list, err, step,
                       pair_mode, uniform_material)
        if bond_i.shape[0] > 0:
            bond_forces(pos, vel, omega, radius, bond_i, bond_j, bond_state, bond_intact, bond_law, dt,
                        fbuf[0], tbuf[0], dirty[0])
        more = s + 1 < nsteps
        vmax = finish_and_start(fbuf, tbuf, dirty, chunks, force, torque, pos, vel, omega, h_mass, h_inertia,
                                clump, clump_blocks, gx, gy, gz, h, dt, more, err, step)
        if more:   # margins far above the rounding of x += dt v (relative 1e-9, 1e-15 m a step)
            bound += dt * vmax * (1.0 + 1e-9) + 1e-15
        disp = bound
        for t in range(1, wbuf.shape[0]):
            for w in range(wbuf.shape[1]):
                for c in range(6):
                    wbuf[0, w, c] += wbuf[t, w, c]
        if has_clumps:
            # second half kick of this step; if more, the first of the next and its drift
            integrate_clumps(body_pos, body_vel, body_angmom, body_quat, body_omega, body_mass, body_inertia,
                             member_start, member_idx, member_offset, pos, vel, omega, force, torque,
                             gx, gy, gz, h, dt, 2 if more else 1, more)
            if more:
                disp = max(disp, members_max_displacement(pos, pos_build, member_idx))
        if err[0] != ERR_NONE:
            return s + 1, more
        if more:
            _move_walls(motion_t, motion_v, motion_n, (step + 1) * dt, wall_off, wall_vel, wall_ref0, wall_ref)
            if 2.0 * disp > skin or (moving and disp + _walls_moved(wall_off, wall_off_build, wall_vel, 0.0) > skin):
                disp = max_displacement(pos, pos_build)      # members included
                bound = disp
                if 2.0 * disp > skin or (moving and disp + _walls_moved(wall_off, wall_off_build, wall_vel, 0.0)
                                         > skin):
                    return s + 1, True
    return nsteps, False


_PARTICLE_FIELDS = {  # name: (trailing shape, dtype)
    "pos": ((3,), np.float64), "vel": ((3,), np.float64), "omega": ((3,), np.float64),
    "radius": ((), np.float64), "mass": ((), np.float64), "inertia": ((), np.float64),
    "material": ((), np.int64), "clump": ((), np.int64), "id": ((), np.int64),
}
def _no_bonds() -> dict:
    return {"bond_i": np.zeros(0, dtype=np.int64), "bond_j": np.zeros(0, dtype=np.int64),
            "bond_state": np.zeros((0, BOND_STATE)), "bond_intact": np.zeros(0, dtype=np.uint8),
            "bond_law": np.zeros(5)}


_BODY_FIELDS = {
    "body_pos": ((3,), np.float64), "body_vel": ((3,), np.float64), "body_angmom": ((3,), np.float64),
    "body_quat": ((4,), np.float64), "body_omega": ((3,), np.float64), "body_mass": ((), np.float64),
    "body_inertia": ((3,), np.float64),
}


class Simulation:
    """A DEM system: particles, clumps, walls, an interaction table.

    Parameters
    ----------
    table : InteractionTable  — materials and pair properties.
    gravity : (3,) m/s2.
    dt : time step [s]; ``None`` = ``dt_safety`` x the Rayleigh time of the
        smallest particle present at the first run.  A given dt above
        0.5 x that Rayleigh time is refused.
    skin : Verlet skin [m]; default 0.3 x the smallest diameter, at least 0.1 mm.
    threads : Numba threads (default: all); results are reproducible for a
        given (seed, thread count).
    """

    def __init__(self, table: InteractionTable, gravity=(0.0, 0.0, -9.81), dt: float | None = None,
                 dt_safety: float = 0.2, skin: float | None = None, threads: int | None = None):
        if not 0 < dt_safety <= MAX_DT_FRACTION:
            raise ValueError(f"dt_safety = {dt_safety} is outside the allowed range (0, {MAX_DT_FRACTION}]")
        if dt is not None and not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt = {dt!r} must be a positive number of seconds")
        self.table = table
        self.pair = table.arrays()
        self.gravity = np.asarray(gravity, dtype=np.float64)
        self._dt_requested = dt
        self.dt_safety = dt_safety
        self.dt: float | None = dt
        self.skin = skin
        self.threads = int(threads or numba.config.NUMBA_NUM_THREADS)
        self.time = 0.0
        self.step = 0
        self.walls: list[Wall] = []
        self.factories = []
        self.a = {k: np.zeros((0,) + shp, dtype=dt_) for k, (shp, dt_) in _PARTICLE_FIELDS.items()}
        self.a.update({k: np.zeros((0,) + shp, dtype=dt_) for k, (shp, dt_) in _BODY_FIELDS.items()})
        self.a["member_start"] = np.zeros(1, dtype=np.int64)
        self.a["member_idx"] = np.zeros(0, dtype=np.int64)
        self.a["member_offset"] = np.zeros((0, 3))
        self.a.update(_no_bonds())
        self.force = np.zeros((0, 3))
        self.torque = np.zeros((0, 3))
        self._lists_valid = False
        self._forces_valid = False
        self._wall_hist = np.zeros((0, 0, HIST), dtype=WALL_HIST_DTYPE)
        self.wall_force = np.zeros((0, 6))
        self.rebuilds = 0
        self.compute_seconds = 0.0
        self._drifted = False      # True between a drift and the rebuild it asked for
        self._next_id = 0
        self.sort_every = 1        # reorder particles in space every k-th list build (0 = never)
        self.sort_order = "rows"   # how: see dem.engine.neighbours.spatial_order
        self.pair_pass = "auto"    # "general": never the batched (Hertz–Mindlin or JKR) pair pass

    # ------------------------------------------------------------------ set-up
    @property
    def n(self) -> int:
        return self.a["pos"].shape[0]

    @property
    def n_clumps(self) -> int:
        return self.a["body_pos"].shape[0]

    def _material(self, material) -> int:
        return material if isinstance(material, (int, np.integer)) else self.table.index(material)

    def add_wall(self, wall: Wall) -> int:
        """Add a wall; returns its index (the column of its force record)."""
        w = self.table.index(wall.material)
        eepa = [m.name for k, m in enumerate(self.table.materials) if self.pair["eepa"][w, k, 0] > 0.0]
        if eepa:
            raise ValueError(f"wall material {wall.material!r}: its pairs with {', '.join(eepa)} use "
                             f"normal_model 'eepa', which the engine runs for particle-particle pairs only "
                             f"(walls: hertz, with JKR through surface_energy)")
        wall.geometry()  # validates
        self.walls.append(wall)
        self._wall_arrays = None
        self._lists_valid = False
        old = self._wall_hist
        self._wall_hist = np.zeros((self.n, len(self.walls), HIST), dtype=WALL_HIST_DTYPE)
        self._wall_hist[:, : old.shape[1]] = old[: self.n]
        return len(self.walls) - 1

    def add_walls(self, walls) -> list[int]:
        return [self.add_wall(w) for w in walls]

    def _append(self, fields: dict):
        n_new = fields["pos"].shape[0]
        for k in _PARTICLE_FIELDS:
            self.a[k] = np.ascontiguousarray(np.concatenate([self.a[k], fields[k]]))
        self.force = np.concatenate([self.force, np.zeros((n_new, 3))])
        self.torque = np.concatenate([self.torque, np.zeros((n_new, 3))])
        self._wall_hist = np.concatenate([self._wall_hist, np.zeros((n_new, len(self.walls), HIST), dtype=WALL_HIST_DTYPE)])
        self._lists_valid = False
        self._check_dt()

    def _new_ids(self, k: int) -> np.ndarray:
        first = self._next_id
        self._next_id += k
        return np.arange(first, first + k, dtype=np.int64)

    def add_spheres(self, positions, radii, material, velocities=None, angular_velocities=None) -> np.ndarray:
        """Add free spheres; returns their indices."""
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        k = pos.shape[0]
        rad = np.broadcast_to(np.asarray(radii, dtype=np.float64), (k,)).copy()
        if np.any(~(rad > 0)):
            raise ValueError("radius must be > 0 for every sphere")
        mat = self._material(material)
        rho = self.pair["density"][mat]
        mass = rho * 4.0 / 3.0 * np.pi * rad ** 3
        first = self.n
        self._append({
            "pos": pos, "vel": _vec(velocities, k), "omega": _vec(angular_velocities, k), "radius": rad,
            "mass": mass, "inertia": 0.4 * mass * rad ** 2, "material": np.full(k, mat, dtype=np.int64),
            "clump": np.full(k, -1, dtype=np.int64), "id": self._new_ids(k)})
        return np.arange(first, first + k)

    def add_clumps(self, template: ClumpTemplate, positions, material, orientations=None, scales=None,
                   velocities=None, angular_velocities=None) -> np.ndarray:
        """Add rigid clumps of ``template`` centred (centre of mass) at ``positions``.

        ``orientations`` are unit quaternions (w, x, y, z) of the template frame;
        ``scales`` multiply the template's size per clump.  Returns clump indices."""
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        k = pos.shape[0]
        quats = np.tile([1.0, 0, 0, 0], (k, 1)) if orientations is None else np.asarray(orientations, float).reshape(k, 4)
        scales = np.ones(k) if scales is None else np.broadcast_to(np.asarray(scales, float), (k,))
        vel = _vec(velocities, k)
        ang = _vec(angular_velocities, k)
        mat = self._material(material)
        rho = self.pair["density"][mat]
        props = template.mass_properties()
        evals, evecs = np.linalg.eigh(props.inertia_per_density)
        if np.linalg.det(evecs) < 0:
            evecs[:, 0] *= -1
        body_offsets = (template.offsets - props.centre) @ evecs      # in the principal frame
        q_principal = _quat_from_matrix(evecs)
        m_members = template.radii.size
        first_body = self.n_clumps
        R = np.empty((3, 3))
        new = {f: [] for f in _PARTICLE_FIELDS}
        bodies = {f: [] for f in _BODY_FIELDS}
        offsets, idx = [], []
        starts = list(self.a["member_start"])
        base = self.n
        for c in range(k):
            s = scales[c]
            mass = rho * props.volume * s ** 3
            inertia_b = rho * evals * s ** 5
            q = _quat_mul(_normalise(quats[c]), q_principal)
            rotation_matrix(q, R)
            members = pos[c] + (body_offsets * s) @ R.T
            I_world = R @ np.diag(inertia_b) @ R.T
            bodies["body_pos"].append(pos[c]); bodies["body_vel"].append(vel[c])
            bodies["body_angmom"].append(I_world @ ang[c]); bodies["body_quat"].append(q)
            bodies["body_omega"].append(ang[c]); bodies["body_mass"].append(mass)
            bodies["body_inertia"].append(inertia_b)
            r_mem = template.radii * s
            new["pos"].append(members)
            new["vel"].append(vel[c] + np.cross(ang[c], members - pos[c]))
            new["omega"].append(np.tile(ang[c], (m_members, 1)))
            new["radius"].append(r_mem)
            new["mass"].append(np.full(m_members, mass))
            new["inertia"].append(np.full(m_members, inertia_b.min()))
            new["material"].append(np.full(m_members, mat, dtype=np.int64))
            new["clump"].append(np.full(m_members, first_body + c, dtype=np.int64))
            new["id"].append(self._new_ids(m_members))
            offsets.append(body_offsets * s)
            idx.append(base + c * m_members + np.arange(m_members))
            starts.append(starts[-1] + m_members)
        for f in _BODY_FIELDS:
            self.a[f] = np.ascontiguousarray(np.concatenate([self.a[f], np.array(bodies[f]).reshape((k,) + _BODY_FIELDS[f][0])]))
        self.a["member_start"] = np.array(starts, dtype=np.int64)
        self.a["member_idx"] = np.concatenate([self.a["member_idx"], np.concatenate(idx)]).astype(np.int64)
        self.a["member_offset"] = np.ascontiguousarray(np.concatenate([self.a["member_offset"], np.concatenate(offsets)]))
        self._append({f: np.concatenate(v) for f, v in new.items()})
        return np.arange(first_body, first_body + k)

    def form_bonds(self, law: ParallelBondLaw, gap: float = 0.0) -> int:
        """Bond every pair of particles that touch now (surface distance <= ``gap`` [m]) with a
        parallel bond of ``law`` (:mod:`dem.engine.bonding`); pairs already bonded and members of
        one clump are skipped.  Returns the number of bonds formed."""
        if not isinstance(law, ParallelBondLaw):
            raise ValueError(f"law = {law!r}: expected a ParallelBondLaw")
        if not (math.isfinite(gap) and gap >= 0.0):
            raise ValueError(f"gap = {gap!r} is outside the allowed range [0, inf) m")
        a = self.a
        if a["bond_i"].size and not np.array_equal(a["bond_law"], law.as_array()):
            raise ValueError("bonds of another law exist already; one bond law per simulation")
        if self.n < 2:
            return 0
        if gap > self._default_skin():
            raise ValueError(f"gap = {gap:g} m is larger than the neighbour-list skin {self.skin:g} m")
        if not self._lists_valid:
            self._rebuild()
        bi, bj = touching_pairs(a["pos"], a["radius"], self._nl[0], self._nl[1], float(gap))
        if a["bond_i"].size:
            known = set(zip(np.minimum(a["bond_i"], a["bond_j"]).tolist(), np.maximum(a["bond_i"], a["bond_j"]).tolist()))
            keep = np.array([(min(x, y), max(x, y)) not in known for x, y in zip(bi.tolist(), bj.tolist())], dtype=bool)
            bi, bj = bi[keep], bj[keep]
        a["bond_i"] = np.ascontiguousarray(np.concatenate([a["bond_i"], bi]))
        a["bond_j"] = np.ascontiguousarray(np.concatenate([a["bond_j"], bj]))
        a["bond_state"] = np.ascontiguousarray(np.concatenate([a["bond_state"], np.zeros((bi.size, BOND_STATE))]))
        a["bond_intact"] = np.ascontiguousarray(np.concatenate([a["bond_intact"], np.ones(bi.size, dtype=np.uint8)]))
        a["bond_law"] = law.as_array()
        return int(bi.size)

    def remove_particles(self, select) -> int:
        """Delete the selected spheres (``select``: (n,) bool or indices); a clump goes as a whole
        when any of its members is selected, a bond when either end goes.  The contact history of
        the pairs that remain is kept (it moves with the pair at the next list build), so a
        settled, cohesive bed can be struck off without being shaken.  Returns the number of
        spheres removed."""
        a, n = self.a, self.n
        sel = np.zeros(n, dtype=bool)
        idx = np.asarray(select)
        if idx.dtype == bool:
            if idx.shape != (n,):
                raise ValueError(f"select: a bool mask must have shape ({n},), got {idx.shape}")
            sel |= idx
        else:
            idx = idx.astype(np.int64).ravel()
            if idx.size and (idx.min() < 0 or idx.max() >= n):
                raise ValueError(f"select: sphere indices must lie in [0, {n - 1}]")
            sel[idx] = True
        gone_body = np.zeros(self.n_clumps, dtype=bool)
        gone_body[np.unique(a["clump"][sel & (a["clump"] >= 0)])] = True
        if gone_body.any():
            sel |= (a["clump"] >= 0) & gone_body[np.maximum(a["clump"], 0)]
        if not sel.any():
            return 0
        keep = np.nonzero(~sel)[0]
        new_of_old = np.full(n, -1, dtype=np.int64)
        new_of_old[keep] = np.arange(keep.size)
        body_keep = np.nonzero(~gone_body)[0]
        new_body = np.full(self.n_clumps, -1, dtype=np.int64)
        new_body[body_keep] = np.arange(body_keep.size)
        starts, members, offsets = [0], [], []
        for b in body_keep:
            s0, s1 = a["member_start"][b], a["member_start"][b + 1]
            members.append(new_of_old[a["member_idx"][s0:s1]])
            offsets.append(a["member_offset"][s0:s1])
            starts.append(starts[-1] + s1 - s0)
        for k in _PARTICLE_FIELDS:
            a[k] = np.ascontiguousarray(a[k][keep])
        free = a["clump"] < 0
        if self.n_clumps:
            a["clump"] = np.where(free, -1, new_body[np.maximum(a["clump"], 0)])
        for k in _BODY_FIELDS:
            a[k] = np.ascontiguousarray(a[k][body_keep])
        a["member_start"] = np.array(starts, dtype=np.int64)
        a["member_idx"] = np.concatenate(members).astype(np.int64) if members else np.zeros(0, dtype=np.int64)
        a["member_offset"] = np.ascontiguousarray(np.concatenate(offsets)) if offsets else np.zeros((0, 3))
        if a["bond_i"].size:
            bk = (new_of_old[a["bond_i"]] >= 0) & (new_of_old[a["bond_j"]] >= 0)
            a["bond_i"], a["bond_j"] = new_of_old[a["bond_i"][bk]], new_of_old[a["bond_j"][bk]]
            a["bond_state"] = np.ascontiguousarray(a["bond_state"][bk])
            a["bond_intact"] = np.ascontiguousarray(a["bond_intact"][bk])
        self.force = np.ascontiguousarray(self.force[keep])
        self.torque = np.ascontiguousarray(self.torque[keep])
        self._wall_hist = np.ascontiguousarray(self._wall_hist[keep])
        self._fbuf = None
        self._lists_valid = False
        self._drifted = False
        # the kept forces stay valid: they lack nothing but the removed particles' pushes for one
        # half kick (recomputing them now would mix the half-step velocities' damping in)
        if self.n and getattr(self, "_nl", None) is not None:
            self._old_index = keep   # new i was old i = keep[i]: the rebuild carries its history
            self._rebuild()
        return int(sel.sum())

    @property
    def n_bonds(self) -> int:
        """Intact bonds."""
        return int(self.a["bond_intact"].sum())

    def add_factory(self, factory):
        """Register a particle factory; it inserts particles during :meth:`run`."""
        self.factories.append(factory)

    # -------------------------------------------------------------- time step
    def rayleigh_time(self, radius: float | None = None, material: int | None = None) -> float:
        """Shortest Rayleigh time over the particles present: per material, that of its smallest
        particle (materials may differ in stiffness and density, so the smallest particle is
        not always the critical one); or that of a given radius/material.

        With EEPA pairs in the table the time is shortened by sqrt(1 - lambda_p,max):
        the un/reloading branch is 1 / (1 - lambda_p) times stiffer than Hertz."""
        ep = self.pair["eepa"]
        lam = float(ep[..., 1][ep[..., 0] > 0.0].max(initial=0.0))
        if radius is not None:
            return rayleigh_time(radius, self.table.materials[material]) * math.sqrt(1.0 - lam)
        if self.n == 0:
            return math.inf
        mats = self.a["material"]
        t_r = math.inf
        for m in np.unique(mats):
            r_min = float(self.a["radius"][mats == m].min())
            t_r = min(t_r, rayleigh_time(r_min, self.table.materials[int(m)]))
        return t_r * math.sqrt(1.0 - lam)

    def _check_dt(self, radius=None, material=None):
        t_r = self.rayleigh_time(radius, material)
        if self._dt_requested is None:
            if self.dt is None or self.dt > self.dt_safety * t_r * (1 + 1e-12):
                if self.step > 0 and self.dt is not None:
                    raise SimulationError(
                        f"a particle of radius {radius or self.a['radius'].min():.3g} m needs dt <= "
                        f"{self.dt_safety * t_r:.3g} s, smaller than the running dt = {self.dt:.3g} s")
                self.dt = self.dt_safety * t_r if math.isfinite(t_r) else None
        elif self._dt_requested > MAX_DT_FRACTION * t_r:
            raise SimulationError(
                f"time step dt = {self._dt_requested:.3g} s is unsafe: the allowed range is (0, "
                f"{MAX_DT_FRACTION * t_r:.3g}] s ({MAX_DT_FRACTION} x the Rayleigh time {t_r:.3g} s of the "
                f"smallest particle)")

    # ------------------------------------------------------------ kernel data
    def _build_wall_arrays(self):
        W = len(self.walls)
        kinds = np.array([w.kind for w in self.walls], dtype=np.int64)
        geom = np.zeros((W, 6))
        ref0 = np.zeros((W, 3))
        tris, tri_wall = [np.zeros((0, 3, 3))], [np.zeros(0, dtype=np.int64)]
        kmax = max([w.motion.times.size for w in self.walls] + [1])
        mt = np.zeros((W, kmax))
        mv = np.zeros((W, kmax, 3))
        mn = np.zeros(W, dtype=np.int64)
        for k, w in enumerate(self.walls):
            g = w.geometry()
            geom[k, : min(6, g.size)] = g[:6]
            ref0[k] = w.reference_point()
            if isinstance(w, TriangleMesh):
                tris.append(w.triangles)
                tri_wall.append(np.full(len(w.triangles), k, dtype=np.int64))
                ref0[k] = w.triangles.reshape(-1, 3).mean(0)
            n_k = w.motion.times.size
            mt[k, :n_k], mv[k, :n_k], mn[k] = w.motion.times, w.motion.velocities, n_k
        self._wall_arrays = {
            "wall_kind": kinds, "wall_geom": geom,
            "wall_mat": np.array([self.table.index(w.material) for w in self.walls], dtype=np.int64),
            "wall_off": np.zeros((W, 3)), "wall_vel": np.zeros((W, 3)), "wall_ref0": ref0,
            "wall_ref": ref0.copy(), "motion_t": mt, "motion_v": mv, "motion_n": mn,
            "wall_off_build": np.zeros((W, 3)),
            "tri": np.ascontiguousarray(np.concatenate(tris)), "tri_wall": np.concatenate(tri_wall),
        }
        update_walls(mt, mv, mn, self.time, self._wall_arrays["wall_off"], self._wall_arrays["wall_vel"])
        self._wall_arrays["wall_ref"][:] = ref0 + self._wall_arrays["wall_off"]

    def _default_skin(self) -> float:
        if self.skin is None:
            dmin = 2 * float(self.a["radius"].min()) if self.n else 1e-3
            self.skin = max(0.3 * dmin, 1e-4)
        return self.skin

    def _rebuild(self):
        if getattr(self, "_wall_arrays", None) is None:
            self._build_wall_arrays()
        skin = self._default_skin()
        old = getattr(self, "_nl", None)
        n_old = 0 if old is None else old[0].size - 1
        if old is None:
            old = (np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int32), np.zeros((0, HIST)),
                   np.zeros(0, dtype=np.uint8))
        p = self.pair
        # old_index[i]: particle i's row in the old list (-1: not in it); rows move on a removal
        old_index = np.arange(self.n, dtype=np.int64)
        moved = getattr(self, "_old_index", None)
        if moved is not None:                   # set by remove_particles just before
            old_index = moved.astype(np.int64)
            self._old_index = None
        old_index[old_index >= n_old] = -1
        if self.sort_every and self.rebuilds % self.sort_every == 0 and self.n > 1:
            order = spatial_order(self.a["pos"], 2.0 * float(self.a["radius"].max()) + skin, self.sort_order)
            self._permute(order)
            old_index = old_index[order]
        self._nl = build_pair_list(self.a["pos"], self.a["radius"], self.a["clump"], skin, *old, old_index,
                                   pair_history_width(p["gamma"], p["eepa"], p["law"]))
        wa = self._wall_arrays
        wa["wall_off_build"][:] = wa["wall_off"]
        tri_off = wa["wall_off"][wa["tri_wall"]] if wa["tri"].shape[0] else np.zeros((0, 3))
        self._mc = build_mesh_candidates(self.a["pos"], self.a["radius"], skin, wa["tri"],
                                         np.ascontiguousarray(tri_off))
        self._wall_mask = build_wall_mask(self.a["pos"], self.a["radius"], skin, wa["wall_kind"], wa["wall_geom"],
                                          wa["wall_off"], self._wall_hist)
        self._pos_build = self.a["pos"].copy()
        self._chunks = balanced_chunks(self._nl[0], self.threads)
        self._clear_buffers()
        self._lists_valid = True
        self.rebuilds += 1

    def _permute(self, order: np.ndarray):
        """Reorder every per-particle array by ``order`` (new i = old order[i])."""
        if np.array_equal(order, np.arange(order.size)):
            return
        for k in _PARTICLE_FIELDS:
            self.a[k] = np.ascontiguousarray(self.a[k][order])
        self.force = np.ascontiguousarray(self.force[order])
        self.torque = np.ascontiguousarray(self.torque[order])
        self._wall_hist = np.ascontiguousarray(self._wall_hist[order])
        inverse = np.empty_like(order)
        inverse[order] = np.arange(order.size)
        if self.a["member_idx"].size:
            self.a["member_idx"] = inverse[self.a["member_idx"]]
        if self.a["bond_i"].size:
            self.a["bond_i"] = inverse[self.a["bond_i"]]
            self.a["bond_j"] = inverse[self.a["bond_j"]]
        self._fbuf = None

    def _buffers(self):
        """Per-thread force buffers (zero, with no block flagged: see dem.engine.kernel) and the
        summed force/torque arrays ``self.force`` / ``self.torque``."""
        T, n, W = self.threads, self.n, len(self.walls)
        fb = getattr(self, "_fbuf", None)
        if fb is None or fb.shape[:2] != (T, n) or self._wbuf.shape[1] != W:
            self._fbuf = np.zeros((T, n, 3))
            self._tbuf = np.zeros((T, n, 3))
            self._wbuf = np.zeros((T, W, 6))
            self._dirty = np.zeros((T, (n >> BLOCK_SHIFT) + 1), dtype=np.uint8)
            if W and self.wall_force.shape[0] == W:
                self._wbuf[0] = self.wall_force
        if self.force.shape != (n, 3):
            self.force, self.torque = np.zeros((n, 3)), np.zeros((n, 3))
        return self._fbuf, self._tbuf, self._wbuf

    def _clear_buffers(self):
        """Zero the per-thread buffers and their block flags (the chunks are about to change)."""
        if getattr(self, "_fbuf", None) is not None:
            self._fbuf[:] = 0.0
            self._tbuf[:] = 0.0
            self._dirty[:] = 0

    def _kernel_args(self):
        a, wa, p = self.a, self._wall_arrays, self.pair
        return (a["pos"], a["vel"], a["omega"], a["radius"], a["mass"], a["inertia"], a["material"], a["clump"],
                self._nl[0], self._nl[1], self._nl[2], self._nl[3], self._pos_build, self.skin,
                wa["wall_kind"], wa["wall_geom"], wa["wall_mat"], wa["wall_off"], wa["wall_vel"], wa["wall_ref0"],
                wa["wall_ref"], self._wall_hist, wa["motion_t"], wa["motion_v"], wa["motion_n"],
                wa["wall_off_build"], wa["tri"], wa["tri_wall"], self._mc[0], self._mc[1], self._wall_mask,
                a["body_pos"], a["body_vel"], a["body_angmom"], a["body_quat"], a["body_omega"], a["body_mass"],
                a["body_inertia"], a["member_start"], a["member_idx"], a["member_offset"],
                a["bond_i"], a["bond_j"], a["bond_state"], a["bond_intact"], a["bond_law"],
                p["E_star"], p["tangential_ratio"], p["beta"], p["mu"], p["mu_roll"], p["gamma"], p["eepa"],
                p["law"], p["roll_damp"], *self._pair_pass_args())

    def _pair_pass_args(self):
        """(pair_mode, uniform_material) for the force pass: the batched pass of
        :mod:`dem.engine.batched_pairs` that the pair laws allow (``batched_mode``) where
        ``pair_pass`` is "auto" ("general": always the contact-by-contact path, GENERAL), and
        the one material of all particles (-1 if they differ)."""
        if self.pair_pass not in ("auto", "general"):
            raise ValueError(f"pair_pass = {self.pair_pass!r} must be 'auto' or 'general'")
        p = self.pair
        mode = batched_mode(p["gamma"], p["eepa"], p["law"]) if self.pair_pass == "auto" else GENERAL
        m = self.a["material"]
        uniform = int(m[0]) if m.size and bool(np.all(m == m[0])) else -1
        return mode, uniform

    def engine_info(self) -> dict:
        """What a result file records of the engine that computed it, beside the versions that
        :func:`dem.io.library_versions` records: the pair pass in use (``general``, ``batched``
        or ``batched-jkr``) and the thread count."""
        return {"pair_pass": PAIR_PASS_NAMES[self._pair_pass_args()[0]], "threads": int(self.threads)}

    def _wide_enough(self, hist):
        """A copy of the pair history with at least the columns this simulation's laws need."""
        p = self.pair
        need = pair_history_width(p["gamma"], p["eepa"], p["law"])
        if hist.shape[1] >= need:
            return hist.copy()
        wide = np.zeros((hist.shape[0], need))
        wide[:, : hist.shape[1]] = hist
        return wide

    def _initial_forces(self):
        """Forces at the current state without advancing the contact history."""
        fb, tb, wb = self._buffers()
        a, wa, p = self.a, self._wall_arrays, self.pair
        err = np.zeros(4, dtype=np.int64)
        compute_forces(a["pos"], a["vel"], a["omega"], a["radius"], a["mass"], a["inertia"], a["material"],
                       self._nl[0], self._nl[1], self._nl[2], self._nl[3], wa["wall_kind"], wa["wall_geom"], wa["wall_mat"],
                       wa["wall_off"], wa["wall_vel"], wa["wall_ref"], self._wall_hist, wa["tri"], wa["tri_wall"],
                       self._mc[0], self._mc[1], self._wall_mask, p["E_star"], p["tangential_ratio"], p["beta"], p["mu"], p["mu_roll"],
                       p["gamma"], p["eepa"], p["law"], p["roll_damp"], 0.0, self._chunks, fb, tb, wb,
                       self._dirty, np.empty(self._nl[1].size, dtype=np.int32),
                       np.empty(self._nl[1].size, dtype=np.int32), *list_owners(self._nl[0], self._wall_mask), err,
                       self.step, *self._pair_pass_args())
        if a["bond_i"].size:
            bond_forces(a["pos"], a["vel"], a["omega"], a["radius"], a["bond_i"], a["bond_j"], a["bond_state"],
                        a["bond_intact"], a["bond_law"], 0.0, fb[0], tb[0], self._dirty[0])
        force, torque = fb[0].copy(), tb[0].copy()
        for t in range(1, fb.shape[0]):
            force += fb[t]
            torque += tb[t]
            wb[0] += wb[t]
        self.force, self.torque = force, torque
        fb[:] = 0.0                  # the invariant of the force pass: buffers zero between steps
        tb[:] = 0.0
        self._raise_fault(err)
        self._sync_forces()
        self._forces_valid = True

    def _sync_forces(self):
        self.wall_force = self._wbuf[0]

    # ----------------------------------------------------------------- faults
    def _raise_fault(self, err):
        code = int(err[0])
        if code == ERR_NONE:
            return
        step, i, j = int(err[1]), int(err[2]), int(err[3])
        t = step * (self.dt or 0.0)
        if code == ERR_NAN:
            raise SimulationError(f"step {step} (t = {t:.6g} s): particle {i} has a non-finite position (NaN); "
                                  f"the time step is likely too large or a force diverged")
        if code == ERR_OVERLAP:
            other = f"wall {-1 - j}" if j < 0 else f"particle {j}"
            raise SimulationError(f"step {step} (t = {t:.6g} s): exploding overlap between particle {i} and "
                                  f"{other} (more than {MAX_OVERLAP_FRACTION:g} x the smaller radius)")
        raise SimulationError(f"step {step}: fault code {code} at particle {i}")

    def _os_threads(self) -> int:
        """Threads that execute the ``self.threads`` fixed work chunks.

        Results depend only on the chunk count, so small systems (where a
        parallel region costs more than it saves, badly so on a loaded
        machine) run their chunks on fewer OS threads without changing a bit."""
        by_size = max(1, self.n // MIN_PARTICLES_PER_THREAD)
        return max(1, min(self.threads, numba.config.NUMBA_NUM_THREADS, by_size))

    # -------------------------------------------------------------------- run
    def run(self, duration: float | None = None, steps: int | None = None, output_every: int | None = None,
            on_output=None, stop_when=None):
        """Advance by ``steps`` (or ``duration`` seconds).

        ``on_output(sim)`` is called every ``output_every`` steps (and at the end);
        ``stop_when(sim) -> bool`` is evaluated at those times and ends the run
        early when true.  Returns the number of steps taken."""
        if self.n == 0 and not self.factories:
            raise ValueError("nothing to simulate: add particles or a factory first")
        for f in self.factories:
            f.prime(self)
        self._check_dt()
        if self.dt is None:
            raise ValueError("no particles yet: give dt explicitly when starting from an empty domain")
        if steps is None:
            if duration is None:
                raise ValueError("give steps or duration")
            steps = int(round(duration / self.dt))
        if steps < 0:
            raise ValueError(f"steps = {steps} must be >= 0")
        done = 0
        while done < steps:
            if not self._drifted:
                for f in self.factories:
                    f.insert_due(self)
            if not self._lists_valid:
                self._rebuild()
            # re-judged as factories fill the domain: a pour that starts empty must not stay on
            # one OS thread for the whole run (the chunks, and so the results, do not change)
            os_threads = self._os_threads()
            if os_threads != numba.get_num_threads():
                numba.set_num_threads(os_threads)
            if not self._forces_valid:
                self._initial_forces()
            target = steps - done
            if output_every:
                target = min(target, output_every - done % output_every)
            for f in self.factories:
                target = min(target, max(1, f.steps_until_next(self)))
            err = np.zeros(4, dtype=np.int64)
            fb, tb, wb = self._buffers()
            t0 = _time.perf_counter()
            k, self._drifted = advance(target, self.step, self.dt, self.gravity[0], self.gravity[1],
                                       self.gravity[2], self._drifted, *self._kernel_args(),
                                       self._chunks, fb, tb, wb, self._dirty, self.force, self.torque, err)
            self.compute_seconds += _time.perf_counter() - t0
            self.step += k
            done += k
            self.time = self.step * self.dt
            self._sync_forces()
            self._raise_fault(err)
            if self._drifted:
                self._lists_valid = False
                continue
            if (output_every and done % output_every == 0) or done == steps:
                if on_output is not None:
                    on_output(self)
                if stop_when is not None and stop_when(self):
                    break
        return done

    # ------------------------------------------------------------ diagnostics
    def kinetic_energy(self) -> float:
        """Translational + rotational kinetic energy [J] of spheres and clumps."""
        a = self.a
        free = a["clump"] < 0
        ke = 0.5 * np.sum(a["mass"][free] * np.sum(a["vel"][free] ** 2, axis=1))
        ke += 0.5 * np.sum(a["inertia"][free] * np.sum(a["omega"][free] ** 2, axis=1))
        if self.n_clumps:
            ke += 0.5 * np.sum(a["body_mass"] * np.sum(a["body_vel"] ** 2, axis=1))
            ke += 0.5 * np.sum(np.sum(a["body_angmom"] * a["body_omega"], axis=1))
        return float(ke)

    def centre_of_mass_height(self) -> float:
        a = self.a
        free = a["clump"] < 0
        m = np.r_[a["mass"][free], a["body_mass"]]
        z = np.r_[a["pos"][free, 2], a["body_pos"][:, 2]]
        return float(np.sum(m * z) / np.sum(m)) if m.size else math.nan

    def coordination(self) -> np.ndarray:
        """Number of touching partners (particles and walls) per particle."""
        if not self._lists_valid and getattr(self, "_nl", None) is None:
            return np.zeros(self.n, dtype=np.int64)
        start, nbr, hist, touch = self._nl
        touching = touch != 0
        counts = np.zeros(self.n, dtype=np.int64)
        owner = np.repeat(np.arange(start.size - 1), np.diff(start))
        np.add.at(counts, owner[touching], 1)
        np.add.at(counts, nbr[touching], 1)
        counts[: self._wall_hist.shape[0]] += (self._wall_hist[:, :, 7] != 0.0).sum(axis=1)
        return counts

    def snapshot(self) -> dict[str, np.ndarray]:
        """Per-particle arrays for output (SI units)."""
        a = self.a
        return {"id": a["id"].copy(), "position": a["pos"].copy(), "radius": a["radius"].copy(), "velocity": a["vel"].copy(),
                "angular_velocity": a["omega"].copy(), "material": a["material"].copy(),
                "clump_id": a["clump"].copy(), "coordination": self.coordination()}

    # ------------------------------------------------------- checkpointing
    def checkpoint_state(self) -> tuple[dict, dict]:
        """Everything needed to continue bit-identically: arrays and scalars."""
        if getattr(self, "_nl", None) is None:
            self._rebuild()
        state = {k: v for k, v in self.a.items()}
        state.update(force=self.force, torque=self.torque, wall_force=self.wall_force, wall_hist=self._wall_hist,
                     nl_start=self._nl[0], nl_nbr=self._nl[1], nl_hist=self._nl[2], nl_touch=self._nl[3], pos_build=self._pos_build,
                     mc_start=self._mc[0], mc_tri=self._mc[1], wall_mask=self._wall_mask, chunks=self._chunks,
                     wall_off_build=self._wall_arrays["wall_off_build"])
        scalars = {"next_id": self._next_id, "time": self.time, "step": self.step, "dt": self.dt, "skin": self.skin,
                   "threads": self.threads, "lists_valid": int(self._lists_valid), "rebuilds": self.rebuilds,
                   "drifted": int(self._drifted)}
        for k, f in enumerate(self.factories):
            scalars[f"factory_{k}"] = f.state_json()
        return state, scalars

    def restore_state(self, state: dict, scalars: dict):
        """Load a :meth:`checkpoint_state` into a simulation built the same way."""
        for k in list(self.a):
            if k in state or not k.startswith("bond_"):     # checkpoints from before bonds have none
                self.a[k] = np.ascontiguousarray(state[k])
            else:
                self.a[k] = _no_bonds()[k]
        self.force, self.torque = state["force"].copy(), state["torque"].copy()
        self.wall_force = state["wall_force"].copy()
        self._wall_hist = np.ascontiguousarray(state["wall_hist"])
        self.time, self.step = float(scalars["time"]), int(scalars["step"])
        self.dt, self.skin = float(scalars["dt"]), float(scalars["skin"])
        self.threads = int(scalars["threads"])
        self._build_wall_arrays()
        self._wall_arrays["wall_off_build"][:] = state["wall_off_build"]
        self._nl = (state["nl_start"].copy(), state["nl_nbr"].copy(), self._wide_enough(state["nl_hist"]),
                    state["nl_touch"].copy())
        self._mc = (state["mc_start"].copy(), state["mc_tri"].copy())
        self._wall_mask = state["wall_mask"].copy()
        self._pos_build = state["pos_build"].copy()
        self._chunks = state["chunks"].copy()
        self._lists_valid = bool(scalars["lists_valid"])
        self.rebuilds = int(scalars["rebuilds"])
        self._drifted = bool(scalars.get("drifted", 0))
        self._next_id = int(scalars["next_id"])
        self._fbuf = None
        self._buffers()
        self._forces_valid = True
        for k, f in enumerate(self.factories):
            f.load_state_json(scalars[f"factory_{k}"])


def _vec(v, k):
    if v is None:
        return np.zeros((k, 3))
    return np.broadcast_to(np.asarray(v, dtype=np.float64), (k, 3)).copy()


def _normalise(q):
    q = np.asarray(q, float)
    n = np.linalg.norm(q)
    if not n > 0:
        raise ValueError("orientation quaternion must be non-zero")
    return q / n


def _quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _quat_from_matrix(R):
    """Unit quaternion of a proper rotation matrix (Shepperd's method)."""
    tr = np.trace(R)
    if tr > 0:
        s = 2 * math.sqrt(1 + tr)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        k = int(np.argmax(np.diag(R)))
        if k == 0:
            s = 2 * math.sqrt(1 + R[0, 0] - R[1, 1] - R[2, 2])
            q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
        elif k == 1:
            s = 2 * math.sqrt(1 + R[1, 1] - R[0, 0] - R[2, 2])
            q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
        else:
            s = 2 * math.sqrt(1 + R[2, 2] - R[0, 0] - R[1, 1])
            q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    return _normalise(q)
