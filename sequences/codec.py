"""Plans as plain JSON: ``plan_to_json(plan)`` and ``plan_from_json(data)``.

A plan compiled when a run is queued is stored with the run and read back by the worker, so the
run executes exactly what was checked. The JSON is plain (no NaN or infinity, lists for tuples)::

    {"plan_format": 1, "name": "efficiency_map", "version": 1, "description": "...",
     "ratings": {"max_torque_nm": 52.0, ...}, "limits": {"max_winding_temp_c": 150.0},
     "points_total": 105,
     "steps": [{"type": "set_decoupling", "mode": "p12"},
               {"type": "begin_point", "index": 0, "kind": "reference", ...}, ...],
     "points": [{"source_step": 1, "decoupling": "p12"}, ...],
     "clipped": [], "thermal_estimates_s": []}

Each step is its dataclass's fields plus ``type`` (``STEP_TYPES``). ``points[k]`` goes with the
``k``-th ``begin_point`` of ``steps`` (the marker is not written twice). Reading checks every
field's type (pydantic, strict), refuses an unknown step type, an unknown field, a newer
``plan_format`` and a ``points_total`` that disagrees with the points, each with a
``PlanFormatError`` that names what it found. A field missing from a stored step takes its
dataclass default, so a plan stored before a field with a default was added still reads.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any, NoReturn

from pydantic import BaseModel, ConfigDict, TypeAdapter, ValidationError

from sequences.errors import ErrorDetail, PlanFormatError
from sequences.grid import ClippedPoint
from sequences.models import Limits
from sequences.plan import Plan, PlannedPoint
from sequences.steps import (
    BeginPoint,
    Cooldown,
    DecouplingMode,
    Hold,
    Identify,
    Measure,
    SetDecoupling,
    SetPoint,
    Step,
    StepResponse,
    ThermalHold,
    TuneDecoupler,
    WaitSteady,
)

#: The format ``plan_to_json`` writes; ``plan_from_json`` reads it and every earlier one.
PLAN_FORMAT = 1

#: The ``type`` of each step in the JSON.
STEP_TYPES: dict[str, type[Step]] = {
    "begin_point": BeginPoint,
    "set_decoupling": SetDecoupling,
    "set_point": SetPoint,
    "wait_steady": WaitSteady,
    "measure": Measure,
    "hold": Hold,
    "thermal_hold": ThermalHold,
    "cooldown": Cooldown,
    "step_response": StepResponse,
    "identify": Identify,
    "tune_decoupler": TuneDecoupler,
}
_TYPE_OF: dict[type, str] = {cls: name for name, cls in STEP_TYPES.items()}
_ADAPTERS: dict[type, TypeAdapter[Any]] = {cls: TypeAdapter(cls) for cls in STEP_TYPES.values()}


class _Ratings(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    max_torque_nm: float
    max_speed_rpm: float
    max_power_w: float
    max_winding_temp_c: float
    max_housing_temp_c: float


class _Point(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    source_step: int
    decoupling: DecouplingMode


class _Document(BaseModel):
    """The plan without its steps (read one by one, by their ``type``)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    plan_format: int
    name: str
    version: int
    description: str
    ratings: _Ratings
    limits: Limits
    points_total: int
    steps: list[dict[str, Any]]
    points: list[_Point]
    clipped: list[ClippedPoint]
    thermal_estimates_s: list[float | None]


def plan_to_json(plan: Plan) -> dict[str, Any]:
    """``plan`` as plain JSON values (``json.dumps(..., allow_nan=False)`` accepts them).

    Raises ``ValueError`` naming the field if the plan holds a NaN or an infinity (a compiled
    plan never does: documents and ratings are finite).
    """
    data = _encode(plan)
    try:
        json.dumps(data, allow_nan=False)
    except ValueError:
        bad = _non_finite(data)
        if not bad:
            raise
        loc, value = bad[0]
        raise ValueError(
            f"plan_to_json: {_path(loc)} = {value!r}: JSON has no NaN or infinity"
        ) from None
    return data


def plan_from_json(data: Mapping[str, Any]) -> Plan:
    """The plan ``plan_to_json`` wrote; ``PlanFormatError`` naming every problem otherwise."""
    doc = _document(data)
    steps = tuple(_step_from_json(k, raw) for k, raw in enumerate(doc.steps))
    begins = [s for s in steps if isinstance(s, BeginPoint)]
    if len(begins) != len(doc.points) or doc.points_total != len(doc.points):
        _fail(
            _problem(
                "points_mismatch",
                ("points_total",),
                doc.points_total,
                f"{len(doc.points)} points, {len(begins)} begin_point steps and points_total = "
                f"{doc.points_total}: they must agree",
            )
        )
    plan = Plan(
        name=doc.name,
        version=doc.version,
        description=doc.description,
        steps=steps,
        points=tuple(
            PlannedPoint(b, p.source_step, p.decoupling)
            for b, p in zip(begins, doc.points, strict=True)
        ),
        clipped=tuple(doc.clipped),
        limits=doc.limits.as_dict(),
        ratings=doc.ratings.model_dump(),
        thermal_estimates_s=tuple(doc.thermal_estimates_s),
    )
    unknown = _unknown_fields(data, _encode(plan), ())
    if unknown:
        _fail(
            *(
                _problem(
                    "unknown_field",
                    loc,
                    value,
                    f"{_path(loc)}: unknown field (plan_format {PLAN_FORMAT} has no such field)",
                )
                for loc, value in unknown
            )
        )
    return plan


