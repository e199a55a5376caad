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

from ..contact.hertz_mindlin import hertz_normal
from ..contact.jkr import DELTA_BREAK, WARM_LO
from ..contact.law import ROLL_CDT, ROLL_EPSD, ROLL_MASK, ROLL_STANDARD, jkr_loads, tangential_rolling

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
# rows of the gather table (G_II, G_IJ: the two moments of inertia; G_MUR, G_MURS: the CDT and
# the standard rolling coefficient, 0 where the pair has the other model; G_LAW: the law code)
(G_DX, G_DY, G_DZ, G_RI, G_RJ, G_VX, G_VY, G_VZ, G_WIX, G_WIY, G_WIZ, G_WJX, G_WJY, G_WJZ,
 G_MSTAR, G_ISTAR, G_E, G_TR, G_BETA, G_MU, G_MUR, G_SX, G_SY, G_SZ, G_GAM, G_JC, G_JK, G_AW,
 G_II, G_IJ, G_MURS, G_LAW) = range(32)
G_ROWS = 32
# rows of the result table (R_A, R_SCALAR: JKR contact radius, column left to the general law)
(R_FX, R_FY, R_FZ, R_TIX, R_TIY, R_TIZ, R_TJX, R_TJY, R_TJZ, R_SX, R_SY, R_SZ, R_DELTA, R_APART,
 R_A, R_SCALAR) = range(16)
R_ROWS = 16

#: pair-pass modes of the force kernel, and their names in result files and benchmark rows
#: (``*_STANDARD``: some pair has EDEM's standard rolling friction)
GENERAL, BATCHED_HERTZ, BATCHED_JKR, BATCHED_HERTZ_STANDARD, BATCHED_JKR_STANDARD = 0, 1, 2, 3, 4
PAIR_PASS_NAMES = {GENERAL: "general", BATCHED_HERTZ: "batched", BATCHED_JKR: "batched-jkr",
                   BATCHED_HERTZ_STANDARD: "batched-standard", BATCHED_JKR_STANDARD: "batched-jkr-standard"}


def batched_mode(GAM, EPA, LAW) -> int:
    """The pair pass a table allows: GENERAL if some pair has the EEPA law or EPSD rolling,
    else BATCHED_JKR if some pair has JKR cohesion, else BATCHED_HERTZ; the ``*_STANDARD``
    variant where some pair has standard rolling friction."""
    rolling = np.asarray(LAW) & ROLL_MASK
    if np.any(np.asarray(EPA)[..., 0] > 0.0) or np.any(rolling == ROLL_EPSD):
        return GENERAL
    std = bool(np.any(rolling == ROLL_STANDARD))
    if np.any(np.asarray(GAM) > 0.0):
        return BATCHED_JKR_STANDARD if std else BATCHED_JKR
    return BATCHED_HERTZ_STANDARD if std else BATCHED_HERTZ


@njit(cache=True, inline="always")
def pair_constants(G, q, mi, mj, E, TR, BETA, MU, MUR, LAW):
    """The constants of the material pair (mi, mj) into column q (the rolling coefficient into
    the row of its model, 0 into the other)."""
    G[G_E * STRIDE + q] = E[mi, mj]
    G[G_TR * STRIDE + q] = TR[mi, mj]
    G[G_BETA * STRIDE + q] = BETA[mi, mj]
    G[G_MU * STRIDE + q] = MU[mi, mj]
    rolling = LAW[mi, mj] & ROLL_MASK
    G[G_MUR * STRIDE + q] = MUR[mi, mj] if rolling == ROLL_CDT else 0.0
    G[G_MURS * STRIDE + q] = MUR[mi, mj] if rolling == ROLL_STANDARD else 0.0
    G[G_LAW * STRIDE + q] = LAW[mi, mj]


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
    G[G_II * STRIDE + q] = inertia[i]
    G[G_IJ * STRIDE + q] = inertia[j]
    G[G_SX * STRIDE + q] = hist[k, 0]
    G[G_SY * STRIDE + q] = hist[k, 1]
    G[G_SZ * STRIDE + q] = hist[k, 2]


@njit(cache=True, inline="always")
def _damping_tangential_rolling(G, R, q, dt, dx, dy, dz, d, ri, rj, delta, r_star, sn, f_el, f_roll, f_fric, std):
    """Column q's part of the law after the normal force:
    :func:`dem.contact.law.tangential_rolling` (the same function the contact-by-contact
    law calls) on the column's inputs, and its outputs into the result table (the torque on j
    as the amount the scatter subtracts)."""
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
    fn, sx, sy, sz, ftx, fty, ftz, tix, tiy, tiz, tjx, tjy, tjz = tangential_rolling(
        f_el, f_roll, sn, f_fric, (nx, ny, nz), (vrx, vry, vrz),
        (G[G_WIX * STRIDE + q], G[G_WIY * STRIDE + q], G[G_WIZ * STRIDE + q]),
        (G[G_WJX * STRIDE + q], G[G_WJY * STRIDE + q], G[G_WJZ * STRIDE + q]), cri, crj,
        G[G_TR * STRIDE + q], G[G_BETA * STRIDE + q], G[G_MU * STRIDE + q], G[G_MUR * STRIDE + q],
        G[G_MURS * STRIDE + q], r_star, G[G_MSTAR * STRIDE + q], G[G_II * STRIDE + q], G[G_IJ * STRIDE + q],
        G[G_ISTAR * STRIDE + q], dt, (G[G_SX * STRIDE + q], G[G_SY * STRIDE + q], G[G_SZ * STRIDE + q]), std)
    R[R_SX * STRIDE + q] = sx
    R[R_SY * STRIDE + q] = sy
    R[R_SZ * STRIDE + q] = sz
    R[R_FX * STRIDE + q] = fn * nx + ftx
    R[R_FY * STRIDE + q] = fn * ny + fty
    R[R_FZ * STRIDE + q] = fn * nz + ftz
    tx = ny * ftz - nz * fty
    ty = nz * ftx - nx * ftz
    tz = nx * fty - ny * ftx
    R[R_TIX * STRIDE + q] = tix - cri * tx
    R[R_TIY * STRIDE + q] = tiy - cri * ty
    R[R_TIZ * STRIDE + q] = tiz - cri * tz
    R[R_TJX * STRIDE + q] = crj * tx - tjx
    R[R_TJY * STRIDE + q] = crj * ty - tjy
    R[R_TJZ * STRIDE + q] = crj * tz - tjz


