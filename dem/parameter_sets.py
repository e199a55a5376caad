"""Named DEM parameter sets for the moist sowing substrate, and parameter files.

Source: Xia et al. (2025), Agronomy 15(4):971 (the calibrated set ``xia2025`` and the earlier
sets it compares against, shipped as ``dem/data/prior_parameter_sets.csv``).

Factors (the paper's Plackett–Burman letters; pp = particle–particle, ps = particle–steel):

====  =====================================  ==============
A     pp sliding (static) friction            [0, 2]
B     pp rolling friction                     [0, 1]
C     pp coefficient of restitution           (0, 1]
D     ps sliding (static) friction            [0, 2]
E     ps rolling friction                     [0, 1]
F     ps coefficient of restitution           (0, 1]
G     JKR surface energy [J/m2]               [0, 50]
====  =====================================  ==============

The ranges (here, ``FACTOR_INFO`` and ``EXTRA_KEYS``) are the material's: a coarse-grained run
simulates G x s (:func:`dem.experiments.common.scaled_parameters`), which is not held to them
again, so a set in range runs at every fidelity preset.

The earlier sets (``wang``, ``cui``, ``hu``) give particle–particle values only; every factor they
do not give takes the ``xia2025`` value and is listed in ``ParameterSet.defaulted_factors``.
Sets whose contact model the engine lacks (``cui``: hertz_mindlin_bonding) can be listed and
loaded, but ``require_supported()`` raises ``UnsupportedContactModelError`` naming the missing
model, so nothing else is run in their place.  ``hu`` (edinburgh_elasto_plastic_adhesion) runs the
EEPA normal law for particle–particle contacts (:func:`dem.substrate.particle_interaction`); its
``eepa_*`` extras are the law's values, G its surface energy (the adhesion floor).

Parameter file (JSON), accepted wherever a set name is::

    {"factors": {"A": 0.62, "B": 0.0349, ...},      # required object; missing factors -> xia2025
     "name": "my-set", "contact_model": "hertz_mindlin_jkr", "source": "...", "description": "...",
     "shear_modulus_Pa": 1e7, "poisson_ratio": 0.4, "density_kg_m3": 632,
     "wall_youngs_modulus_Pa": 1.93e11, "wall_poisson_ratio": 0.3, "wall_density_kg_m3": 7850,
     "rolling_model": "standard", "jkr_form": "edem", "rolling_load": "net", "rolling_damping": 0.3}

All keys except ``factors`` are optional; see ``EXTRA_KEYS`` for every extra key, its meaning,
default and allowed range.  The contact sub-models (:mod:`dem.contact.law`), by name:
``rolling_model``: ``"standard"`` (the reference code's (EDEM's) standard rolling friction, each
body's own spin and lever; default), ``"cdt"`` (LIGGGHTS' relative-spin CDT), ``"epsd"``
(elastic–plastic spring dashpot, with the optional ``rolling_damping`` ratio) or ``"none"``;
``jkr_form``: ``"edem"`` (EDEM's JKR: Hertz–Mindlin stiffness and damping from sqrt(R* delta),
friction from the repulsive part; default) or ``"thornton_yin"``; ``rolling_load`` under JKR:
``"net"`` (the JKR normal force, clamped at >= 0; default), ``"repulsive"`` or ``"magnitude"``
(|F_JKR|).  Values are SI.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from dem.data import read_csv

__all__ = [
    "FACTORS",
    "FACTOR_INFO",
    "EXTRA_KEYS",
    "CONTACT_MODELS",
    "SUPPORTED_CONTACT_MODELS",
    "ParameterSet",
    "ParameterSetError",
    "UnsupportedContactModelError",
    "list_parameter_sets",
    "get_parameter_set",
    "load_parameters",
    "with_extras",
    "validate_factors",
]


class ParameterSetError(ValueError):
    """Bad parameter set name, file or value; the message is one line naming the field."""


class UnsupportedContactModelError(ParameterSetError):
    """The set needs a contact model the engine does not implement."""


FACTORS: tuple[str, ...] = ("A", "B", "C", "D", "E", "F", "G")

# letter -> (meaning, low, high, low_inclusive)
FACTOR_INFO: dict[str, tuple[str, float, float, bool]] = {
    "A": ("particle-particle sliding friction", 0.0, 2.0, True),
    "B": ("particle-particle rolling friction", 0.0, 1.0, True),
    "C": ("particle-particle restitution", 0.0, 1.0, False),
    "D": ("particle-steel sliding friction", 0.0, 2.0, True),
    "E": ("particle-steel rolling friction", 0.0, 1.0, True),
    "F": ("particle-steel restitution", 0.0, 1.0, False),
    "G": ("JKR surface energy [J/m2]", 0.0, 50.0, True),
}

XIA2025_FACTORS: dict[str, float] = {
    "A": 0.62, "B": 0.0349, "C": 0.5448, "D": 0.25, "E": 0.0233, "F": 0.16, "G": 0.4279,
}

# key -> (meaning, default or None, low, high, low_inclusive, high_inclusive); None default means
# "model-specific, only present when given". Strings are handled in _validate_extra.
EXTRA_KEYS: dict[str, tuple[str, Any, float, float, bool, bool]] = {
    "shear_modulus_Pa": ("particle shear modulus", 1.0e7, 0.0, 1.0e12, False, True),
    "poisson_ratio": ("particle Poisson's ratio", 0.4, 0.0, 0.5, True, False),
    "density_kg_m3": ("particle density", 632.0, 0.0, 25000.0, False, True),
    # at least 1 Pa: the pair takes the shear modulus E / (2 (1 + nu)), which underflows to 0 (a
    # wall the contact law refuses) for an E in (0, 1e-323]
    "wall_youngs_modulus_Pa": ("steel wall Young's modulus", 1.93e11, 1.0, 1.0e13, True, True),
    "wall_poisson_ratio": ("steel wall Poisson's ratio", 0.3, 0.0, 0.5, True, False),
    "wall_density_kg_m3": ("steel wall density", 7850.0, 0.0, 25000.0, False, True),
    "wall_surface_energy_J_m2": ("JKR surface energy of the particle-steel pair (none when not given)", None, 0.0,
                                 100.0, True, True),
    "table_surface_energy_J_m2": ("JKR surface energy of the particle-table pair of the funnel test (the "
                                  "table is the particle-steel pair otherwise)", None, 0.0, 100.0, True, True),
    "rolling_model": ("rolling resistance model ('standard', 'cdt', 'epsd' or 'none')", "standard", 0, 0,
                      True, True),
    "jkr_form": ("JKR stiffness, damping and friction form ('edem' or 'thornton_yin')", "edem", 0, 0, True, True),
    "rolling_load": ("normal load of the rolling torque under JKR ('net', 'repulsive' or 'magnitude')", "net", 0, 0,
                     True, True),
    "rolling_damping": ("EPSD rolling viscous damping ratio (ignored by the others)", None, 0.0, 10.0,
                        True, True),
    # hertz_mindlin_bonding (cui)
    "normal_stiffness_N_m3": ("bond normal stiffness per area", None, 0.0, math.inf, False, False),
    "shear_stiffness_N_m3": ("bond shear stiffness per area", None, 0.0, math.inf, False, False),
    "critical_normal_stress_Pa": ("bond critical normal stress", None, 0.0, math.inf, False, False),
    "critical_shear_stress_Pa": ("bond critical shear stress", None, 0.0, math.inf, False, False),
    # edinburgh_elasto_plastic_adhesion (hu): the ranges the EEPA law runs (dem.materials.Interaction;
    # the pull-off force is x s^2 <= 9 on the coarse-grained pair, whose bound is -1000 N)
    "eepa_pull_off_force_N": ("EEPA constant pull-off force", None, -100.0, 0.0, True, True),
    "eepa_contact_plasticity_ratio": ("EEPA contact plasticity ratio", None, 0.0, 1.0, False, False),
    "eepa_slope_exp": ("EEPA slope exponent", None, 1.0, 3.0, True, True),
    "eepa_tensile_exp": ("EEPA tensile exponent", None, 0.0, 3.0, False, True),
    "eepa_tangential_stiff_multiplier": (
        "EEPA tangential stiffness multiplier", None, 0.0, 10.0, False, True),
}
#: the contact model whose normal law is EEPA, and the extras a set of it must give (the others
#: default: slope 1.5, tensile 1, Mindlin tangential stiffness)
EEPA_MODEL = "edinburgh_elasto_plastic_adhesion"
EEPA_REQUIRED = ("eepa_contact_plasticity_ratio", "eepa_pull_off_force_N")
ROLLING_MODELS = ("standard", "cdt", "epsd", "none")
#: the extras that name a sub-model, and the names each allows
NAMED_EXTRAS = {"rolling_model": ROLLING_MODELS, "jkr_form": ("edem", "thornton_yin"),
                "rolling_load": ("net", "repulsive", "magnitude")}
META_KEYS = ("factors", "name", "contact_model", "source", "description", "defaulted_factors")

CONTACT_MODELS: tuple[str, ...] = (
    "hertz_mindlin_jkr", "hertz_mindlin_bonding", "edinburgh_elasto_plastic_adhesion",
)
SUPPORTED_CONTACT_MODELS: frozenset[str] = frozenset({"hertz_mindlin_jkr",
                                                      "edinburgh_elasto_plastic_adhesion"})

_CSV_FACTOR_COLUMNS = {
    "pp_static_friction": "A",
    "pp_rolling_friction": "B",
    "pp_restitution": "C",
    "jkr_surface_energy_J_m2": "G",
}
_CSV_EXTRA_COLUMNS = (
    "normal_stiffness_N_m3", "shear_stiffness_N_m3", "critical_normal_stress_Pa",
    "critical_shear_stress_Pa", "eepa_pull_off_force_N", "eepa_contact_plasticity_ratio",
    "eepa_slope_exp", "eepa_tensile_exp", "eepa_tangential_stiff_multiplier",
)
_PRIOR_SOURCES = {
    "wang": "earlier set (Wang), Hertz-Mindlin + JKR",
    "cui": "earlier set (Cui), Hertz-Mindlin with bonding",
    "hu": "earlier set (Hu), Edinburgh elasto-plastic adhesion (EEPA)",
}


def _fmt_range(low: float, high: float, low_inc: bool, high_inc: bool) -> str:
    def num(v: float) -> str:
        return "inf" if v == math.inf else "-inf" if v == -math.inf else f"{v:g}"
    return f"{'[' if low_inc else '('}{num(low)}, {num(high)}{']' if high_inc else ')'}"


def _number(field_name: str, value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterSetError(f"{where}: {field_name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ParameterSetError(f"{where}: {field_name} must be finite, got {value!r}")
    return v


def _check_range(field_name: str, v: float, low: float, high: float, low_inc: bool,
                 high_inc: bool, where: str) -> None:
    ok_low = v >= low if low_inc else v > low
    ok_high = v <= high if high_inc else v < high
    if not (ok_low and ok_high):
        raise ParameterSetError(
            f"{where}: {field_name} = {v:g} is outside the allowed range "
            f"{_fmt_range(low, high, low_inc, high_inc)}")


def validate_factors(factors: Mapping[str, Any], where: str = "params") -> dict[str, float]:
    """Check factor letters and ranges; return a new dict of floats (only the given letters)."""
    out: dict[str, float] = {}
    for key, value in factors.items():
        if key not in FACTOR_INFO:
            raise ParameterSetError(
                f"{where}: unknown factor {key!r}; allowed factors: {', '.join(FACTORS)}")
        meaning, low, high, low_inc = FACTOR_INFO[key]
        name = f"factors.{key} ({meaning})"
        v = _number(name, value, where)
        _check_range(name, v, low, high, low_inc, True, where)
        out[key] = v
    return out


def _validate_extra(key: str, value: Any, where: str) -> Any:
    meaning, _default, low, high, low_inc, high_inc = EXTRA_KEYS[key]
    if key in NAMED_EXTRAS:
        if value not in NAMED_EXTRAS[key]:
            raise ParameterSetError(
                f"{where}: {key} = {value!r} is not allowed; allowed: "
                f"{', '.join(NAMED_EXTRAS[key])}")
        return value
    name = f"{key} ({meaning})"
    v = _number(name, value, where)
    _check_range(name, v, low, high, low_inc, high_inc, where)
    return v


def _default_extras() -> dict[str, Any]:
    return {k: spec[1] for k, spec in EXTRA_KEYS.items() if spec[1] is not None}


@dataclass(frozen=True)
class ParameterSet:
    """One DEM parameter set.

    ``factors`` holds all seven letters A–G (see module docstring); ``extras`` holds the material
    and wall values (defaults filled in) plus any model-specific values; ``defaulted_factors``
    lists the letters that were not given by the source and took the xia2025 value.
    """

    name: str
    contact_model: str
    factors: dict
    extras: dict
    source: str
    defaulted_factors: tuple = field(default=())

    def __hash__(self) -> int:
        return hash(self.to_json())

    @property
    def supported(self) -> bool:
        """True when the engine implements this set's contact model."""
        return self.contact_model in SUPPORTED_CONTACT_MODELS

    def require_supported(self) -> "ParameterSet":
        """Return self, or raise UnsupportedContactModelError naming the missing contact model."""
        if not self.supported:
            raise UnsupportedContactModelError(
                f"parameter set {self.name!r} needs contact model {self.contact_model!r}, which "
                f"the engine does not implement (implemented: "
                f"{', '.join(sorted(SUPPORTED_CONTACT_MODELS))}); refusing to run a substitute")
        return self

    def to_dict(self) -> dict[str, Any]:
        """Plain dict in the parameter-file layout (extras flattened at top level)."""
        d: dict[str, Any] = {
            "name": self.name,
            "contact_model": self.contact_model,
            "factors": {k: self.factors[k] for k in FACTORS},
            "source": self.source,
            "defaulted_factors": list(self.defaulted_factors),
        }
        d.update(self.extras)
        return d

    def to_json(self, indent: int | None = None) -> str:
        """JSON text loadable again by ``load_parameters`` (when written to a .json file)."""
        return json.dumps(self.to_dict(), indent=indent, sort_keys=False)


