"""Job specifications: the one contract shared by the API, the CLI and the workers.

A job body is a flat JSON object with a ``kind`` discriminator; the other field
names are the CLI options, underscored::

    {"kind": "press", "depth_mm": 10, "speed_mm_s": 6,
     "params": "xia2025", "fidelity": "quick", "seed": 0}

Every field states its allowed range in :data:`ALLOWED`; validation errors quote
it, so a client always learns which field is wrong and what would be right.
Numbers are strict: a float field takes a JSON number (an integer too), an int
field a JSON integer; ``true`` and numeric strings such as ``"5"`` are refused,
and so are ``1``/``"true"`` for a boolean field.
Workers receive the validated spec as a plain ``dict`` (``spec.model_dump()``).

Server-side code may add kinds with :func:`register_spec` (tests do); clients
cannot.
"""
from __future__ import annotations

import csv
import importlib
import math
import re
from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    GetJsonSchemaHandler,
    TypeAdapter,
    ValidationError,
    field_validator,
)
from pydantic_core import CoreSchema

FIDELITIES = ("quick", "standard", "paper")
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")

#: Human-readable allowed values per field, quoted in every validation error.
ALLOWED: dict[str, str] = {
    "kind": "one of aor, press, press-grid, calibration, diagnosis, settle",
    "params": "a known parameter-set name or a parameter-set object "
              '{"factors": {"A".."G": number}}',
    "fidelity": "one of quick, standard, paper",
    "seed": "an integer in [0, 4294967295]",
    "depth_mm": "a number in (0, 40] mm",
    "speed_mm_s": "a number in (0, 100] mm/s",
    "depths_mm": "1 to 10 numbers, each in (0, 40] mm",
    "speeds_mm_s": "1 to 10 numbers, each in (0, 100] mm/s",
    "target": "an angle of repose in (0, 90) deg",
    "n_particles": "an integer in [10, 200000]",
    "sim_time_s": "a number in (0, 2] s",
    "measured": '"reference" or 1 to 1000 rows {"depth_mm", "speed_mm_s", "ZE_mm"}',
    "effects": "up to 20 effect names (letters, digits, _ . -)",
    "holdout_depth_mm": "null or a number in (0, 40] mm",
    "simulator": "dem or surrogate",
    "beds": "an integer 1 to 16",
    "null_beds": "an integer 0 to 32",
    "pool_speeds_mm_s": "null or a number in (0, 100] mm/s",
    "heldout_from": "runs or grid",
    "response": "one of aor (the DEM funnel angle of repose), synthetic (an analytic test response)",
    "max_runs": "null or an integer in [1, 10000]",
    "max_refinements": "null or an integer in [0, 20]",
    "max_attempts": "an integer in [1, 10]",
    "steepest_patience": "an integer in [0, 20]",
}

def known_parameter_set_names() -> set[str] | None:
    """Names of the parameter sets this installation knows, or None if unknown.

    Asks ``dem.parameter_sets.list_parameter_sets`` when it exists, else reads
    the names from ``dem/data/prior_parameter_sets.csv``; ``None`` means neither
    is installed and any well-formed name is accepted (the runner checks it).
    """
    try:
        module = importlib.import_module("dem.parameter_sets")
        listed = module.list_parameter_sets()
    except Exception:
        listed = None
    if listed is not None:
        names = _names_of(listed)
        if names:
            return names
    try:
        import dem

        path = Path(dem.__file__).parent / "data" / "prior_parameter_sets.csv"
        with open(path, newline="") as fh:
            names = {row["name"] for row in csv.DictReader(fh) if row.get("name")}
        return names | {"xia2025"} if names else None
    except Exception:
        return None


def _names_of(listed: Any) -> set[str]:
    """Extract set names from whatever shape ``list_parameter_sets`` returns."""
    if isinstance(listed, dict):
        return {str(k) for k in listed}
    names = set()
    for item in listed:
        if isinstance(item, str):
            names.add(item)
        elif isinstance(item, dict) and "name" in item:
            names.add(str(item["name"]))
        elif hasattr(item, "name"):
            names.add(str(item.name))
    return names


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
        if names is not None and value not in names:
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


def _number_schema(lo: float, hi: float, lo_inclusive: bool, hi_inclusive: bool) -> dict:
    schema: dict[str, Any] = {"type": "number"}
    if math.isfinite(lo):
        schema["minimum" if lo_inclusive else "exclusiveMinimum"] = lo
    if math.isfinite(hi):
        schema["maximum" if hi_inclusive else "exclusiveMaximum"] = hi
    return schema


def _params_object_schema() -> dict:
    """The JSON schema of a parameter-set object, from the tables its check uses
    (:data:`dem.parameter_sets.FACTOR_INFO`, ``EXTRA_KEYS``, ``META_KEYS``)."""
    from dem import parameter_sets as ps

    text = {"type": "string", "maxLength": 256}
    known = {
        "factors": {"type": "object", "additionalProperties": False, "properties": {
            name: {**_number_schema(lo, hi, lo_inclusive, True), "description": meaning}
            for name, (meaning, lo, hi, lo_inclusive) in ps.FACTOR_INFO.items()}},
        "name": text, "source": text, "description": text,
        "contact_model": {"type": "string", "enum": list(ps.CONTACT_MODELS)},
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
            "properties": properties}


