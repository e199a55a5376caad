"""The inputs of the experiments, calibration and diagnosis: one pydantic model per kind, the
one contract of the direct commands (``dibble aor``, ``dibble press``, ``dibble press-grid``),
the job runners (:mod:`worker.runners`) and the HTTP service (``POST /jobs``,
``dibble submit``; :mod:`service.specs` adds the registry of job kinds).

A spec is a flat object with a ``kind``; the other field names are the CLI options,
underscored (``--depth-mm`` -> ``depth_mm``)::

    {"kind": "press", "depth_mm": 5, "speed_mm_s": 6,
     "params": "xia2025", "fidelity": "quick", "seed": 0}

Every field states its allowed range in :data:`ALLOWED` or its description; validation
errors quote it, so a caller always learns which field is wrong and what would be right.
Numbers are strict: a float field takes a JSON number (an integer too), an int field a JSON
integer (``5``, or ``5.0``, which the JSON schema's ``integer`` admits too; not ``5.5``);
``true`` and numeric strings such as ``"5"`` are refused, and so are ``1``/``"true"`` for a
boolean field.  The ranges are the library's own: a parameter-set object is checked by
:func:`dem.parameter_sets.load_parameters` (its factor ranges are ``FACTOR_INFO``), a pressing
depth against the chosen preset's cell (:func:`dem.experiments.pressing.validate_press_input`,
:attr:`dem.experiments.fidelity.PressPreset.depth_limit_mm`), and a kind that runs the DEM takes
only a parameter set whose contact model the engine implements (:func:`dem_refusal`), checked
as its run builds the contact pairs (:func:`_raise_run_limits`), so a spec that validates is
one the preset can run.

:func:`add_spec_options` turns a model into argparse options and :func:`spec_from_args` the
parsed options back into a validated model; both the direct commands and ``dibble submit``
use them.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import re
import types
import typing
from pathlib import Path
from typing import Annotated, Any, Iterable, Literal, Union

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    GetJsonSchemaHandler,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import CoreSchema, InitErrorDetails, PydanticCustomError

from dem.experiments.fidelity import PRESETS, costs_text, depth_limits_text, get_fidelity

FIDELITIES = tuple(PRESETS)
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
#: The deepest hole any preset presses [mm] (the static bound of a pressing depth; the
#: chosen preset's own limit is checked with the spec).
DEEPEST_HOLE_MM = max(f.press.depth_limit_mm for f in PRESETS.values())
#: Depths of measured holes and of a held-out depth: data, not presses, so not a preset's.
MEASURED_DEPTH_MAX_MM = 40.0
#: The error type of a value within its field's range that the chosen preset cannot run.
PRESET_LIMIT = "preset_limit"
#: The error type of a value within its field's range that the job's run cannot take (e.g. a
#: parameter set of a contact model the DEM lacks); its message names what is allowed.
RUN_LIMIT = "run_limit"

_DEPTH = (f"a number in (0, {DEEPEST_HOLE_MM:g}] mm, at most the fidelity's deepest hole: "
          + depth_limits_text())

#: Human-readable allowed values per field, quoted in every validation error.
ALLOWED: dict[str, str] = {
    "kind": "one of aor, press, press-grid, calibration, diagnosis, settle",
    "params": "a known parameter-set name or a parameter-set object "
              '{"factors": {"A".."G": number}}',
    "fidelity": "one of " + ", ".join(FIDELITIES),
    "seed": "an integer in [0, 4294967295]",
    "depth_mm": _DEPTH,
    "speed_mm_s": "a number in (0, 100] mm/s",
    "depths_mm": "1 to 10 numbers, each " + _DEPTH,
    "speeds_mm_s": "1 to 10 numbers, each in (0, 100] mm/s",
    "target": "an angle of repose in (0, 90) deg",
    "n_particles": "an integer in [10, 200000]",
    "sim_time_s": "a number in (0, 2] s",
    "measured": '"reference" or 3 to 1000 rows {"depth_mm", "speed_mm_s", "ZE_mm"} at two or '
                "more depths; on the DEM each depth within the fidelity's deepest hole",
    "effects": "null (every candidate) or up to 20 names of candidate effects "
               "(dem.diagnosis.effects)",
    "holdout_depth_mm": f"null or one of the measured depths, a number in (0, {MEASURED_DEPTH_MAX_MM:g}] mm "
                        "(the reference's: 5, 10, 15)",
    "simulator": "dem or surrogate",
    "beds": "an integer 1 to 16",
    "null_beds": "an integer 0 to 32",
    "pool_speeds_mm_s": "null or a number in (0, 100] mm/s",
    "heldout_from": "runs or grid",
    "response": "one of aor (the DEM funnel angle of repose), synthetic (an analytic test response)",
    "max_runs": "null or an integer in [1, 10000], at least the runs a campaign at the fidelity "
                "cannot go without (quick 34, standard and paper 74)",
    "max_refinements": "null or an integer in [0, 20]",
    "max_attempts": "an integer in [1, 10]",
    "steepest_patience": "an integer in [0, 20]",
}


def known_parameter_set_names() -> set[str]:
    """Names of the parameter sets this installation knows (:mod:`dem.parameter_sets`)."""
    from dem.parameter_sets import list_parameter_sets

    return {item["name"] for item in list_parameter_sets()}


def runnable_parameter_set_names() -> set[str]:
    """Names of the known parameter sets the DEM runs (their contact model is one the engine
    implements, :data:`dem.parameter_sets.SUPPORTED_CONTACT_MODELS`)."""
    from dem.parameter_sets import list_parameter_sets

    known = known_parameter_set_names()
    return {item["name"] for item in list_parameter_sets() if item["supported"] and item["name"] in known}


def _dem_models() -> list[str]:
    from dem.parameter_sets import CONTACT_MODELS, SUPPORTED_CONTACT_MODELS

    return [m for m in CONTACT_MODELS if m in SUPPORTED_CONTACT_MODELS]


def _check_json_value(value: Any, depth: int = 0) -> None:
    """Allow plain JSON data only, bounded in depth and size."""
    if depth > 4:
        raise ValueError("is nested too deeply (at most 4 levels)")
    if isinstance(value, bool) or value is None:
        return
    if isinstance(value, (int, float)):
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError("contains a non-finite number")
        return
    if isinstance(value, str):
        if len(value) > 256:
            raise ValueError("contains a string longer than 256 characters")
        return
    if isinstance(value, list):
        if len(value) > 256:
            raise ValueError("contains a list longer than 256 items")
        for item in value:
            _check_json_value(item, depth + 1)
        return
    if isinstance(value, dict):
        if len(value) > 64:
            raise ValueError("contains an object with more than 64 keys")
        for key, item in value.items():
            if not isinstance(key, str) or not NAME_PATTERN.match(key):
                raise ValueError(f"has an invalid key {key!r}")
            _check_json_value(item, depth + 1)
        return
    raise ValueError(f"contains an unsupported value of type {type(value).__name__}")


def validate_params(value: Any) -> str | dict:
    """Check a ``params`` value: a known set name or a parameter-set object."""
    if isinstance(value, str):
        if not NAME_PATTERN.match(value):
            raise ValueError("must be a set name of letters, digits, _ . - (at most 64)")
        names = known_parameter_set_names()
        if value not in names:
            raise ValueError(f"unknown parameter set {value!r}; known: {', '.join(sorted(names))}")
        return value
    if not isinstance(value, dict):
        raise ValueError("must be a set name (string) or a parameter-set object")
    _check_json_value(value)
    from dem.parameter_sets import load_parameters  # the one table of keys and factor ranges

    try:
        load_parameters(value)
    except Exception as exc:
        raise ValueError(str(exc).removeprefix("params: ")) from None
    return value


def dem_refusal(value: Any) -> str | None:
    """Why a DEM run cannot take the parameter set ``value`` (one :func:`validate_params`
    accepts), naming what it takes; None when it can.  The DEM runs refuse a set whose
    contact model the engine lacks (``cui``, hertz_mindlin_bonding:
    :meth:`dem.parameter_sets.ParameterSet.require_supported`) instead of simulating another."""
    from dem.parameter_sets import load_parameters

    try:
        load_parameters(value).require_supported()
    except ValueError as exc:
        return (f"{exc}; a DEM run takes a set of contact model {' or '.join(_dem_models())}: "
                f"{', '.join(sorted(runnable_parameter_set_names()))} or such a parameter-set object")
    return None


def validate_dem_params(value: Any) -> str | dict:
    """Check the ``params`` of a kind that runs the DEM: :func:`validate_params`, and a set the
    DEM runs (:func:`dem_refusal`, an error of type :data:`RUN_LIMIT`)."""
    value = validate_params(value)
    reason = dem_refusal(value)
    if reason:
        raise PydanticCustomError(RUN_LIMIT, "{reason}", {"reason": reason})
    return value


def _raise_run_limits(spec: BaseModel, size_scale: float, where: str) -> None:
    """The check a DEM run makes of its parameter set before it steps: coarse-grained for its
    preset (:func:`dem.experiments.common.scaled_parameters`) and its contact pairs built, each
    within the contact law's bounds (:func:`dem.substrate.interaction_table`).  The parameter
    tables keep every set the spec accepts within them; this says so at ``params`` should a
    set ever get past them."""
    from dem.experiments.common import scaled_parameters
    from dem.substrate import interaction_table  # imports the engine: on use

    try:
        interaction_table(scaled_parameters(spec.params, size_scale)[1])
    except ValueError as exc:
        _raise_run_limit(spec, [(("params",), spec.params,
                                 f"{exc} ({where}, particles coarse-grained {size_scale:g}x)")])


def _raise_run_limit(spec: BaseModel, errors: list[tuple[tuple, Any, str]]) -> None:
    """``errors`` (location, input, message) as one validation error of type :data:`RUN_LIMIT`."""
    if errors:
        raise ValidationError.from_exception_data(type(spec).__name__, [InitErrorDetails(
            type=PydanticCustomError(RUN_LIMIT, "{reason}", {"reason": reason}), loc=loc, input=value)
            for loc, value, reason in errors])


def _number_schema(lo: float, hi: float, lo_inclusive: bool, hi_inclusive: bool) -> dict:
    schema: dict[str, Any] = {"type": "number"}
    if math.isfinite(lo):
        schema["minimum" if lo_inclusive else "exclusiveMinimum"] = lo
    if math.isfinite(hi):
        schema["maximum" if hi_inclusive else "exclusiveMaximum"] = hi
    return schema


def _params_object_schema(dem: bool = False) -> dict:
    """The JSON schema of a parameter-set object, from the tables its check uses
    (:data:`dem.parameter_sets.FACTOR_INFO`, ``EXTRA_KEYS``, ``META_KEYS``); with ``dem``, of
    one a DEM run takes (its contact model one the engine implements)."""
    from dem import parameter_sets as ps

    text = {"type": "string", "maxLength": 256}
    known = {
        "factors": {"type": "object", "additionalProperties": False, "properties": {
            name: {**_number_schema(lo, hi, lo_inclusive, True), "description": meaning}
            for name, (meaning, lo, hi, lo_inclusive) in ps.FACTOR_INFO.items()}},
        "name": text, "source": text, "description": text,
        "contact_model": {"type": "string", "enum": _dem_models() if dem else list(ps.CONTACT_MODELS)},
        "defaulted_factors": {"type": "array", "maxItems": 256,
                              "items": {"type": "string", "enum": list(ps.FACTORS)}},
    }
    properties = {key: known.get(key, {}) for key in ps.META_KEYS}
    for key, (meaning, _default, lo, hi, lo_inclusive, hi_inclusive) in ps.EXTRA_KEYS.items():
        if key in ps.NAMED_EXTRAS:
            properties[key] = {"type": "string", "enum": list(ps.NAMED_EXTRAS[key])}
        else:
            properties[key] = _number_schema(lo, hi, lo_inclusive, hi_inclusive)
        properties[key]["description"] = meaning
    return {"type": "object", "required": ["factors"], "additionalProperties": False,
            "properties": properties,
            # a set of the EEPA contact model gives the values its law needs
            "anyOf": [{"properties": {"contact_model": {"not": {"const": ps.EEPA_MODEL}}}},
                      {"required": list(ps.EEPA_REQUIRED)}]}


def params_json_schema(dem: bool = False) -> dict:
    """The JSON schema of ``params``: exactly what :func:`validate_params` accepts; with
    ``dem``, what :func:`validate_dem_params` accepts."""
    names = runnable_parameter_set_names() if dem else known_parameter_set_names()
    name = {"type": "string", "enum": sorted(names)}
    return {"anyOf": [name, _params_object_schema(dem)]}


class _ParamsSchema:
    """Describes ``params`` in JSON schemas with :func:`params_json_schema`."""

    dem = False

    @classmethod
    def __get_pydantic_json_schema__(cls, core_schema: CoreSchema,
                                     handler: GetJsonSchemaHandler) -> dict:
        return params_json_schema(cls.dem)


class _DemParamsSchema(_ParamsSchema):
    dem = True


Params = Annotated[
    Union[str, dict[str, Any]],
    BeforeValidator(validate_params),
    _ParamsSchema,
    Field(description="parameter-set name or object: " + ALLOWED["params"]),
]
#: ``params`` of a kind that runs the DEM: a set whose contact model the engine implements.
DemParams = Annotated[
    Union[str, dict[str, Any]],
    BeforeValidator(validate_dem_params),
    _DemParamsSchema,
    Field(description="parameter-set name or object: " + ALLOWED["params"] + ", of a contact "
          "model the DEM implements (hertz_mindlin_jkr or edinburgh_elasto_plastic_adhesion; "
          "cui's hertz_mindlin_bonding is refused, not simulated by another)"),
]
Fidelity = Annotated[
    Literal["quick", "standard", "paper"],
    Field(description="fidelity preset: " + ALLOWED["fidelity"] + ". " + costs_text()),
]
Seed = Annotated[int, Field(strict=True, ge=0, le=2**32 - 1,
                            description="random seed, " + ALLOWED["seed"])]
Depth = Annotated[float, Field(strict=True, gt=0, le=DEEPEST_HOLE_MM)]
Speed = Annotated[float, Field(strict=True, gt=0, le=100)]


def _raise_preset_limits(spec: BaseModel, depths: list[tuple[tuple, float]], speed_mm_s: float) -> None:
    """Each depth the spec's preset cannot press, as a validation error at its field with the
    library's message (:func:`dem.experiments.pressing.validate_press_input`: the field, the
    allowed range for that fidelity and the cell's size)."""
    from dem.experiments.pressing import validate_press_input  # imports the engine: on use

    fid = get_fidelity(spec.fidelity)
    errors = []
    for loc, depth in depths:
        try:
            validate_press_input(depth, speed_mm_s, fid)
        except ValueError as exc:
            errors.append(InitErrorDetails(type=PydanticCustomError(PRESET_LIMIT, "{reason}",
                                                                      {"reason": str(exc)}),
                                           loc=loc, input=depth))
    if errors:
        raise ValidationError.from_exception_data(type(spec).__name__, errors)