def _from_mapping(data: Mapping[str, Any], where: str, default_name: str,
                  default_source: str) -> ParameterSet:
    if not isinstance(data, Mapping) or not isinstance(data.get("factors"), Mapping):
        raise ParameterSetError(
            f"{where}: not a parameter set: expected a JSON object with a 'factors' object, "
            f'e.g. {{"factors": {{"G": 0.4279}}}}')
    allowed = META_KEYS + tuple(EXTRA_KEYS)
    for key in data:
        if key not in allowed:
            raise ParameterSetError(
                f"{where}: unknown key {key!r}; allowed keys: {', '.join(allowed)}")
    given = validate_factors(data["factors"], where)
    factors = dict(XIA2025_FACTORS)
    factors.update(given)
    defaulted = set(k for k in FACTORS if k not in given)
    extra_def = data.get("defaulted_factors", [])
    if not isinstance(extra_def, (list, tuple)) or any(k not in FACTORS for k in extra_def):
        raise ParameterSetError(
            f"{where}: defaulted_factors must be a list of factor letters {', '.join(FACTORS)}")
    defaulted |= set(extra_def)
    model = data.get("contact_model", "hertz_mindlin_jkr")
    if model not in CONTACT_MODELS:
        raise ParameterSetError(
            f"{where}: contact_model = {model!r} is unknown; known: {', '.join(CONTACT_MODELS)}")
    missing = [k for k in EEPA_REQUIRED if data.get(k) is None] if model == EEPA_MODEL else []
    if missing:
        raise ParameterSetError(
            f"{where}: contact_model = {model!r} needs {' and '.join(missing)} "
            f"({'; '.join(f'{k} in {_fmt_range(*EXTRA_KEYS[k][2:])}' for k in missing)})")
    name = data.get("name", default_name)
    for key in ("name", "source", "description"):
        if key in data and not isinstance(data[key], str):
            raise ParameterSetError(f"{where}: {key} must be a string")
    extras = _default_extras()
    for key in EXTRA_KEYS:
        if key in data:
            extras[key] = _validate_extra(key, data[key], where)
    source = data.get("source", default_source)
    if "description" in data:
        source = f"{source}; {data['description']}"
    return ParameterSet(name=name, contact_model=model, factors=factors, extras=extras,
                        source=source, defaulted_factors=tuple(sorted(defaulted)))


