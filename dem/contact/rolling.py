"""Rolling resistance sub-models.

CDT — constant directional torque (Zhou et al. 1999; EDEM "type A"; LIGGGHTS
``rolling_friction cdt``):  tau = -mu_r F_n R_r w_hat, with w the relative
angular velocity (omega_i - omega_j) with its component along the normal
removed, R_r = R* for particle pairs and the particle radius against walls,
and F_n the elastic (Hertz) normal force.  Guard: the torque magnitude is
capped at I_r |w| / dt so that it can stop the relative spin within one step
but never reverse it (I_r: reduced moment of inertia of the pair).

EPSD — elastic–plastic spring–dashpot (Ai, Chen, Rotter & Ooi 2011, "type C"):
a rolling spring k_r = 2.25 k_n mu_r^2 R_r^2 (k_n = S_n), M_k += -k_r dtheta,
capped at mu_r R_r F_n; a viscous part -eta_r 2 sqrt(I_r k_r) w acting only
while the spring is below its cap.
"""
from __future__ import annotations

import math

from numba import njit


@njit(cache=True, inline="always")
def cdt_torque(wx, wy, wz, nx, ny, nz, mu_r, fn, r_roll, i_red, dt):
    """CDT torque on particle i (the partner gets the opposite).  Returns (tx, ty, tz)."""
    wn = wx * nx + wy * ny + wz * nz
    wx -= wn * nx
    wy -= wn * ny
    wz -= wn * nz
    wmag = math.sqrt(wx * wx + wy * wy + wz * wz)
    if wmag <= 0.0 or fn <= 0.0:
        return 0.0, 0.0, 0.0
    tmag = mu_r * fn * r_roll
    if tmag * dt > i_red * wmag:             # cap I_r |w| / dt, tested without a division
        tmag = i_red * wmag / dt
    s = -tmag / wmag
    return s * wx, s * wy, s * wz


@njit(cache=True, inline="always")
def epsd_torque(mx, my, mz, wx, wy, wz, nx, ny, nz, mu_r, fn, kn, r_roll, i_red, eta_r, dt):
    """EPSD: update the spring torque history m and return (mx, my, mz, tx, ty, tz)."""
    wn = wx * nx + wy * ny + wz * nz
    wx -= wn * nx
    wy -= wn * ny
    wz -= wn * nz
    kr = 2.25 * kn * mu_r * mu_r * r_roll * r_roll
    mx -= kr * wx * dt
    my -= kr * wy * dt
    mz -= kr * wz * dt
    mn = mx * nx + my * ny + mz * nz          # keep the spring in the tangent plane
    mx -= mn * nx
    my -= mn * ny
    mz -= mn * nz
    m_max = mu_r * r_roll * (fn if fn > 0.0 else 0.0)
    mmag = math.sqrt(mx * mx + my * my + mz * mz)
    if mmag > m_max:
        if mmag > 0.0:
            s = m_max / mmag
            mx *= s
            my *= s
            mz *= s
        return mx, my, mz, mx, my, mz
    cr = eta_r * 2.0 * math.sqrt(i_red * kr)
    return mx, my, mz, mx - cr * wx, my - cr * wy, mz - cr * wz
