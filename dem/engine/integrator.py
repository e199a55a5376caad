"""Time integration: velocity Verlet for spheres, quaternions for clumps.

Per step (as LIGGGHTS ``nve/sphere``): half kick v += dt/2 (F/m + g),
omega += dt/2 T/I; drift x += dt v; new forces; second half kick.  Rigid clumps
keep their world-frame angular momentum L; during the drift the orientation q
is advanced by the exact rotation of angle |omega| dt about omega, with
omega = R I_body^-1 R^T L re-evaluated after it (Euler's equations enter
through that re-evaluation).  Member spheres are slaved to their clump.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .kernel import BLOCK_SHIFT


@njit(cache=True, inline="always")
def _rotation(q):
    """R(q) for the unit quaternion q = (w, x, y, z), as 9 numbers row by row (no array: the
    clump passes call it per clump and step, and an array is a heap allocation each time)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


@njit(cache=True)
def rotation_matrix(q, R):
    """R(q) for the unit quaternion q = (w, x, y, z), written into the 3 x 3 array R."""
    r = _rotation(q)
    for a in range(3):
        for b in range(3):
            R[a, b] = r[3 * a + b]


@njit(cache=True, inline="always")
def _angular_velocity(r, inertia_body, L, w_out):
    """omega = R diag(1/I) R^T L, with R as :func:`_rotation` returns it."""
    for a in range(3):
        w_out[a] = 0.0
    for k in range(3):
        lb = (r[k] * L[0] + r[3 + k] * L[1] + r[6 + k] * L[2]) / inertia_body[k]
        for a in range(3):
            w_out[a] += r[3 * a + k] * lb


@njit(cache=True, inline="always")
def _slave_members(c, r, body_pos, body_vel, body_omega, member_start, member_idx, member_offset,
                   pos, vel, omega, move):
    for m in range(member_start[c], member_start[c + 1]):
        i = member_idx[m]
        b = member_offset[m]
        rx = r[0] * b[0] + r[1] * b[1] + r[2] * b[2]
        ry = r[3] * b[0] + r[4] * b[1] + r[5] * b[2]
        rz = r[6] * b[0] + r[7] * b[1] + r[8] * b[2]
        if move:
            pos[i, 0] = body_pos[c, 0] + rx
            pos[i, 1] = body_pos[c, 1] + ry
            pos[i, 2] = body_pos[c, 2] + rz
        w = body_omega[c]
        vel[i, 0] = body_vel[c, 0] + w[1] * rz - w[2] * ry
        vel[i, 1] = body_vel[c, 1] + w[2] * rx - w[0] * rz
        vel[i, 2] = body_vel[c, 2] + w[0] * ry - w[1] * rx
        omega[i, 0] = w[0]
        omega[i, 1] = w[1]
        omega[i, 2] = w[2]


