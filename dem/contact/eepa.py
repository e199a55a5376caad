"""Edinburgh elasto-plastic adhesion (EEPA) normal contact law, one contact at a time.

Sources: Morrissey J.P. (2013) "Discrete element modelling of iron ore pellets to include the
effects of moisture and fines", PhD thesis, University of Edinburgh, ch. 4; Thakur S.C., Morrissey
J.P., Sun J., Chen J.F., Ooi J.Y. (2014) "Micromechanical analysis of cohesive granular materials
using the discrete element method with an adhesive elasto-plastic contact model", Granular Matter
16:383-400, eq. (1)-(4).

With overlap ``delta`` > 0, slope exponent n, virgin loading stiffness k1, unloading/reloading
stiffness k2, contact plasticity ratio lambda_p = 1 - k1/k2 (so k2 = k1 / (1 - lambda_p)),
constant pull-off force f0 (<= 0), adhesive stiffness k_adh and tensile exponent chi::

    loading      f = f0 + k1 delta^n                 if k2 (delta^n - dp^n) >= k1 delta^n
    un/reloading f = f0 + k2 (delta^n - dp^n)        if k1 delta^n > k2 (delta^n - dp^n) > -k_adh delta^chi
    adhesive     f = f0 - k_adh delta^chi            if -k_adh delta^chi >= k2 (delta^n - dp^n)

The plastic overlap dp is the history variable: on the loading branch the unloading line
through (delta, k1 delta^n) gives dp^n = lambda_p delta^n, i.e. dp = lambda_p^(1/n) delta
(dp never decreases).  The total force is floored at ``f_min`` (Thakur et al.: the largest
attainable adhesive force; pass -inf for no floor).  At delta <= 0 there is no contact and the
force is zero.  Positive forces are repulsive.

With lambda_p = 0, f0 = 0, n = 3/2 and k1 = 4/3 E* sqrt(R*) (:func:`eepa_k1_hertz`) the law
is the elastic Hertz force, so an EEPA effect switched to zero strength reproduces the baseline
normal law.  Tangential: the kernel keeps the Mindlin spring with stiffness
``eepa_tangential_stiffness`` = (tangential stiffness multiplier) x the current normal stiffness.

Branch codes returned: 0 no contact, 1 loading, 2 unloading/reloading, 3 adhesive.
"""
from __future__ import annotations

import math

from numba import njit

NO_CONTACT, LOADING, UNLOADING, ADHESIVE = 0, 1, 2, 3


@njit(cache=True)
def eepa_k1_hertz(e_star, r_star):
    """k1 = 4/3 E* sqrt(R*) [N/m^1.5]: the EEPA loading stiffness that equals Hertz for n = 3/2."""
    return 4.0 / 3.0 * e_star * math.sqrt(r_star)


@njit(cache=True)
def eepa_unloading_stiffness(k1, lambda_p):
    """k2 = k1 / (1 - lambda_p), lambda_p in [0, 1)."""
    return k1 / (1.0 - lambda_p)


@njit(cache=True)
def eepa_normal_force(delta, delta_p, k1, lambda_p, n, f0, k_adh, chi, f_min):
    """EEPA normal force for overlap ``delta`` and plastic overlap history ``delta_p``.

    Returns (force [N], updated delta_p [m], branch code)."""
    if delta <= 0.0:
        return 0.0, delta_p, NO_CONTACT
    k2 = k1 / (1.0 - lambda_p)
    dn = delta ** n
    f_load = k1 * dn
    f_unload = k2 * (dn - delta_p ** n)
    f_adh = -k_adh * delta ** chi
    if f_unload >= f_load:
        f = f0 + f_load
        dp = lambda_p ** (1.0 / n) * delta if lambda_p > 0.0 else 0.0
        if dp > delta_p:
            delta_p = dp
        branch = LOADING
    elif f_unload > f_adh:
        f = f0 + f_unload
        branch = UNLOADING
    else:
        f = f0 + f_adh
        branch = ADHESIVE
    if f < f_min:
        f = f_min
    return f, delta_p, branch


@njit(cache=True)
def eepa_normal_stiffness(delta, delta_p, k1, lambda_p, n, k_adh, chi):
    """df/ddelta on the current branch (for damping and the tangential spring) [N/m]."""
    if delta <= 0.0:
        return 0.0
    k2 = k1 / (1.0 - lambda_p)
    dn = delta ** n
    f_load = k1 * dn
    f_unload = k2 * (dn - delta_p ** n)
    f_adh = -k_adh * delta ** chi
    if f_unload >= f_load:
        return n * k1 * delta ** (n - 1.0)
    if f_unload > f_adh:
        return n * k2 * delta ** (n - 1.0)
    return -chi * k_adh * delta ** (chi - 1.0)


@njit(cache=True)
def eepa_tangential_stiffness(multiplier, normal_stiffness):
    """k_t = (tangential stiffness multiplier) x k_n (Thakur et al. 2014)."""
    return multiplier * normal_stiffness


@njit(cache=True)
def eepa_min_force(f0, surface_energy, contact_radius):
    """f_min = f0 - 3/2 pi Delta_gamma a: the adhesion floor for contact radius a (Morrissey 2013)."""
    return f0 - 1.5 * math.pi * surface_energy * contact_radius


def eepa_plastic_restitution(lambda_p):
    """Restitution of a head-on EEPA impact with n = 3/2, f0 = 0 and no adhesion (undamped):
    e^2 = W_unload / W_load with dp = lambda_p^(2/3) d_max, W_load = k1 d_max^2.5 / 2.5,
    W_unload = k2 [(d_max^2.5 - dp^2.5) / 2.5 - dp^1.5 (d_max - dp)], k2 = k1 / (1 - lambda_p);
    independent of the impact speed."""
    x = lambda_p ** (2.0 / 3.0)
    return math.sqrt(((1.0 - x ** 2.5) - 2.5 * lambda_p * (1.0 - x)) / (1.0 - lambda_p))
