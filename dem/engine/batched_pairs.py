"""The pair pass for Hertz–Mindlin and JKR pairs in batches: gather, compute, scatter.

When no pair of the interaction table has the EEPA law or EPSD rolling, every contact runs
the same short formula: the Hertz or JKR normal force with Tsuji damping, the Mindlin
no-slip spring with its Coulomb cap and, for CDT pairs, the constant directional torque.
Two variants: :func:`compute` for tables without cohesion (the benchmark deck) and
:func:`compute_jkr` where some pair has JKR cohesion (every calibration and pressing run).  Contact by contact (the general
path, :func:`dem.engine.kernel.pair_contact`) that formula is one long chain of square
roots and divisions that the processor cannot overlap with the next contact's.  Here the
candidate contacts are taken BATCH at a time:

1. gather: each contact's inputs (centre distance, radii, velocities, spins, masses,
   moments of inertia, the pair's constants and its shear spring) into one column of a
   small scratch table;
2. compute: the contact law on the columns, vectorised (four columns per instruction), so
   consecutive contacts' chains run side by side;
3. scatter: forces and torques added to both bodies in the order of the general path,
   the shear spring and the "touching" flag written back.

The compute step calls the same sub-model functions as the general path
(:mod:`dem.contact.hertz_mindlin`, :mod:`dem.contact.rolling`); the compiler turns their
branches (Coulomb cap, CDT guards) into selections, so the two paths agree to rounding; a test
holds them to 1e-12.

JKR (:func:`compute_jkr`): the contact radius is the same Newton iteration on s = sqrt(a) as
:func:`dem.contact.jkr.jkr_root`, run a fixed JKR_ITERATIONS times over all columns, each
column keeping the first iterate that passes the root's convergence test, so a column gets the
root's own value.  Only the root's warm start (last step's contact radius, nearly every
contact) is taken here; a column that needs any other start (a new contact, a contact whose
radius left the warm-start range) or whose root has not converged within JKR_ITERATIONS is
marked R_SCALAR and the scatter hands it to the contact-by-contact law.  The
break test delta < delta_c = DELTA_BREAK (gamma^2 R* / E*^2)^(1/3) is taken cubed, without
the cube root (equal up to rounding at the break point itself).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..contact.hertz_mindlin import damping_coefficient, hertz_normal, mindlin_tangential
from ..contact.jkr import DELTA_BREAK, WARM_LO
from ..contact.rolling import cdt_torque

#: contacts per batch: the scratch tables (G_ROWS + R_ROWS rows of STRIDE doubles, 22 kB) stay in L1
BATCH = 64
#: doubles from one row of a scratch table to the next: not a multiple of 512, so that rows
#: (and the two tables) are not 4 kB apart, where loads can wait on unrelated stores (4K
#: aliasing); a precaution: on this machine strides of 64 and 72 timed the same
STRIDE = BATCH + 8

#: Newton iterations of the vectorised JKR root; a column not converged by then goes to the
#: contact-by-contact law (from last step's contact radius the root's first step already
#: passes its test: every one of 11,137 contacts of a cohesive pour, measured)
JKR_ITERATIONS = 2

# rows of the gather table (JKR: surface energy gamma, c = sqrt(4 pi gamma / E*),
# k = 4 sqrt(pi gamma E*) of the pair, last step's contact radius)
(G_DX, G_DY, G_DZ, G_RI, G_RJ, G_VX, G_VY, G_VZ, G_WIX, G_WIY, G_WIZ, G_WJX, G_WJY, G_WJZ,
 G_MSTAR, G_ISTAR, G_E, G_TR, G_BETA, G_MU, G_MUR, G_SX, G_SY, G_SZ, G_GAM, G_JC, G_JK, G_AW) = range(28)
G_ROWS = 28
# rows of the result table (R_A, R_SCALAR: JKR contact radius, column left to the general law)
(R_FX, R_FY, R_FZ, R_TIX, R_TIY, R_TIZ, R_TJX, R_TJY, R_TJZ, R_SX, R_SY, R_SZ, R_DELTA, R_APART,
 R_A, R_SCALAR) = range(16)
R_ROWS = 16

#: pair-pass modes of the force kernel, and their names in result files and benchmark rows
GENERAL, BATCHED_HERTZ, BATCHED_JKR = 0, 1, 2
PAIR_PASS_NAMES = {GENERAL: "general", BATCHED_HERTZ: "batched", BATCHED_JKR: "batched-jkr"}


def batched_mode(GAM, EPA, RMODEL) -> int:
    """The pair pass a table allows: GENERAL if some pair has the EEPA law or EPSD rolling,
    else BATCHED_JKR if some pair has JKR cohesion, else BATCHED_HERTZ."""
    if np.any(np.asarray(EPA)[..., 0] > 0.0) or np.any(np.asarray(RMODEL) == 2):
        return GENERAL
    return BATCHED_JKR if np.any(np.asarray(GAM) > 0.0) else BATCHED_HERTZ


@njit(cache=True, inline="always")
def pair_constants(G, q, mi, mj, E, TR, BETA, MU, MUR, RMODEL):
    """The constants of the material pair (mi, mj) into column q (a CDT-free pair gets mu_r 0)."""
    G[G_E * STRIDE + q] = E[mi, mj]
    G[G_TR * STRIDE + q] = TR[mi, mj]
    G[G_BETA * STRIDE + q] = BETA[mi, mj]
    G[G_MU * STRIDE + q] = MU[mi, mj]
    G[G_MUR * STRIDE + q] = MUR[mi, mj] if RMODEL[mi, mj] == 1 else 0.0


@njit(cache=True)
def jkr_tables(E, GAM):
    """Per material pair: (c, k) = (sqrt(4 pi gamma / E*), 4 sqrt(pi gamma E*)), the JKR root's
    and force's constants (:mod:`dem.contact.jkr`), so that the compute step does not take
    their square roots per contact."""
    return np.sqrt(4.0 * np.pi * GAM / E), 4.0 * np.sqrt(np.pi * GAM * E)


@njit(cache=True, inline="always")
def jkr_constants(G, q, mi, mj, GAM, JC, JK):
    """The JKR constants of the material pair (mi, mj) into column q (see :func:`jkr_tables`)."""
    G[G_GAM * STRIDE + q] = GAM[mi, mj]
    G[G_JC * STRIDE + q] = JC[mi, mj]
    G[G_JK * STRIDE + q] = JK[mi, mj]


@njit(cache=True, inline="always")
def gather(G, q, i, j, k, pos, vel, omega, radius, mass, inertia, hist):
    """Column q of the (flat) gather table for the pair (i, j), list entry k: all but the
    pair's constants (:func:`pair_constants`)."""
    G[G_DX * STRIDE + q] = pos[i, 0] - pos[j, 0]
    G[G_DY * STRIDE + q] = pos[i, 1] - pos[j, 1]
    G[G_DZ * STRIDE + q] = pos[i, 2] - pos[j, 2]
    G[G_RI * STRIDE + q] = radius[i]
    G[G_RJ * STRIDE + q] = radius[j]
    G[G_VX * STRIDE + q] = vel[i, 0] - vel[j, 0]
    G[G_VY * STRIDE + q] = vel[i, 1] - vel[j, 1]
    G[G_VZ * STRIDE + q] = vel[i, 2] - vel[j, 2]
    G[G_WIX * STRIDE + q] = omega[i, 0]
    G[G_WIY * STRIDE + q] = omega[i, 1]
    G[G_WIZ * STRIDE + q] = omega[i, 2]
    G[G_WJX * STRIDE + q] = omega[j, 0]
    G[G_WJY * STRIDE + q] = omega[j, 1]
    G[G_WJZ * STRIDE + q] = omega[j, 2]
    G[G_MSTAR * STRIDE + q] = mass[i] * mass[j] / (mass[i] + mass[j])
    G[G_ISTAR * STRIDE + q] = inertia[i] * inertia[j] / (inertia[i] + inertia[j])
    G[G_SX * STRIDE + q] = hist[k, 0]
    G[G_SY * STRIDE + q] = hist[k, 1]
    G[G_SZ * STRIDE + q] = hist[k, 2]


