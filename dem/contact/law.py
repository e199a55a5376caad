"""The composed contact law: one place where the sub-models meet.

A contact's force is built from independent sub-models, each in its own module and each chosen
by name per material pair (:class:`dem.materials.Interaction`):

* normal: Hertz (:mod:`.hertz_mindlin`), JKR cohesion (:mod:`.jkr`) when the surface energy is
  > 0, or EEPA (:mod:`.eepa`);
* the **JKR form** — how the tangential spring, the damping and the Coulomb limit read a JKR
  contact:

  - ``"edem"`` — as EDEM implements "Hertz-Mindlin with JKR Cohesion".  Its documentation:
    "Hertz-Mindlin with JKR Cohesion uses the same calculations as the Hertz-Mindlin (no slip)
    contact model for the following types of forces: Tangential elastic force, Normal
    dissipation force, Tangential dissipation force", i.e. from S_n = 2 E* sqrt(R* delta) and
    S_t = 8 G* sqrt(R* delta) (zero at delta <= 0: no spring and no dashpot in the neck); and the
    friction limit depends on the positive (repulsive) part of the JKR normal force,
    mu * 4 E* a^3 / (3 R*) (Altair EDEM help, "Hertz-Mindlin with JKR Model").
  - ``"thornton_yin"`` — S_n = 2 E* a, S_t = 8 G* a with the JKR contact radius a (also in the
    neck) and the limit mu (F_JKR + 6 pi gamma R*) (Thornton & Yin 1991).  Not EDEM's form.

* tangential: Mindlin no-slip spring with Tsuji damping and a Coulomb cap
  (:func:`.hertz_mindlin.mindlin_tangential`);
* rolling (:mod:`.rolling`): ``"standard"`` (EDEM's standard rolling friction: each body's own
  spin and lever), ``"cdt"`` (LIGGGHTS' relative-spin CDT), ``"epsd"`` or ``"none"``;
* the **rolling load** F_n of a JKR contact: ``"net"`` (the JKR normal force F_JKR, clamped at
  >= 0: a contact under tension has no rolling resistance; default) or ``"repulsive"`` (the
  repulsive part 4 E* a^3 / (3 R*)).  EDEM's rolling page writes "F_n", the normal force, and
  its JKR page names the repulsive part for the friction only, so the normal force it is;
  the repulsive part is kept as the alternative reading, and ``"magnitude"`` |F_JKR| (the
  length of the normal force, tension included) as a third (docs/convergence.md measures all).
  Without cohesion both are the Hertz force.

The kernel reads one integer **law code** per material pair (``law_code``: the rolling model in
bits 0-1, the JKR form and the rolling load as flags); the result files record it by name
(``law_names``).  :func:`tangential_rolling` is the part after the normal force that both pair
passes (contact by contact, :func:`dem.engine.kernel.pair_contact`, and in batches,
:mod:`dem.engine.batched_pairs`) and the walls call.
"""
from __future__ import annotations

import math

from numba import njit

from .hertz_mindlin import damping_coefficient, mindlin_tangential
from .rolling import cdt_torque, standard_torque

#: rolling sub-models and their codes (bits 0-1 of the law code)
ROLLING_CODES = {"none": 0, "cdt": 1, "epsd": 2, "standard": 3}
ROLL_NONE, ROLL_CDT, ROLL_EPSD, ROLL_STANDARD = 0, 1, 2, 3
ROLL_MASK = 3
#: JKR forms (flag 4 of the law code)
JKR_FORMS = {"edem": 0, "thornton_yin": 4}
JKR_THORNTON_YIN = 4
#: the rolling load of a JKR contact (flags 8 and 16 of the law code)
ROLLING_LOADS = {"repulsive": 0, "net": 8, "magnitude": 16}
LOAD_NET = 8   # the code of "net" (the default) is a flag so that LIGGGHTS' forms keep code 1
LOAD_MAGNITUDE = 16

#: the forms the paper's parameter sets run with (the reference code's, EDEM 2021)
EDEM_FORMS = {"rolling_model": "standard", "jkr_form": "edem", "rolling_load": "net"}
#: the forms the LIGGGHTS benchmark compares (``model hertz tangential history rolling_friction cdt``)
LIGGGHTS_FORMS = {"rolling_model": "cdt", "jkr_form": "thornton_yin", "rolling_load": "repulsive"}


def law_code(rolling_model: str = "standard", jkr_form: str = "edem", rolling_load: str = "net") -> int:
    """The kernel's integer code of a sub-model choice; an unknown name raises ValueError."""
    for field, value, table in (("rolling_model", rolling_model, ROLLING_CODES), ("jkr_form", jkr_form, JKR_FORMS),
                                ("rolling_load", rolling_load, ROLLING_LOADS)):
        if value not in table:
            raise ValueError(f"{field} = {value!r}; allowed: {', '.join(table)}")
    return ROLLING_CODES[rolling_model] | JKR_FORMS[jkr_form] | ROLLING_LOADS[rolling_load]


