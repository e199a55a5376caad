"""Verification suite: the engine against analytic results (``dibble verify``).

Every check runs the real engine (:class:`dem.engine.simulation.Simulation`,
one thread, no gravity unless stated) on a tiny problem and compares one number
with theory.  :func:`run_verification` returns rows
``{"test", "quantity", "expected", "got", "rel_error", "tolerance", "pass"}``
with ``rel_error = |got - expected| / |expected|``; :func:`main_json` prints
them as one JSON array and returns 0 only if every row passes.

Chung & Ooi (2011, Granular Matter 13:643-656) benchmark tests
----------------------------------------------------------------
Materials (E [Pa], nu, rho [kg/m3]); those of tests 1-4 are the paper's
Table 1 (as also used by Yade's implementation of the benchmark), the
aluminium alloy / nylon pair of test 8 is our pick of two dissimilar materials
from the paper's set.  Test numbering and content follow our issue's list
(tests 4-6 are three read-outs of one oblique-impact series):

=====================  ========  =====  =====
glass                  4.8e10    0.20   2800
limestone              2.0e10    0.25   2500
aluminium alloy (T2)   7.0e10    0.30   2699
magnesium alloy        4.0e10    0.35   1800
aluminium oxide        3.8e11    0.23   4000
cast iron              1.0e11    0.25   7000
aluminium alloy        7.0e10    0.33   2700
nylon                  2.5e9     0.40   1000
=====================  ========  =====  =====

The "rigid" plane is the sphere's material with the shear modulus raised to
1e13 Pa (the largest the material check allows; 65-11000 x the spheres').
Theory always uses the engine's own pair E* = effective_youngs(sphere, wall)
and G*, so the finite wall stiffness is no error.  The time step is the Hertz
contact time / 400 (normal impacts) or / 800 (oblique impacts), far below the
engine's limit of 0.5 x the Rayleigh time.

1. Two identical spheres, R = 10 mm, each at 10 m/s towards the other (glass;
   limestone), e = 1.  Hertz: delta_max = (15 m* v^2 / (16 E* sqrt R*))^(2/5),
   F_max = 4/3 E* sqrt(R*) delta_max^(3/2), t_c = 2.8683 (m*^2/(R* E*^2 v))^(1/5)
   (2.8683 = 2 (2/5) B(2/5, 1/2) (15/16)^(2/5), the exact value of the paper's
   2.868), v the relative approach speed; rebound speed = impact speed.
   delta_max is read from positions, F_max from the particle force, t_c from
   the free-flight gap (start) and the linearly interpolated zero crossing of
   the overlap (end).  Tolerance 0.5 %: the sampling error of a smooth maximum
   with 400 samples per contact is ~1e-5, of the end crossing ~1/400 of a step.
2. Sphere on a rigid plane, R = 0.1 m, 0.2 m/s (aluminium alloy; magnesium
   alloy), e = 1: the same Hertz quantities with m* = m, R* = R; force from the
   wall's reaction record ``sim.wall_force``.  Tolerance 0.5 %.
3. Normal restitution in = out for e = 0.2, 0.4, 0.6, 0.8, 1.0: sphere-plane
   (aluminium oxide, R = 2.5 mm, 3.9 m/s) and sphere-sphere (cast iron,
   relative 3.9 m/s).  The damping -2 sqrt(5/6) beta sqrt(S_n m*) v with
   beta(e) is exact for Hertz (the continuous model returns e to 1e-9), so 1 %
   is only the time-discretisation allowance (observed errors < 0.1 %).

Oblique impacts (tests 4-8).  Rigid-body Coulomb theory with normal impact
speed v_n and incident contact-point slip w_in: when sliding lasts the whole
contact the tangential impulse is mu (1+e) m* v_n, so for a solid sphere on a
plane

    dv_t = -mu (1+e) v_n,   d(omega) R = 5/2 mu (1+e) v_n,
    w_out = w_in - 7/2 mu (1+e) v_n.

For the engine's law (Hertz + Mindlin no-slip spring with the Coulomb cap)
this is *exact*, not an approximation, whenever w_in / (mu v_n) >= 7/2 (1+e)
(and >= E*/(6 G*), always smaller here): the cap mu F_n / k_t = mu E* delta /
(6 G*) grows no faster than the slip during loading and the slip never
reverses before separation.  That bound is the transition (tan theta_c =
7/2 mu (1+e) for an unspun sphere); at theta_c exactly the sphere leaves in
pure rolling, omega R = v_t,out — the limiting rolling value, checked as
omega R / v_t,out = 1.  Rows in the gross-sliding regime are compared with the
closed forms above (tolerance 1 %; the lever arm R - delta and the contact
start/end within one step give < 0.3 %).

In the sticking / micro-slip regime (theta < theta_c) there is no closed form
for this law; Maw, Barber & Fawcett's curves belong to the incremental
Mindlin-Deresiewicz law, which the Hertz-Mindlin (no slip) model only
approximates.  What is compared there is the exact continuum solution of the
*same* contact law for a sphere on a plane (e = 1), integrated independently
of the engine by :func:`oblique_reference` (event-driven stick/slip switching,
scipy DOP853, rtol 1e-10): its only parameters are mu, Maw's kappa = 7/2 *
4G*/E* and w_in / v_n, so it plays the role of the theory curve.  Tolerance
2 %: the engine switches stick/slip on step boundaries, and the reference
contains no time-step error.

4. Sphere-plane, aluminium oxide, R = 2.5 mm, resultant speed 3.9 m/s at
   incident angles theta (from the normal), mu = 0.092, e = 0.98 (sliding
   regime, theta = 40-80 deg: theta_c = 32.5 deg) and e = 1 (sticking regime,
   theta = 5, 15, 25 deg): tangential restitution e_t = v_t,out / v_t,in.
5. Same impacts: rebound spin omega R / v_n.
6. Same impacts: rebound angle of the contact patch, tan theta_r =
   w_out / v_n,out (degrees), in the sliding regime; omega R / v_t,out = 1 at
   theta_c.
7. Two identical spheres (aluminium oxide, R = 2.5 mm, relative normal speed
   0.01 m/s so that the line of centres turns by < 3e-4 rad during contact),
   mu = 0.092, e = 0.98, at 45 and 60 deg between the relative velocity and the
   line of centres, and at the transition: relative tangential restitution
   (expected 1 - mu (1+e) / tan theta), spin of each sphere omega R / v_n
   (expected 5/4 mu (1+e)), and omega R = relative v_t,out at theta_c.
8. Sphere with initial spin omega_0 and no tangential velocity hitting a plane
   at v_n = 0.2 m/s (aluminium alloy 7.0e10/0.33/2700 and nylon 2.5e9/0.4/1000,
   R = 0.1 m, mu = 0.4, e = 1): in the sliding regime v_t,out / v_n (expected
   mu (1+e)) and the spin change (5/2 mu (1+e) v_n / R); pure rolling at the
   transition spin omega_0 R = 7/2 mu (1+e) v_n; below it, v_t,out and
   omega_out against :func:`oblique_reference`.

   Why e = 1 here: the engine caps friction at mu |F_n| (as LIGGGHTS'
   ``tangential history``), F_n including the dashpot.  Near the end of an
   inelastic contact the dashpot makes F_n tensile and friction still acts, so
   the tangential impulse exceeds the Coulomb value mu (1+e) m v_n: by 14-17 %
   at e = 0.5 in this test, < 0.1 % at e = 0.98 (tests 4-7).  That is a
   property of the convention, not of the integration, and is left out of the
   pass/fail rows.

More checks
-----------
* JKR (dem.contact.jkr): pure-function pins — the minimum of F_JKR(a) is
  -3 pi gamma R* (found by bounded minimisation), F_JKR(a_c) = -1.5 pi gamma
  R*, jkr_break_radius and jkr_break_overlap = delta(a_c) against independent
  evaluations.  Engine: a sphere of the substrate's elasticity (G = 10 MPa,
  nu = 0.4, R = 0.5 mm) against a steel plane with gamma = 0.4279 J/m2 (the
  paper's calibrated G), e = 1.  The sphere is held (position and velocity
  reset after every step; density 1e5 kg/m3 so that the one-step drift
  between resets is < 1e-4 |delta_c|) and the plane is pulled away
  (displacement control): fast down to 0.995 delta_c, then 1e-5 |delta_c| per
  step.  Overlaps are read from the actual positions.  Compared: the largest
  tensile force = 3 pi gamma R* (0.5 %), the overlap at which the contact
  breaks = delta_c (0.5 %), the last force before the break = F_JKR at the
  stable-branch root a' of delta(a') = delta_c (brentq; 1 %, the force varies
  steeply with delta there).
* CDT rolling: a glass sphere (R = 5 mm) set on a steel plane under gravity at
  its static overlap, in pure rolling (omega = v0 / R), v0 = 0.05 m/s,
  mu_r = 0.2, mu = 0.5: its speed at t_stop / 2 is v0 / 2 (deceleration
  5/7 mu_r g) and it stops after s = 7 v0^2 / (10 mu_r g) (1 % each).
* Standard rolling friction (EDEM's, :func:`dem.contact.rolling.standard_torque`): the same
  rolling sphere decelerates at 5/7 mu_r g R_i / R with the lever R_i = R - delta and stops
  after 7 v0^2 / (10 mu_r g R_i / R) (1 % each); a sphere spinning about the plane's normal
  (omega0 = 20 rad/s) is braked at I dw/dt = -mu_r m g R_i (omega halves in half the stopping
  time, 1 %), which the CDT leaves free (the normal component removed: omega unchanged); two
  spheres turning rigidly about their common centre (no contact-point slip) each get
  -mu_r F_n R_i w_hat (1e-9) where the CDT, seeing no relative spin, gives zero.
* JKR forms (:func:`dem.contact.law.jkr_loads`) at a compressed, an adhesive and a neck
  overlap: EDEM's S_n = 2E* sqrt(R* max(delta, 0)) (zero in the neck) and Coulomb base = the
  repulsive part 4E*a^3/(3R*); the rolling load max(F_JKR, 0) (default) or the repulsive part;
  Thornton & Yin's S_n = 2E*a and base F_JKR + 6 pi gamma R* (1e-12).  Engine: a sphere
  adhered at zero net force to a plane that is dragged sideways (the sphere held) reaches the
  sliding force mu 4E*a0^3/(3R) in EDEM's form and mu 6 pi gamma R in Thornton & Yin's (2 %).
* Clumps: mass and principal inertia of (a) two non-overlapping spheres of
  different radii (parallel-axis theorem, 1e-9) and (b) two equal overlapping
  spheres, exact union = two spheres minus the lens (volume
  pi (4r + d)(2r - d)^2 / 12; lens inertia by exact polynomial integration),
  against the engine's grid integration (0.5 %), both through
  Simulation.add_clumps (body_mass, body_inertia).
* Energy: six glass spheres (R = 1 mm, random velocities of 6 m/s rms) in a
  closed 10 mm steel box, no gravity, e = 1, mu = 0, mu_r = 0, dt = 0.05 x the
  Rayleigh time (50-100 steps per impact), 1e5 steps with about 80 sphere-wall and
  sphere-sphere impacts; the total energy (kinetic + 8/15 E* sqrt(R*)
  delta^(5/2) of every open contact) changes by < 1e-4 of its initial value.
  (Velocity Verlet conserves energy only up to an error made at each contact
  onset, where the Hertz force is not smooth; with 0.1 x the Rayleigh time and
  3 m/s the drift is ~1e-4, so the step here is the one such checks need.)
"""
from __future__ import annotations