def _builtin_sets() -> dict[str, ParameterSet]:
    sets: dict[str, ParameterSet] = {
        "xia2025": ParameterSet(
            name="xia2025", contact_model="hertz_mindlin_jkr", factors=dict(XIA2025_FACTORS),
            extras=_default_extras(),
            source="Xia et al. 2025, Agronomy 15(4):971, calibrated set (A, D, F at PB midpoints)"),
    }
    for row in read_csv("prior_parameter_sets.csv"):
        name = row["name"]
        if name in sets:
            continue  # xia2025 row duplicates the built-in set
        given = {letter: float(row[col]) for col, letter in _CSV_FACTOR_COLUMNS.items()
                 if row.get(col, "").strip()}
        data: dict[str, Any] = {"factors": given, "name": name,
                                "contact_model": row["contact_model"]}
        for col in _CSV_EXTRA_COLUMNS:
            if row.get(col, "").strip():
                data[col] = float(row[col])
        missing = [k for k in FACTORS if k not in given]
        source = (f"{_PRIOR_SOURCES.get(name, 'earlier set')}, as cited by Xia et al. 2025 "
                  f"(prior_parameter_sets.csv); pp values only, factors "
                  f"{', '.join(missing)} take the xia2025 values")
        if row["contact_model"] == "hertz_mindlin_bonding":
            source += " (G is not used by the bonding model)"
        sets[name] = _from_mapping(data, f"built-in set {name!r}", name, source)
    return sets


