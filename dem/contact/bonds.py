"""Parallel bond between two neighbouring particles, one bond at a time.

Source: Potyondy D.O., Cundall P.A. (2004) "A bonded-particle model for rock", Int. J. Rock
Mech. Min. Sci. 41:1329-1364, section 2.3 (parallel bond), eqs (8)-(13).

A bond is an elastic beam of radius Rb = lambda_b min(R1, R2) acting in parallel with the contact,
cross-section A = pi Rb^2, moment of inertia I = pi Rb^4 / 4, polar moment J = pi Rb^4 / 2,
normal and shear stiffness per area kn, ks [N/m3].  Its forces and moments are built up
incrementally from zero when it forms (the bond carries no load at creation)::

    dFn = kn A dUn        (tension positive: the bond pulls the particles together)
    dFs = -ks A dUs       (vector in the tangent plane, force on particle i)
    dMn = -ks J dthn      (twist about the normal)
    dMs = -kn I dths      (bending, vector in the tangent plane)

with dU = v_rel dt split into dUn = dU . n and dUs = dU - dUn n, and dtheta = (w_i - w_j) dt
split alike; n points from particle j to particle i, v_rel is the velocity of i's contact point
relative to j's.  The shear force and bending moment are first rotated into the current tangent
plane (normal part removed, magnitude kept).  Maximum stresses on the bond periphery::

    sigma = Fn / A + |Ms| Rb / I          tau = |Fs| / A + |Mn| Rb / J

The bond breaks when sigma >= sigma_c (critical normal stress) or tau >= tau_c (critical shear
stress) and is then removed for good.  Force on particle i from the normal part: -Fn n.
"""
from __future__ import annotations

import math

from numba import njit


@njit(cache=True)
def bond_geometry(r1, r2, radius_multiplier):
    """(Rb, A, I, J) of a parallel bond between radii r1, r2 (Rb = lambda min(r1, r2))."""
    rb = radius_multiplier * min(r1, r2)
    area = math.pi * rb * rb
    inertia = 0.25 * math.pi * rb ** 4
    return rb, area, inertia, 2.0 * inertia


@njit(cache=True)
def _tangent(x, y, z, nx, ny, nz):
    """Rotate (x, y, z) into the plane normal to n, keeping its magnitude."""
    mag = math.sqrt(x * x + y * y + z * z)
    d = x * nx + y * ny + z * nz
    x -= d * nx
    y -= d * ny
    z -= d * nz
    m2 = math.sqrt(x * x + y * y + z * z)
    if m2 > 0.0 and mag > 0.0:
        s = mag / m2
        return x * s, y * s, z * s
    return 0.0, 0.0, 0.0


@njit(cache=True)
def bond_update(fn, fsx, fsy, fsz, mn, msx, msy, msz, nx, ny, nz, vx, vy, vz, wx, wy, wz, dt,
                kn, ks, area, inertia, polar):
    """One time step of the bond's force/moment increments (module docstring).

    Returns the updated (fn, fsx, fsy, fsz, mn, msx, msy, msz)."""
    fsx, fsy, fsz = _tangent(fsx, fsy, fsz, nx, ny, nz)
    msx, msy, msz = _tangent(msx, msy, msz, nx, ny, nz)
    dux, duy, duz = vx * dt, vy * dt, vz * dt
    dun = dux * nx + duy * ny + duz * nz
    dusx, dusy, dusz = dux - dun * nx, duy - dun * ny, duz - dun * nz
    dtx, dty, dtz = wx * dt, wy * dt, wz * dt
    dtn = dtx * nx + dty * ny + dtz * nz
    dtsx, dtsy, dtsz = dtx - dtn * nx, dty - dtn * ny, dtz - dtn * nz
    fn += kn * area * dun
    fsx -= ks * area * dusx
    fsy -= ks * area * dusy
    fsz -= ks * area * dusz
    mn -= ks * polar * dtn
    msx -= kn * inertia * dtsx
    msy -= kn * inertia * dtsy
    msz -= kn * inertia * dtsz
    return fn, fsx, fsy, fsz, mn, msx, msy, msz


@njit(cache=True)
def bond_stresses(fn, fs_mag, mn, ms_mag, rb, area, inertia, polar):
    """(sigma, tau): maximum normal (tension positive) and shear stress on the bond [Pa]."""
    sigma = fn / area + abs(ms_mag) * rb / inertia
    tau = abs(fs_mag) / area + abs(mn) * rb / polar
    return sigma, tau


@njit(cache=True)
def bond_breaks(sigma, tau, sigma_c, tau_c):
    """True when the bond fails in tension/bending (sigma >= sigma_c) or shear/twist (tau >= tau_c)."""
    return sigma >= sigma_c or tau >= tau_c


@njit(cache=True)
def bond_force_on_i(fn, fsx, fsy, fsz, nx, ny, nz):
    """Total bond force on particle i: -Fn n (tension pulls i towards j) plus the shear force."""
    return -fn * nx + fsx, -fn * ny + fsy, -fn * nz + fsz