import json
import math
import sys

import numpy as np

from .contact.jkr import jkr_break_overlap, jkr_break_radius, jkr_force
from .engine.simulation import Simulation
from .geometry.motion import VelocityProfile
from .geometry.walls import Box, Plane
from .materials import Interaction, InteractionTable, Material, effective_shear, effective_youngs, rayleigh_time
from .particles import ClumpTemplate

#: exact Hertz contact-time coefficient (the paper's 2.868)
HERTZ_TC = 2.0 * 0.4 * math.gamma(0.4) * math.gamma(0.5) / math.gamma(0.9) * (15.0 / 16.0) ** 0.4
RIGID_G = 1e13          # shear modulus of the "rigid" planes [Pa]


def _mat(name, e, nu, rho):
    return Material.from_youngs(name, e, nu, rho)


GLASS = _mat("glass", 4.8e10, 0.20, 2800.0)
LIMESTONE = _mat("limestone", 2.0e10, 0.25, 2500.0)
AL_ALLOY_T2 = _mat("aluminium_alloy", 7.0e10, 0.30, 2699.0)
MG_ALLOY = _mat("magnesium_alloy", 4.0e10, 0.35, 1800.0)
AL_OXIDE = _mat("aluminium_oxide", 3.8e11, 0.23, 4000.0)
CAST_IRON = _mat("cast_iron", 1.0e11, 0.25, 7000.0)
AL_ALLOY = _mat("aluminium_alloy", 7.0e10, 0.33, 2700.0)
NYLON = _mat("nylon", 2.5e9, 0.40, 1000.0)
SUBSTRATE = Material("substrate", shear_modulus=10e6, poisson_ratio=0.4, density=632.0)
STEEL = Material.from_youngs("steel", 193e9, 0.3, 7850.0)


def _rigid(m: Material) -> Material:
    return Material(m.name + "_wall", RIGID_G, m.poisson_ratio, m.density)


def _row(test, quantity, expected, got, tolerance):
    expected, got = float(expected), float(got)
    rel = abs(got - expected) / abs(expected) if expected != 0 else abs(got)
    ok = bool(math.isfinite(got) and rel <= tolerance)
    return {"test": test, "quantity": quantity, "expected": expected, "got": got,
            "rel_error": float(rel), "tolerance": float(tolerance), "pass": ok}