@njit(parallel=True, cache=True)
def integrate_clumps(body_pos, body_vel, body_angmom, body_quat, body_omega, body_mass, body_inertia,
                     member_start, member_idx, member_offset, pos, vel, omega, force, torque, gx, gy, gz, h, dt,
                     kicks, drift):
    """``kicks`` (0, 1 or 2) half kicks of every clump with its members' summed force and
    torque (2: the second half kick of a step and the first of the next, which read the same
    forces), then, if ``drift``, the drift: x += dt v, q advanced by the exact rotation of
    angle |omega| dt about omega, omega = R I_body^-1 R^T L re-evaluated.  Members are slaved
    to their clump once, at the end (their velocities between two kicks are never read), in
    one parallel pass instead of one per kick and drift."""
    for c in prange(body_pos.shape[0]):
        if kicks > 0:
            fx = fy = fz = tx = ty = tz = 0.0
            for m in range(member_start[c], member_start[c + 1]):
                i = member_idx[m]
                rx = pos[i, 0] - body_pos[c, 0]
                ry = pos[i, 1] - body_pos[c, 1]
                rz = pos[i, 2] - body_pos[c, 2]
                fx += force[i, 0]
                fy += force[i, 1]
                fz += force[i, 2]
                tx += torque[i, 0] + ry * force[i, 2] - rz * force[i, 1]
                ty += torque[i, 1] + rz * force[i, 0] - rx * force[i, 2]
                tz += torque[i, 2] + rx * force[i, 1] - ry * force[i, 0]
            a = h / body_mass[c]
            for _ in range(kicks):
                body_vel[c, 0] += a * fx + h * gx
                body_vel[c, 1] += a * fy + h * gy
                body_vel[c, 2] += a * fz + h * gz
                body_angmom[c, 0] += h * tx
                body_angmom[c, 1] += h * ty
                body_angmom[c, 2] += h * tz
            _angular_velocity(_rotation(body_quat[c]), body_inertia[c], body_angmom[c], body_omega[c])
        q = body_quat[c]
        if drift:
            for a3 in range(3):
                body_pos[c, a3] += dt * body_vel[c, a3]
            w = body_omega[c]
            wmag = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
            if wmag > 0.0:
                half = 0.5 * wmag * dt
                s = math.sin(half) / wmag
                dw, dx, dy, dz = math.cos(half), s * w[0], s * w[1], s * w[2]
                qw = dw * q[0] - dx * q[1] - dy * q[2] - dz * q[3]
                qx = dw * q[1] + dx * q[0] + dy * q[3] - dz * q[2]
                qy = dw * q[2] - dx * q[3] + dy * q[0] + dz * q[1]
                qz = dw * q[3] + dx * q[2] - dy * q[1] + dz * q[0]
                norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
                q[0] = qw / norm
                q[1] = qx / norm
                q[2] = qy / norm
                q[3] = qz / norm
            r = _rotation(q)
            _angular_velocity(r, body_inertia[c], body_angmom[c], body_omega[c])
        else:
            r = _rotation(q)
        _slave_members(c, r, body_pos, body_vel, body_omega, member_start, member_idx, member_offset,
                       pos, vel, omega, drift)


@njit(cache=True, inline="always")
def _half_kick(i, vel, omega, force, torque, mass, inertia, gx, gy, gz, h):
    """v += h (F/m + g), omega += h T / I for particle i."""
    a = h / mass[i]
    b = h / inertia[i]
    for c in range(3):
        vel[i, c] += a * force[i, c]
        omega[i, c] += b * torque[i, c]
    vel[i, 0] += h * gx
    vel[i, 1] += h * gy
    vel[i, 2] += h * gz


@njit(cache=True, inline="always")
def _half_kick_f(i, vel, omega, fx, fy, fz, tx, ty, tz, a, b, gx, gy, gz, h):
    """:func:`_half_kick` with the force and torque of particle i given as values and
    a = h / m, b = h / I precomputed.  Without a torque the spin is left unwritten (adding
    b * 0 changes nothing), so a free particle's spin stays a clean cache line."""
    vel[i, 0] += a * fx
    vel[i, 1] += a * fy
    vel[i, 2] += a * fz
    if tx != 0.0 or ty != 0.0 or tz != 0.0:
        omega[i, 0] += b * tx
        omega[i, 1] += b * ty
        omega[i, 2] += b * tz
    vel[i, 0] += h * gx
    vel[i, 1] += h * gy
    vel[i, 2] += h * gz


@njit(cache=True, inline="always")
def _flag_non_finite(i, pos, err, step):
    """Record the first non-finite position (particle i, after the drift of step + 1) in err."""
    if not (math.isfinite(pos[i, 0]) and math.isfinite(pos[i, 1]) and math.isfinite(pos[i, 2])):
        if err[0] == 0:
            err[0] = 1
            err[1] = step + 1
            err[2] = i


@njit(cache=True, inline="always")
def _drift(i, pos, vel, pos_build, dt, err, step):
    """x += dt v for particle i; flags a non-finite position; returns |x - x_build|^2."""
    d2 = 0.0
    for c in range(3):
        pos[i, c] += dt * vel[i, c]
        dd = pos[i, c] - pos_build[i, c]
        d2 += dd * dd
    _flag_non_finite(i, pos, err, step)
    return d2