# --- reading -------------------------------------------------------------------------------------


def _document(data: Mapping[str, Any]) -> _Document:
    if not isinstance(data, Mapping):
        _fail(_problem("plan_type", (), None, f"expected a JSON object, got {type(data).__name__}"))
    found = data.get("plan_format")
    where = ("plan_format",)
    if found is None:
        _fail(_problem("plan_format", where, None, "no plan_format: this is not a stored plan"))
    if not isinstance(found, int) or isinstance(found, bool) or found < 1:
        _fail(
            _problem(
                "plan_format",
                where,
                found,
                f"plan_format = {found!r}: expected a format number from 1 to {PLAN_FORMAT}",
            )
        )
    if found > PLAN_FORMAT:
        _fail(
            _problem(
                "plan_format",
                where,
                found,
                f"plan_format = {found} is newer than this drivebench reads (up to "
                f"{PLAN_FORMAT}): upgrade drivebench, or compile the sequence again",
            )
        )
    try:
        text = json.dumps(data, allow_nan=False)
    except ValueError:
        bad = _non_finite(data)
        if not bad:
            raise
        _fail(
            *(
                _problem(
                    "finite_number", loc, v, f"{_path(loc)} = {v!r}: JSON has no NaN or infinity"
                )
                for loc, v in bad
            )
        )
    except TypeError as exc:
        _fail(_problem("plan_type", (), None, f"not plain JSON: {exc}"))
    try:
        return _Document.model_validate_json(text, strict=True)
    except ValidationError as exc:
        raise PlanFormatError.from_pydantic(exc) from None


def _step_from_json(k: int, raw: dict[str, Any]) -> Step:
    name = raw.get("type")
    cls = STEP_TYPES.get(name) if isinstance(name, str) else None
    if cls is None:
        _fail(
            _problem(
                "unknown_step_type",
                ("steps", k, "type"),
                name,
                f"steps[{k}]: unknown step type {name!r} (known: {', '.join(STEP_TYPES)})",
            )
        )
    body = {key: v for key, v in raw.items() if key != "type"}
    try:
        step: Step = _ADAPTERS[cls].validate_json(json.dumps(body), strict=True)
    except ValidationError as exc:
        raise PlanFormatError.from_pydantic(exc, ("steps", k)) from None
    return step


def _unknown_fields(
    found: Any, known: Any, at: tuple[str | int, ...]
) -> list[tuple[tuple[str | int, ...], Any]]:
    """Where ``found`` has a key that ``known`` (the plan written again) lacks, and its value:
    the fields the reader ignored."""
    out: list[tuple[tuple[str | int, ...], Any]] = []
    if isinstance(found, Mapping) and isinstance(known, Mapping):
        for key, value in found.items():
            if key not in known:
                out.append(((*at, key), value))
            else:
                out += _unknown_fields(value, known[key], (*at, key))
    elif isinstance(found, list) and isinstance(known, list):
        for i, (a, b) in enumerate(zip(found, known, strict=False)):
            out += _unknown_fields(a, b, (*at, i))
    return out


def _problem(kind: str, loc: tuple[str | int, ...], value: Any, msg: str) -> ErrorDetail:
    """One problem at ``loc``; ``field`` is dotted and within the step, as in a document's."""
    in_step = len(loc) > 1 and loc[0] == "steps" and isinstance(loc[1], int)
    step = loc[1] if in_step else None
    field = ".".join(str(part) for part in (loc[2:] if in_step else loc))
    return ErrorDetail(
        type=kind,
        msg=msg,
        loc=loc,
        step=step if isinstance(step, int) else None,
        field=field or None,
        value=value,
    )


def _fail(*details: ErrorDetail) -> NoReturn:
    raise PlanFormatError.of(details)


# --- writing -------------------------------------------------------------------------------------


def _encode(plan: Plan) -> dict[str, Any]:
    return {
        "plan_format": PLAN_FORMAT,
        "name": plan.name,
        "version": plan.version,
        "description": plan.description,
        "ratings": dict(plan.ratings),
        "limits": dict(plan.limits),
        "points_total": plan.points_total,
        "steps": [_step_to_json(s) for s in plan.steps],
        "points": [{"source_step": p.source_step, "decoupling": p.decoupling} for p in plan.points],
        "clipped": [c.model_dump(mode="json") for c in plan.clipped],
        "thermal_estimates_s": list(plan.thermal_estimates_s),
    }


def _step_to_json(step: Step) -> dict[str, Any]:
    cls = type(step)
    if cls not in _TYPE_OF:
        raise TypeError(f"plan_to_json: {step!r} is not a step of sequences.steps")
    return {"type": _TYPE_OF[cls], **_ADAPTERS[cls].dump_python(step, mode="json")}


def _non_finite(
    value: Any, at: tuple[str | int, ...] = ()
) -> list[tuple[tuple[str | int, ...], float]]:
    """Where ``value`` holds a NaN or an infinity, and which."""
    if isinstance(value, float):
        return [] if math.isfinite(value) else [(at, value)]
    if isinstance(value, Mapping):
        return [bad for k, v in value.items() for bad in _non_finite(v, (*at, k))]
    if isinstance(value, list | tuple):
        return [bad for i, v in enumerate(value) for bad in _non_finite(v, (*at, i))]
    return []


def _path(loc: tuple[str | int, ...]) -> str:
    """``steps[3].criteria.window_s``"""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out