# ---------------------------------------------------------------- theory
def hertz_impact(m_star, r_star, e_star, v):
    """(delta_max, F_max, t_c) of an elastic Hertz impact at approach speed v."""
    d = (15.0 * m_star * v * v / (16.0 * e_star * math.sqrt(r_star))) ** 0.4
    f = 4.0 / 3.0 * e_star * math.sqrt(r_star) * d ** 1.5
    tc = HERTZ_TC * (m_star * m_star / (r_star * e_star * e_star * v)) ** 0.2
    return d, f, tc


def oblique_reference(vn, vt, omega_r, radius, mass, inertia, e_star, g_star, mu):
    """Continuum solution of the engine's sphere-plane law for one impact, e = 1.

    Hertz normal force; tangential spring F_t = -k_t s, k_t = 8 G* sqrt(R delta),
    ds/dt = slip velocity w = v_t - (R - delta) omega; when k_t |s| reaches
    mu F_n the spring stays on the cap s = sign(s) mu E* delta / (6 G*) until
    the slip no longer outruns the cap.  Stick/slip switches are located as
    events.  ``omega_r`` is omega R with omega about the axis that makes
    omega R = v_t pure rolling.  Returns (v_t,out, omega_out R)."""
    from scipy.integrate import solve_ivp

    dstar = (15.0 * mass * vn * vn / (16.0 * e_star * math.sqrt(radius))) ** 0.4
    kt_bar = 7.5 * g_star / e_star          # 8 G* sqrt(R d*) d*^2 / (m vn^2)
    lam = mass * radius ** 2 / inertia
    eps = dstar / radius
    cap = 1.25 * mu / kt_bar                # s_cap / d* per unit x

    def forces(y, mode, sigma):
        x = max(y[0], 0.0)
        fn = 1.25 * x ** 1.5
        if mode == 0:
            ft = -kt_bar * math.sqrt(x) * y[4]
        else:
            ft = -sigma * mu * fn
        return x, fn, ft

    def rhs(mode, sigma):
        def f(t, y):
            x, fn, ft = forces(y, mode, sigma)
            lr = 1.0 - eps * x
            w = y[2] - lr * y[3]
            ds = w if mode == 0 else sigma * cap * y[1]
            return [y[1], -fn, ft, -lr * lam * ft, ds]
        return f

    def ev_end(t, y):
        return y[0] if t > 0.1 else 1.0
    ev_end.terminal, ev_end.direction = True, -1

    def ev_slip(t, y):         # stick -> slip: spring reaches the cap
        x = max(y[0], 0.0)
        return kt_bar * math.sqrt(x) * abs(y[4]) - mu * 1.25 * x ** 1.5
    ev_slip.terminal, ev_slip.direction = True, 1

    def make_ev_stick(sigma):  # slip -> stick: slip slower than the cap's growth
        def ev(t, y):
            lr = 1.0 - eps * max(y[0], 0.0)
            return sigma * (y[2] - lr * y[3]) - cap * y[1]
        ev.terminal, ev.direction = True, -1
        return ev

    w0 = (vt - omega_r) / vn
    ratio = 6.0 * g_star * abs(w0) / (mu * e_star)
    mode, sigma = (1, math.copysign(1.0, w0)) if ratio > 1.0 else (0, 0.0)
    y = np.array([0.0, 1.0, vt / vn, omega_r / vn, 0.0])
    t = 0.0
    for _ in range(200):
        if mode == 0:
            evs = [ev_end, ev_slip]
        else:
            evs = [ev_end, make_ev_stick(sigma)]
        sol = solve_ivp(rhs(mode, sigma), (t, 10.0), y, method="DOP853", rtol=1e-10, atol=1e-13,
                        events=evs, max_step=0.01)
        t, y = sol.t[-1], sol.y[:, -1].copy()
        if sol.status != 1 or sol.t_events[0].size:
            break
        if mode == 0:
            mode, sigma = 1, math.copysign(1.0, y[4])
            y[4] = sigma * cap * max(y[0], 0.0)
        else:
            mode = 0
        t += 1e-12
    return y[2] * vn, y[3] * vn


# ---------------------------------------------------------------- engine runs
def _table(materials, mu=0.0, e=1.0, gamma=0.0, mu_r=0.0, **forms):
    it = Interaction(sliding_friction=mu, rolling_friction=mu_r, restitution=e, surface_energy=gamma, **forms)
    return InteractionTable(list(materials), default=it)


def _plane_impact(mat, radius, vn, vt=0.0, spin=0.0, mu=0.0, e=1.0, per_contact=400, record=False):
    """Sphere hitting the plane z = 0 with velocity (vt, 0, -vn), spin (0, spin, 0).

    Returns a dict with the final velocity/spin and (if ``record``) the
    overlap and normal-force histories sampled every step."""
    wall = _rigid(mat)
    table = _table([mat, wall], mu=mu, e=e)
    e_star = effective_youngs(mat, wall)
    mass = mat.density * 4.0 / 3.0 * math.pi * radius ** 3
    _, _, tc = hertz_impact(mass, radius, e_star, vn)
    dt = tc / per_contact
    gap = 20.0 * dt * vn
    sim = Simulation(table, gravity=(0.0, 0.0, 0.0), dt=dt, threads=1)
    sim.add_wall(Plane(material=wall.name, point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0)))
    sim.add_spheres([(0.0, 0.0, radius + gap)], radius, mat.name, velocities=[(vt, 0.0, -vn)],
                    angular_velocities=[(0.0, spin, 0.0)])
    steps = int((gap / vn + 1.4 * tc) / dt) + 40
    out = {"dt": dt, "t0": gap / vn, "mass": mass, "e_star": e_star, "g_star": effective_shear(mat, wall)}
    if record:
        t, d, f = [], [], []

        def cb(s):
            t.append(s.time)
            d.append(radius - s.a["pos"][0, 2])
            f.append(-s.wall_force[0, 2])
        sim.run(steps=steps, output_every=1, on_output=cb)
        out.update(t=np.array(t), delta=np.array(d), force=np.array(f))
    else:
        sim.run(steps=steps)
    out["vel"] = sim.a["vel"][0].copy()
    out["omega"] = sim.a["omega"][0].copy()
    return out


def _pair_impact(mat, radius, vn_rel, vt_rel=0.0, mu=0.0, e=1.0, per_contact=400, record=False):
    """Identical spheres A (above) and B: relative velocity (vt_rel, 0, -vn_rel), aligned at touch."""
    table = _table([mat], mu=mu, e=e)
    e_star = effective_youngs(mat, mat)
    mass = mat.density * 4.0 / 3.0 * math.pi * radius ** 3
    _, _, tc = hertz_impact(0.5 * mass, 0.5 * radius, e_star, vn_rel)
    dt = tc / per_contact
    gap = 20.0 * dt * vn_rel
    t0 = gap / vn_rel
    x0 = 0.5 * vt_rel * t0
    sim = Simulation(table, gravity=(0.0, 0.0, 0.0), dt=dt, threads=1)
    sim.add_spheres([(-x0, 0.0, radius + 0.5 * gap), (x0, 0.0, -radius - 0.5 * gap)], radius, mat.name,
                    velocities=[(0.5 * vt_rel, 0.0, -0.5 * vn_rel), (-0.5 * vt_rel, 0.0, 0.5 * vn_rel)])
    steps = int((t0 + 1.4 * tc) / dt) + 40
    out = {"dt": dt, "t0": t0, "mass": mass, "e_star": e_star}
    if record:
        t, d, f = [], [], []

        def cb(s):
            p = s.a["pos"]
            t.append(s.time)
            d.append(2.0 * radius - float(np.linalg.norm(p[0] - p[1])))
            f.append(float(np.linalg.norm(s.force[0])))
        sim.run(steps=steps, output_every=1, on_output=cb)
        out.update(t=np.array(t), delta=np.array(d), force=np.array(f))
    else:
        sim.run(steps=steps)
    out["vel"] = sim.a["vel"].copy()
    out["omega"] = sim.a["omega"].copy()
    return out