_SETS = _builtin_sets()


def list_parameter_sets() -> list[dict[str, Any]]:
    """One summary dict per named set: name, contact_model, supported, factors, defaulted, source."""
    return [{"name": s.name, "contact_model": s.contact_model, "supported": s.supported,
             "factors": dict(s.factors), "defaulted_factors": list(s.defaulted_factors),
             "source": s.source} for s in _SETS.values()]


def get_parameter_set(name: str) -> ParameterSet:
    """The named set; unknown names raise ParameterSetError listing the known names."""
    try:
        return _SETS[name]
    except KeyError:
        raise ParameterSetError(
            f"params: unknown parameter set {name!r}; known sets: {', '.join(_SETS)} "
            f"(or give a path to a .json parameter file)") from None


def with_extras(params, **extras) -> ParameterSet:
    """A copy of a parameter set (anything :func:`load_parameters` takes) with the given extras
    set, each validated (e.g. ``with_extras("xia2025", rolling_model="cdt")``)."""
    import dataclasses
    ps = load_parameters(params)
    where = f"params {ps.name!r}"
    for key, value in extras.items():
        if key not in EXTRA_KEYS:
            raise ParameterSetError(f"{where}: unknown key {key!r}; allowed: {', '.join(EXTRA_KEYS)}")
        extras[key] = _validate_extra(key, value, where)
    return dataclasses.replace(ps, extras={**ps.extras, **extras})