def params_json_schema() -> dict:
    """The JSON schema of ``params``: exactly what :func:`validate_params` accepts."""
    names = known_parameter_set_names()
    name = {"type": "string", "enum": sorted(names)} if names is not None else {
        "type": "string", "pattern": NAME_PATTERN.pattern}
    return {"anyOf": [name, _params_object_schema()]}


class _ParamsSchema:
    """Describes ``params`` in JSON schemas with :func:`params_json_schema`."""

    @classmethod
    def __get_pydantic_json_schema__(cls, core_schema: CoreSchema,
                                     handler: GetJsonSchemaHandler) -> dict:
        return params_json_schema()


Params = Annotated[
    Union[str, dict[str, Any]],
    BeforeValidator(validate_params),
    _ParamsSchema,
    Field(description="parameter-set name or object: " + ALLOWED["params"]),
]
Fidelity = Annotated[
    Literal["quick", "standard", "paper"],
    Field(description="fidelity preset: " + ALLOWED["fidelity"]),
]
Seed = Annotated[int, Field(strict=True, ge=0, le=2**32 - 1,
                            description="random seed, " + ALLOWED["seed"])]
Depth = Annotated[float, Field(strict=True, gt=0, le=40)]
Speed = Annotated[float, Field(strict=True, gt=0, le=100)]


class _Spec(BaseModel):
    """Base of every job spec: unknown fields and non-finite numbers are errors."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class AorSpec(_Spec):
    """Angle of repose by the funnel method."""

    kind: Literal["aor"] = "aor"
    params: Params = "xia2025"
    fidelity: Fidelity = "standard"
    seed: Seed = 0


class PressSpec(_Spec):
    """One pressed hole at a given depth and head speed."""

    kind: Literal["press"] = "press"
    depth_mm: float = Field(
        ..., strict=True, gt=0, le=40, description="pressing depth, " + ALLOWED["depth_mm"]
    )
    speed_mm_s: float = Field(
        ..., strict=True, gt=0, le=100, description="head speed, " + ALLOWED["speed_mm_s"]
    )
    params: Params = "xia2025"
    fidelity: Fidelity = "standard"
    seed: Seed = 0


class PressGridSpec(_Spec):
    """The speed x depth grid of pressing runs, with its two-way ANOVA."""

    kind: Literal["press-grid"] = "press-grid"
    depths_mm: list[Depth] = Field(
        [5.0, 10.0, 15.0], min_length=1, max_length=10, description=ALLOWED["depths_mm"]
    )
    speeds_mm_s: list[Speed] = Field(
        [4.0, 6.0, 8.0], min_length=1, max_length=10, description=ALLOWED["speeds_mm_s"]
    )
    params: Params = "xia2025"
    fidelity: Fidelity = "standard"
    seed: Seed = 0


class CalibrationSpec(_Spec):
    """A calibration campaign towards a target angle of repose."""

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


class MeasuredPoint(BaseModel):
    """One measured hole depth."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    depth_mm: float = Field(..., strict=True, gt=0, le=40)
    speed_mm_s: float = Field(..., strict=True, gt=0, le=100)
    ZE_mm: float = Field(..., strict=True, ge=0, le=40)


EffectName = Annotated[str, Field(pattern=NAME_PATTERN.pattern)]


class _RowsSchema:
    """Puts the 1 to 1000 rows that ``DiagnosisSpec._rows`` checks into the JSON schema."""

    @classmethod
    def __get_pydantic_json_schema__(cls, core_schema: CoreSchema,
                                     handler: GetJsonSchemaHandler) -> dict:
        return {**handler(core_schema), "minItems": 1, "maxItems": 1000}