def _contact_duration(res):
    t, d = res["t"], res["delta"]
    pos = np.nonzero(d > 0)[0]
    k = pos[-1]
    t_end = t[k] + (t[k + 1] - t[k]) * d[k] / (d[k] - d[k + 1])
    return t_end - res["t0"]


# ---------------------------------------------------------------- the tests
def _test1(rows):
    name = "C&O 1: sphere-sphere elastic normal"
    for mat in (GLASS, LIMESTONE):
        r, v = 0.010, 10.0
        res = _pair_impact(mat, r, 2.0 * v, record=True)
        m = res["mass"]
        d, f, tc = hertz_impact(0.5 * m, 0.5 * r, res["e_star"], 2.0 * v)
        rows.append(_row(name, f"{mat.name}: max overlap [m]", d, res["delta"].max(), 5e-3))
        rows.append(_row(name, f"{mat.name}: max force [N]", f, res["force"].max(), 5e-3))
        rows.append(_row(name, f"{mat.name}: contact duration [s]", tc, _contact_duration(res), 5e-3))
        rows.append(_row(name, f"{mat.name}: rebound speed [m/s]", v, res["vel"][0, 2], 5e-3))


def _test2(rows):
    name = "C&O 2: sphere-plane elastic normal"
    for mat in (AL_ALLOY_T2, MG_ALLOY):
        r, v = 0.10, 0.2
        res = _plane_impact(mat, r, v, record=True)
        d, f, tc = hertz_impact(res["mass"], r, res["e_star"], v)
        rows.append(_row(name, f"{mat.name}: max overlap [m]", d, res["delta"].max(), 5e-3))
        rows.append(_row(name, f"{mat.name}: max force [N]", f, res["force"].max(), 5e-3))
        rows.append(_row(name, f"{mat.name}: contact duration [s]", tc, _contact_duration(res), 5e-3))
        rows.append(_row(name, f"{mat.name}: rebound speed [m/s]", v, res["vel"][2], 5e-3))


def _test3(rows, restitutions=(0.2, 0.4, 0.6, 0.8, 1.0), engine_restitution=None):
    """``engine_restitution`` (for the self-test) maps e to the value given to the engine."""
    name = "C&O 3: normal restitution"
    v = 3.9
    for e in restitutions:
        e_eng = engine_restitution(e) if engine_restitution else e
        res = _plane_impact(AL_OXIDE, 0.0025, v, e=e_eng)
        rows.append(_row(name, f"sphere-plane e={e:g}: e_out", e, res["vel"][2] / v, 1e-2))
        res = _pair_impact(CAST_IRON, 0.0025, v, e=e_eng)
        rows.append(_row(name, f"sphere-sphere e={e:g}: e_out", e, (res["vel"][0, 2] - res["vel"][1, 2]) / v, 1e-2))


def _tests_4_6(rows):
    mat, r, v, mu = AL_OXIDE, 0.0025, 3.9, 0.092
    t4, t5, t6 = ("C&O 4: oblique sphere-plane, tangential restitution", "C&O 5: oblique sphere-plane, rebound spin",
                  "C&O 6: oblique sphere-plane, rebound angle")
    e = 0.98
    for deg in (40.0, 50.0, 60.0, 70.0, 80.0):
        th = math.radians(deg)
        vn, vt = v * math.cos(th), v * math.sin(th)
        res = _plane_impact(mat, r, vn, vt, mu=mu, e=e, per_contact=800)
        vx, vz, wy = res["vel"][0], res["vel"][2], res["omega"][1]
        k = mu * (1 + e)
        rows.append(_row(t4, f"{deg:g} deg (sliding): e_t", 1.0 - k * vn / vt, vx / vt, 1e-2))
        rows.append(_row(t5, f"{deg:g} deg (sliding): omega R / v_n", 2.5 * k, wy * r / vn, 1e-2))
        expected_angle = math.degrees(math.atan((vt / vn - 3.5 * k) / e))
        rows.append(_row(t6, f"{deg:g} deg (sliding): rebound angle [deg]", expected_angle,
                         math.degrees(math.atan((vx - r * wy) / vz)), 1e-2))
    # the transition: sliding ends exactly at separation -> rolling at exit
    th_c = math.atan(3.5 * mu * (1 + e))
    vn, vt = v * math.cos(th_c), v * math.sin(th_c)
    res = _plane_impact(mat, r, vn, vt, mu=mu, e=e, per_contact=800)
    rows.append(_row(t6, f"theta_c = {math.degrees(th_c):.2f} deg: omega R / v_t,out", 1.0,
                     res["omega"][1] * r / res["vel"][0], 1e-2))
    rows.append(_row(t4, f"theta_c = {math.degrees(th_c):.2f} deg: e_t", 1.0 - mu * (1 + e) * vn / vt,
                     res["vel"][0] / vt, 1e-2))
    # sticking / micro-slip regime against the continuum solution of the same law (e = 1)
    mass = mat.density * 4.0 / 3.0 * math.pi * r ** 3
    for deg in (5.0, 15.0, 25.0):
        th = math.radians(deg)
        vn, vt = v * math.cos(th), v * math.sin(th)
        res = _plane_impact(mat, r, vn, vt, mu=mu, e=1.0, per_contact=800)
        vt_ref, wr_ref = oblique_reference(vn, vt, 0.0, r, mass, 0.4 * mass * r * r, res["e_star"], res["g_star"], mu)
        rows.append(_row(t4, f"{deg:g} deg (sticking, e=1): e_t", vt_ref / vt, res["vel"][0] / vt, 2e-2))
        rows.append(_row(t5, f"{deg:g} deg (sticking, e=1): omega R / v_n", wr_ref / vn,
                         res["omega"][1] * r / vn, 2e-2))