def load_parameters(name_or_path: "str | Path | ParameterSet | Mapping[str, Any]") -> ParameterSet:
    """A ParameterSet from a set name, a JSON parameter file path, a dict, or a ParameterSet.

    A string is a file path if it names an existing file or ends in ``.json``; otherwise a set
    name. Errors are ParameterSetError with a one-line message.
    """
    if isinstance(name_or_path, ParameterSet):
        return name_or_path
    if isinstance(name_or_path, Mapping):
        return _from_mapping(name_or_path, "params", "custom", "parameter dict")
    if not isinstance(name_or_path, (str, Path)):
        raise ParameterSetError(
            f"params: expected a set name or a JSON file path, got {type(name_or_path).__name__}")
    text = str(name_or_path)
    path = Path(text)
    is_file = path.is_file()
    looks_like_name = (isinstance(name_or_path, str) and not text.lower().endswith(".json")
                       and "/" not in text and "\\" not in text)
    if looks_like_name and (text in _SETS or not is_file):
        return get_parameter_set(text)
    where = f"params file {text}"
    if not is_file:
        raise ParameterSetError(f"{where}: no such file")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ParameterSetError(f"{where}: not a parameter set (not UTF-8 text)") from None
    except json.JSONDecodeError as exc:
        raise ParameterSetError(
            f"{where}: not a parameter set (invalid JSON at line {exc.lineno}: {exc.msg})") from None
    return _from_mapping(data, where, path.stem, f"file {path}")