@njit(cache=True, inline="always")
def _damping_tangential_rolling(G, R, q, dt, dx, dy, dz, d, ri, rj, delta, r_star, sn, f_el, f_load, f_base):
    """The part of the law after the normal force, common to :func:`compute` and
    :func:`compute_jkr`: Tsuji damping, the Mindlin spring with its Coulomb cap (mu |F_n|, or
    mu times ``f_base`` = F_JKR + 6 pi gamma R* when that is >= 0: the adhesive pair's cap),
    the CDT torque from ``f_load`` and the outputs of column q."""
    nx = dx / d
    ny = dy / d
    nz = dz / d
    cri = ri - 0.5 * delta
    crj = rj - 0.5 * delta
    # contact-point velocity of i relative to j
    wsx = cri * G[G_WIX * STRIDE + q] + crj * G[G_WJX * STRIDE + q]
    wsy = cri * G[G_WIY * STRIDE + q] + crj * G[G_WJY * STRIDE + q]
    wsz = cri * G[G_WIZ * STRIDE + q] + crj * G[G_WJZ * STRIDE + q]
    vrx = G[G_VX * STRIDE + q] - (wsy * nz - wsz * ny)
    vry = G[G_VY * STRIDE + q] - (wsz * nx - wsx * nz)
    vrz = G[G_VZ * STRIDE + q] - (wsx * ny - wsy * nx)
    vn = vrx * nx + vry * ny + vrz * nz
    vtx = vrx - vn * nx
    vty = vry - vn * ny
    vtz = vrz - vn * nz
    gamma_n = damping_coefficient(G[G_BETA * STRIDE + q], sn, G[G_MSTAR * STRIDE + q])
    fn = f_el - gamma_n * vn
    limit = G[G_MU * STRIDE + q] * (abs(fn) if f_base < 0.0 else f_base)
    tr = G[G_TR * STRIDE + q]
    sx, sy, sz, ftx, fty, ftz = mindlin_tangential(
        G[G_SX * STRIDE + q], G[G_SY * STRIDE + q], G[G_SZ * STRIDE + q], vtx, vty, vtz, nx, ny, nz, dt,
        sn * tr * tr, gamma_n * tr, limit)
    R[R_SX * STRIDE + q] = sx
    R[R_SY * STRIDE + q] = sy
    R[R_SZ * STRIDE + q] = sz
    # CDT rolling torque (mu_r = 0 for a pair without rolling resistance)
    rx, ry, rz = cdt_torque(G[G_WIX * STRIDE + q] - G[G_WJX * STRIDE + q],
                            G[G_WIY * STRIDE + q] - G[G_WJY * STRIDE + q],
                            G[G_WIZ * STRIDE + q] - G[G_WJZ * STRIDE + q], nx, ny, nz,
                            G[G_MUR * STRIDE + q], f_load, r_star, G[G_ISTAR * STRIDE + q], dt)
    R[R_FX * STRIDE + q] = fn * nx + ftx
    R[R_FY * STRIDE + q] = fn * ny + fty
    R[R_FZ * STRIDE + q] = fn * nz + ftz
    tx = ny * ftz - nz * fty
    ty = nz * ftx - nx * ftz
    tz = nx * fty - ny * ftx
    R[R_TIX * STRIDE + q] = rx - cri * tx
    R[R_TIY * STRIDE + q] = ry - cri * ty
    R[R_TIZ * STRIDE + q] = rz - cri * tz
    R[R_TJX * STRIDE + q] = rx + crj * tx
    R[R_TJY * STRIDE + q] = ry + crj * ty
    R[R_TJZ * STRIDE + q] = rz + crj * tz


