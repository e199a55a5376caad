"""The pair pass for Hertz–Mindlin pairs in batches: gather, compute, scatter.

When no pair of the interaction table has JKR cohesion, the EEPA law or EPSD rolling
(the non-cohesive deck of the benchmarks), every contact runs the same short formula:
Hertz normal force with Tsuji damping, the Mindlin no-slip spring with its Coulomb cap
and, for CDT pairs, the constant directional torque.  Contact by contact (the general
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
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..contact.hertz_mindlin import damping_coefficient, hertz_normal, mindlin_tangential
from ..contact.rolling import cdt_torque

#: contacts per batch: the scratch tables (G_ROWS + R_ROWS rows of STRIDE doubles, 22 kB) stay in L1
BATCH = 64
#: doubles from one row of a scratch table to the next: not a multiple of 512, so that rows
#: (and the two tables) are not 4 kB apart, where loads can wait on unrelated stores (4K
#: aliasing); a precaution: on this machine strides of 64 and 72 timed the same
STRIDE = BATCH + 8

# rows of the gather table
(G_DX, G_DY, G_DZ, G_RI, G_RJ, G_VX, G_VY, G_VZ, G_WIX, G_WIY, G_WIZ, G_WJX, G_WJY, G_WJZ,
 G_MSTAR, G_ISTAR, G_E, G_TR, G_BETA, G_MU, G_MUR, G_SX, G_SY, G_SZ) = range(24)
G_ROWS = 24
# rows of the result table
(R_FX, R_FY, R_FZ, R_TIX, R_TIY, R_TIZ, R_TJX, R_TJY, R_TJZ, R_SX, R_SY, R_SZ, R_DELTA, R_APART) = range(14)
R_ROWS = 14


def batched_path_applies(GAM, EPA, RMODEL) -> bool:
    """True when every pair is plain Hertz–Mindlin with CDT or no rolling resistance."""
    return not (np.any(np.asarray(GAM) > 0.0) or np.any(np.asarray(EPA)[..., 0] > 0.0)
                or np.any(np.asarray(RMODEL) == 2))


@njit(cache=True, inline="always")
def pair_constants(G, q, mi, mj, E, TR, BETA, MU, MUR, RMODEL):
    """The constants of the material pair (mi, mj) into column q (a CDT-free pair gets mu_r 0)."""
    G[G_E * STRIDE + q] = E[mi, mj]
    G[G_TR * STRIDE + q] = TR[mi, mj]
    G[G_BETA * STRIDE + q] = BETA[mi, mj]
    G[G_MU * STRIDE + q] = MU[mi, mj]
    G[G_MUR * STRIDE + q] = MUR[mi, mj] if RMODEL[mi, mj] == 1 else 0.0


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
        # Hertz normal force and stiffness
        f_el, sn, _ = hertz_normal(dpos, G[G_E * STRIDE + q], r_star)
        vn = vrx * nx + vry * ny + vrz * nz
        vtx = vrx - vn * nx
        vty = vry - vn * ny
        vtz = vrz - vn * nz
        gamma_n = damping_coefficient(G[G_BETA * STRIDE + q], sn, G[G_MSTAR * STRIDE + q])
        fn = f_el - gamma_n * vn
        # Mindlin spring with the Coulomb cap (the compiler turns its branch into selections)
        tr = G[G_TR * STRIDE + q]
        sx, sy, sz, ftx, fty, ftz = mindlin_tangential(
            G[G_SX * STRIDE + q], G[G_SY * STRIDE + q], G[G_SZ * STRIDE + q], vtx, vty, vtz, nx, ny, nz, dt,
            sn * tr * tr, gamma_n * tr, G[G_MU * STRIDE + q] * abs(fn))
        R[R_SX * STRIDE + q] = sx
        R[R_SY * STRIDE + q] = sy
        R[R_SZ * STRIDE + q] = sz
        # CDT rolling torque (mu_r = 0 for a pair without rolling resistance)
        rx, ry, rz = cdt_torque(G[G_WIX * STRIDE + q] - G[G_WJX * STRIDE + q],
                                G[G_WIY * STRIDE + q] - G[G_WJY * STRIDE + q],
                                G[G_WIZ * STRIDE + q] - G[G_WJZ * STRIDE + q], nx, ny, nz,
                                G[G_MUR * STRIDE + q], f_el, r_star, G[G_ISTAR * STRIDE + q], dt)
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