def _preset_depths_schema(field: str, items: bool):
    """``json_schema_extra`` of a model whose ``field`` is a depth (or, with ``items``, a list of
    depths) checked against the preset: one ``anyOf`` branch per fidelity with its deepest
    hole, so that what the schema describes is what the server accepts.  A body without
    ``fidelity`` is the default preset's (its branch does not require the field); a preset
    that cannot press the field's default (the paper's grid at quick) requires the field."""
    def extra(schema: dict, model: type[BaseModel]) -> None:
        default = model.model_fields["fidelity"].default
        info = model.model_fields[field]
        given = [] if info.is_required() else info.get_default(call_default_factory=True)
        branches = []
        for name, fid in PRESETS.items():
            limit = fid.press.depth_limit_mm
            bound = {"maximum": limit}
            branch = {"properties": {"fidelity": {"const": name},
                                     field: {"items": bound} if items else bound}}
            required = [] if name == default else ["fidelity"]
            if any(d > limit for d in (given if items else [given] if given else [])):
                required.append(field)
            if required:
                branch["required"] = required
            branches.append(branch)
        schema["anyOf"] = branches
    return extra


def whole_floats_as_ints(model: type[BaseModel], data: Any) -> Any:
    """``data`` with a whole float (``5.0``) at an int field of ``model`` as the int it spells:
    JSON has one number type and the JSON schema's ``integer`` admits ``5.0``, so the server
    takes what its description says.  A fraction, a boolean or a string is left to the strict
    int check, which refuses it."""
    if not isinstance(data, dict):
        return data
    ints = {name for name, info in model.model_fields.items() if field_kind(info.annotation)[0] == "int"}
    return {k: int(v) if k in ints and isinstance(v, float) and v.is_integer() else v
            for k, v in data.items()}