@njit(cache=True, fastmath={"contract", "arcp", "afn", "reassoc"}, error_model="numpy")
def compute(G, R, dt):
    """The Hertz–Mindlin–CDT law on the BATCH columns of G into R (see the module docstring).

    G and R are flat (row * STRIDE + column) and the loop runs over all BATCH columns (a short
    batch's unused columns repeat its first), so that the compiler can prove the rows
    disjoint and run four columns per vector instruction.  A column whose spheres are apart
    (R_APART set: they touched last step) gets values that the scatter does not read."""
    for q in range(BATCH):
        ri = G[G_RI * STRIDE + q]
        rj = G[G_RJ * STRIDE + q]
        rsum = ri + rj
        dx = G[G_DX * STRIDE + q]
        dy = G[G_DY * STRIDE + q]
        dz = G[G_DZ * STRIDE + q]
        d2 = dx * dx + dy * dy + dz * dz
        R[R_APART * STRIDE + q] = 1.0 if d2 >= rsum * rsum else 0.0
        d = math.sqrt(d2)
        delta = rsum - d
        R[R_DELTA * STRIDE + q] = delta
        dpos = max(delta, 0.0)
        r_star = ri * rj / rsum
        f_el, sn, _ = hertz_normal(dpos, G[G_E * STRIDE + q], r_star)
        _damping_tangential_rolling(G, R, q, dt, dx, dy, dz, d, ri, rj, delta, r_star, sn, f_el, f_el, -1.0)