class DiagnosisSpec(_Spec):
    """Sim-to-real gap diagnosis against measured pressing data."""

    kind: Literal["diagnosis"] = "diagnosis"
    measured: Union[Literal["reference"], Annotated[list[MeasuredPoint], _RowsSchema]] = Field(
        "reference", description=ALLOWED["measured"]
    )
    effects: list[EffectName] | None = Field(None, max_length=20, description=ALLOWED["effects"])
    holdout_depth_mm: float | None = Field(
        None, strict=True, gt=0, le=40, description=ALLOWED["holdout_depth_mm"]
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
        if isinstance(value, list) and not 1 <= len(value) <= 1000:
            raise ValueError("must hold 1 to 1000 rows")
        return value


class SettleSpec(_Spec):
    """Particles poured into a box and left to settle (the demo job)."""

    kind: Literal["settle"] = "settle"
    n_particles: int = Field(
        1000, strict=True, ge=10, le=200_000, description="particle count, " + ALLOWED["n_particles"]
    )
    sim_time_s: float = Field(
        0.3, strict=True, gt=0, le=2, description="simulated time, " + ALLOWED["sim_time_s"]
    )
    params: Params = "xia2025"
    seed: Seed = 0


#: The built-in kinds. Their union, discriminated by ``kind``, is the POST /jobs body.
BUILTIN_SPECS: tuple[type[BaseModel], ...] = (
    AorSpec, PressSpec, PressGridSpec, CalibrationSpec, DiagnosisSpec, SettleSpec,
)
JobSpec = Annotated[Union[BUILTIN_SPECS], Field(discriminator="kind")]  # type: ignore[valid-type]

#: kind -> spec model; extended only by server-side code through register_spec.
SPEC_MODELS: dict[str, type[BaseModel]] = {
    m.model_fields["kind"].default: m for m in BUILTIN_SPECS
}
_adapter: TypeAdapter | None = None


def register_spec(model: type[BaseModel]) -> None:
    """Add a job kind (server-side only, e.g. a test kind); ``kind`` is its default."""
    global _adapter
    kind = model.model_fields["kind"].default
    if not isinstance(kind, str) or not NAME_PATTERN.match(kind):
        raise ValueError(f"spec model {model.__name__} needs a string default for 'kind'")
    SPEC_MODELS[kind] = model
    _adapter = None


def unregister_spec(kind: str) -> None:
    """Remove a kind added by :func:`register_spec` (built-in kinds stay)."""
    global _adapter
    if kind in SPEC_MODELS and SPEC_MODELS[kind] not in BUILTIN_SPECS:
        del SPEC_MODELS[kind]
        _adapter = None


def _spec_adapter() -> TypeAdapter:
    global _adapter
    if _adapter is None:
        models = tuple(SPEC_MODELS.values())
        union = Union[models] if len(models) > 1 else models[0]  # type: ignore[valid-type]
        _adapter = TypeAdapter(Annotated[union, Field(discriminator="kind")])
    return _adapter


def job_spec_json_schema(ref_template: str = "#/$defs/{model}") -> dict:
    """The JSON schema of a job body, for every registered kind.

    ``kind`` is required in each kind's schema: the union is told apart by it, so a body
    without it is refused even where the field has a default.
    """
    schema = _spec_adapter().json_schema(ref_template=ref_template)
    for model in SPEC_MODELS.values():
        branch = schema.get("$defs", {}).get(model.__name__, schema)
        required = [name for name in branch.get("required", []) if name != "kind"]
        branch["required"] = ["kind", *required]
    return schema


def parse_spec(data: Any) -> BaseModel:
    """Validate a job body; raises :class:`pydantic.ValidationError`."""
    return _spec_adapter().validate_python(data)


def allowed_text(field: str) -> str | None:
    """The allowed-range text of a field, also for kinds added at run time."""
    if field == "kind":
        return "one of " + ", ".join(SPEC_MODELS)
    if field in ALLOWED:
        return ALLOWED[field]
    for model in SPEC_MODELS.values():
        info = model.model_fields.get(field)
        if info is not None and info.description:
            return info.description
    return None


def describe_errors(exc: ValidationError | list[dict],
                    extra_allowed: dict[str, str] | None = None) -> list[dict]:
    """Turn pydantic errors into ``{"field", "msg", "allowed", "type", "loc"}`` items.

    ``field`` is the dotted location without the ``body``/``query`` and kind-tag
    parts; ``msg`` reads on its own, e.g. ``"depth_mm: Input should be less than
    or equal to 40; allowed: a number in (0, 40] mm"``.
    """
    errors = exc.errors(include_url=False, include_context=False, include_input=False) \
        if isinstance(exc, ValidationError) else exc
    out = []
    for err in errors:
        raw = [str(p) for p in err.get("loc", ())]
        prefix = raw[:1] if raw and raw[0] in ("body", "query", "path", "header") else []
        # drop the request part and union-branch labels such as "list[MeasuredPoint]"
        loc = [p for p in raw[len(prefix):] if "[" not in p]
        if loc and loc[0] in SPEC_MODELS:  # the discriminated-union tag
            loc = loc[1:]
        etype = str(err.get("type", ""))
        msg = str(err.get("msg", "invalid value")).removeprefix("Value error, ")
        if etype.startswith("union_tag") or (not loc and "discriminator" in msg):
            loc = ["kind"]
        field = ".".join(loc) if loc else "body"
        top = loc[0] if loc else "body"
        if etype == "extra_forbidden":
            msg = "is not a field of this job kind"
        allowed = (extra_allowed or {}).get(top) or allowed_text(top)
        text = f"{field}: {msg}"
        if allowed:
            text += f"; allowed: {allowed}"
        out.append({"field": field, "loc": prefix + loc, "msg": text,
                    "allowed": allowed, "type": etype})
    return out


def spec_error_summary(exc: ValidationError) -> str:
    """All errors of a spec as one line (for the CLI and logs)."""
    return " | ".join(item["msg"] for item in describe_errors(exc))