@njit(cache=True, inline="always")
def _drift_speed2(i, pos, vel, dt, err, step):
    """x += dt v for particle i; flags a non-finite position; returns |v|^2 (the step moved
    the particle by dt |v|: the displacement bound of :func:`dem.engine.simulation.advance`
    needs no build position)."""
    v2 = 0.0
    for c in range(3):
        v = vel[i, c]
        pos[i, c] += dt * v
        v2 += v * v
    _flag_non_finite(i, pos, err, step)
    return v2


@njit(cache=True, inline="always")
def _finish_clean_block(i0, i1, pos, vel, gx, gy, gz, h, dt, err, step):
    """:func:`finish_and_start`'s work on particles i0..i1-1 of a block that no chunk flagged
    and that holds no clump member, with a next step to start: no force and no torque, so
    the spin is left as it is and each velocity gets the two half kicks of gravity alone.
    The same operations in the same order as the general path (``v + 0.0`` is the
    ``v + h/m * 0.0`` of a zero force, which turns -0.0 into +0.0), so the result is the
    same bit for bit; a branch-free loop (no buffer, mass or flag is read) that the compiler
    vectorises.  Returns the largest |v|^2 of the block."""
    m = 0.0
    finite = True
    for i in range(i0, i1):
        vx = vel[i, 0] + 0.0
        vy = vel[i, 1] + 0.0
        vz = vel[i, 2] + 0.0
        vx += h * gx
        vy += h * gy
        vz += h * gz
        vx += 0.0
        vy += 0.0
        vz += 0.0
        vx += h * gx
        vy += h * gy
        vz += h * gz
        vel[i, 0] = vx
        vel[i, 1] = vy
        vel[i, 2] = vz
        px = pos[i, 0] + dt * vx
        py = pos[i, 1] + dt * vy
        pz = pos[i, 2] + dt * vz
        pos[i, 0] = px
        pos[i, 1] = py
        pos[i, 2] = pz
        finite &= math.isfinite(px) & math.isfinite(py) & math.isfinite(pz)
        m = max(m, vx * vx + vy * vy + vz * vz)
    if not finite:
        for i in range(i0, i1):
            _flag_non_finite(i, pos, err, step)
    return m


@njit(parallel=True, cache=True)
def finish_and_start(fbuf, tbuf, dirty, chunks, force, torque, pos, vel, omega, h_mass, h_inertia, clump,
                     clump_blocks, gx, gy, gz, h, dt, start_next, err, step):
    """One fused pass per particle (a single parallel region, one task per chunk):

    sum the per-thread force buffers (in thread order; a buffer's row counts
    when its block is flagged in ``dirty``: a row never written is zero, see
    :mod:`dem.engine.kernel`) and zero each non-zero row read; store the sums in ``force`` / ``torque`` where
    they are read later (clump members; every particle on the last step of a
    call, for the next call's first half kick and the caller); second half kick of
    this step; and, if ``start_next``, the first half kick and the drift of the
    next step.  ``h_mass`` = h / m and ``h_inertia`` = h / I (the same values, bit
    for bit, as dividing here).  Returns the largest speed |v| of a particle drifted (0 when
    no drift was done): the step moved none of them farther than dt times it.  Clump members
    are only summed here; their clumps are integrated by :func:`integrate_clumps`.

    The chunk is walked block by block (the blocks of ``dirty``); ``clump_blocks[b]`` != 0
    where block b holds a clump member.  A block that no chunk flagged and that holds no
    clump member takes :func:`_finish_clean_block` (most of a falling gas)."""
    nthreads = fbuf.shape[0]
    nchunks = chunks.shape[0] - 1
    chunk_max = np.zeros(nchunks)
    for t in prange(nchunks):
        m = 0.0
        lo = chunks[t]
        hi = chunks[t + 1]
        for b in range(lo >> BLOCK_SHIFT, (hi + (1 << BLOCK_SHIFT) - 1) >> BLOCK_SHIFT):   # the blocks lo..hi-1 meet
            i0 = max(lo, b << BLOCK_SHIFT)
            i1 = min(hi, (b + 1) << BLOCK_SHIFT)
            flagged = clump_blocks[b]
            for u in range(nthreads):
                flagged |= dirty[u, b]
            if flagged == 0 and start_next:
                m = max(m, _finish_clean_block(i0, i1, pos, vel, gx, gy, gz, h, dt, err, step))
                continue
            for i in range(i0, i1):
                fx = fy = fz = tx = ty = tz = 0.0
                for u in range(nthreads):
                    if dirty[u, b] != 0:
                        f0 = fbuf[u, i, 0]
                        f1 = fbuf[u, i, 1]
                        f2 = fbuf[u, i, 2]
                        t0 = tbuf[u, i, 0]
                        t1 = tbuf[u, i, 1]
                        t2 = tbuf[u, i, 2]
                        fx += f0
                        fy += f1
                        fz += f2
                        tx += t0
                        ty += t1
                        tz += t2
                        # zero only rows that hold something: a row without contacts stays a clean
                        # cache line (no write-back; the gas state is memory-bound)
                        if f0 != 0.0 or f1 != 0.0 or f2 != 0.0:
                            for c in range(3):
                                fbuf[u, i, c] = 0.0
                        if t0 != 0.0 or t1 != 0.0 or t2 != 0.0:
                            for c in range(3):
                                tbuf[u, i, c] = 0.0
                if clump[i] >= 0 or not start_next:   # read later: by the clump pass or the next start
                    force[i, 0] = fx
                    force[i, 1] = fy
                    force[i, 2] = fz
                    torque[i, 0] = tx
                    torque[i, 1] = ty
                    torque[i, 2] = tz
                    if clump[i] >= 0:
                        continue
                a = h_mass[i]          # h / m and h / I, divided once per call of advance
                bi = h_inertia[i]
                _half_kick_f(i, vel, omega, fx, fy, fz, tx, ty, tz, a, bi, gx, gy, gz, h)
                if start_next:
                    _half_kick_f(i, vel, omega, fx, fy, fz, tx, ty, tz, a, bi, gx, gy, gz, h)
                    m = max(m, _drift_speed2(i, pos, vel, dt, err, step))
        chunk_max[t] = m
    return math.sqrt(chunk_max.max())


