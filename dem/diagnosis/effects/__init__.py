"""Candidate unmodelled effects: the interface and the registry.

An effect is one module in this package that defines ``EFFECT``, an instance of a subclass of
:class:`Effect`.  Adding an effect = adding one module; :func:`list_effects` discovers it.

Interface (all values SI; names carry units):

* ``name``, ``description``, ``parameters`` — a tuple of :class:`EffectParameter`, each with
  its baseline value (what the calibrated model uses, i.e. "no effect") and its strongest prior
  value; the prior range is the interval between the two.
* ``strength_to_parameters(x)`` — x in [0, 1] -> {parameter: value}: 0 = no effect (baseline
  values), 1 = strongest prior values, in between interpolated (linearly, or geometrically for
  ``scale = "log"``).  ``to_unit``/``from_unit`` map parameter values to unit coordinates u in
  [0, 1]^k along the same path, the coordinates the diagnosis fits in.
* ``apply(params, effect_params)`` -> :class:`SimulationOptions`: the modified parameter set plus
  the options a simulator needs beyond a parameter set (per-template materials, tray-wall
  interaction, contact-law replacement, bonds, particle shape).
"""
from __future__ import annotations

import importlib
import math
import pkgutil
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ...experiments.options import SimulationOptions  # noqa: F401  (the options an effect gives)
from ...parameter_sets import ParameterSet, load_parameters

__all__ = ["EffectParameter", "Effect", "SimulationOptions", "list_effects", "get_effect",
           "effect_names", "UnknownEffectError"]


class UnknownEffectError(ValueError):
    """An effect name that no module in dem.diagnosis.effects defines."""


@dataclass(frozen=True)
class EffectParameter:
    """One parameter of an effect: baseline ("no effect") and strongest prior value."""

    name: str
    unit: str
    baseline: float
    strongest: float
    meaning: str
    scale: str = "linear"          # "linear" or "log" interpolation between the two

    @property
    def prior_range(self) -> tuple[float, float]:
        return (min(self.baseline, self.strongest), max(self.baseline, self.strongest))

    def value(self, u: float) -> float:
        """Parameter value at unit coordinate u in [0, 1] (0 = baseline)."""
        u = float(np.clip(u, 0.0, 1.0))
        if self.scale == "log":
            return float(self.baseline * (self.strongest / self.baseline) ** u)
        return float(self.baseline + (self.strongest - self.baseline) * u)

    def unit_of(self, value: float) -> float:
        """Inverse of :meth:`value`; raises ValueError outside the prior range."""
        lo, hi = self.prior_range
        tol = 1e-9 * max(abs(lo), abs(hi), 1e-30)
        if not (lo - tol <= value <= hi + tol):
            raise ValueError(f"{self.name} = {value:g} {self.unit} is outside its prior range "
                             f"[{lo:g}, {hi:g}] {self.unit}")
        if self.baseline == self.strongest:
            return 0.0
        if self.scale == "log":
            return float(np.clip(math.log(value / self.baseline)
                                 / math.log(self.strongest / self.baseline), 0.0, 1.0))
        return float(np.clip((value - self.baseline) / (self.strongest - self.baseline), 0.0, 1.0))

    def dvalue_du(self, u: float) -> float:
        """d value / d u (to convert unit-coordinate uncertainties into parameter units)."""
        if self.scale == "log":
            return self.value(u) * math.log(self.strongest / self.baseline)
        return self.strongest - self.baseline


def _parameter_dict(params) -> dict:
    """A parameter set (name, file, dict, ParameterSet) as a plain dict for load_parameters."""
    d = load_parameters(params).to_dict()
    d["factors"] = dict(d["factors"])
    return d