@njit(cache=True, inline="always")
def _column_geometry(G, q):
    """(ri, rj, ri + rj, dx, dy, dz, |d|^2) of column q: the pair's radii and centre offset."""
    ri = G[G_RI * STRIDE + q]
    rj = G[G_RJ * STRIDE + q]
    dx = G[G_DX * STRIDE + q]
    dy = G[G_DY * STRIDE + q]
    dz = G[G_DZ * STRIDE + q]
    return ri, rj, ri + rj, dx, dy, dz, dx * dx + dy * dy + dz * dz


@njit(cache=True, inline="always")
def _hertz_column(G, R, q, dt, std):
    """Column q of :func:`compute`."""
    ri, rj, rsum, dx, dy, dz, d2 = _column_geometry(G, q)
    R[R_APART * STRIDE + q] = 1.0 if d2 >= rsum * rsum else 0.0
    d = math.sqrt(d2)
    delta = rsum - d
    R[R_DELTA * STRIDE + q] = delta
    dpos = max(delta, 0.0)
    r_star = ri * rj / rsum
    f_el, sn, _ = hertz_normal(dpos, G[G_E * STRIDE + q], r_star)
    _damping_tangential_rolling(G, R, q, dt, dx, dy, dz, d, ri, rj, delta, r_star, sn, f_el, f_el, -1.0, std)


@njit(cache=True, fastmath={"contract", "arcp", "afn", "reassoc"}, error_model="numpy")
def compute(G, R, dt, std):
    """The Hertz–Mindlin law with CDT (and, if ``std``, standard) rolling friction on the BATCH
    columns of G into R (see the module docstring).

    G and R are flat (row * STRIDE + column) and the loop runs over all BATCH columns (a short
    batch's unused columns repeat its first), so that the compiler can prove the rows
    disjoint and run four columns per vector instruction.  A column whose spheres are apart
    (R_APART set: they touched last step) gets values that the scatter does not read.  The two
    loops differ only in the constant ``std`` they pass, so a table without standard rolling
    runs code without it."""
    if std:
        for q in range(BATCH):
            _hertz_column(G, R, q, dt, True)
    else:
        for q in range(BATCH):
            _hertz_column(G, R, q, dt, False)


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


@njit(cache=True, inline="always")
def _jkr_column(G, R, q, dt, std):
    """Column q of :func:`compute_jkr`."""
    ri, rj, rsum, dx, dy, dz, d2 = _column_geometry(G, q)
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
    f_rep = 4.0 * e_star * a * a * a / (3.0 * r_star)
    f_jkr = f_rep - G[G_JK * STRIDE + q] * a * s_root
    f_roll_jkr, sn_jkr, f_fric_jkr = jkr_loads(f_rep, f_jkr, a, delta, e_star, r_star, gamma,
                                               int(G[G_LAW * STRIDE + q]))
    f_hz, sn_hz, _ = hertz_normal(max(delta, 0.0), e_star, r_star)
    f_el = f_jkr if jkr else f_hz
    f_roll = f_roll_jkr if jkr else f_hz
    sn = sn_jkr if jkr else sn_hz
    f_fric = f_fric_jkr if jkr else -1.0
    R[R_A * STRIDE + q] = a if jkr else a_guess
    _damping_tangential_rolling(G, R, q, dt, dx, dy, dz, d, ri, rj, delta, r_star, sn, f_el, f_roll, f_fric,
                                std)


@njit(cache=True, fastmath={"contract", "arcp", "afn", "reassoc"}, error_model="numpy")
def compute_jkr(G, R, dt, std):
    """:func:`compute` for tables with JKR cohesion: per column the Hertz law (G_GAM = 0) or the
    JKR law of :func:`dem.engine.kernel.normal_law` (G_GAM > 0) in the form of the column's
    law code (:func:`dem.contact.law.jkr_loads`), both evaluated and one selected, so that the
    loop stays branch-free (see the module docstring)."""
    if std:
        for q in range(BATCH):
            _jkr_column(G, R, q, dt, True)
    else:
        for q in range(BATCH):
            _jkr_column(G, R, q, dt, False)
