"""One exception hierarchy for the sequence language, with structured details.

Every problem is an ``ErrorDetail``: where it is (``loc``, ``step``, ``field``), what was found
(``value``) and what was allowed (``limit``, ``limit_name``). ``SequenceError.to_dict()`` is what
the API returns with status 422 (values as found: a NaN in a document stays NaN here, and the
service makes the body JSON-safe where it leaves the process)::

    {"error": "limit", "message": "...", "details": [
        {"type": "over_limit", "loc": ["steps", 3, "torque_nm"], "step": 3, "field": "torque_nm",
         "value": 60.0, "limit": 52.0, "limit_name": "ratings.max_torque_nm",
         "msg": "steps[3] (set_point): torque_nm = 60 N m exceeds ratings.max_torque_nm = 52 N m"}
    ]}

``SequenceParseError``: the text is not YAML/JSON (or the file is missing). ``SequenceSchemaError``:
the document does not match the language (unknown field, wrong type, NaN, negative window...).
``SequenceLimitError``: the document is well formed but commands something the bench (or the
sequence's own limits) does not allow. ``PlanFormatError``: a stored plan (``sequences.codec``)
that this version cannot read.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from pydantic import ValidationError


@dataclass(frozen=True)
class ErrorDetail:
    """One problem in a sequence document.

    ``loc``: path in the document (``["steps", 3, "reference", "torque_nm"]``); ``step``: the index
    into ``steps`` (``None`` for document-level fields); ``field``: the dotted path within the step
    (or the document); ``value``: what was found; ``limit`` / ``limit_name``: what was allowed and
    where that bound comes from (``ratings.max_power_w``, ``limits.max_torque_nm``, ``gt``...).

    ``to_dict()`` keeps ``value`` as it was found, NaN included (a document may carry one): JSON
    has no NaN, so whoever writes JSON makes it safe at that boundary (the service:
    ``service.jsonsafe``).
    """

    type: str
    msg: str
    loc: tuple[str | int, ...] = ()
    step: int | None = None
    field: str | None = None
    value: Any = None
    limit: float | None = None
    limit_name: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "type": self.type,
            "loc": list(self.loc),
            "step": self.step,
            "field": self.field,
            "value": self.value,
            "limit": self.limit,
            "limit_name": self.limit_name,
            "msg": self.msg,
        }


@dataclass(eq=False)  # exceptions compare and hash by identity
class SequenceError(Exception):
    """Base of everything the sequence language raises. ``details`` lists every problem found."""

    message: str
    details: list[ErrorDetail] = field(default_factory=list)
    kind: str = "sequence"

    def __post_init__(self) -> None:
        super().__init__(self.message)

    def __str__(self) -> str:
        if not self.details:
            return self.message
        lines = [self.message, *(f"  - {d.msg}" for d in self.details)]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return {
            "error": self.kind,
            "message": self.message,
            "details": [d.to_dict() for d in self.details],
        }


class SequenceParseError(SequenceError):
    """The source is not readable YAML/JSON, or the file does not exist."""

    def __init__(self, message: str, details: Sequence[ErrorDetail] = ()) -> None:
        super().__init__(message, list(details), "parse")


class SequenceSchemaError(SequenceError):
    """The document does not follow the sequence language."""

    def __init__(self, message: str, details: Sequence[ErrorDetail] = ()) -> None:
        super().__init__(message, list(details), "schema")

    @classmethod
    def from_pydantic(cls, exc: ValidationError, source: str = "sequence") -> SequenceSchemaError:
        details = _collapse_unions([_detail_from_pydantic(e) for e in exc.errors()])
        n = len(details)
        return cls(f"{source}: {n} problem{'s' if n != 1 else ''} in the document", details)


class PlanFormatError(SequenceError):
    """A stored plan (``sequences.codec``) that cannot be read: not a plan, a newer format, an
    unknown step type, a field missing or of the wrong type."""

    def __init__(self, message: str, details: Sequence[ErrorDetail] = ()) -> None:
        super().__init__(message, list(details), "plan")

    @classmethod
    def from_pydantic(
        cls, exc: ValidationError, loc: tuple[str | int, ...] = ()
    ) -> PlanFormatError:
        """Every problem pydantic found, at ``loc`` within the plan."""
        return cls.of(
            [
                _detail_from_pydantic({**e, "loc": (*loc, *e.get("loc", ()))}, whole="plan")
                for e in exc.errors()
            ]
        )

    @classmethod
    def of(cls, details: Sequence[ErrorDetail]) -> PlanFormatError:
        n = len(details)
        return cls(f"plan: {n} problem{'s' if n != 1 else ''} in the stored plan", details)


class SequenceLimitError(SequenceError):
    """A commanded value lies outside the bench ratings or the sequence's own limits."""

    def __init__(self, message: str, details: Sequence[ErrorDetail] = ()) -> None:
        super().__init__(message, list(details), "limit")