class Effect:
    """Base class of a candidate effect (see module docstring)."""

    name: str = ""
    description: str = ""
    parameters: tuple[EffectParameter, ...] = ()
    #: where the effect acts, in words (shown in the evidence)
    signature: str = ""

    @property
    def n_parameters(self) -> int:
        return len(self.parameters)

    def parameter(self, name: str) -> EffectParameter:
        for p in self.parameters:
            if p.name == name:
                return p
        raise ValueError(f"effect {self.name}: unknown parameter {name!r}; known: "
                         f"{', '.join(p.name for p in self.parameters) or '(none)'}")

    def strength_to_parameters(self, x: float) -> dict[str, float]:
        """x in [0, 1] -> parameter values (0 = baseline, 1 = strongest prior value)."""
        if not (isinstance(x, (int, float)) and 0.0 <= float(x) <= 1.0):
            raise ValueError(f"strength = {x!r} is outside the allowed range [0, 1]")
        return self.from_unit([float(x)] * self.n_parameters)

    def from_unit(self, u) -> dict[str, float]:
        u = np.atleast_1d(np.asarray(u, dtype=float))
        if u.size != self.n_parameters:
            raise ValueError(f"effect {self.name}: expected {self.n_parameters} coordinates, "
                             f"got {u.size}")
        return {p.name: p.value(ui) for p, ui in zip(self.parameters, u)}

    def to_unit(self, values: Mapping[str, float]) -> np.ndarray:
        unknown = set(values) - {p.name for p in self.parameters}
        if unknown:
            raise ValueError(f"effect {self.name}: unknown parameter(s) {', '.join(sorted(unknown))}; "
                             f"known: {', '.join(p.name for p in self.parameters) or '(none)'}")
        return np.array([p.unit_of(float(values[p.name])) if p.name in values else 0.0
                         for p in self.parameters])

    def complete(self, values: Mapping[str, float] | None) -> dict[str, float]:
        """All parameters: given values checked against the prior, the rest at baseline."""
        return self.from_unit(self.to_unit(dict(values or {})))

    def is_null(self, values: Mapping[str, float] | None) -> bool:
        """True when these values mean "no effect" (all at baseline)."""
        return bool(np.all(self.to_unit(dict(values or {})) == 0.0))

    def apply(self, params, effect_params: Mapping[str, float] | None) -> SimulationOptions:
        """SimulationOptions for the baseline ``params`` with this effect at ``effect_params``."""
        values = self.complete(effect_params)
        opts = SimulationOptions(parameters=_parameter_dict(params), effect=self.name,
                                 effect_parameters=values)
        if not self.is_null(values):
            self._modify(opts, values)
        return opts

    def _modify(self, opts: SimulationOptions, values: dict) -> None:  # pragma: no cover
        raise NotImplementedError

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "description": self.description, "signature": self.signature,
                "parameters": [{"name": p.name, "unit": p.unit, "baseline": p.baseline,
                                "strongest": p.strongest, "prior_range": list(p.prior_range),
                                "scale": p.scale, "meaning": p.meaning} for p in self.parameters]}


_REGISTRY: dict[str, Effect] | None = None


def _discover() -> dict[str, Effect]:
    global _REGISTRY
    if _REGISTRY is None:
        found = {}
        for info in sorted(pkgutil.iter_modules(__path__), key=lambda i: i.name):
            mod = importlib.import_module(f"{__name__}.{info.name}")
            eff = getattr(mod, "EFFECT", None)
            if isinstance(eff, Effect):
                found[eff.name] = eff
        order = ["material_stiffness", "elastoplastic_adhesion", "bonded_particles",
                 "rolling_model", "wall_friction", "particle_shape", "none"]
        _REGISTRY = {k: found[k] for k in order if k in found}
        _REGISTRY.update({k: v for k, v in found.items() if k not in _REGISTRY})
    return _REGISTRY


def list_effects() -> list[Effect]:
    """All effects (the issue's order, then any added ones alphabetically; ``none`` included)."""
    return list(_discover().values())


def effect_names() -> list[str]:
    return list(_discover())


def get_effect(name: str) -> Effect:
    reg = _discover()
    if name not in reg:
        raise UnknownEffectError(f"unknown effect {name!r}; known: {', '.join(reg)}")
    return reg[name]
