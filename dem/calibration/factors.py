"""The factor space of a calibration: named factors, their two levels, and coding.

A factor is one DEM input parameter varied by the designs, tied to the entry of the
interaction table it sets (``pair`` + ``parameter``, e.g. particle-particle
``rolling_friction``). Designs work in coded units, where the low level is -1, the high
level +1 and the midpoint 0 (Montgomery, *Design and Analysis of Experiments*, ch. 6);
the DEM receives real (SI) values.

The default space is Table 1 of the reference (Xia et al. 2025, Agronomy 15, 971),
factors A-G.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Iterable, Mapping, Sequence

import numpy as np

PARTICLE_PARTICLE = "particle-particle"
PARTICLE_WALL = "particle-wall"


@dataclass(frozen=True)
class Factor:
    """One design factor: a name, its low/high levels and the interaction-table entry.

    ``lower_bound``/``upper_bound`` are physical limits (a restitution coefficient cannot
    exceed 1, a friction coefficient cannot be negative); designs that extrapolate past
    them, such as a long steepest-ascent path, are rejected.
    """

    name: str
    low: float
    high: float
    pair: str = ""
    parameter: str = ""
    unit: str = "1"
    description: str = ""
    lower_bound: float | None = None
    upper_bound: float | None = None

    def __post_init__(self) -> None:
        if not self.name or not str(self.name).strip():
            raise ValueError("factor name must be a non-empty string")
        for label, value in (("low", self.low), ("high", self.high)):
            if not math.isfinite(float(value)):
                raise ValueError(f"factor {self.name}: {label} must be a finite number, got {value!r}")
        if not float(self.low) < float(self.high):
            raise ValueError(
                f"factor {self.name}: low must be less than high, got low={self.low} high={self.high}")
        if self.lower_bound is not None and self.low < self.lower_bound:
            raise ValueError(
                f"factor {self.name}: low={self.low} is below its physical bound {self.lower_bound}")
        if self.upper_bound is not None and self.high > self.upper_bound:
            raise ValueError(
                f"factor {self.name}: high={self.high} is above its physical bound {self.upper_bound}")

    @property
    def entry(self) -> str:
        """Interaction-table entry as ``pair.parameter`` (empty for user-defined factors)."""
        return f"{self.pair}.{self.parameter}" if self.pair or self.parameter else ""

    @property
    def midpoint(self) -> float:
        return 0.5 * (self.low + self.high)

    @property
    def half_range(self) -> float:
        return 0.5 * (self.high - self.low)

    def encode(self, real):
        """Real value(s) -> coded units (-1 at ``low``, +1 at ``high``)."""
        return (np.asarray(real, dtype=float) - self.midpoint) / self.half_range

    def decode(self, coded):
        """Coded unit(s) -> real value(s)."""
        return self.midpoint + np.asarray(coded, dtype=float) * self.half_range

    def with_range(self, low: float, high: float) -> "Factor":
        """The same factor (entry, bounds) on a new low/high range."""
        return replace(self, low=float(low), high=float(high))

    def check_within_bounds(self, values) -> None:
        """Raise ValueError if any real value lies outside the physical bounds."""
        values = np.atleast_1d(np.asarray(values, dtype=float))
        if self.lower_bound is not None and np.any(values < self.lower_bound - 1e-12):
            raise ValueError(
                f"factor {self.name}: value {values.min():.6g} is below its physical bound "
                f"{self.lower_bound}")
        if self.upper_bound is not None and np.any(values > self.upper_bound + 1e-12):
            raise ValueError(
                f"factor {self.name}: value {values.max():.6g} is above its physical bound "
                f"{self.upper_bound}")

    def to_dict(self) -> dict:
        return {
            "name": self.name, "low": float(self.low), "high": float(self.high),
            "pair": self.pair, "parameter": self.parameter, "unit": self.unit,
            "description": self.description,
            "lower_bound": self.lower_bound, "upper_bound": self.upper_bound,
        }

    @classmethod
    def from_dict(cls, data: Mapping) -> "Factor":
        return cls(**{k: data[k] for k in (
            "name", "low", "high", "pair", "parameter", "unit", "description",
            "lower_bound", "upper_bound") if k in data})


@dataclass(frozen=True)
class FactorSpace:
    """An ordered set of factors with unique names; coding of whole design matrices."""

    factors: tuple[Factor, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        object.__setattr__(self, "factors", tuple(self.factors))
        if not self.factors:
            raise ValueError("a factor space needs at least one factor")
        names = [f.name for f in self.factors]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"factor names must be unique, repeated: {', '.join(duplicates)}")

    def __len__(self) -> int:
        return len(self.factors)

    def __iter__(self):
        return iter(self.factors)

    def __getitem__(self, name: str) -> Factor:
        for factor in self.factors:
            if factor.name == name:
                return factor
        raise KeyError(f"no factor named {name!r}; factors are {', '.join(self.names)}")

    def __contains__(self, name: object) -> bool:
        return any(f.name == name for f in self.factors)

    @property
    def names(self) -> list[str]:
        return [f.name for f in self.factors]

    @property
    def lows(self) -> np.ndarray:
        return np.array([f.low for f in self.factors], dtype=float)

    @property
    def highs(self) -> np.ndarray:
        return np.array([f.high for f in self.factors], dtype=float)

    @property
    def midpoints(self) -> dict[str, float]:
        return {f.name: f.midpoint for f in self.factors}

    @property
    def bounds(self) -> np.ndarray:
        """(k, 2) array of [low, high] per factor."""
        return np.column_stack([self.lows, self.highs])

    def encode(self, real) -> np.ndarray:
        """(n, k) real matrix -> coded matrix, columns in factor order."""
        real = np.atleast_2d(np.asarray(real, dtype=float))
        self._check_columns(real)
        return (real - 0.5 * (self.lows + self.highs)) / (0.5 * (self.highs - self.lows))

    def decode(self, coded) -> np.ndarray:
        """(n, k) coded matrix -> real matrix, columns in factor order."""
        coded = np.atleast_2d(np.asarray(coded, dtype=float))
        self._check_columns(coded)
        return 0.5 * (self.lows + self.highs) + coded * (0.5 * (self.highs - self.lows))

    def _check_columns(self, matrix: np.ndarray) -> None:
        if matrix.shape[1] != len(self):
            raise ValueError(
                f"design has {matrix.shape[1]} columns but the factor space has {len(self)} "
                f"factors ({', '.join(self.names)})")

    def subset(self, names: Iterable[str]) -> "FactorSpace":
        """The factors named, in the order given."""
        return FactorSpace(tuple(self[n] for n in names))

    def with_ranges(self, ranges: Mapping[str, Sequence[float]]) -> "FactorSpace":
        """A copy with new (low, high) for the factors named in ``ranges``."""
        unknown = [n for n in ranges if n not in self]
        if unknown:
            raise KeyError(f"unknown factor(s) {', '.join(unknown)}; factors are {', '.join(self.names)}")
        return FactorSpace(tuple(
            f.with_range(*ranges[f.name]) if f.name in ranges else f for f in self.factors))

    def rows_to_dicts(self, real) -> list[dict[str, float]]:
        """Real design matrix -> one ``{factor: value}`` dict per run."""
        real = np.atleast_2d(np.asarray(real, dtype=float))
        self._check_columns(real)
        return [{n: float(v) for n, v in zip(self.names, row)} for row in real]

    def to_list(self) -> list[dict]:
        return [f.to_dict() for f in self.factors]

    @classmethod
    def from_list(cls, data: Iterable[Mapping]) -> "FactorSpace":
        return cls(tuple(Factor.from_dict(d) for d in data))


def reference_factors() -> FactorSpace:
    """Factors A-G with the Plackett-Burman levels of Table 1 (Xia et al. 2025)."""
    pp, pw = PARTICLE_PARTICLE, PARTICLE_WALL
    return FactorSpace((
        Factor("A", 0.20, 1.04, pp, "sliding_friction", "1",
               "particle-particle static (sliding) friction coefficient", 0.0, None),
        Factor("B", 0.01, 0.10, pp, "rolling_friction", "1",
               "particle-particle rolling friction coefficient", 0.0, None),
        Factor("C", 0.15, 0.75, pp, "restitution", "1",
               "particle-particle coefficient of restitution", 0.0, 1.0),
        Factor("D", 0.20, 0.30, pw, "sliding_friction", "1",
               "particle-steel static (sliding) friction coefficient", 0.0, None),
        Factor("E", 0.020, 0.035, pw, "rolling_friction", "1",
               "particle-steel rolling friction coefficient", 0.0, None),
        Factor("F", 0.12, 0.20, pw, "restitution", "1",
               "particle-steel coefficient of restitution", 0.0, 1.0),
        Factor("G", 0.1, 3.5, pp, "surface_energy", "J/m2",
               "particle-particle JKR surface energy", 0.0, None),
    ))


def parse_factor_spec(text: str, base: FactorSpace | None = None) -> tuple[Factor, int | None]:
    """Parse ``NAME=LOW:HIGH`` or ``NAME=LOW:HIGH:+`` / ``:-`` into (factor, direction).

    A name that is in ``base`` (the reference factors by default) keeps that factor's
    interaction-table entry and physical bounds. ``direction`` is +1, -1 or None.
    """
    base = reference_factors() if base is None else base
    if "=" not in text:
        raise ValueError(f"--factor {text!r}: expected NAME=LOW:HIGH (optionally :+ or :-)")
    name, _, levels = text.partition("=")
    name = name.strip()
    parts = [p.strip() for p in levels.split(":")]
    if not name or len(parts) not in (2, 3):
        raise ValueError(f"--factor {text!r}: expected NAME=LOW:HIGH (optionally :+ or :-)")
    try:
        low, high = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"--factor {text!r}: LOW and HIGH must be numbers") from None
    direction = None
    if len(parts) == 3:
        if parts[2] not in ("+", "-"):
            raise ValueError(f"--factor {text!r}: direction must be + or -, got {parts[2]!r}")
        direction = 1 if parts[2] == "+" else -1
    if name in base:
        template = base[name]
        if not low < high:
            raise ValueError(f"factor {name}: low must be less than high, got low={low} high={high}")
        factor = template.with_range(low, high)
        # Re-run validation against the physical bounds.
        factor = Factor(**factor.to_dict())
    else:
        factor = Factor(name, low, high)
    return factor, direction
