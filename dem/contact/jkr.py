"""JKR cohesion in the form EDEM implements it (Johnson, Kendall & Roberts 1971).

With contact radius ``a``, surface energy ``gamma`` and the effective E*, R*:

    F_JKR(a)  = 4 E* a^3 / (3 R*) - 4 sqrt(pi gamma E*) a^(3/2)
    delta(a)  = a^2 / R* - sqrt(4 pi gamma a / E*)

(``gamma`` enters as EDEM's "surface energy"; the work of adhesion of the
classical theory is w = 2 gamma.)  Conventions followed here:

* ``a(delta)`` is the root on the stable, large-``a`` branch (a >= a_m, where
  d delta / d a = 0, a_m^3 = pi gamma R*^2 / (4 E*)), found by Newton's method.
* A contact, once made (delta >= 0), persists at negative overlap down to
  delta_c = delta(a_c) with a_c = [9 pi gamma R*^2 / (2 E*) (3/4 - 1/sqrt 2)]^(1/3),
  EDEM's break point; below delta_c the force is zero and the contact is gone.
  At a_c itself F_JKR = -1.5 pi gamma R*.  Because delta_c lies on the stable
  branch at a' (a_m < a' ), the last force the kernel applies before the break
  is F_JKR(a') ~ -1.83 pi gamma R*; the force-controlled pull-off (the minimum
  of F_JKR) is -3 pi gamma R* at a^3 = 9 pi gamma R*^2 / (4 E*).
* How the damping, the tangential spring and the Coulomb limit read a JKR contact is the
  contact law's "JKR form" (:func:`dem.contact.law.jkr_loads`): EDEM's (Hertz–Mindlin
  stiffness from sqrt(R* delta), limit mu 4 E* a^3 / (3 R*)) or Thornton & Yin's (S_n = 2 E* a,
  S_t = 8 G* a, limit mu (F_JKR + 2 F_po) with F_po = 3 pi gamma R*).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def jkr_force(a, e_star, r_star, gamma):
    """F_JKR(a) = 4 E* a^3 / (3 R*) - 4 sqrt(pi gamma E*) a^(3/2)."""
    return 4.0 * e_star * a * a * a / (3.0 * r_star) - 4.0 * math.sqrt(math.pi * gamma * e_star) * a * math.sqrt(a)


@njit(cache=True)
def jkr_overlap(a, e_star, r_star, gamma):
    """delta(a) = a^2 / R* - sqrt(4 pi gamma a / E*)."""
    return a * a / r_star - math.sqrt(4.0 * math.pi * gamma * a / e_star)


#: a_c = K_BREAK (gamma R*^2 / E*)^(1/3), K_BREAK^3 = 9 pi / 2 (3/4 - 1/sqrt 2)
K_BREAK = (4.5 * math.pi * (0.75 - 1.0 / math.sqrt(2.0))) ** (1.0 / 3.0)
#: delta_c = DELTA_BREAK (gamma^2 R* / E*^2)^(1/3): delta(a_c) in closed form
DELTA_BREAK = K_BREAK * K_BREAK - math.sqrt(4.0 * math.pi * K_BREAK)


@njit(cache=True)
def jkr_break_radius(e_star, r_star, gamma):
    """a_c = [9 pi gamma R*^2 / (2 E*) (3/4 - 1/sqrt 2)]^(1/3) (EDEM)."""
    return (9.0 * math.pi * gamma * r_star * r_star / (2.0 * e_star) * (0.75 - 1.0 / math.sqrt(2.0))) ** (1.0 / 3.0)


@njit(cache=True)
def jkr_break_overlap(e_star, r_star, gamma):
    """delta_c = delta(a_c) < 0: the contact breaks below this overlap.

    Closed form: with a_c = K (gamma R*^2 / E*)^(1/3), both terms of delta(a_c) scale as
    (gamma / E*)^(2/3) R*^(1/3), so delta_c = (K^2 - sqrt(4 pi K)) (gamma^2 R* / E*^2)^(1/3)
    (one cube root instead of a power, a square root and two divisions)."""
    g = gamma / e_star
    return DELTA_BREAK * np.cbrt(g * g * r_star)


@njit(cache=True)
def jkr_pull_off_force(r_star, gamma):
    """Force-controlled pull-off magnitude F_po = 3 pi gamma R* (min of F_JKR)."""
    return 3.0 * math.pi * gamma * r_star


@njit(cache=True)
def jkr_force_s(a, s, e_star, r_star, gamma):
    """:func:`jkr_force` with s = sqrt(a) given (as :func:`jkr_root` returns it; sqrt(s*s)
    is s exactly in IEEE arithmetic, so the value is the same up to how the compiler fuses the
    products into multiply-adds)."""
    return 4.0 * e_star * a * a * a / (3.0 * r_star) - 4.0 * math.sqrt(math.pi * gamma * e_star) * a * s


#: a warm start a > 1.02 a_m, as s^3 against c R*: a_m^(3/2) = s_m^3 = c R* / 4
WARM_LO = 1.02 ** 1.5 * 0.25


@njit(cache=True)
def jkr_root(delta, e_star, r_star, gamma, a_guess):
    """(a, sqrt a) on the stable branch (:func:`jkr_contact_radius` returns its a).

    Start: the warm start ``a_guess`` when it lies in (1.02 a_m, 4 a_m); otherwise
    a0 = sqrt(2 R* |delta|) or 4 a_m, whichever is larger, or the warm start if it is above
    1.02 a_m and below that.  The bounds are compared as s^3 = a^(3/2) against c R*
    (s_m^3 = c R* / 4), so the cube root s_m is only taken when 4 a_m itself is the start
    (a cold start near the pull-off): it was a third of a cohesive pour's force pass.
    From any start right of s_m, Newton on the convex delta(s) stays right of s_m (a step
    from the left of the root lands right of it, and from there it descends onto it), so the
    guard below only acts with the cube root taken."""
    c = math.sqrt(4.0 * math.pi * gamma / e_star)
    inv_r = 1.0 / r_star
    cr = c * r_star
    s_m = 0.0
    sg = math.sqrt(a_guess)
    sg3 = sg * sg * sg
    warm_ok = sg3 > WARM_LO * cr             # a_guess > 1.02 a_m
    if warm_ok and sg3 < 2.0 * cr:          # and a_guess < 4 a_m
        a = a_guess
        s = sg
    else:
        a0 = math.sqrt(2.0 * r_star * abs(delta))
        s0 = math.sqrt(a0)
        if s0 * s0 * s0 > 2.0 * cr:         # a0 > 4 a_m
            a = a0
            s = s0
        else:
            s_m = np.cbrt(0.25 * c * r_star)    # not 0.25 * cr: that rounds differently
            a = 4.0 * (s_m * s_m)
            s = math.sqrt(a)
        if warm_ok and a_guess < a:
            a = a_guess
            s = sg
    for _ in range(50):
        s2 = s * s
        f = s2 * s2 * inv_r - c * s - delta
        df = 4.0 * s2 * s * inv_r - c
        s_new = s - f / df
        if s_new < s_m:
            s_new = 0.5 * (s + s_m)
        if abs(s_new - s) <= 1e-8 * s:
            return s_new * s_new, s_new
        s = s_new
    return s * s, s


@njit(cache=True)
def jkr_contact_radius(delta, e_star, r_star, gamma, a_guess):
    """Contact radius on the stable branch for overlap ``delta`` (Newton).

    Newton runs on s = sqrt(a), for which delta(s) = s^4 / R* - c s with
    c = sqrt(4 pi gamma / E*): a polynomial, so an iteration needs one division
    and no square root.  delta(s) is convex, with its minimum at
    s_m = (c R* / 4)^(1/3) (a_m = s_m^2), so any start right of s_m converges.
    ``a_guess`` (e.g. last step's value, 0 if none) speeds convergence."""
    return jkr_root(delta, e_star, r_star, gamma, a_guess)[0]
