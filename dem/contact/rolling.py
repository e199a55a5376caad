"""Rolling resistance sub-models.

Standard — EDEM's "Standard Rolling Friction Model" (Sakaguchi, Ozaki & Igarashi 1993), as
Altair's EDEM documentation gives it: "With mu_r as the Coefficient of Rolling Friction, R_i the
distance of the contact point from the center of mass, and omega_i, the unit angular velocity
vector of the object at the contact point: tau_i = -mu_r F_n R_i omega_i" (help page "Standard
Rolling Friction Model").  Each body of a contact gets its own torque from its **own** spin and
its own lever, so the two torques of a pair are neither equal nor opposite, and a pair that
turns rigidly (omega_i = omega_j) is braked.  Guard (ours; the documentation gives none): each
contact's torque is capped at I_i |omega_i| / (STANDARD_CAP_CONTACTS dt), so that up to
``STANDARD_CAP_CONTACTS`` (12) contacts together can stop the body's spin within one step but
never reverse it.  All of a body's standard torques point along -omega_i, so a cap of
I_i |omega_i| / dt per contact would let n capped contacts turn omega into (1 - n) omega: a
spin that flips and grows every step.  That happened to a 0.36 mm grain squeezed under the
pressing head (3600 rad/s, then an exploding overlap); the cap removes it, and it binds only
where the full torque would stop the spin within 12 steps (below ~1 microsecond of physics).  For a clump member the lever is the member sphere's centre-to-contact
distance, not the clump's centre of mass (EDEM's R_i): the kernel has no body position.

CDT — constant directional torque as LIGGGHTS implements it (``rolling_friction cdt``;
LIGGGHTS documentation: "torque_rf = rmu*k_n*delta_n*w_r_shear/mag(w_r_shear)*(R*) ... where
w_r = w1-w2"): tau = -mu_r F_n R_r w_hat, with w the relative angular velocity
(omega_i - omega_j) with its component along the normal removed, R_r = R* for particle pairs
and the particle radius against walls, equal and opposite on the pair.  EDEM's relative-spin
model of this kind is not its standard one (EDEM names a relative-velocity form "RVD").  Guard:
the torque magnitude is capped at I_r |w| / dt so that it can stop the relative spin within one
step but never reverse it (I_r: reduced moment of inertia of the pair).

EPSD — elastic–plastic spring–dashpot (Ai, Chen, Rotter & Ooi 2011, "type C"):
a rolling spring k_r = 2.25 k_n mu_r^2 R_r^2 (k_n = S_n), M_k += -k_r dtheta,
capped at mu_r R_r F_n; a viscous part -eta_r 2 sqrt(I_r k_r) w acting only
while the spring is below its cap.
"""
from __future__ import annotations

import math

from numba import njit

#: contacts whose capped standard torques together stop, but never reverse, a body's spin
STANDARD_CAP_CONTACTS = 12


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
def standard_torque(wx, wy, wz, mu_r, fn, r_i, inertia_i, dt):
    """EDEM standard rolling friction on one body: tau_i = -mu_r F_n R_i w_i / |w_i| with the
    body's own spin w_i (not projected) and lever R_i, capped at I_i |w_i| / (12 dt)
    (``STANDARD_CAP_CONTACTS``; see the module docstring).  Returns (tx, ty, tz)."""
    wmag = math.sqrt(wx * wx + wy * wy + wz * wz)
    if wmag <= 0.0 or fn <= 0.0:
        return 0.0, 0.0, 0.0
    tmag = mu_r * fn * r_i
    dt_cap = STANDARD_CAP_CONTACTS * dt
    if tmag * dt_cap > inertia_i * wmag:      # the cap, tested without a division
        tmag = inertia_i * wmag / dt_cap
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
