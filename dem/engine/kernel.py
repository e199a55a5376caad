"""The force kernel: one pass over the neighbour list and the walls.

Reading order, top to bottom: :func:`normal_law` (Hertz, JKR or EEPA),
:func:`contact_law` (normal force, damping, Mindlin tangential spring, rolling
resistance), :func:`pair_contact` (one particle pair),
:func:`pairs_batched` (the same for many Hertz–Mindlin or JKR pairs at once, see
:mod:`dem.engine.batched_pairs`), :func:`wall_contact` (one particle against one wall
surface point), and :func:`compute_forces`, the parallel loop that applies them.

Race-free parallel accumulation: particles are split into T fixed chunks (T =
thread count); chunk t writes only into its own force buffer ``fbuf[t]`` and
the buffers are summed in a fixed order, so a run is bit-reproducible for a
given thread count.  With a half list, chunk t writes its own rows and, for a
pair (i, j > i) reaching into a later chunk, row j; every row written is flagged
per block of 2**BLOCK_SHIFT particles in ``dirty[t]``.  Only flagged blocks are
summed, so the threads do not stream each other's whole buffers every step, and
a block without contacts (most of a falling gas) reads no buffer at all; the
summing pass zeroes each row right after reading it
(the line is in cache then), so the force pass never clears its buffers
(invariant: between steps every row is zero).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ..contact.hertz_mindlin import hertz_normal
from ..contact.jkr import jkr_break_overlap, jkr_force_s, jkr_pull_off_force, jkr_root
from ..contact.eepa import LOADING, eepa_k1_hertz, eepa_min_force, eepa_normal_force
from ..contact.law import ROLL_CDT, ROLL_EPSD, ROLL_MASK, ROLL_STANDARD, jkr_loads, tangential_rolling
from ..contact.rolling import epsd_torque
from .batched_pairs import (BATCH, BATCHED_HERTZ_STANDARD, BATCHED_JKR, BATCHED_JKR_STANDARD, GENERAL, STRIDE, G_AW, G_RI, G_RJ, G_ROWS, R_A, R_APART, R_DELTA,
                            R_FX, R_FY, R_FZ, R_ROWS, R_SCALAR, R_SX, R_SY, R_SZ, R_TIX, R_TIY, R_TIZ, R_TJX, R_TJY,
                            R_TJZ, compute, compute_jkr, gather, jkr_constants, jkr_tables, pair_constants)
from ..geometry.stl import closest_point_on_triangle_xyz
from ..geometry.walls import MESH, PLANE, REVOLUTION
from .prefetch import prefetch_row

# layout of one contact-history row (pairs keep their "touching" flag in a
# separate uint8 array so that pairs in the list but apart cost one byte);
# H_A is the JKR contact radius, or the EEPA plastic overlap of an EEPA pair
H_SX, H_SY, H_SZ, H_MX, H_MY, H_MZ, H_A, H_FLAG = 0, 1, 2, 3, 4, 5, 6, 7
HIST = 8
#: width of a pair's history row when no pair law needs more than the shear spring (Hertz or
#: no-slip Mindlin with CDT or no rolling resistance): 3 instead of HIST columns, so the list's
#: history takes 24 instead of 64 bytes per entry (see :func:`pair_history_width`)
HIST_SHEAR = 3
#: the EEPA row of a pair that is not EEPA (walls): slope exponent 0
NO_EEPA = np.zeros(6)

#: LLVM fast-math flags of the force pass: contraction into FMA, reciprocal and
#: fast library approximations; no "no-NaN"/"no-inf" assumptions, so faults
#: still propagate to the NaN check of the integrator
FASTMATH = {"contract", "arcp", "afn", "reassoc"}

#: particles per dirty-flag block: log2
BLOCK_SHIFT = 6

# error codes written to err[0]
ERR_NONE, ERR_NAN, ERR_OVERLAP, ERR_LIST_FULL = 0, 1, 2, 3
#: an overlap beyond this fraction of the smaller radius stops the run
MAX_OVERLAP_FRACTION = 0.5

#: from this many particles on, the batched pair pass prefetches the next batch's neighbour rows
#: (:func:`prefetch_batch`): frozen force pass, one thread, paired in one process (2026-12-21):
#: 10k bed (its 5 MB stay in the L3) 5 % slower with it, 40k bed 12 % and 1M bed 10 % faster
PREFETCH_MIN_PARTICLES = 20_000


def pair_history_width(gamma, eepa, law) -> int:
    """Columns of the pair history: HIST if any pair has JKR cohesion (contact radius), the
    EEPA law (plastic overlap) or EPSD rolling (rolling spring), else HIST_SHEAR."""
    needs_more = (np.any(np.asarray(gamma) > 0.0) or np.any(np.asarray(eepa)[..., 0] > 0.0)
                  or np.any((np.asarray(law) & ROLL_MASK) == ROLL_EPSD))
    return HIST if needs_more else HIST_SHEAR


@njit(cache=True, inline="always")
def _reset(H, k):
    for c in range(H.shape[1]):
        H[k, c] = 0.0


@njit(cache=True, inline="always")
def _reset_wall(WH, i, w):
    for c in range(HIST):
        WH[i, w, c] = 0.0


@njit(cache=True, inline="always")
def normal_law(delta, e_star, r_star, gamma, ep, code, H, k):
    """Normal elastic force, rolling load, stiffness and Coulomb base of one contact.

    Hertz when ``gamma`` = 0 and the pair's EEPA row ``ep`` is off (slope
    exponent ep[0] = 0); JKR when ``gamma`` > 0 (see :mod:`dem.contact.jkr`), in the
    form its law ``code`` names (:func:`dem.contact.law.jkr_loads`); EEPA when ep[0] > 0
    (:mod:`dem.contact.eepa`: k1 = 4/3 E* sqrt(R*), floor f_min = f0 - 3/2 pi gamma_eepa
    sqrt(R* delta)).  H[k] is the contact's history row (JKR contact radius as a warm start,
    or the EEPA plastic overlap).  Returns (F_elastic, F_roll, S_n, F_fric): the rolling load,
    the normal stiffness of the damping and the tangential spring (S_t = S_n 4G*/E*), and the
    Coulomb base (-1: Hertz, the cap is mu |F_n|).  EEPA's S_n is the slope of its loading or
    un/reloading branch (the reloading slope on the adhesive branch), and its Coulomb base and
    rolling load are the force above the constant pull-off, F - f0 (>= 0)."""
    if gamma > 0.0:
        a, sa = jkr_root(delta, e_star, r_star, gamma, H[k, H_A])
        H[k, H_A] = a
        f_el = jkr_force_s(a, sa, e_star, r_star, gamma)
        f_rep = 4.0 * e_star * a * a * a / (3.0 * r_star)
        f_roll, sn, f_fric = jkr_loads(f_rep, f_el, a, delta, e_star, r_star, gamma, code)
        return f_el, f_roll, sn, f_fric
    if ep[0] > 0.0:
        n = ep[0]
        lam = ep[1]
        k1 = eepa_k1_hertz(e_star, r_star)
        f_el, dp, branch = eepa_normal_force(delta, H[k, H_A], k1, lam, n, ep[2], ep[3], ep[4],
                                             eepa_min_force(ep[2], ep[5], math.sqrt(r_star * delta)))
        H[k, H_A] = dp
        slope = n * delta ** (n - 1.0) * (k1 if branch == LOADING else k1 / (1.0 - lam))
        f_base = max(f_el - ep[2], 0.0)
        return f_el, f_base, slope, f_base
    f_el, sn, a = hertz_normal(delta, e_star, r_star)
    return f_el, f_el, sn, -1.0


@njit(cache=True, inline="always")
def contact_law(delta, n, vr, wi, wj, cri, crj, e_star, tr, beta, mu, mu_r, gamma, ep, code, rdamp, r_star, m_star,
                inertia_i, inertia_j, dt, H, k):
    """The contact law of one contact, the same for pairs and walls (a wall is body j with
    zero spin; its torque is dropped).

    Inputs: overlap, unit normal n (towards body i), relative velocity vr of the contact point,
    both spins wi, wj (3-tuples) and lever arms, the pair's constants, its law ``code``
    (:mod:`dem.contact.law`), R* (the particle radius at a wall; also the lever of CDT and
    EPSD) and the history row H[k] (shear spring, rolling spring, JKR contact
    radius or EEPA plastic overlap), updated in place; ``ep`` is the pair's EEPA row.
    Returns the force on body i (fx, fy, fz), its tangential part (ftx, fty, ftz) and the
    rolling torques on i (tix, tiy, tiz) and on j (tjx, tjy, tjz)."""
    f_el, f_roll, sn, f_fric = normal_law(delta, e_star, r_star, gamma, ep, code, H, k)
    rolling = code & ROLL_MASK
    i_red = 1.0 / (1.0 / inertia_i + 1.0 / inertia_j)     # a wall (inertia_j = inf): inertia_i
    std_on = rolling == ROLL_STANDARD
    mu_r_cdt = mu_r if rolling == ROLL_CDT else 0.0
    mu_r_std = mu_r if std_on else 0.0
    fn, sx, sy, sz, ftx, fty, ftz, tix, tiy, tiz, tjx, tjy, tjz = tangential_rolling(
        f_el, f_roll, sn, f_fric, n, vr, wi, wj, cri, crj, tr, beta, mu, mu_r_cdt, mu_r_std, r_star, m_star,
        inertia_i, inertia_j, i_red, dt, (H[k, H_SX], H[k, H_SY], H[k, H_SZ]), std_on)
    H[k, H_SX] = sx
    H[k, H_SY] = sy
    H[k, H_SZ] = sz
    nx, ny, nz = n
    if rolling == ROLL_EPSD:
        mx, my, mz, tix, tiy, tiz = epsd_torque(H[k, H_MX], H[k, H_MY], H[k, H_MZ], wi[0] - wj[0], wi[1] - wj[1],
                                                wi[2] - wj[2], nx, ny, nz, mu_r, f_roll, sn, r_star, i_red, rdamp, dt)
        H[k, H_MX] = mx
        H[k, H_MY] = my
        H[k, H_MZ] = mz
        tjx = -tix
        tjy = -tiy
        tjz = -tiz
    return fn * nx + ftx, fn * ny + fty, fn * nz + ftz, ftx, fty, ftz, tix, tiy, tiz, tjx, tjy, tjz


@njit(cache=True, inline="always")
def contact_point_velocity(i, j, nx, ny, nz, cri, crj, vel, omega):
    """Velocity of i's contact point relative to j's, v_i - v_j - (cri w_i + crj w_j) x n, with n
    from j to i and lever arms cri, crj to the contact plane."""
    wsx = cri * omega[i, 0] + crj * omega[j, 0]
    wsy = cri * omega[i, 1] + crj * omega[j, 1]
    wsz = cri * omega[i, 2] + crj * omega[j, 2]
    return (vel[i, 0] - vel[j, 0] - (wsy * nz - wsz * ny),
            vel[i, 1] - vel[j, 1] - (wsz * nx - wsx * nz),
            vel[i, 2] - vel[j, 2] - (wsx * ny - wsy * nx))


@njit(cache=True, inline="always")
def apply_pair(i, j, fx, fy, fz, ftx, fty, ftz, tix, tiy, tiz, tjx, tjy, tjz, nx, ny, nz, cri, crj, F, TQ):
    """Add a pair interaction to both bodies: force f on i and -f on j; the torque of its
    tangential part ft acting at the contact plane, tau = -cr (n x ft) on both bodies (n from j
    to i, lever arms cri, crj); and the moments ti on i and tj on j (rolling resistance, bond
    moments)."""
    F[i, 0] += fx
    F[i, 1] += fy
    F[i, 2] += fz
    F[j, 0] -= fx
    F[j, 1] -= fy
    F[j, 2] -= fz
    tx = ny * ftz - nz * fty
    ty = nz * ftx - nx * ftz
    tz = nx * fty - ny * ftx
    TQ[i, 0] += tix - cri * tx
    TQ[i, 1] += tiy - cri * ty
    TQ[i, 2] += tiz - cri * tz
    TQ[j, 0] -= crj * tx - tjx
    TQ[j, 1] -= crj * ty - tjy
    TQ[j, 2] -= crj * tz - tjz


@njit(cache=True, inline="always")
def pair_contact(i, j, k, pos, vel, omega, radius, mass, inertia, material, hist, touch,
                 E, TR, BETA, MU, MUR, GAM, EPA, LAW, RDAMP, dt, F, TQ, err, step):
    """Forces between particles i and j (neighbour entry k), added to F and TQ."""
    dx = pos[i, 0] - pos[j, 0]
    dy = pos[i, 1] - pos[j, 1]
    dz = pos[i, 2] - pos[j, 2]
    ri = radius[i]
    rj = radius[j]
    rsum = ri + rj
    d2 = dx * dx + dy * dy + dz * dz
    mi = material[i]
    mj = material[j]
    gamma = GAM[mi, mj]
    if d2 >= rsum * rsum:
        if touch[k] == 0:
            return
        if gamma == 0.0:
            _reset(hist, k)
            touch[k] = 0
            return
    d = math.sqrt(d2)
    delta = rsum - d
    r_star = ri * rj / rsum
    e_star = E[mi, mj]
    if delta < 0.0 and delta < jkr_break_overlap(e_star, r_star, gamma):
        _reset(hist, k)                       # adhesive neck broken
        touch[k] = 0
        return
    if delta > MAX_OVERLAP_FRACTION * min(ri, rj) and err[0] == ERR_NONE:
        err[0] = ERR_OVERLAP
        err[1] = step
        err[2] = i
        err[3] = j
    touch[k] = 1
    nx = dx / d
    ny = dy / d
    nz = dz / d
    # relative velocity of the contact point (i relative to j), lever arms to the contact plane
    cri = ri - 0.5 * delta
    crj = rj - 0.5 * delta
    vrx, vry, vrz = contact_point_velocity(i, j, nx, ny, nz, cri, crj, vel, omega)
    fx, fy, fz, ftx, fty, ftz, tix, tiy, tiz, tjx, tjy, tjz = contact_law(
        delta, (nx, ny, nz), (vrx, vry, vrz), (omega[i, 0], omega[i, 1], omega[i, 2]),
        (omega[j, 0], omega[j, 1], omega[j, 2]), cri, crj, e_star, TR[mi, mj], BETA[mi, mj], MU[mi, mj], MUR[mi, mj], gamma,
        EPA[mi, mj], LAW[mi, mj], RDAMP[mi, mj], r_star, mass[i] * mass[j] / (mass[i] + mass[j]),
        inertia[i], inertia[j], dt, hist, k)
    apply_pair(i, j, fx, fy, fz, ftx, fty, ftz, tix, tiy, tiz, tjx, tjy, tjz, nx, ny, nz, cri, crj, F, TQ)


@njit(cache=True, inline="always")
def prefetch_batch(c_lo, c_hi, cand_k, nl_nbr, pos, vel, omega, radius, mass, inertia, F, TQ):
    """Prefetch hints for candidates c_lo..c_hi-1: the rows of their neighbours j that the
    gather reads and the scatter writes.  Issued one batch ahead, the lines arrive while the
    present batch is computed; the owners i are read in order, which the processor's own
    prefetcher follows, so only the j rows are hinted."""
    for c in range(c_lo, c_hi):
        j = nl_nbr[cand_k[c]]
        prefetch_row(pos, j)
        prefetch_row(vel, j)
        prefetch_row(omega, j)
        prefetch_row(radius, j)
        prefetch_row(mass, j)
        prefetch_row(inertia, j)
        prefetch_row(F, j)
        prefetch_row(TQ, j)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def pairs_batched(c_lo, c_hi, hi, t, cand_k, cand_i, nl_nbr, pos, vel, omega, radius, mass, inertia,
                  material, hist, touch, E, TR, BETA, MU, MUR, GAM, EPA, LAW, RDAMP, JC, JK, mode,
                  uniform_material, dt, F, TQ, dirty, err, step, prefetch):
    """Candidates c_lo..c_hi-1 of chunk t (rows below ``hi`` its own) through the batched
    pair pass of :mod:`dem.engine.batched_pairs`: gather, compute (:func:`compute`, or
    :func:`compute_jkr` when ``mode`` has JKR; with the standard rolling torques when it is a
    ``*_STANDARD`` mode), then the scatter below, which does what
    :func:`pair_contact` and :func:`apply_pair` do and hands a column the vector loop left
    (R_SCALAR) to :func:`pair_contact` itself.  ``uniform_material`` is the material of every
    particle, or -1 if they differ; JC, JK the JKR constants of
    :func:`dem.engine.batched_pairs.jkr_tables`; ``prefetch``: hint the next batch's neighbour
    rows (:func:`prefetch_batch`) before gathering this one."""
    G = np.empty(G_ROWS * STRIDE)
    R = np.empty(R_ROWS * STRIDE)
    ncol = hist.shape[1]
    jkr = mode == BATCHED_JKR or mode == BATCHED_JKR_STANDARD
    std = mode == BATCHED_HERTZ_STANDARD or mode == BATCHED_JKR_STANDARD
    uniform = uniform_material >= 0
    if uniform:                               # the constants once, for every column
        for q in range(BATCH):
            pair_constants(G, q, uniform_material, uniform_material, E, TR, BETA, MU, MUR, LAW)
            if jkr:
                jkr_constants(G, q, uniform_material, uniform_material, GAM, JC, JK)
    for c0 in range(c_lo, c_hi, BATCH):
        m = min(BATCH, c_hi - c0)
        if prefetch:
            prefetch_batch(c0 + BATCH, min(c0 + 2 * BATCH, c_hi), cand_k, nl_nbr, pos, vel, omega, radius, mass,
                           inertia, F, TQ)
        # a short batch repeats its first column; two loops, so that neither tests ``uniform``
        # per contact (a test there made the whole pass 1.45x slower)
        if uniform:
            for q in range(BATCH):
                c = c0 + q if q < m else c0
                k = cand_k[c]
                gather(G, q, cand_i[c], nl_nbr[k], k, pos, vel, omega, radius, mass, inertia, hist)
        else:
            for q in range(BATCH):
                c = c0 + q if q < m else c0
                k = cand_k[c]
                i = cand_i[c]
                j = nl_nbr[k]
                gather(G, q, i, j, k, pos, vel, omega, radius, mass, inertia, hist)
                pair_constants(G, q, material[i], material[j], E, TR, BETA, MU, MUR, LAW)
                if jkr:
                    jkr_constants(G, q, material[i], material[j], GAM, JC, JK)
        if jkr:
            for q in range(BATCH):
                c = c0 + q if q < m else c0
                G[G_AW * STRIDE + q] = hist[cand_k[c], H_A]
            if std:
                compute_jkr(G, R, dt, True)
            else:
                compute_jkr(G, R, dt, False)
        elif std:
            compute(G, R, dt, True)
        else:
            compute(G, R, dt, False)
        for q in range(m):
            k = cand_k[c0 + q]
            i = cand_i[c0 + q]
            j = nl_nbr[k]
            dirty[t, i >> BLOCK_SHIFT] = 1
            dirty[t, j >> BLOCK_SHIFT] = 1
            if jkr and R[R_SCALAR * STRIDE + q] != 0.0:  # a start other than the warm one, or a slow root
                pair_contact(i, j, k, pos, vel, omega, radius, mass, inertia, material, hist, touch,
                             E, TR, BETA, MU, MUR, GAM, EPA, LAW, RDAMP, dt, F, TQ, err, step)
                continue
            if R[R_APART * STRIDE + q] != 0.0:          # apart now (or the adhesive neck broke)
                for c in range(ncol):
                    hist[k, c] = 0.0
                touch[k] = 0
                continue
            limit = MAX_OVERLAP_FRACTION * min(G[G_RI * STRIDE + q], G[G_RJ * STRIDE + q])
            if R[R_DELTA * STRIDE + q] > limit and err[0] == ERR_NONE:
                err[0] = ERR_OVERLAP
                err[1] = step
                err[2] = i
                err[3] = j
            touch[k] = 1
            hist[k, H_SX] = R[R_SX * STRIDE + q]
            hist[k, H_SY] = R[R_SY * STRIDE + q]
            hist[k, H_SZ] = R[R_SZ * STRIDE + q]
            if jkr:
                hist[k, H_A] = R[R_A * STRIDE + q]
            F[i, 0] += R[R_FX * STRIDE + q]
            F[i, 1] += R[R_FY * STRIDE + q]
            F[i, 2] += R[R_FZ * STRIDE + q]
            F[j, 0] -= R[R_FX * STRIDE + q]
            F[j, 1] -= R[R_FY * STRIDE + q]
            F[j, 2] -= R[R_FZ * STRIDE + q]
            TQ[i, 0] += R[R_TIX * STRIDE + q]
            TQ[i, 1] += R[R_TIY * STRIDE + q]
            TQ[i, 2] += R[R_TIZ * STRIDE + q]
            TQ[j, 0] -= R[R_TJX * STRIDE + q]
            TQ[j, 1] -= R[R_TJY * STRIDE + q]
            TQ[j, 2] -= R[R_TJZ * STRIDE + q]


@njit(cache=True, inline="always")
def wall_contact(i, w, delta, nx, ny, nz, pos, vel, omega, radius, mass, inertia, material,
                 wall_mat, wall_vel, wall_ref, WH, E, TR, BETA, MU, MUR, GAM, LAW, RDAMP,
                 dt, F, TQ, WF):
    """Force of wall w on particle i; n points from the wall into the particle.

    Returns True if the overlap is beyond the fault limit (the caller reports it)."""
    ri = radius[i]
    mi = material[i]
    mw = wall_mat[w]
    gamma = GAM[mi, mw]
    e_star = E[mi, mw]
    if delta < 0.0:
        if WH[i, w, H_FLAG] == 0.0 or gamma == 0.0 or delta < jkr_break_overlap(e_star, ri, gamma):
            if WH[i, w, H_FLAG] != 0.0:
                _reset_wall(WH, i, w)
            return False
    exploding = delta > MAX_OVERLAP_FRACTION * ri
    WH[i, w, H_FLAG] = 1.0
    cri = ri - delta
    wsx = cri * omega[i, 0]
    wsy = cri * omega[i, 1]
    wsz = cri * omega[i, 2]
    vrx = vel[i, 0] - wall_vel[w, 0] - (wsy * nz - wsz * ny)
    vry = vel[i, 1] - wall_vel[w, 1] - (wsz * nx - wsx * nz)
    vrz = vel[i, 2] - wall_vel[w, 2] - (wsx * ny - wsy * nx)
    fx, fy, fz, ftx, fty, ftz, rx, ry, rz, _, _, _ = contact_law(
        delta, (nx, ny, nz), (vrx, vry, vrz), (omega[i, 0], omega[i, 1], omega[i, 2]), (0.0, 0.0, 0.0), cri, 0.0, e_star,
        TR[mi, mw], BETA[mi, mw], MU[mi, mw], MUR[mi, mw], gamma, NO_EEPA, LAW[mi, mw], RDAMP[mi, mw], ri, mass[i],
        inertia[i], math.inf, dt, WH[i], w)
    F[i, 0] += fx
    F[i, 1] += fy
    F[i, 2] += fz
    tx = rx - cri * (ny * ftz - nz * fty)
    ty = ry - cri * (nz * ftx - nx * ftz)
    tz = rz - cri * (nx * fty - ny * ftx)
    TQ[i, 0] += tx
    TQ[i, 1] += ty
    TQ[i, 2] += tz
    # reaction on the wall: force -f at the contact point, torque about wall_ref
    cx = pos[i, 0] - cri * nx - wall_ref[w, 0]
    cy = pos[i, 1] - cri * ny - wall_ref[w, 1]
    cz = pos[i, 2] - cri * nz - wall_ref[w, 2]
    WF[w, 0] -= fx
    WF[w, 1] -= fy
    WF[w, 2] -= fz
    WF[w, 3] -= cy * fz - cz * fy
    WF[w, 4] -= cz * fx - cx * fz
    WF[w, 5] -= cx * fy - cy * fx
    return exploding


@njit(cache=True, inline="always")
def revolution_distance(px, py, pz, g, off):
    """Closest point of a revolved segment g = (cx, cy, r0, z0, r1, z1) (moved by off).

    Returns (distance, nx, ny, nz) with n from the surface to the point."""
    ex = px - (g[0] + off[0])
    ey = py - (g[1] + off[1])
    z = pz - off[2]
    rho = math.sqrt(ex * ex + ey * ey)
    if rho > 0.0:
        ux = ex / rho
        uy = ey / rho
    else:
        ux = 1.0
        uy = 0.0
    sr = g[4] - g[2]
    sz = g[5] - g[3]
    s = ((rho - g[2]) * sr + (z - g[3]) * sz) / (sr * sr + sz * sz)
    s = min(1.0, max(0.0, s))
    dr = rho - (g[2] + s * sr)
    dzz = z - (g[3] + s * sz)
    dist = math.sqrt(dr * dr + dzz * dzz)
    if dist > 0.0:
        return dist, dr / dist * ux, dr / dist * uy, dzz / dist
    return 0.0, ux, uy, 0.0


@njit(cache=True, inline="always")
def _is_candidate(k, i, j, pos, radius, touch):
    """List entry k, the pair (i, j): overlapping now, or touching last step (``touch``)."""
    dx = pos[i, 0] - pos[j, 0]
    dy = pos[i, 1] - pos[j, 1]
    dz = pos[i, 2] - pos[j, 2]
    rs = radius[i] + radius[j]
    return (dx * dx + dy * dy + dz * dz < rs * rs) | (touch[k] != 0)


#: list entries per segment of the candidate pass (:func:`pass1_candidates`)
PASS1_SEGMENT = 256


@njit(cache=True, inline="always")
def pass1_candidates(base, end, owner, nl_nbr, pos, radius, touch, cand_k, cand_i, hit):
    """Write list entries base..end-1 that overlap now or touched last step (``touch``) into
    ``cand_k`` / ``cand_i`` from slot ``base`` on, in list order; returns the slot after the
    last.  Segment by segment of :data:`PASS1_SEGMENT` entries, each in one of two forms that
    give the same slots: where the segment before had at least one candidate in eight (a
    bed), the overlap tests go branch-free into ``hit`` (one byte per entry) and a second loop
    compacts them (a compaction inside the test loop makes every store address wait for the
    test before it: 6.4 against 5.5 ns per entry on the 10k and 40k beds); where it had fewer
    (a gas), a branch that is almost never taken stores the rare candidate (3.7 against 5.6 ns
    per entry on the falling 10k gas).  Segment-local, so a chunk that holds a bed and a gas
    above it takes each form where it pays."""
    nc = base
    sparse = False
    for s0 in range(base, end, PASS1_SEGMENT):
        s1 = min(s0 + PASS1_SEGMENT, end)
        n0 = nc
        if sparse:
            for k in range(s0, s1):
                if _is_candidate(k, owner[k], nl_nbr[k], pos, radius, touch):
                    cand_k[nc] = k
                    cand_i[nc] = owner[k]
                    nc += 1
        else:
            for k in range(s0, s1):
                hit[k - s0] = _is_candidate(k, owner[k], nl_nbr[k], pos, radius, touch)
            for k in range(s0, s1):
                cand_k[nc] = k
                cand_i[nc] = owner[k]
                nc += hit[k - s0]
        sparse = (nc - n0) * 8 < s1 - s0
    return nc


@njit(cache=True)
def list_owners(nl_start, wall_mask):
    """(owner, wall_list) of a list build: ``owner[k]`` the particle i of list entry k, and the
    particles with a wall or mesh nearby (``wall_mask`` != 0), ascending."""
    n = nl_start.shape[0] - 1
    owner = np.empty(nl_start[n], dtype=np.int32)
    for i in range(n):
        for k in range(nl_start[i], nl_start[i + 1]):
            owner[k] = i
    return owner, np.nonzero(wall_mask)[0].astype(np.int32)


@njit(parallel=True, cache=True, fastmath=FASTMATH)
def compute_forces(pos, vel, omega, radius, mass, inertia, material,
                   nl_start, nl_nbr, hist, touch,
                   wall_kind, wall_geom, wall_mat, wall_off, wall_vel, wall_ref, wall_hist,
                   tri, tri_wall, mc_start, mc_tri, wall_mask,
                   E, TR, BETA, MU, MUR, GAM, EPA, LAW, RDAMP,
                   dt, chunks, fbuf, tbuf, wbuf, dirty, cand_k, cand_i, owner, wall_list, err, step, pair_mode,
                   uniform_material):
    """All contact forces and torques at the current positions.

    Chunk t adds its share into fbuf[t], tbuf[t] (zero on entry) and wbuf[t], and
    flags in dirty[t] every block of rows it wrote; the caller sums the flagged rows
    in thread order and zeroes every row it read (see
    :func:`dem.engine.integrator.finish_and_start`), so the buffers are all zero
    again at the next call.  ``cand_k`` / ``cand_i``
    are int32 scratch arrays with at least one slot per list entry; ``owner`` and ``wall_list``
    come from :func:`list_owners` (valid until the next list build).  ``pair_mode``: GENERAL
    (contact by contact, :func:`pair_contact`) or a batched mode of
    :mod:`dem.engine.batched_pairs` (:func:`pairs_batched`; valid only as far as
    :func:`dem.engine.batched_pairs.batched_mode` allows), with ``uniform_material`` the
    material of every particle or -1."""
    nthreads = chunks.shape[0] - 1
    nwall = wall_kind.shape[0]
    JC, JK = jkr_tables(E, GAM)
    prefetch = pos.shape[0] >= PREFETCH_MIN_PARTICLES
    for t in prange(nthreads):
        hit = np.empty(PASS1_SEGMENT, dtype=np.uint8)
        F = fbuf[t]
        TQ = tbuf[t]
        WF = wbuf[t]
        lo = chunks[t]
        hi = chunks[t + 1]
        # the rows this chunk wrote last step were zeroed by their reader (finish_and_start);
        # only the block flags are cleared here
        for b in range(dirty.shape[1]):
            dirty[t, b] = 0
        WF[:, :] = 0.0
        # pass 1: the list entries that touch now or touched last step, written into this
        # chunk's slice of the scratch arrays (one list entry each at most), segment by segment
        # (one loop over the chunk's list entries, each with its owner i: a loop over particles
        # with an inner loop over their 0-8 entries paid a mispredicted loop exit per particle)
        base = nl_start[lo]
        nc = pass1_candidates(base, nl_start[hi], owner, nl_nbr, pos, radius, touch, cand_k, cand_i, hit)
        # pass 2: contact forces of those pairs
        if pair_mode != GENERAL:
            pairs_batched(base, nc, hi, t, cand_k, cand_i, nl_nbr, pos, vel, omega, radius, mass, inertia,
                          material, hist, touch, E, TR, BETA, MU, MUR, GAM, EPA, LAW, RDAMP, JC, JK, pair_mode,
                          uniform_material, dt, F, TQ, dirty, err, step, prefetch)
        else:
            for c in range(base, nc):
                k = cand_k[c]
                j = nl_nbr[k]
                i = cand_i[c]
                pair_contact(i, j, k, pos, vel, omega, radius, mass, inertia, material, hist, touch,
                             E, TR, BETA, MU, MUR, GAM, EPA, LAW, RDAMP, dt, F, TQ, err, step)
                dirty[t, i >> BLOCK_SHIFT] = 1
                dirty[t, j >> BLOCK_SHIFT] = 1
        # walls and meshes: the chunk's particles near a wall (wall_list, ascending)
        for wl in range(np.searchsorted(wall_list, lo), np.searchsorted(wall_list, hi)):
            i = wall_list[wl]
            mask = wall_mask[i]
            ri = radius[i]
            k = mc_start[i]                 # this particle's candidate triangles, grouped by wall
            kend = mc_start[i + 1]
            for w in range(nwall):
                if not (mask >> w) & 1:
                    continue
                kind = wall_kind[w]
                if kind == PLANE:
                    g = wall_geom[w]
                    nx = g[3]
                    ny = g[4]
                    nz = g[5]
                    dist = ((pos[i, 0] - g[0] - wall_off[w, 0]) * nx + (pos[i, 1] - g[1] - wall_off[w, 1]) * ny
                            + (pos[i, 2] - g[2] - wall_off[w, 2]) * nz)
                elif kind == REVOLUTION:
                    dist, nx, ny, nz = revolution_distance(pos[i, 0], pos[i, 1], pos[i, 2], wall_geom[w], wall_off[w])
                else:
                    # mesh: one contact, at the closest candidate triangle
                    best = 1e300
                    bx = 0.0
                    by = 0.0
                    bz = 0.0
                    px = pos[i, 0] - wall_off[w, 0]
                    py = pos[i, 1] - wall_off[w, 1]
                    pz = pos[i, 2] - wall_off[w, 2]
                    while k < kend and tri_wall[mc_tri[k]] == w:
                        tr = tri[mc_tri[k]]
                        qx, qy, qz = closest_point_on_triangle_xyz(
                            px, py, pz, tr[0, 0], tr[0, 1], tr[0, 2], tr[1, 0], tr[1, 1], tr[1, 2],
                            tr[2, 0], tr[2, 1], tr[2, 2])
                        ddx = px - qx
                        ddy = py - qy
                        ddz = pz - qz
                        dd = ddx * ddx + ddy * ddy + ddz * ddz
                        if dd < best:
                            best = dd
                            bx = ddx
                            by = ddy
                            bz = ddz
                        k += 1
                    if best == 1e300:
                        if wall_hist[i, w, H_FLAG] != 0.0:
                            for c in range(HIST):
                                wall_hist[i, w, c] = 0.0
                        continue
                    dist = math.sqrt(best)
                    if dist == 0.0:
                        continue
                    nx = bx / dist
                    ny = by / dist
                    nz = bz / dist
                # a contact that was open can only end in the band ri <= dist < 2 ri (a step moves a
                # particle far less than ri), so the history flag is read only there
                if (dist < ri or (dist < 2.0 * ri and wall_hist[i, w, H_FLAG] != 0.0)) and dist > -ri:
                    dirty[t, i >> BLOCK_SHIFT] = 1
                    if wall_contact(i, w, ri - dist, nx, ny, nz, pos, vel, omega, radius, mass, inertia,
                                    material, wall_mat, wall_vel, wall_ref, wall_hist, E, TR, BETA, MU, MUR, GAM,
                                    LAW, RDAMP, dt, F, TQ, WF) and err[0] == ERR_NONE:
                        err[0] = ERR_OVERLAP
                        err[1] = step
                        err[2] = i
                        err[3] = -1 - w