def where(step: int | None, field_path: str | None = None, step_type: str | None = None) -> str:
    """``steps[3] (set_point): torque_nm`` or ``limits.max_torque_nm``: for messages."""
    if step is None:
        return field_path or ""
    kind = f" ({step_type})" if step_type else ""
    return f"steps[{step}]{kind}: {field_path}" if field_path else f"steps[{step}]{kind}"


def _got(value: Any) -> str:
    """`` (got 5)`` for a message: the value as found, a non-finite or unusual one as its text
    (``(got 'nan')``); nothing for a list or a mapping."""
    if isinstance(value, list | tuple | dict):
        return ""
    plain = value is None or isinstance(value, bool | str | int)
    if plain or (isinstance(value, float) and math.isfinite(value)):
        return f" (got {value!r})"
    return f" (got {repr(value)!r})"


def _detail_from_pydantic(err: Any, whole: str = "document") -> ErrorDetail:
    raw_loc = tuple(err.get("loc", ()))
    step: int | None = None
    step_type: str | None = None
    rest: tuple[str | int, ...] = raw_loc
    if len(raw_loc) >= 2 and raw_loc[0] == "steps" and isinstance(raw_loc[1], int):
        step = raw_loc[1]
        rest = raw_loc[2:]
        # a discriminated union puts the tag ("set_point") into the location: keep it aside
        if rest and isinstance(rest[0], str) and rest[0] in _STEP_TYPES:
            step_type = str(rest[0])
            rest = rest[1:]
        loc: tuple[str | int, ...] = ("steps", step, *rest)
    else:
        loc = raw_loc
    # a union puts each member's name ("literal[...]", "Grid", "list[...]") into the location
    rest = tuple(p for p in rest if isinstance(p, int) or _FIELD_NAME.match(p))
    loc = tuple(p for p in loc if isinstance(p, int) or _FIELD_NAME.match(p))
    field_path = ".".join(str(p) for p in rest)
    ctx = err.get("ctx") or {}
    limit: float | None = None
    limit_name: str | None = None
    for key in ("gt", "ge", "lt", "le", "min_length", "max_length"):
        if key in ctx:
            limit_name = key
            try:
                limit = float(ctx[key])
            except (TypeError, ValueError):
                limit = None
            break
    value = err.get("input")
    text = str(err.get("msg", "invalid"))
    if text.startswith("Value error, "):
        text = text[len("Value error, ") :]
    msg = f"{where(step, field_path, step_type) or whole}: {text}{_got(value)}"
    return ErrorDetail(
        type=str(err.get("type", "invalid")),
        msg=msg,
        loc=loc,
        step=step,
        field=field_path or None,
        value=value,
        limit=limit,
        limit_name=limit_name,
    )


def _collapse_unions(details: list[ErrorDetail]) -> list[ErrorDetail]:
    """One detail per location: a value that fits no member of a union gives one error per
    member; keep the first, and drop a location's error when a deeper one explains it."""
    out: list[ErrorDetail] = []
    seen: set[tuple[str | int, ...]] = set()
    for d in details:
        if d.loc in seen:
            continue
        deeper = any(len(o.loc) > len(d.loc) and o.loc[: len(d.loc)] == d.loc for o in details)
        if deeper:
            continue
        seen.add(d.loc)
        same = [o for o in details if o.loc == d.loc]
        # the member whose shape the value has explains best: skip "wrong type" errors
        fitting = [o for o in same if o.type not in _WRONG_TYPE]
        out.append(fitting[0] if fitting else d)
    return out


_WRONG_TYPE = frozenset(
    {
        "list_type",
        "dict_type",
        "model_type",
        "model_attributes_type",
        "float_type",
        "int_type",
        "string_type",
        "bool_type",
    }
)


_FIELD_NAME = re.compile(r"^[a-z_][a-z0-9_]*$")

_STEP_TYPES = frozenset(
    {
        "set_point",
        "set_decoupling",
        "wait_steady",
        "measure",
        "hold",
        "thermal_hold",
        "efficiency_map",
        "step_response",
    }
)