def _test7(rows):
    name = "C&O 7: oblique sphere-sphere"
    mat, r, vn, mu, e = AL_OXIDE, 0.0025, 0.01, 0.092, 0.98
    k = mu * (1 + e)
    for deg in (45.0, 60.0):
        vt = vn * math.tan(math.radians(deg))
        res = _pair_impact(mat, r, vn, vt, mu=mu, e=e, per_contact=800)
        vrel = res["vel"][0, 0] - res["vel"][1, 0]
        rows.append(_row(name, f"{deg:g} deg (sliding): relative e_t", 1.0 - k / math.tan(math.radians(deg)),
                         vrel / vt, 1e-2))
        rows.append(_row(name, f"{deg:g} deg (sliding): omega R / v_n (each)", 1.25 * k,
                         0.5 * (res["omega"][0, 1] + res["omega"][1, 1]) * r / vn, 1e-2))
    vt = vn * 3.5 * k
    res = _pair_impact(mat, r, vn, vt, mu=mu, e=e, per_contact=800)
    vrel = res["vel"][0, 0] - res["vel"][1, 0]
    rows.append(_row(name, f"theta_c = {math.degrees(math.atan(3.5 * k)):.2f} deg: (w_A + w_B) R / v_t,rel,out", 1.0,
                     (res["omega"][0, 1] + res["omega"][1, 1]) * r / vrel, 1e-2))


def _test8(rows):
    name = "C&O 8: sphere-plane with initial spin"
    r, vn, mu = 0.1, 0.2, 0.4
    for mat in (AL_ALLOY, NYLON):
        e = 1.0
        k = mu * (1 + e)
        for psi in (8.0, 12.0):                    # w_in / (mu v_n), > 7/2 (1+e) = 7
            w0 = psi * mu * vn / r                 # backspin: contact point slides in +x
            res = _plane_impact(mat, r, vn, 0.0, spin=-w0, mu=mu, e=e, per_contact=800)
            rows.append(_row(name, f"{mat.name} omega0 R/v_n={w0 * r / vn:g}: v_t,out / v_n", -k,
                             res["vel"][0] / vn, 1e-2))
            rows.append(_row(name, f"{mat.name} omega0 R/v_n={w0 * r / vn:g}: (omega-omega0) R / v_n", 2.5 * k,
                             (res["omega"][1] + w0) * r / vn, 1e-2))
        w0 = 3.5 * k * vn / r
        res = _plane_impact(mat, r, vn, 0.0, spin=-w0, mu=mu, e=e, per_contact=800)
        rows.append(_row(name, f"{mat.name} transition spin: omega R / v_t,out", 1.0,
                         res["omega"][1] * r / res["vel"][0], 1e-2))
        w0 = 3.0 * mu * vn / r                      # below the transition (7 mu v_n / R)
        res = _plane_impact(mat, r, vn, 0.0, spin=-w0, mu=mu, e=e, per_contact=800)
        m = res["mass"]
        vt_ref, wr_ref = oblique_reference(vn, 0.0, -w0 * r, r, m, 0.4 * m * r * r, res["e_star"], res["g_star"], mu)
        rows.append(_row(name, f"{mat.name} omega0 R/v_n={w0 * r / vn:g} (sticking): v_t,out / v_n",
                         vt_ref / vn, res["vel"][0] / vn, 2e-2))
        rows.append(_row(name, f"{mat.name} omega0 R/v_n={w0 * r / vn:g} (sticking): omega R / v_n",
                         wr_ref / vn, res["omega"][1] * r / vn, 2e-2))


def _test_jkr(rows):
    from scipy.optimize import brentq, minimize_scalar

    name = "JKR pull-off and break"
    gamma, r = 0.4279, 0.5e-3
    e_star = effective_youngs(SUBSTRATE, STEEL)
    pi_g_r = math.pi * gamma * r
    # pure functions
    a_m = (math.pi * gamma * r * r / (4.0 * e_star)) ** (1.0 / 3.0)
    res = minimize_scalar(lambda a: jkr_force(a, e_star, r, gamma), bounds=(0.5 * a_m, 10 * a_m), method="bounded",
                          options={"xatol": 1e-12 * a_m})
    rows.append(_row(name, "min F_JKR(a) / (pi gamma R*)", -3.0, res.fun / pi_g_r, 1e-6))
    a_c = (9.0 * math.pi * gamma * r * r / (2.0 * e_star) * (0.75 - 1.0 / math.sqrt(2.0))) ** (1.0 / 3.0)
    rows.append(_row(name, "a_c (jkr_break_radius) [m]", a_c, jkr_break_radius(e_star, r, gamma), 1e-9))
    rows.append(_row(name, "F_JKR(a_c) / (pi gamma R*)", -1.5, jkr_force(a_c, e_star, r, gamma) / pi_g_r, 1e-9))
    d_c = a_c * a_c / r - math.sqrt(4.0 * math.pi * gamma * a_c / e_star)
    rows.append(_row(name, "jkr_break_overlap [m]", d_c, jkr_break_overlap(e_star, r, gamma), 1e-9))
    # engine: sphere held, plane pulled away (fast to 0.995 delta_c, then 1e-5 |delta_c| per step)
    held = Material("substrate_held", SUBSTRATE.shear_modulus, SUBSTRATE.poisson_ratio, 1e5)
    table = _table([held, STEEL], mu=0.3, e=1.0, gamma=gamma)   # no dashpot: the held sphere's
    # velocity after the first half kick would otherwise add a damping force
    dt = 0.2 * rayleigh_time(r, SUBSTRATE)
    fast_steps, slow_steps = 1000, 2000
    v_fast = 1.995 * abs(d_c) / (fast_steps * dt)
    v_slow = 1e-5 * abs(d_c) / dt
    t1 = fast_steps * dt
    motion = VelocityProfile([0.0, t1, t1 + dt], [(0, 0, -v_fast), (0, 0, -v_fast), (0, 0, -v_slow)])
    sim = Simulation(table, gravity=(0.0, 0.0, 0.0), dt=dt, threads=1)
    sim.add_wall(Plane(material="steel", point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), motion=motion))
    z0 = r - abs(d_c)                      # start at overlap |delta_c| > 0
    sim.add_spheres([(0.0, 0.0, z0)], r, held.name)
    hist_d, hist_f = [], []

    def hold(s):
        wall_z = motion.displacement(s.time)[2]          # the plane's height (it starts at 0)
        hist_d.append(r - (s.a["pos"][0, 2] - wall_z))
        hist_f.append(-s.wall_force[0, 2])
        s.a["pos"][0] = (0.0, 0.0, z0)
        s.a["vel"][0] = 0.0
        s.a["omega"][0] = 0.0
    sim.run(steps=fast_steps + slow_steps, output_every=1, on_output=hold)
    d, f = np.array(hist_d), np.array(hist_f)
    touching = np.nonzero(f != 0.0)[0]
    k = touching[-1]
    rows.append(_row(name, "engine: largest tensile force / (pi gamma R*)", -3.0, f.min() / pi_g_r, 5e-3))
    rows.append(_row(name, "engine: overlap at break [m]", d_c, 0.5 * (d[k] + d[k + 1]), 5e-3))
    c = math.sqrt(4.0 * math.pi * gamma / e_star)
    a_stable = brentq(lambda a: a * a / r - c * math.sqrt(a) - d_c, a_m, 100 * a_m, xtol=1e-16, rtol=1e-14)
    rows.append(_row(name, "engine: last force before break / (pi gamma R*)",
                     jkr_force(a_stable, e_star, r, gamma) / pi_g_r, f[k] / pi_g_r, 1e-2))


