"""SURROGATE hole model: a reduced-order stand-in for the DEM pressing run (not a DEM result).

It exists so that the diagnosis machinery (localisation, fitting, ranking, twin validation) can
be run and tested in seconds.  Everything it returns is labelled ``"simulator": "surrogate"``;
nothing it produces may be reported as a DEM result.

Geometry (Xia et al. 2025): a 100 deg cone (half angle alpha = 50 deg, t = tan alpha) pressed to
depth D, read in a 2 mm slice (half width w = 1 mm) at the sampling points of
:func:`dem.experiments.hole_measure.sampling_points_mm`.  With nominal hole radius r_h = D t and
xi = |x| / r_h the depth below the undisturbed surface is built from five mechanisms:

* cone imprint, slab reading: h(x) = max(0, D - sqrt(x^2 + w^2) / t)
  (:func:`~dem.experiments.hole_measure.ideal_cone_slab_depth_mm`);
* compaction under the head (head in place): the compressed zone settles the surface around the
  hole, C(x) = c(D) D B(xi / 1.5), B(s) = (1 - s^2)^2 for s < 1; confinement by the tray walls
  reduces it as the zone reaches them: c(D) = c0 - c_w (mu_w - mu_steel) D / 15 mm;
* dilatancy of interlocking (clumped) particles sheared along the cone face lifts the rim:
  H(x) = a_s (AR - 1) D exp(-((xi - 1) / 0.18)^2);
* after the head leaves, elastic rebound of the compressed column: E(x) = eps h(x) with
  eps = eps0 (G_ref / G_eff)^(2/3) (1 - lambda_p^(1/n)); G_eff is the Reuss (compliance) average of
  the template moduli by volume fraction (peat 0.6, perlite 0.3, vermiculite 0.1, equal
  densities); the exponent 2/3 is the Hertzian network's strain ~ (p / E*)^(2/3); EEPA keeps only
  the overlap delta_max - delta_p = delta_max (1 - lambda_p^(1/n)) elastic;
  bonds add the spring-back of the bonded network until bonds break,
  Bd(x) = beta0 (k_n / 1e8 N/m3) h H_c / (h + H_c), H_c = 10 sigma_c / k_n (ten bond layers at
  the break stretch sigma_c / k_n);
  an EEPA pull-off force lifts the material stuck to the tip, A(x) = A0 (|f0| / 2 mN)
  exp(-x^2 / (2 l^2)), l = 1.5 mm;
  EPSD rolling springs release on the flanks, R(x) = r_f g D exp(-((xi - 0.45) / 0.2)^2);
* wall slump: the 40 deg cone wall is steeper than the ~33 deg repose slope and its upper part
  slumps, S(x) = s0 (B0 / B)^0.3 (1 - k_r g) D exp(-((xi - 0.85) / 0.12)^2), with g = 0 for CDT
  and g = (1 + eta_r) / 2 for EPSD (rolling stiffness steadies the wall).

    z_loaded(x) = h + C - H          z_final(x) = z_loaded - E - Bd - A - R - S

Constants (below) are order-of-magnitude choices: eps0, c0 and s0 make the baseline's mean depth
about 0.9 mm deeper than the measured Z_E at 10 mm (the paper's simulated dZ = 0.879 mm) with a
centre-heavy rebound deficit as the paper describes; the effect constants give each effect at
full prior strength a change of 0.5-1.5 mm at 15 mm depth.  They are not fitted to DEM runs.
Speed does not enter (the paper found no significant speed effect).  A seeded bed-realisation
term (smooth, sd ~ 0.03 mm) stands for the scatter between DEM beds.

Repose angle (:func:`repose_angle_deg`): theta = 32.46 deg (the paper's simulated value for the
xia2025 set) + 100 deg x (B - 0.0349) + 2 deg (AR - 1) + 1 deg g + 1.5 deg |f0| / 2 mN
+ 0.5 deg lambda_p / 0.6 (bonds form only in a settled bed and the repose test has no tray).
"""
from __future__ import annotations

import math
import zlib

import numpy as np

from ..experiments.hole_measure import sampling_points_mm
from ..parameter_sets import load_parameters
from .effects import SimulationOptions

HALF_ANGLE_DEG = 50.0
SLICE_HALF_WIDTH_M = 1.0e-3
VOLUME_FRACTIONS = {"peat": 0.6, "perlite": 0.3, "vermiculite": 0.1}
G_REF_PA = 1.0e7
EPS0 = 0.06            # baseline elastic recovery fraction
C0 = 0.10              # baseline compaction settlement / depth at the axis
C_WALL = 0.12          # settlement reduction per unit wall-friction increase at 15 mm
A_SHAPE = 0.07         # rim dilatancy per unit (aspect ratio - 1) per depth
BETA0 = 0.15           # bond spring-back fraction at k_n = 1e8 N/m3
BOND_LAYERS = 10.0
A0_M = 0.6e-3          # tip lift at |f0| = 2 mN
LIFT_WIDTH_M = 1.5e-3
R_FLANK = 0.05         # EPSD flank spring-back per depth at g = 1
S0 = 0.06              # baseline rim slump per depth
K_ROLL = 0.6
B0 = 0.0349
MU_STEEL = 0.25
REALISATION_SD_M = 3.0e-5
REPOSE_BASE_DEG = 32.46


def _g_rolling(ps) -> float:
    if ps.extras.get("rolling_model", "cdt") != "epsd":
        return 0.0
    return 0.5 * (1.0 + float(ps.extras.get("rolling_damping", 0.3)))


def _eepa(opts):
    law = opts.contact_law or {}
    if law.get("model") != "eepa":
        return 0.0, 0.0, 1.5
    return (float(law.get("contact_plasticity_ratio", 0.0)), float(law.get("pull_off_force_N", 0.0)),
            float(law.get("slope_exp", 1.5)))