class _Spec(BaseModel):
    """Base of every job spec: unknown fields and non-finite numbers are errors; an int field
    takes a whole float (:func:`whole_floats_as_ints`)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _whole_floats(cls, data: Any) -> Any:
        return whole_floats_as_ints(cls, data)


class AorSpec(_Spec):
    """Angle of repose by the funnel method."""

    kind: Literal["aor"] = "aor"
    params: DemParams = "xia2025"
    fidelity: Fidelity = "standard"
    seed: Seed = 0

    @model_validator(mode="after")
    def _runnable(self) -> "AorSpec":
        fid = get_fidelity(self.fidelity)
        _raise_run_limits(self, fid.aor.size_scale, f"fidelity {fid.name}'s repose test")
        return self


class PressSpec(_Spec):
    """One pressed hole at a given depth and head speed."""

    model_config = ConfigDict(json_schema_extra=_preset_depths_schema("depth_mm", items=False))

    kind: Literal["press"] = "press"
    depth_mm: float = Field(
        ..., strict=True, gt=0, le=DEEPEST_HOLE_MM,
        description="pressing depth below the surface, " + ALLOWED["depth_mm"]
    )
    speed_mm_s: float = Field(
        ..., strict=True, gt=0, le=100, description="head speed, " + ALLOWED["speed_mm_s"]
    )
    params: DemParams = "xia2025"
    fidelity: Fidelity = "standard"
    seed: Seed = 0

    @model_validator(mode="after")
    def _within_the_presets_cell(self) -> "PressSpec":
        _raise_preset_limits(self, [(("depth_mm",), self.depth_mm)], self.speed_mm_s)
        fid = get_fidelity(self.fidelity)
        _raise_run_limits(self, fid.press.size_scale, f"fidelity {fid.name}'s pressing")
        return self


class PressGridSpec(_Spec):
    """The speed x depth grid of pressing runs, with its two-way ANOVA."""

    model_config = ConfigDict(json_schema_extra=_preset_depths_schema("depths_mm", items=True))

    kind: Literal["press-grid"] = "press-grid"
    depths_mm: list[Depth] = Field(
        [5.0, 10.0, 15.0], min_length=1, max_length=10,
        description="pressing depths below the surface, one run per depth and speed (the "
        "default is the paper's grid), " + ALLOWED["depths_mm"]
    )
    speeds_mm_s: list[Speed] = Field(
        [4.0, 6.0, 8.0], min_length=1, max_length=10,
        description="head speeds (the default is the paper's), " + ALLOWED["speeds_mm_s"]
    )
    params: DemParams = "xia2025"
    fidelity: Fidelity = "standard"
    seed: Seed = 0

    @model_validator(mode="after")
    def _within_the_presets_cell(self) -> "PressGridSpec":
        _raise_preset_limits(self, [(("depths_mm", i), d) for i, d in enumerate(self.depths_mm)],
                             self.speeds_mm_s[0])
        fid = get_fidelity(self.fidelity)
        _raise_run_limits(self, fid.press.size_scale, f"fidelity {fid.name}'s pressing")
        return self


def _campaign_config(fidelity: str):
    """The campaign configuration of a calibration at ``fidelity`` as its runner builds it
    (:func:`worker.runners.calibration.job_config`: the fidelity's budget preset, the standard
    one where the campaign has none)."""
    from dem.calibration.campaign_config import FIDELITY_PRESETS, CampaignConfig

    return CampaignConfig(fidelity=fidelity,
                          **FIDELITY_PRESETS.get(fidelity, FIDELITY_PRESETS["standard"]))


def fewest_campaign_runs(fidelity: str) -> int:
    """The runs a calibration campaign at ``fidelity`` cannot go without
    (:func:`dem.calibration.campaign_config.required_runs`): a smaller ``max_runs`` fails it."""
    from dem.calibration.campaign_config import required_runs

    return sum(required_runs(_campaign_config(fidelity)).values())


def _calibration_schema(schema: dict, model: type[BaseModel]) -> None:
    """``json_schema_extra`` of :class:`CalibrationSpec`: per fidelity, the fewest runs a
    ``max_runs`` must allow (a body without ``fidelity`` is the default's)."""
    default = model.model_fields["fidelity"].default
    branches = []
    for name in PRESETS:
        least = {"anyOf": [{"type": "null"}, {"type": "integer", "minimum": fewest_campaign_runs(name)}]}
        branch = {"properties": {"fidelity": {"const": name}, "max_runs": least}}
        if name != default:
            branch["required"] = ["fidelity"]
        branches.append(branch)
    schema["anyOf"] = branches


class CalibrationSpec(_Spec):
    """A calibration campaign towards a target angle of repose."""

    model_config = ConfigDict(json_schema_extra=_calibration_schema)

    kind: Literal["calibration"] = "calibration"
    target: float = Field(
        32.86, strict=True, gt=0, lt=90, description="target angle, " + ALLOWED["target"]
    )
    fidelity: Fidelity = "standard"
    seed: Seed = 0
    response: Literal["aor", "synthetic"] = Field("aor", description="response, " + ALLOWED["response"])
    max_runs: int | None = Field(
        None, strict=True, ge=1, le=10_000, description="run budget, " + ALLOWED["max_runs"]
    )
    max_refinements: int | None = Field(
        None, strict=True, ge=0, le=20,
        description="refinement rounds after the first verification, " + ALLOWED["max_refinements"]
    )
    max_attempts: int = Field(
        2, strict=True, ge=1, le=10,
        description="attempts of a run that fails with the same error each time (a run "
        "repeats its seed) before it gives up; a lost worker does not count, " + ALLOWED["max_attempts"]
    )
    drop_failed: bool = Field(
        False, strict=True,
        description="go on without runs that gave up (each point's mean over its other "
        "replicates; recorded as dropped_runs) instead of failing the job"
    )
    steepest_patience: int = Field(
        0, strict=True, ge=0, le=20,
        description="end the steepest-ascent path once this many levels in a row "
        "after the one nearest the target moved farther from it (0: every level), " + ALLOWED["steepest_patience"]
    )

    @model_validator(mode="after")
    def _a_budget_the_campaign_can_finish(self) -> "CalibrationSpec":
        """A ``max_runs`` below the runs of the stages a campaign cannot go without fails the
        job once it reaches the first stage it has no room for (``BudgetExceeded``), after
        the runs before it: refused here, with the stages' runs."""
        if self.max_runs is None:
            return self
        from dem.calibration.campaign_config import required_runs

        config = _campaign_config(self.fidelity)
        need = required_runs(config)
        least = sum(need.values())
        if self.max_runs < least:
            most = sum(required_runs(config, len(config.space)).values())
            _raise_run_limit(self, [(("max_runs",), self.max_runs, (
                f"max_runs = {self.max_runs} is fewer than a campaign at fidelity {self.fidelity} "
                f"cannot go without: {least} runs (screening {need['pb']}, steepest ascent "
                f"{need['steepest']}, Box-Behnken on {config.min_factors} factors {need['bbd']}, "
                f"verification {need['verify']}; a screening that keeps more factors needs more, "
                f"{most} with all {len(config.space)}); allowed: null or an integer in "
                f"[{least}, 10000]"))])
        return self


class MeasuredPoint(BaseModel):
    """One measured hole depth."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    depth_mm: float = Field(..., strict=True, gt=0, le=MEASURED_DEPTH_MAX_MM)
    speed_mm_s: float = Field(..., strict=True, gt=0, le=100)
    ZE_mm: float = Field(..., strict=True, ge=0, le=MEASURED_DEPTH_MAX_MM)


#: The rows a diagnosis fits: at least three observations (one per row), at most 1000.
MEASURED_ROWS = (3, 1000)


def effect_names() -> list[str]:
    """The candidate effects of the diagnosis (:func:`dem.diagnosis.effects.effect_names`)."""
    from dem.diagnosis.effects import effect_names as names  # imports the effect modules: on use

    return names()


def _check_effect(name: str) -> str:
    """A known effect name, or the library's error (``unknown effect ...; known: ...``)."""
    from dem.diagnosis.effects import get_effect

    get_effect(name)
    return name


class _EffectSchema:
    """Describes an effect name by the names the diagnosis knows."""

    @classmethod
    def __get_pydantic_json_schema__(cls, core_schema: CoreSchema,
                                     handler: GetJsonSchemaHandler) -> dict:
        return {"type": "string", "enum": effect_names()}


EffectName = Annotated[str, Field(pattern=NAME_PATTERN.pattern), AfterValidator(_check_effect),
                       _EffectSchema]


class _RowsSchema:
    """Puts the 3 to 1000 rows that ``DiagnosisSpec._rows`` checks into the JSON schema."""

    @classmethod
    def __get_pydantic_json_schema__(cls, core_schema: CoreSchema,
                                     handler: GetJsonSchemaHandler) -> dict:
        return {**handler(core_schema), "minItems": MEASURED_ROWS[0], "maxItems": MEASURED_ROWS[1]}


def reference_depths_mm() -> list[float]:
    """The pressing depths of the reference data (``measured = "reference"``)."""
    from dem.diagnosis.data import reference_measured

    return reference_measured().depths()


#: The diagnosis' rules that compare one value of a body with another, which a JSON schema cannot
#: state (field -> rule); ``DiagnosisSpec._runnable`` refuses a body that breaks one (type
#: :data:`RUN_LIMIT`), as the diagnosis would once it ran.
CROSS_FIELD_RULES = {
    "measured": "rows at two or more different depths (a depth is held out to test each candidate)",
    "holdout_depth_mm": "with rows, one of their depths (math.isclose)",
}


def _diagnosis_schema(schema: dict, model: type[BaseModel]) -> None:
    """``json_schema_extra`` of :class:`DiagnosisSpec`, what its ``_runnable`` checks as far as
    a JSON schema can say it: on the DEM (the default simulator) the parameter set is one the
    DEM runs and every measured depth one the fidelity presses (the reference's 10 and 15 mm
    are not at quick, so a quick diagnosis on the DEM names its rows); the surrogate takes any.
    With the reference data a held-out depth is one of its depths.  That rows hold two or more
    depths and a held-out depth is one of theirs, no JSON schema can say (it cannot compare one
    value with another): the descriptions say it, and so does ``x-cross-field-rules``
    (:data:`CROSS_FIELD_RULES`)."""
    default = model.model_fields["fidelity"].default
    reference = reference_depths_mm()
    by_fidelity = []
    for name, fid in PRESETS.items():
        limit = fid.press.depth_limit_mm
        rows = {"type": "array", "items": {"properties": {"depth_mm": {"maximum": limit}}}}
        fits = max(reference) <= limit
        branch = {"properties": {"fidelity": {"const": name},
                                 "measured": {"anyOf": [{"const": "reference"}, rows]} if fits else rows}}
        required = ([] if name == default else ["fidelity"]) + ([] if fits else ["measured"])
        if required:
            branch["required"] = required
        by_fidelity.append(branch)
    schema["x-cross-field-rules"] = dict(CROSS_FIELD_RULES)
    schema["allOf"] = [
        {"anyOf": [
            {"properties": {"simulator": {"const": "surrogate"}}, "required": ["simulator"]},
            {"properties": {"simulator": {"const": "dem"}, "params": params_json_schema(dem=True)},
             "anyOf": by_fidelity},
        ]},
        {"anyOf": [
            {"properties": {"measured": {"type": "array"}}, "required": ["measured"]},
            {"properties": {"measured": {"const": "reference"},
                            "holdout_depth_mm": {"anyOf": [{"type": "null"}, {"enum": reference}]}}},
        ]},
    ]


class DiagnosisSpec(_Spec):
    """Sim-to-real gap diagnosis against measured pressing data."""

    model_config = ConfigDict(json_schema_extra=_diagnosis_schema)

    kind: Literal["diagnosis"] = "diagnosis"
    measured: Union[Literal["reference"], Annotated[list[MeasuredPoint], _RowsSchema]] = Field(
        "reference", description=ALLOWED["measured"]
    )
    effects: list[EffectName] | None = Field(None, max_length=20, description=ALLOWED["effects"])
    holdout_depth_mm: float | None = Field(
        None, strict=True, gt=0, le=MEASURED_DEPTH_MAX_MM, description=ALLOWED["holdout_depth_mm"]
    )
    params: Params = "xia2025"
    fidelity: Fidelity = "standard"
    seed: Seed = 0
    simulator: Literal["dem", "surrogate"] = Field(
        "dem", description="hole model: the DEM, or the reduced-order surrogate that tests the "
        "diagnosis in seconds, " + ALLOWED["simulator"]
    )
    beds: int = Field(
        1, strict=True, ge=1, le=16,
        description="beds every simulated profile is averaged over (seeds seed..seed+beds-1; "
        "bed-to-bed scatter divided by about sqrt(beds) at beds times the runs), " + ALLOWED["beds"]
    )
    null_beds: int = Field(
        4, strict=True, ge=0, le=32,
        description="beds of the baseline for the bed-replicate null test (a candidate must "
        "fit the data better than it fits the baseline on those beds; 0 = no test), " + ALLOWED["null_beds"]
    )
    pool_speeds_mm_s: float | None = Field(
        None, strict=True, gt=0, le=100,
        description="simulate every condition at this press speed and use the profile for "
        "all speeds of its depth (a third of the runs), " + ALLOWED["pool_speeds_mm_s"]
    )
    heldout_from: Literal["runs", "grid"] = Field(
        "runs", description="predict held-out conditions by new runs at the fitted values or from the "
        "candidate's interpolated grid runs, " + ALLOWED["heldout_from"]
    )

    @field_validator("measured")
    @classmethod
    def _rows(cls, value: Any) -> Any:
        lo, hi = MEASURED_ROWS
        if isinstance(value, list) and not lo <= len(value) <= hi:
            raise ValueError(f"must hold {lo} to {hi} rows (the diagnosis fits at least three "
                             f"observations, one per row)")
        return value

    @model_validator(mode="after")
    def _runnable(self) -> "DiagnosisSpec":
        """What the diagnosis refuses once it runs (:func:`dem.diagnosis.diagnose.diagnose`,
        the DEM simulator's ``check_conditions``), refused here: data of one depth, a held-out
        depth that is not measured, a set or a depth the DEM cannot press."""
        rows = self.measured != "reference"
        depths = sorted({r.depth_mm for r in self.measured}) if rows else reference_depths_mm()
        shown = ", ".join(f"{d:g}" for d in depths)
        errors: list[tuple[tuple, Any, str]] = []
        if len(depths) < 2:
            errors.append((("measured",), "rows", f"the rows are all at {shown} mm; allowed: rows at "
                           "two or more depths (the diagnosis holds a depth out to test each "
                           "candidate's prediction)"))
        elif self.holdout_depth_mm is not None and not any(
                math.isclose(self.holdout_depth_mm, d) for d in depths):
            errors.append((("holdout_depth_mm",), self.holdout_depth_mm,
                           f"holdout_depth_mm = {self.holdout_depth_mm:g} mm is no measured depth; "
                           f"allowed: null (each depth in turn) or one of {shown} mm"))
        if self.simulator == "dem":
            reason = dem_refusal(self.params)
            if reason:
                errors.insert(0, (("params",), self.params,
                                  reason + " (or simulator surrogate, which takes any)"))
            errors += self._unpressable(depths if not rows else None)
        _raise_run_limit(self, errors)
        if self.simulator == "dem":
            fid = get_fidelity(self.fidelity)
            _raise_run_limits(self, fid.press.size_scale, f"fidelity {fid.name}'s pressing")
        return self

    def _unpressable(self, reference: list[float] | None) -> list[tuple[tuple, Any, str]]:
        """The measured depths this fidelity's cell cannot press, with the library's message
        (:func:`dem.experiments.pressing.validate_press_input`, as the DEM simulator checks
        them): each row at its index, the reference data as a whole."""
        from dem.experiments.pressing import validate_press_input  # imports the engine: on use

        fid = get_fidelity(self.fidelity)
        speed = self.pool_speeds_mm_s
        if reference is not None:
            for depth in reference:
                try:
                    validate_press_input(depth, speed or 6.0, fid)
                except ValueError as exc:
                    return [(("measured",), "reference",
                             f"the reference data press to {', '.join(f'{d:g}' for d in reference)} mm: "
                             f"{exc}; allowed at {fid.name}: rows within its cell, or another fidelity "
                             f"or simulator surrogate")]
            return []
        errors = []
        for i, row in enumerate(self.measured):
            try:
                validate_press_input(row.depth_mm, speed or row.speed_mm_s, fid)
            except ValueError as exc:
                errors.append((("measured", i, "depth_mm"), row.depth_mm, str(exc)))
        return errors


class SettleSpec(_Spec):
    """Particles poured into a box and left to settle (the demo job)."""

    kind: Literal["settle"] = "settle"
    n_particles: int = Field(
        1000, strict=True, ge=10, le=200_000, description="particle count, " + ALLOWED["n_particles"]
    )
    sim_time_s: float = Field(
        0.3, strict=True, gt=0, le=2, description="simulated time, " + ALLOWED["sim_time_s"]
    )
    params: DemParams = "xia2025"
    seed: Seed = 0

    @model_validator(mode="after")
    def _runnable(self) -> "SettleSpec":
        _raise_run_limits(self, 1.0, "the settling box")
        return self


#: The built-in kinds. Their union, discriminated by ``kind``, is the POST /jobs body.
BUILTIN_SPECS: tuple[type[BaseModel], ...] = (
    AorSpec, PressSpec, PressGridSpec, CalibrationSpec, DiagnosisSpec, SettleSpec,
)


def _kind_of(model: type[BaseModel]) -> str:
    return model.model_fields["kind"].default


def allowed_text(field: str, models: Iterable[type[BaseModel]] = BUILTIN_SPECS) -> str | None:
    """The allowed-range text of a field: :data:`ALLOWED`, else the description the field has
    in one of ``models`` (kinds added at run time describe their fields so)."""
    models = list(models)
    if field == "kind":
        return "one of " + ", ".join(_kind_of(m) for m in models)
    if field in ALLOWED:
        return ALLOWED[field]
    for model in models:
        info = model.model_fields.get(field)
        if info is not None and info.description:
            return info.description
    return None


def describe_errors(exc: ValidationError | list[dict], extra_allowed: dict[str, str] | None = None,
                    models: Iterable[type[BaseModel]] = BUILTIN_SPECS) -> list[dict]:
    """Turn pydantic errors into ``{"field", "msg", "allowed", "type", "loc"}`` items.

    ``field`` is the dotted location without the ``body``/``query`` and kind-tag
    parts; ``msg`` reads on its own, e.g. ``"speed_mm_s: Input should be less than
    or equal to 100; allowed: a number in (0, 100] mm/s"``.  A depth beyond the chosen
    preset's cell (type ``preset_limit``) has the library's message, which names the range
    for that fidelity, e.g. ``"depth_mm: depth_mm = 10.0 is outside the allowed range (0, 5]
    mm for fidelity quick (its cell is 24 mm wide, 10 mm deep)"``.
    """
    models = list(models)
    kinds = {_kind_of(m) for m in models}
    errors = exc.errors(include_url=False, include_context=False, include_input=False) \
        if isinstance(exc, ValidationError) else exc
    out = []
    for err in errors:
        raw = [str(p) for p in err.get("loc", ())]
        prefix = raw[:1] if raw and raw[0] in ("body", "query", "path", "header") else []
        # drop the request part and union-branch labels such as "list[MeasuredPoint]"
        loc = [p for p in raw[len(prefix):] if "[" not in p]
        if loc and loc[0] in kinds:  # the discriminated-union tag
            loc = loc[1:]
        etype = str(err.get("type", ""))
        msg = str(err.get("msg", "invalid value")).removeprefix("Value error, ")
        if etype.startswith("union_tag") or (not loc and "discriminator" in msg):
            loc = ["kind"]
        field = ".".join(loc) if loc else "body"
        top = loc[0] if loc else "body"
        if etype == "extra_forbidden":
            msg = "is not a field of this job kind"
        allowed = (extra_allowed or {}).get(top) or allowed_text(top, models)
        text = f"{field}: {msg}"
        if allowed and etype not in (PRESET_LIMIT, RUN_LIMIT):
            text += f"; allowed: {allowed}"
        out.append({"field": field, "loc": prefix + loc, "msg": text,
                    "allowed": allowed, "type": etype})
    return out


# -- the command line: options from a model, and a model from the options -------------------
def field_kind(annotation: Any) -> tuple[str, Any]:
    """How the CLI reads a field: ('bool'|'int'|'float'|'choice'|'list'|'str', detail)."""
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return field_kind(args[0])
    if origin in (typing.Union, types.UnionType):
        if len(args) == 1:
            return field_kind(args[0])
        return "str", None  # e.g. a set name or a parameter object: read by cli_value
    if origin is typing.Literal:
        return "choice", list(typing.get_args(annotation))
    if origin is list:
        inner = field_kind(args[0])[0] if args else "str"
        return "list", {"int": int, "float": float}.get(inner, str)
    if annotation is bool:
        return "bool", None
    if annotation in (int, float):
        return annotation.__name__, annotation
    return "str", None


#: Fields whose option may name a file, read by :func:`cli_value`.
_FILE_OPTIONS = {"params": "; or a .json parameter file",
                 "measured": "; or a .csv or .json file of the rows"}


def add_spec_options(parser: argparse.ArgumentParser, model: type[BaseModel]) -> None:
    """One option per field of ``model`` (``depth_mm`` -> ``--depth-mm``), its help the field's
    description and default; a field without a default is a required option, an omitted
    option is left out of the parsed arguments, so the model's default applies
    (:func:`spec_values`)."""
    for name, info in model.model_fields.items():
        if name == "kind":
            continue
        flag = "--" + name.replace("_", "-")
        kind, detail = field_kind(info.annotation)
        default = None if info.is_required() else info.get_default(call_default_factory=True)
        text = info.description or f"the {name} field"
        if name in _FILE_OPTIONS:
            text += _FILE_OPTIONS[name]
        if default is not None and kind != "bool":
            text += f" (default {' '.join(map(str, default)) if kind == 'list' else default})"
        elif info.is_required():
            text += " (required)"
        common = {"dest": name, "default": argparse.SUPPRESS, "help": text.replace("%", "%%"),
                  **({"required": True} if info.is_required() else {})}
        if kind == "bool":
            parser.add_argument(flag, action="store_true", **common)
        elif kind == "choice":  # checked by the model, so a wrong one is a one-line error too
            parser.add_argument(flag, metavar="{" + ",".join(str(c) for c in detail) + "}", **common)
        elif kind == "list":
            parser.add_argument(flag, nargs="+", type=detail, **common)
        elif kind in ("int", "float"):
            parser.add_argument(flag, type=detail, **common)
        else:
            parser.add_argument(flag, type=str, **common)


def cli_value(value: Any, field: str | None = None) -> Any:
    """A string option naming a .json or .csv file becomes its content (a .csv file: its rows);
    a parameter file (``field`` params) is read by :func:`dem.parameter_sets.load_parameters`
    first, so a file that is not a parameter set is refused with the library's message."""
    if not isinstance(value, str) or not value.endswith((".json", ".csv")):
        return value
    path = Path(value)
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {value}")
    if field == "params" and path.suffix == ".json":
        from dem.parameter_sets import load_parameters

        load_parameters(value)
    if path.suffix == ".json":
        try:
            return json.loads(path.read_text())
        except ValueError as exc:
            raise ValueError(f"{value}: not a JSON file ({exc})") from None
    with open(path, newline="") as fh:
        return [{k: _number(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def _number(text: str) -> Any:
    try:
        return float(text)
    except (TypeError, ValueError):
        return text


def spec_values(model: type[BaseModel], args: argparse.Namespace) -> dict:
    """The fields given on the command line (files read by :func:`cli_value`), with ``kind``."""
    values = {"kind": _kind_of(model)}
    for name in model.model_fields:
        if name != "kind" and hasattr(args, name):
            values[name] = cli_value(getattr(args, name), name)
    return values


def spec_from_args(model: type[BaseModel], args: argparse.Namespace) -> BaseModel:
    """The validated spec of the parsed options; a ValueError of one line naming every wrong
    field and its allowed range otherwise."""
    try:
        return model.model_validate(spec_values(model, args))
    except ValidationError as exc:
        raise ValueError(" | ".join(item["msg"] for item in describe_errors(exc, models=[model]))) from None