def _rolling_sphere(rolling_model, duration_fraction=0.5):
    """Glass sphere (R = 5 mm) in pure rolling on a steel plane at its static overlap."""
    mat, r, v0, mu_r, g = GLASS, 0.005, 0.05, 0.2, 9.81
    table = _table([mat, STEEL], mu=0.5, e=0.5, mu_r=mu_r, rolling_model=rolling_model)
    e_star = effective_youngs(mat, STEEL)
    m = mat.density * 4.0 / 3.0 * math.pi * r ** 3
    d_eq = (3.0 * m * g / (4.0 * e_star * math.sqrt(r))) ** (2.0 / 3.0)
    sim = Simulation(table, gravity=(0.0, 0.0, -g), dt_safety=0.4, threads=1)
    sim.add_wall(Plane(material="steel"))
    sim.add_spheres([(0.0, 0.0, r - d_eq)], r, mat.name, velocities=[(v0, 0.0, 0.0)],
                    angular_velocities=[(0.0, v0 / r, 0.0)])
    return sim, dict(r=r, v0=v0, mu_r=mu_r, g=g, m=m, d_eq=d_eq)


def _test_rolling(rows):
    name = "CDT rolling friction"
    sim, c = _rolling_sphere("cdt")
    v0, mu_r, g = c["v0"], c["mu_r"], c["g"]
    s_exp = 7.0 * v0 * v0 / (10.0 * mu_r * g)
    t_stop = v0 / (5.0 / 7.0 * mu_r * g)
    half = int(round(0.5 * t_stop / sim.dt))
    sim.run(steps=half)
    rows.append(_row(name, "speed at t_stop/2 / v0 (deceleration 5/7 mu_r g)", 1.0 - half * sim.dt / t_stop,
                     sim.a["vel"][0, 0] / v0, 1e-2))
    sim.run(duration=0.7 * t_stop)
    rows.append(_row(name, "stopping distance 7 v0^2/(10 mu_r g) [m]", s_exp, sim.a["pos"][0, 0], 1e-2))


def _test_standard_rolling(rows):
    """EDEM's standard rolling friction (:func:`dem.contact.rolling.standard_torque`)."""
    name = "standard rolling friction"
    # (a) pure rolling on a plane: deceleration 5/7 mu_r g R_i / R with the lever R_i = R - delta
    sim, c = _rolling_sphere("standard")
    r, v0, mu_r, g = c["r"], c["v0"], c["mu_r"], c["g"]
    lever = (r - c["d_eq"]) / r
    t_stop = v0 / (5.0 / 7.0 * mu_r * g * lever)
    half = int(round(0.5 * t_stop / sim.dt))
    sim.run(steps=half)
    rows.append(_row(name, "rolling on a plane: speed at t_stop/2 / v0 (deceleration 5/7 mu_r g R_i/R)",
                     1.0 - half * sim.dt / t_stop, sim.a["vel"][0, 0] / v0, 1e-2))
    sim.run(duration=0.7 * t_stop)
    rows.append(_row(name, "rolling on a plane: stopping distance 7 v0^2/(10 mu_r g R_i/R) [m]",
                     7.0 * v0 * v0 / (10.0 * mu_r * g * lever), sim.a["pos"][0, 0], 1e-2))
    # (b) a sphere spinning about the plane's normal: the body's own spin is not projected,
    # so it is braked at I dw/dt = -mu_r m g R_i (the CDT removes the normal part: no torque)
    w0 = 20.0
    for model in ("standard", "cdt"):
        mat = GLASS
        table = _table([mat, STEEL], mu=0.5, e=0.5, mu_r=mu_r, rolling_model=model)
        spin = Simulation(table, gravity=(0.0, 0.0, -g), dt_safety=0.4, threads=1)
        spin.add_wall(Plane(material="steel"))
        spin.add_spheres([(0.0, 0.0, r - c["d_eq"])], r, mat.name, angular_velocities=[(0.0, 0.0, w0)])
        inertia = 0.4 * c["m"] * r * r
        t_run = 0.5 * w0 * inertia / (mu_r * c["m"] * g * (r - c["d_eq"]))
        spin.run(duration=t_run)
        expected = 0.5 if model == "standard" else 1.0
        rows.append(_row(name, f"spinning about the normal, {model}: omega / omega0 at half the standard "
                               f"stopping time", expected, spin.a["omega"][0, 2] / w0, 1e-2))
    # (c) two spheres turning rigidly about their common centre (contact-point velocity zero):
    # each body gets -mu_r F_n R_i w_hat from its own spin; the CDT sees no relative spin
    rr, delta, w = 1e-3, 2e-6, 30.0
    for model in ("standard", "cdt"):
        table = _table([SUBSTRATE], mu=0.5, e=0.5, mu_r=mu_r, rolling_model=model)
        pair = Simulation(table, gravity=(0.0, 0.0, 0.0), threads=1)
        x = rr - 0.5 * delta
        pair.add_spheres([(-x, 0.0, 0.0), (x, 0.0, 0.0)], rr, SUBSTRATE.name,
                         velocities=[(0.0, 0.0, w * x), (0.0, 0.0, -w * x)],
                         angular_velocities=[(0.0, w, 0.0), (0.0, w, 0.0)])
        pair._rebuild()
        pair._initial_forces()
        e_star = effective_youngs(SUBSTRATE, SUBSTRATE)
        r_star = 0.5 * rr
        fn = 4.0 / 3.0 * e_star * math.sqrt(r_star) * delta ** 1.5
        tau = mu_r * fn * (rr - 0.5 * delta) if model == "standard" else 0.0
        scale = mu_r * fn * rr
        for body in (0, 1):
            got = pair.torque[body, 1]
            rows.append(_row(name, f"rigidly turning pair, {model}: torque on body {body} / (mu_r F_n R)",
                             -tau / scale, got / scale, 1e-9 if tau else 1e-12))