def coefficients(opts: SimulationOptions) -> dict:
    """The mechanism coefficients for these options (documented in the module docstring)."""
    ps = load_parameters(opts.parameters)
    g0 = ps.extras.get("shear_modulus_Pa", G_REF_PA)
    comp = sum(phi / float(opts.template_materials.get(k, {}).get("shear_modulus_Pa", g0))
               for k, phi in VOLUME_FRACTIONS.items())
    g_eff = 1.0 / comp
    lam, f0, n = _eepa(opts)
    eps = EPS0 * (G_REF_PA / g_eff) ** (2.0 / 3.0) * (1.0 - lam ** (1.0 / n) if lam > 0 else 1.0)
    bonds = opts.bonds or {}
    kn = float(bonds.get("normal_stiffness_N_m3", 0.0))
    sc = float(bonds.get("critical_normal_stress_Pa", 0.0))
    mu_w = float((opts.tray_wall or {}).get("sliding_friction", ps.factors["D"]))
    ar = float((opts.peat_shape or {}).get("aspect_ratio", 1.0))
    g = _g_rolling(ps)
    b = max(ps.factors["B"], 1e-4)
    return {"eps": eps, "g_eff_Pa": g_eff, "bond_beta": BETA0 * kn / 1e8,
            "bond_Hc_m": BOND_LAYERS * sc / kn if kn > 0 else 0.0, "lift_m": A0_M * abs(f0) / 2e-3,
            "mu_wall": mu_w, "aspect_ratio": ar, "g_roll": g,
            "slump": S0 * (B0 / b) ** 0.3 * (1.0 - K_ROLL * g)}


def _realisation(x_m, depth_mm, speed_mm_s, seed):
    key = zlib.crc32(f"{int(seed)}|{depth_mm:.6g}|{speed_mm_s:.6g}".encode())
    rng = np.random.default_rng(key)
    L = 40e-3
    z = np.zeros_like(x_m)
    for k in range(1, 5):
        a, p = rng.normal(0.0, 1.0), rng.uniform(0, 2 * np.pi)
        z += a * np.cos(2 * np.pi * k * x_m / L + p) / math.sqrt(4)
    return REALISATION_SD_M * z


def profile_m(x_m, depth_m, opts: SimulationOptions) -> tuple[np.ndarray, np.ndarray]:
    """(z_loaded, z_final) [m] at abscissae x [m] (no bed-realisation term)."""
    c = coefficients(opts)
    x = np.asarray(x_m, float)
    t = math.tan(math.radians(HALF_ANGLE_DEG))
    D = float(depth_m)
    rh = D * t
    xi = np.abs(x) / rh
    h = np.maximum(0.0, D - np.sqrt(x ** 2 + SLICE_HALF_WIDTH_M ** 2) / t)
    s = xi / 1.5
    bump = np.where(s < 1.0, (1.0 - s ** 2) ** 2, 0.0)
    comp = (C0 - C_WALL * (c["mu_wall"] - MU_STEEL) * D / 15e-3) * D * bump
    heave = A_SHAPE * (c["aspect_ratio"] - 1.0) * D * np.exp(-((xi - 1.0) / 0.18) ** 2)
    loaded = h + comp - heave
    elastic = c["eps"] * h
    hc = c["bond_Hc_m"]
    bond = c["bond_beta"] * h * hc / (h + hc) if hc > 0 else np.zeros_like(h)
    lift = c["lift_m"] * np.exp(-x ** 2 / (2 * LIFT_WIDTH_M ** 2))
    roll = R_FLANK * c["g_roll"] * D * np.exp(-((xi - 0.45) / 0.2) ** 2)
    slump = c["slump"] * D * np.exp(-((xi - 0.85) / 0.12) ** 2)
    return loaded, loaded - elastic - bond - lift - roll - slump


def simulate_profile(depth_mm: float, speed_mm_s: float, opts: SimulationOptions, seed: int = 0) -> dict:
    """Surrogate hole profile in the layout of a pressing result (sampling points, Z_S, centre,
    end, and the loaded-phase profile), labelled ``simulator = "surrogate"``."""
    if not (0 < depth_mm <= 40):
        raise ValueError(f"depth_mm = {depth_mm!r} is outside the allowed range (0, 40] mm")
    xs_mm = sampling_points_mm(depth_mm)
    x = xs_mm * 1e-3
    loaded, final = profile_m(x, depth_mm * 1e-3, opts)
    final = final + _realisation(x, depth_mm, speed_mm_s, seed)
    zf, zl = final * 1e3, loaded * 1e3
    return {"simulator": "surrogate", "depth_mm": float(depth_mm), "speed_mm_s": float(speed_mm_s),
            "sample_x_mm": xs_mm.tolist(), "sample_depth_mm": zf.tolist(),
            "loaded_sample_depth_mm": zl.tolist(), "mean_depth_mm": float(zf.mean()),
            "centre_depth_mm": float(zf[xs_mm.size // 2]), "end_depth_mm": float(0.5 * (zf[0] + zf[-1])),
            "seed": int(seed)}


def repose_angle_deg(opts: SimulationOptions) -> float:
    """Surrogate angle of repose [deg] (module docstring)."""
    ps = load_parameters(opts.parameters)
    lam, f0, _ = _eepa(opts)
    ar = float((opts.peat_shape or {}).get("aspect_ratio", 1.0))
    return (REPOSE_BASE_DEG + 100.0 * (ps.factors["B"] - B0) + 2.0 * (ar - 1.0) + 1.0 * _g_rolling(ps)
            + 1.5 * abs(f0) / 2e-3 + 0.5 * lam / 0.6)