@njit(cache=True)
def clump_block_flags(clump, nblocks):
    """Per block of 2**BLOCK_SHIFT particles: 1 where the block holds a clump member
    (``clump`` >= 0), else 0 (for :func:`finish_and_start`)."""
    flags = np.zeros(nblocks, dtype=np.uint8)
    for i in range(clump.shape[0]):
        if clump[i] >= 0:
            flags[i >> BLOCK_SHIFT] = 1
    return flags


@njit(parallel=True, cache=True)
def start_step(pos, vel, omega, force, torque, mass, inertia, clump, gx, gy, gz, h, dt, pos_build, err, step):
    """First half kick and drift of a step for free spheres; returns the largest
    displacement since the last list build."""
    n = pos.shape[0]
    nblocks = 64
    block_max = np.zeros(nblocks)
    for b in prange(nblocks):
        m = 0.0
        for i in range(b * n // nblocks, (b + 1) * n // nblocks):
            if clump[i] >= 0:
                continue
            _half_kick(i, vel, omega, force, torque, mass, inertia, gx, gy, gz, h)
            m = max(m, _drift(i, pos, vel, pos_build, dt, err, step))
        block_max[b] = m
    return math.sqrt(block_max.max())


@njit(parallel=True, cache=True)
def max_displacement(pos, pos_build):
    """Largest |x - x_build| over all particles (the same arithmetic as :func:`_drift`)."""
    n = pos.shape[0]
    nblocks = 64
    block_max = np.zeros(nblocks)
    for b in prange(nblocks):
        m = 0.0
        for i in range(b * n // nblocks, (b + 1) * n // nblocks):
            d2 = 0.0
            for c in range(3):
                dd = pos[i, c] - pos_build[i, c]
                d2 += dd * dd
            m = max(m, d2)
        block_max[b] = m
    return math.sqrt(block_max.max())


@njit(cache=True)
def members_max_displacement(pos, pos_build, member_idx):
    m = 0.0
    for k in range(member_idx.shape[0]):
        i = member_idx[k]
        d2 = 0.0
        for c in range(3):
            dd = pos[i, c] - pos_build[i, c]
            d2 += dd * dd
        if d2 > m:
            m = d2
    return math.sqrt(m)