@njit(cache=True, inline="always")
def _newton_step(s, c, inv_r, delta, done, s_root):
    """One step of :func:`dem.contact.jkr.jkr_root`'s iteration (cold-start guard s_m = 0);
    a column not yet ``done`` whose step passes the convergence test takes it as its root."""
    s2 = s * s
    f = s2 * s2 * inv_r - c * s - delta
    df = 4.0 * s2 * s * inv_r - c
    s_new = s - f / df
    if s_new < 0.0:
        s_new = 0.5 * s
    conv = abs(s_new - s) <= 1e-8 * s
    if conv and not done:
        s_root = s_new
    return s_new, done or conv, s_root


@njit(cache=True, fastmath={"contract", "arcp", "afn", "reassoc"}, error_model="numpy")
def compute_jkr(G, R, dt):
    """:func:`compute` for tables with JKR cohesion: per column the Hertz law (G_GAM = 0) or the
    JKR law of :func:`dem.engine.kernel.normal_law` (G_GAM > 0), both evaluated and one
    selected, so that the loop stays branch-free (see the module docstring)."""
    for q in range(BATCH):
        ri = G[G_RI * STRIDE + q]
        rj = G[G_RJ * STRIDE + q]
        rsum = ri + rj
        dx = G[G_DX * STRIDE + q]
        dy = G[G_DY * STRIDE + q]
        dz = G[G_DZ * STRIDE + q]
        d2 = dx * dx + dy * dy + dz * dz
        d = math.sqrt(d2)
        delta = rsum - d
        R[R_DELTA * STRIDE + q] = delta
        r_star = ri * rj / rsum
        e_star = G[G_E * STRIDE + q]
        gamma = G[G_GAM * STRIDE + q]
        jkr = gamma > 0.0
        # JKR contact radius: jkr_root's iteration from its warm start (last step's radius,
        # when in (1.02 a_m, 4 a_m)); any other start is left to the scalar root
        c = G[G_JC * STRIDE + q]
        inv_r = 1.0 / r_star
        cr = c * r_star
        a_guess = G[G_AW * STRIDE + q]
        s = math.sqrt(a_guess)
        s3 = s * s * s
        warm_in = s3 > WARM_LO * cr and s3 < 2.0 * cr
        done = False
        s_root = s
        for _ in range(JKR_ITERATIONS):
            s, done, s_root = _newton_step(s, c, inv_r, delta, done, s_root)
        g = gamma / e_star
        x = delta / DELTA_BREAK
        broken = jkr and delta < 0.0 and x * x * x > g * g * r_star
        R[R_SCALAR * STRIDE + q] = 1.0 if (jkr and not broken and not (warm_in and done)) else 0.0
        R[R_APART * STRIDE + q] = 1.0 if (broken or (not jkr and d2 >= rsum * rsum)) else 0.0
        a = s_root * s_root
        f_load_jkr = 4.0 * e_star * a * a * a / (3.0 * r_star)
        f_jkr = f_load_jkr - G[G_JK * STRIDE + q] * a * s_root
        f_hz, sn_hz, _ = hertz_normal(max(delta, 0.0), e_star, r_star)
        f_el = f_jkr if jkr else f_hz
        f_load = f_load_jkr if jkr else f_hz
        sn = 2.0 * e_star * a if jkr else sn_hz
        f_base = f_jkr + 6.0 * math.pi * gamma * r_star if jkr else -1.0
        R[R_A * STRIDE + q] = a if jkr else a_guess
        _damping_tangential_rolling(G, R, q, dt, dx, dy, dz, d, ri, rj, delta, r_star, sn, f_el, f_load, f_base)
