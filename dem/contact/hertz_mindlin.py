"""Hertz–Mindlin (no slip) contact: normal spring, tangential history spring, damping.

The formulation is the one of EDEM and LIGGGHTS (``model hertz tangential
history``); every function handles one contact and takes scalars so the kernel
can inline it.

Normal (Hertz 1882):   F_n = 4/3 E* sqrt(R*) delta^(3/2),  S_n = 2 E* sqrt(R* delta)
Tangential (Mindlin 1949, no slip):  S_t = 8 G* sqrt(R* delta)
Damping (Tsuji et al. 1992):  F^d = -2 sqrt(5/6) beta sqrt(S m*) v_rel, beta = ln e / sqrt(ln^2 e + pi^2)

Sign conventions: the contact normal ``n`` points from the other body to this
particle; ``vn`` is the relative normal velocity (negative while approaching),
so a positive normal force is repulsive.
"""
from __future__ import annotations

import math

from numba import njit

SQRT_5_6 = math.sqrt(5.0 / 6.0)


@njit(cache=True, inline="always")
def hertz_normal(delta, e_star, r_star):
    """Elastic Hertz force and normal stiffness S_n for overlap ``delta`` >= 0.

    Returns (F_elastic, S_n, contact_radius a = sqrt(R* delta))."""
    a = math.sqrt(r_star * delta)
    return 4.0 / 3.0 * e_star * a * delta, 2.0 * e_star * a, a


@njit(cache=True, inline="always")
def damping_coefficient(beta, stiffness, m_star):
    """gamma = -2 sqrt(5/6) beta sqrt(S m*) >= 0; the damping force is -gamma v."""
    return -2.0 * SQRT_5_6 * beta * math.sqrt(stiffness * m_star)


@njit(cache=True, inline="always")
def mindlin_tangential(sx, sy, sz, vtx, vty, vtz, nx, ny, nz, dt, kt, gamma_t, force_limit):
    """One step of the Mindlin no-slip tangential spring with a Coulomb cap.

    The history (shear displacement) ``s`` is incremented by v_t dt and then
    projected onto the current tangent plane (removing its normal part, as
    LIGGGHTS does).  F_t = -k_t s - gamma_t v_t; if |k_t s| exceeds the Coulomb
    limit ``force_limit`` the spring is rescaled to sit on the limit and the
    damping term is dropped (gross sliding).

    Returns (sx, sy, sz, Ftx, Fty, Ftz)."""
    sx += vtx * dt
    sy += vty * dt
    sz += vtz * dt
    sn = sx * nx + sy * ny + sz * nz
    sx -= sn * nx
    sy -= sn * ny
    sz -= sn * nz
    fx = -kt * sx
    fy = -kt * sy
    fz = -kt * sz
    f2 = kt * kt * (sx * sx + sy * sy + sz * sz)
    if f2 > force_limit * force_limit:       # squared test: no square root while sticking
        ratio = force_limit / math.sqrt(f2)
        fx *= ratio
        fy *= ratio
        fz *= ratio
        sx *= ratio
        sy *= ratio
        sz *= ratio
    else:
        fx -= gamma_t * vtx
        fy -= gamma_t * vty
        fz -= gamma_t * vtz
    return sx, sy, sz, fx, fy, fz
