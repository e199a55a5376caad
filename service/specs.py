"""Job specifications: the one contract shared by the API, the CLI and the workers.

The models of the built-in kinds, their fields, ranges and checks are the library's
(:mod:`dem.specs`: the direct commands ``dibble aor``/``press``/``press-grid`` and the job
runners in :mod:`worker.runners` validate with the same models); this module adds the job
registry: the union of the registered kinds, discriminated by ``kind``, is the ``POST /jobs``
body::

    {"kind": "press", "depth_mm": 5, "speed_mm_s": 6,
     "params": "xia2025", "fidelity": "quick", "seed": 0}

Every field states its allowed range (:data:`dem.specs.ALLOWED`); validation errors
quote it, so a client always learns which field is wrong and what would be right.
A spec the chosen preset cannot run (a hole deeper than its cell allows) or the run cannot take
(a parameter set of a contact model the DEM lacks) is refused here, at submission, with the
library's message. The store keeps the validated spec as a plain
``dict`` (``spec.model_dump(mode="json")``); each runner validates it again with its model.

Server-side code may add kinds with :func:`register_spec` (tests do); clients
cannot.
"""
from __future__ import annotations

from typing import Annotated, Any, Union

from pydantic import BaseModel, Field, TypeAdapter, ValidationError

from dem import specs as _library
from dem.specs import (  # the contract, re-exported for the service and its clients
    ALLOWED,
    BUILTIN_SPECS,
    FIDELITIES,
    NAME_PATTERN,
    PRESET_LIMIT,
    RUN_LIMIT,
    AorSpec,
    CalibrationSpec,
    DiagnosisSpec,
    MeasuredPoint,
    PressGridSpec,
    PressSpec,
    SettleSpec,
    known_parameter_set_names,
    params_json_schema,
    validate_params,
)

__all__ = [
    "ALLOWED", "BUILTIN_SPECS", "FIDELITIES", "NAME_PATTERN", "PRESET_LIMIT", "RUN_LIMIT", "AorSpec",
    "CalibrationSpec", "DiagnosisSpec", "MeasuredPoint", "PressGridSpec", "PressSpec",
    "SettleSpec", "known_parameter_set_names", "params_json_schema", "validate_params",
    "JobSpec", "SPEC_MODELS", "register_spec", "unregister_spec", "job_spec_json_schema",
    "parse_spec", "allowed_text", "describe_errors", "spec_error_summary",
]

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
    return _library.allowed_text(field, SPEC_MODELS.values())


def describe_errors(exc: ValidationError | list[dict],
                    extra_allowed: dict[str, str] | None = None) -> list[dict]:
    """Pydantic errors as ``{"field", "msg", "allowed", "type", "loc"}`` items, for every
    registered kind (:func:`dem.specs.describe_errors`)."""
    return _library.describe_errors(exc, extra_allowed, SPEC_MODELS.values())


def spec_error_summary(exc: ValidationError) -> str:
    """All errors of a spec as one line (for the CLI and logs)."""
    return " | ".join(item["msg"] for item in describe_errors(exc))