def law_names(code: int) -> dict:
    """The sub-model names of a law code (the inverse of :func:`law_code`)."""
    code = int(code)
    inv = lambda table, v: next(k for k, c in table.items() if c == v)
    return {"rolling_model": inv(ROLLING_CODES, code & ROLL_MASK),
            "jkr_form": inv(JKR_FORMS, code & JKR_THORNTON_YIN),
            "rolling_load": inv(ROLLING_LOADS, code & (LOAD_NET | LOAD_MAGNITUDE))}


@njit(cache=True, inline="always")
def jkr_loads(f_rep, f_el, a, delta, e_star, r_star, gamma, code):
    """(F_roll, S_n, F_fric) of a JKR contact with contact radius a, repulsive part
    f_rep = 4 E* a^3 / (3 R*) and net force f_el, in the form the law code names: the rolling
    load, the normal stiffness of the damping and the tangential spring, and the Coulomb base
    (the tangential force is capped at mu F_fric)."""
    ty = (code & JKR_THORNTON_YIN) != 0
    sn = 2.0 * e_star * a if ty else 2.0 * e_star * math.sqrt(r_star * max(delta, 0.0))
    f_fric = f_el + 6.0 * math.pi * gamma * r_star if ty else f_rep
    f_roll = max(f_el, 0.0) if (code & LOAD_NET) != 0 else (abs(f_el) if (code & LOAD_MAGNITUDE) != 0 else f_rep)
    return f_roll, sn, f_fric


@njit(cache=True, inline="always")
def tangential_rolling(f_el, f_roll, sn, f_fric, n, vr, wi, wj, cri, crj, tr, beta, mu, mu_r_cdt, mu_r_std,
                       r_roll, m_star, inertia_i, inertia_j, i_red, dt, spring, std_on):
    """The law after the normal force: Tsuji damping, the Mindlin spring with its Coulomb cap
    (mu |F_n| for Hertz, flagged by ``f_fric`` < 0; else mu max(F_fric, 0)) and rolling
    resistance, CDT with coefficient ``mu_r_cdt`` (lever ``r_roll``, reduced inertia ``i_red``)
    and/or standard with ``mu_r_std`` (each body's own spin w_i, w_j, lever cri, crj and moment
    of inertia); vectors come as 3-tuples (a call with more than 30 arguments cannot be
    inlined); a coefficient of 0 switches that model off, and ``std_on`` False skips the
    standard torques altogether (a compile-time constant in the batched pass, so that a table
    without them runs the CDT-only code).  Inputs: the unit normal n (towards
    body i), the contact-point velocity of i relative to j, the spins, and the shear spring s.

    Returns (F_n, sx, sy, sz, ftx, fty, ftz, tix, tiy, tiz, tjx, tjy, tjz): the normal force
    (elastic + damping), the new spring, the tangential force on i, and the rolling torques on
    i and on j (the partner gets -ft)."""
    nx, ny, nz = n
    vrx, vry, vrz = vr
    wix, wiy, wiz = wi
    wjx, wjy, wjz = wj
    sx, sy, sz = spring
    vn = vrx * nx + vry * ny + vrz * nz
    vtx = vrx - vn * nx
    vty = vry - vn * ny
    vtz = vrz - vn * nz
    gamma_n = damping_coefficient(beta, sn, m_star)
    fn = f_el - gamma_n * vn
    limit = mu * (abs(fn) if f_fric < 0.0 else max(f_fric, 0.0))
    sx, sy, sz, ftx, fty, ftz = mindlin_tangential(sx, sy, sz, vtx, vty, vtz, nx, ny, nz, dt, sn * tr * tr,
                                                   gamma_n * tr, limit)
    cx, cy, cz = cdt_torque(wix - wjx, wiy - wjy, wiz - wjz, nx, ny, nz, mu_r_cdt, f_roll, r_roll, i_red, dt)
    aix = aiy = aiz = ajx = ajy = ajz = 0.0
    if std_on:
        aix, aiy, aiz = standard_torque(wix, wiy, wiz, mu_r_std, f_roll, cri, inertia_i, dt)
        ajx, ajy, ajz = standard_torque(wjx, wjy, wjz, mu_r_std, f_roll, crj, inertia_j, dt)
    return (fn, sx, sy, sz, ftx, fty, ftz, cx + aix, cy + aiy, cz + aiz, ajx - cx, ajy - cy, ajz - cz)