def _test_jkr_forms(rows):
    """The JKR forms of :func:`dem.contact.law.jkr_loads`: EDEM's (Hertz–Mindlin stiffness and
    damping from sqrt(R* delta), Coulomb base = the repulsive part) and Thornton & Yin's."""
    from .contact.law import law_code, jkr_loads
    from .contact.jkr import jkr_contact_radius
    name = "JKR contact forms"
    gamma, r = 0.4279, 0.5e-3
    e_star = effective_youngs(SUBSTRATE, SUBSTRATE)
    r_star = 0.5 * r
    d_c = jkr_break_overlap(e_star, r_star, gamma)
    for label, delta in (("delta = 0.02 R*", 0.02 * r_star), ("delta = 1e-3 R* (adhesive)", 1e-3 * r_star),
                         ("delta = delta_c / 2 (neck)", 0.5 * d_c)):
        a = jkr_contact_radius(delta, e_star, r_star, gamma, 0.0)
        f_rep = 4.0 * e_star * a ** 3 / (3.0 * r_star)
        f_el = jkr_force(a, e_star, r_star, gamma)
        edem = jkr_loads(f_rep, f_el, a, delta, e_star, r_star, gamma, law_code("standard", "edem", "repulsive"))
        net = jkr_loads(f_rep, f_el, a, delta, e_star, r_star, gamma, law_code("standard", "edem", "net"))
        ty = jkr_loads(f_rep, f_el, a, delta, e_star, r_star, gamma, law_code("cdt", "thornton_yin", "repulsive"))
        sn_hm = 2.0 * e_star * math.sqrt(r_star * max(delta, 0.0))
        rows.append(_row(name, f"{label}, edem: S_n / (2 E* a)", sn_hm / (2 * e_star * a), edem[1] / (2 * e_star * a),
                         1e-12))
        rows.append(_row(name, f"{label}, edem: Coulomb base / (4 E* a^3 / 3 R*)", 1.0, edem[2] / f_rep, 1e-12))
        rows.append(_row(name, f"{label}, repulsive load: rolling load / (4 E* a^3 / 3 R*)", 1.0, edem[0] / f_rep,
                         1e-12))
        rows.append(_row(name, f"{label}, net load (default): rolling load / (pi gamma R*)",
                         max(f_el, 0.0) / (math.pi * gamma * r_star), net[0] / (math.pi * gamma * r_star), 1e-12))
        rows.append(_row(name, f"{label}, thornton_yin: S_n / (2 E* a)", 1.0, ty[1] / (2 * e_star * a), 1e-12))
        rows.append(_row(name, f"{label}, thornton_yin: Coulomb base / (pi gamma R*)",
                         (f_el + 6 * math.pi * gamma * r_star) / (math.pi * gamma * r_star),
                         ty[2] / (math.pi * gamma * r_star), 1e-12))
    # engine: a sphere adhered to a plane at rest (no gravity) is dragged by the plane at a slow
    # constant speed; its spin held at zero, the sliding force it reaches is mu F_rep(a0) in the
    # EDEM form (a0: the JKR contact radius at zero net force) and mu 6 pi gamma R (= mu 2 F_po)
    # in Thornton & Yin's
    held = Material("substrate_held", SUBSTRATE.shear_modulus, SUBSTRATE.poisson_ratio, 1e5)
    mu = 0.3
    e_sw = effective_youngs(held, STEEL)
    a0 = (9.0 * math.pi * gamma * r * r / e_sw) ** (1.0 / 3.0)      # F_JKR(a0) = 0
    d0 = a0 * a0 / r - math.sqrt(4.0 * math.pi * gamma * a0 / e_sw)
    for form, limit in (("edem", mu * 4.0 * e_sw * a0 ** 3 / (3.0 * r)), ("thornton_yin", mu * 6.0 * math.pi * gamma * r)):
        table = _table([held, STEEL], mu=mu, e=1.0, gamma=gamma, jkr_form=form, rolling_model="none")
        dt = 0.2 * rayleigh_time(r, SUBSTRATE)
        v = 1e-4 * r / dt                       # the spring reaches the limit within ~1e4 steps
        motion = VelocityProfile([0.0, 1.0], [(v, 0, 0), (v, 0, 0)])
        sim = Simulation(table, gravity=(0.0, 0.0, 0.0), dt=dt, threads=1)
        sim.add_wall(Plane(material="steel", point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), motion=motion))
        sim.add_spheres([(0.0, 0.0, r - d0)], r, held.name)
        peak = [0.0]

        def hold(s):
            peak[0] = max(peak[0], abs(s.wall_force[0, 0]))
            s.a["pos"][0] = (0.0, 0.0, r - d0)
            s.a["vel"][0] = 0.0
            s.a["omega"][0] = 0.0
        sim.run(steps=40000, output_every=1, on_output=hold)
        rows.append(_row(name, f"engine, {form}: sliding force of an adhered sphere at rest / (mu F_limit)", 1.0,
                         peak[0] / limit, 2e-2))


def _lens_properties(r, d):
    """Volume and inertia (about the union's centre) of the lens of two spheres r at distance d.

    The lens is symmetric about x = 0; its half x in [0, h], h = r - d/2, is a cap
    of the sphere centred at x = -d/2 with section radius^2 p(x) = r^2 - (x + d/2)^2."""
    P = np.polynomial.Polynomial
    h = r - 0.5 * d
    p = P([r * r - 0.25 * d * d, -d, -1.0])          # r^2 - (x + d/2)^2
    x2 = P([0.0, 0.0, 1.0])
    integ = lambda q: 2.0 * float(q.integ()(h) - q.integ()(0.0))  # both halves
    vol = math.pi * integ(p)
    i_axial = 0.5 * math.pi * integ(p * p)
    i_perp = math.pi * integ(p * p / 4.0 + p * x2)
    return vol, i_axial, i_perp


def _test_clumps(rows):
    name = "clump mass and inertia"
    rho = 1000.0
    table = _table([Material("m", 1e7, 0.3, rho)])
    # (a) two non-overlapping spheres of radii 1 and 0.5 (mm), centres 2 mm apart
    r1, r2, dist = 1e-3, 0.5e-3, 2e-3
    v1, v2 = 4 / 3 * math.pi * r1 ** 3, 4 / 3 * math.pi * r2 ** 3
    x1 = -dist * v2 / (v1 + v2)
    x2 = x1 + dist
    m_exp = rho * (v1 + v2)
    i_ax = rho * 0.4 * (v1 * r1 ** 2 + v2 * r2 ** 2)
    i_pp = i_ax + rho * (v1 * x1 ** 2 + v2 * x2 ** 2)
    sim = Simulation(table, gravity=(0, 0, 0), threads=1)
    sim.add_clumps(ClumpTemplate("pair", [(0, 0, 0), (dist, 0, 0)], [r1, r2]), [(0, 0, 0)], "m")
    inert = np.sort(sim.a["body_inertia"][0])
    rows.append(_row(name, "non-overlapping: mass [kg]", m_exp, sim.a["body_mass"][0], 1e-9))
    rows.append(_row(name, "non-overlapping: axial inertia [kg m2]", i_ax, inert[0], 1e-9))
    rows.append(_row(name, "non-overlapping: transverse inertia [kg m2]", i_pp, inert[2], 1e-9))
    # (b) two equal spheres r = 1 mm overlapping, centres 1.2 mm apart
    r, dist = 1e-3, 1.2e-3
    vs = 4 / 3 * math.pi * r ** 3
    vl, il_ax, il_pp = _lens_properties(r, dist)
    rows.append(_row(name, "lens volume vs pi(4r+d)(2r-d)^2/12 [m3]",
                     math.pi * (4 * r + dist) * (2 * r - dist) ** 2 / 12.0, vl, 1e-9))
    vol = 2 * vs - vl
    i_ax = rho * (2 * 0.4 * vs * r * r - il_ax)
    i_pp = rho * (2 * (0.4 * vs * r * r + vs * (0.5 * dist) ** 2) - il_pp)
    sim = Simulation(table, gravity=(0, 0, 0), threads=1)
    sim.add_clumps(ClumpTemplate("overlap", [(-0.5 * dist, 0, 0), (0.5 * dist, 0, 0)], [r, r]), [(0, 0, 0)], "m")
    inert = np.sort(sim.a["body_inertia"][0])
    rows.append(_row(name, "overlapping: mass [kg]", rho * vol, sim.a["body_mass"][0], 5e-3))
    rows.append(_row(name, "overlapping: axial inertia [kg m2]", i_ax, inert[0], 5e-3))
    rows.append(_row(name, "overlapping: transverse inertia [kg m2]", i_pp, 0.5 * (inert[1] + inert[2]), 5e-3))


