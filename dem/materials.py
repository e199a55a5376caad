"""Materials and the interaction table of material pairs.

A :class:`Material` holds bulk elastic properties; an :class:`Interaction` holds
what belongs to a *pair* of materials (sliding and rolling friction,
restitution, JKR surface energy, rolling model, normal model: elastic Hertz/JKR
or the elasto-plastic adhesive EEPA law).  The :class:`InteractionTable`
turns both into the dense (M, M) arrays the Numba kernel reads.

The paper's calibration factors map onto the table as (Xia et al. 2025, Table 1):
A = particle–particle sliding friction, B = particle–particle rolling friction,
C = particle–particle restitution, D = particle–steel sliding friction,
E = particle–steel rolling friction, F = particle–steel restitution,
G = particle–particle JKR surface energy [J/m2].
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .contact.law import JKR_FORMS, ROLLING_CODES, ROLLING_LOADS, law_code

#: Rolling resistance sub-models, chosen per material pair (:mod:`dem.contact.law`).
ROLLING_MODELS = ROLLING_CODES
#: Normal-force sub-models per material pair: "hertz" (Hertz, or JKR when the
#: surface energy is > 0) and "eepa" (:mod:`dem.contact.eepa`).
NORMAL_MODELS = ("hertz", "eepa")
#: columns of the kernel's per-pair EEPA row (``arrays()["eepa"]``); slope
#: exponent 0 means the pair is not EEPA
EEPA_N, EEPA_LAMBDA, EEPA_F0, EEPA_KADH, EEPA_CHI, EEPA_GAMMA = range(6)


def _check_range(name: str, value: float, lo: float, hi: float, lo_open=False, hi_open=False):
    ok_lo = value > lo if lo_open else value >= lo
    ok_hi = value < hi if hi_open else value <= hi
    if not (ok_lo and ok_hi and math.isfinite(value)):
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise ValueError(f"{name} = {value!r} is outside the allowed range {lb}{lo:g}, {hi:g}{rb}")


@dataclass(frozen=True)
class Material:
    """An isotropic elastic material (SI units)."""

    name: str
    shear_modulus: float        # G [Pa]
    poisson_ratio: float        # nu [-]
    density: float              # rho [kg/m3]

    def __post_init__(self):
        _check_range(f"{self.name}.shear_modulus", self.shear_modulus, 0.0, 1e13, lo_open=True)
        _check_range(f"{self.name}.poisson_ratio", self.poisson_ratio, -1.0, 0.5, lo_open=True, hi_open=True)
        _check_range(f"{self.name}.density", self.density, 0.0, 1e5, lo_open=True)

    @property
    def youngs_modulus(self) -> float:
        """E = 2 G (1 + nu)."""
        return 2.0 * self.shear_modulus * (1.0 + self.poisson_ratio)

    @classmethod
    def from_youngs(cls, name: str, youngs_modulus: float, poisson_ratio: float, density: float):
        return cls(name, youngs_modulus / (2.0 * (1.0 + poisson_ratio)), poisson_ratio, density)


#: The substrate's shared mechanical properties (Xia et al. 2025) and stainless steel.
SUBSTRATE = Material("substrate", shear_modulus=10e6, poisson_ratio=0.4, density=632.0)
STEEL = Material.from_youngs("steel", youngs_modulus=193e9, poisson_ratio=0.3, density=7850.0)


@dataclass(frozen=True)
class Interaction:
    """Properties of one material pair.

    The sub-models by name (:mod:`dem.contact.law`): ``rolling_model`` ("standard": EDEM's
    standard rolling friction, the default; "cdt": LIGGGHTS' CDT; "epsd"; "none"),
    ``jkr_form`` ("edem", the default, or "thornton_yin") and ``rolling_load`` under JKR
    ("net", the default, or "repulsive").  ``rolling_damping`` is the EPSD viscous damping
    ratio eta_r (Ai et al. 2011, type C); the other rolling models ignore it.

    ``normal_model = "eepa"`` replaces the Hertz/JKR normal force by the EEPA law
    (Morrissey 2013; Thakur et al. 2014; :mod:`dem.contact.eepa`) with
    k1 = 4/3 E* sqrt(R*) (Hertz at zero plasticity), ``plasticity_ratio``
    lambda_p, ``slope_exp`` n, constant ``pull_off_force`` f0 [N] (<= 0),
    ``adhesive_stiffness`` k_adh [N/m^chi] and ``tensile_exp`` chi of the
    adhesive branch (``None``: no adhesive branch, unloading runs down to the
    floor), and the adhesion floor f_min = f0 - 3/2 pi surface_energy a with
    a = sqrt(R* delta) (Morrissey 2013).  ``tangential_stiff_multiplier`` sets
    k_t = multiplier x k_n (``None`` keeps Mindlin's 8G*a / 2E*a ratio).  The
    engine runs EEPA for particle-particle pairs; walls keep Hertz/JKR.
    """

    sliding_friction: float = 0.5
    rolling_friction: float = 0.0
    restitution: float = 0.5
    surface_energy: float = 0.0         # JKR gamma [J/m2]; 0 switches cohesion off
    rolling_model: str = "standard"
    rolling_damping: float = 0.3
    jkr_form: str = "edem"
    rolling_load: str = "net"
    normal_model: str = "hertz"
    plasticity_ratio: float = 0.0       # EEPA lambda_p in [0, 1)
    slope_exp: float = 1.5              # EEPA n
    pull_off_force: float = 0.0         # EEPA f0 [N], <= 0
    adhesive_stiffness: float | None = None   # EEPA k_adh [N/m^chi]; None = no adhesive branch
    tensile_exp: float = 1.0            # EEPA chi
    tangential_stiff_multiplier: float | None = None

    def __post_init__(self):
        # What the contact law can run, not what a calibration may try: the factor ranges of
        # a parameter set are the one table dem.parameter_sets.FACTOR_INFO (e.g. A <= 2,
        # G <= 50 J/m2). An Interaction is the simulated pair after coarse-graining (its
        # surface_energy is G x s) and after a diagnosis effect's changes, so these bounds are
        # wider on purpose and say only where the law stops being meaningful.
        _check_range("sliding_friction", self.sliding_friction, 0.0, 10.0)
        _check_range("rolling_friction", self.rolling_friction, 0.0, 1.0)
        _check_range("restitution", self.restitution, 0.0, 1.0, lo_open=True)
        _check_range("surface_energy", self.surface_energy, 0.0, 1e3)
        _check_range("rolling_damping", self.rolling_damping, 0.0, 10.0)
        for name, allowed in (("rolling_model", ROLLING_MODELS), ("jkr_form", JKR_FORMS),
                              ("rolling_load", ROLLING_LOADS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} = {getattr(self, name)!r}; allowed: {', '.join(allowed)}")
        if self.normal_model not in NORMAL_MODELS:
            raise ValueError(f"normal_model = {self.normal_model!r}; allowed: {', '.join(NORMAL_MODELS)}")
        _check_range("plasticity_ratio", self.plasticity_ratio, 0.0, 1.0, hi_open=True)
        _check_range("slope_exp", self.slope_exp, 1.0, 3.0)
        _check_range("pull_off_force", self.pull_off_force, -1e3, 0.0)
        if self.adhesive_stiffness is not None:
            _check_range("adhesive_stiffness", self.adhesive_stiffness, 0.0, 1e15, lo_open=True)
        _check_range("tensile_exp", self.tensile_exp, 0.0, 3.0, lo_open=True)
        if self.tangential_stiff_multiplier is not None:
            _check_range("tangential_stiff_multiplier", self.tangential_stiff_multiplier, 0.0, 10.0, lo_open=True)

    def with_(self, **changes) -> "Interaction":
        return replace(self, **changes)


def damping_ratio(restitution: float) -> float:
    """beta = ln e / sqrt(ln^2 e + pi^2)  (Tsuji et al. 1992; as in EDEM and LIGGGHTS).

    beta <= 0; e = 1 gives beta = 0 (no damping)."""
    if restitution >= 1.0:
        return 0.0
    ln_e = math.log(restitution)
    return ln_e / math.sqrt(ln_e * ln_e + math.pi * math.pi)


def effective_youngs(m1: Material, m2: Material) -> float:
    """1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2."""
    return 1.0 / ((1 - m1.poisson_ratio ** 2) / m1.youngs_modulus + (1 - m2.poisson_ratio ** 2) / m2.youngs_modulus)


def effective_shear(m1: Material, m2: Material) -> float:
    """1/G* = 2(2 - nu1)(1 + nu1)/E1 + 2(2 - nu2)(1 + nu2)/E2 (Mindlin; as LIGGGHTS Geff)."""
    return 1.0 / (2 * (2 - m1.poisson_ratio) * (1 + m1.poisson_ratio) / m1.youngs_modulus
                  + 2 * (2 - m2.poisson_ratio) * (1 + m2.poisson_ratio) / m2.youngs_modulus)


@dataclass
class InteractionTable:
    """Materials plus one :class:`Interaction` per unordered material pair."""

    materials: list[Material]
    default: Interaction = field(default_factory=Interaction)
    _pairs: dict = field(default_factory=dict, repr=False)

    def index(self, name: str) -> int:
        for k, m in enumerate(self.materials):
            if m.name == name:
                return k
        raise ValueError(f"unknown material {name!r}; known: {', '.join(m.name for m in self.materials)}")

    def _key(self, a, b):
        ia = a if isinstance(a, int) else self.index(a)
        ib = b if isinstance(b, int) else self.index(b)
        return (min(ia, ib), max(ia, ib))

    def set(self, a, b, interaction: Interaction | None = None, **values) -> "InteractionTable":
        base = interaction or self._pairs.get(self._key(a, b), self.default)
        self._pairs[self._key(a, b)] = base.with_(**values) if values else base
        return self

    def get(self, a, b) -> Interaction:
        return self._pairs.get(self._key(a, b), self.default)

    def arrays(self) -> dict[str, np.ndarray]:
        """Dense (M, M) pair arrays and (M,) material arrays for the kernel (``law``: the law code
        of each pair, :func:`dem.contact.law.law_code`)."""
        m = len(self.materials)
        out = {k: np.zeros((m, m)) for k in
               ("E_star", "G_star", "beta", "mu", "mu_roll", "gamma", "roll_damp")}
        out["law"] = np.zeros((m, m), dtype=np.int64)
        out["eepa"] = np.zeros((m, m, 6))
        tmult = np.full((m, m), np.nan)
        for i, mi in enumerate(self.materials):
            for j, mj in enumerate(self.materials):
                it = self.get(i, j)
                out["E_star"][i, j] = effective_youngs(mi, mj)
                out["G_star"][i, j] = effective_shear(mi, mj)
                out["beta"][i, j] = damping_ratio(it.restitution)
                out["mu"][i, j] = it.sliding_friction
                out["mu_roll"][i, j] = it.rolling_friction
                out["gamma"][i, j] = it.surface_energy
                out["roll_damp"][i, j] = it.rolling_damping
                out["law"][i, j] = law_code(it.rolling_model if it.rolling_friction > 0 else "none", it.jkr_form,
                                            it.rolling_load)
                if it.normal_model == "eepa":
                    # the surface energy moves into the EEPA row (its adhesion floor); the JKR
                    # column is 0 so that none of the JKR paths runs for this pair
                    out["gamma"][i, j] = 0.0
                    out["eepa"][i, j] = (it.slope_exp, it.plasticity_ratio, it.pull_off_force,
                                         np.inf if it.adhesive_stiffness is None else it.adhesive_stiffness,
                                         it.tensile_exp, it.surface_energy)
                    if it.tangential_stiff_multiplier is not None:
                        tmult[i, j] = it.tangential_stiff_multiplier
        # sqrt(S_t / S_n) = sqrt(4 G* / E*): the kernel's tangential stiffness and damping
        # (EEPA pairs with a tangential stiffness multiplier: sqrt(multiplier))
        out["tangential_ratio"] = np.where(np.isnan(tmult), np.sqrt(4.0 * out["G_star"] / out["E_star"]),
                                           np.sqrt(np.nan_to_num(tmult)))
        out["density"] = np.array([mt.density for mt in self.materials])
        out["shear_modulus"] = np.array([mt.shear_modulus for mt in self.materials])
        out["poisson_ratio"] = np.array([mt.poisson_ratio for mt in self.materials])
        return out

    def to_dict(self) -> dict:
        pairs = {f"{self.materials[a].name}|{self.materials[b].name}": vars(v).copy()
                 for (a, b), v in sorted(self._pairs.items())}
        return {"materials": [vars(m).copy() for m in self.materials], "pairs": pairs,
                "default": vars(self.default).copy()}


def rayleigh_time(radius: float, material: Material) -> float:
    """Rayleigh wave time T_R = pi R sqrt(rho/G) / (0.1631 nu + 0.8766) (Ning 1995)."""
    return math.pi * radius * math.sqrt(material.density / material.shear_modulus) / (
        0.1631 * material.poisson_ratio + 0.8766)