def _elastic_energy(sim, e_pp, e_pw, lo, hi):
    p, rad = sim.a["pos"], sim.a["radius"]
    en = 0.0
    for i in range(len(rad)):
        for j in range(i + 1, len(rad)):
            d = rad[i] + rad[j] - np.linalg.norm(p[i] - p[j])
            if d > 0:
                rs = rad[i] * rad[j] / (rad[i] + rad[j])
                en += 8.0 / 15.0 * e_pp * math.sqrt(rs) * d ** 2.5
        for c in range(3):
            for d in (rad[i] - (p[i, c] - lo[c]), rad[i] - (hi[c] - p[i, c])):
                if d > 0:
                    en += 8.0 / 15.0 * e_pw * math.sqrt(rad[i]) * d ** 2.5
    return en


def _test_energy(rows, steps=100_000):
    name = "energy conservation"
    mat = GLASS
    table = _table([mat, STEEL], mu=0.0, e=1.0, mu_r=0.0)
    lo, hi = np.zeros(3), np.full(3, 0.01)
    sim = Simulation(table, gravity=(0.0, 0.0, 0.0), dt_safety=0.05, threads=1)
    sim.add_walls(Box(lo, hi, open_top=False, material="steel"))
    rng = np.random.default_rng(7)
    pos = [(0.0025, 0.0025, 0.0025), (0.0075, 0.0025, 0.0025), (0.0025, 0.0075, 0.0025),
           (0.0075, 0.0075, 0.0075), (0.0025, 0.0025, 0.0075), (0.0075, 0.0075, 0.0025)]
    vel = rng.normal(0.0, 6.0, (6, 3))         # ~80 impacts in 1e5 steps
    sim.add_spheres(pos, 0.001, mat.name, velocities=vel)
    e_pp, e_pw = effective_youngs(mat, mat), effective_youngs(mat, STEEL)
    e0 = sim.kinetic_energy() + _elastic_energy(sim, e_pp, e_pw, lo, hi)
    sim.run(steps=steps)
    e1 = sim.kinetic_energy() + _elastic_energy(sim, e_pp, e_pw, lo, hi)
    rows.append(_row(name, f"total energy after {steps} steps / initial", 1.0, e1 / e0, 1e-4))


def _head_on_pair(table, material, r, v, dt_safety, gap=1e-9):
    sim = Simulation(table, gravity=(0.0, 0.0, 0.0), dt_safety=dt_safety, threads=1)
    sim.add_spheres([(0.0, 0.0, 0.0), (2 * r + gap, 0.0, 0.0)], r, material,
                    velocities=[(-v, 0.0, 0.0), (v, 0.0, 0.0)])
    return sim


def _test_eepa(rows):
    """EEPA (dem.contact.eepa) in the kernel: an undamped head-on impact of two substrate spheres
    (R = 0.5 mm, 0.5 m/s each) with plasticity lambda_p, f0 = 0 and no adhesion rebounds with
    e = eepa_plastic_restitution(lambda_p) (energy of the loading curve minus the stiffer
    unloading curve); at lambda_p = 0 the law is Hertz (e = 1).  dt = 0.01 x the Rayleigh time."""
    from .contact.eepa import eepa_plastic_restitution
    name = "EEPA plastic impact"
    r, v = 0.5e-3, 0.5
    for lam in (0.0, 0.3, 0.6):
        table = InteractionTable([SUBSTRATE])
        table.set("substrate", "substrate", Interaction(0.0, 0.0, 1.0, normal_model="eepa", plasticity_ratio=lam))
        sim = _head_on_pair(table, "substrate", r, -v, 0.01)
        while sim.a["pos"][:, 0].max() - sim.a["pos"][:, 0].min() < 2 * r + 1e-6 or sim.time < 1e-6:
            sim.run(steps=20)
        e = (sim.a["vel"][:, 0].max() - sim.a["vel"][:, 0].min()) / (2 * v)
        rows.append(_row(name, f"lambda_p = {lam:g}: restitution", eepa_plastic_restitution(lam), e, 2e-4))


def _test_bonds(rows):
    """Parallel bond (dem.contact.bonds, Potyondy & Cundall 2004) in the engine: two touching
    substrate spheres (R = 1 mm) bonded with kn = 1e8 N/m3, sigma_c = 30 kPa (the Cui set) and
    pulled apart at 2 x 5 m/s.  Before the break the bond force is kn A x stretch; the bond breaks
    at the stretch sigma_c / kn and keeps 1/2 kn A (sigma_c / kn)^2 of the kinetic energy, so the
    relative speed after the break is sqrt(v0^2 - kn A (sigma_c/kn)^2 / m*).  dt = 0.002 x the
    Rayleigh time; the break is detected within one step."""
    from .engine.bonding import ParallelBondLaw
    name = "parallel bond stretch and break"
    r, v0 = 1e-3, 5.0
    law = ParallelBondLaw(1e8, 5e7, 3e4, 1.5e4)
    table = InteractionTable([SUBSTRATE])
    table.set("substrate", "substrate", Interaction(0.3, 0.0, 0.5))
    sim = _head_on_pair(table, "substrate", r, v0, 0.002)
    sim.form_bonds(law, gap=1e-8)
    ka = law.normal_stiffness * math.pi * r * r
    sim.run(steps=200)                     # ~0.1 mm of the 0.3 mm to the break
    stretch = sim.a["pos"][:, 0].max() - sim.a["pos"][:, 0].min() - 2 * r
    rows.append(_row(name, "bond force / (kn A stretch) before the break", 1.0,
                     sim.a["bond_state"][0, 0] / (ka * stretch), 2e-3))
    while sim.n_bonds:
        sim.run(steps=10)
    m_red = 0.5 * sim.a["mass"][0]
    s_c = law.critical_normal_stress / law.normal_stiffness
    v_rel = sim.a["vel"][:, 0].max() - sim.a["vel"][:, 0].min()
    rows.append(_row(name, "relative speed after the break [m/s]",
                     math.sqrt((2 * v0) ** 2 - ka * s_c * s_c / m_red), v_rel, 1e-3))


TESTS = (_test1, _test2, _test3, _tests_4_6, _test7, _test8, _test_jkr, _test_rolling, _test_standard_rolling,
         _test_jkr_forms, _test_clumps, _test_energy, _test_eepa, _test_bonds)


def run_verification() -> list[dict]:
    """Run every check; returns the result rows."""
    rows: list[dict] = []
    for test in TESTS:
        test(rows)
    return rows


def main_json() -> int:
    """Print the rows as one JSON array; 0 only if every row passes."""
    rows = run_verification()
    json.dump(rows, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0 if all(r["pass"] for r in rows) else 1
