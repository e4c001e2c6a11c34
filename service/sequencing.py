"""The service's use of the sequence language: parse a JSON document, check it against a bench,
expand it, preview it, list the shipped library.

One small seam between ``sequences`` (pure: pydantic models, expansion, validation) and its two
users in the service, the API (validate before queueing) and the worker (expand the snapshot
stored with the run). Every problem is a ``SequenceError`` with structured details (API: 422).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import sequences as sq
from sequences.errors import ErrorDetail, SequenceError, SequenceSchemaError
from sequences.models import Sequence
from sequences.steps import BeginPoint
from service.bench.port import Ratings


@dataclass(frozen=True)
class Checked:
    """A sequence that fits a bench: the model, its expansion, its own limits."""

    sequence: Sequence
    document: dict[str, Any]
    steps: list[Any]
    points_total: int
    limits: dict[str, float] | None


def parse(document: Mapping[str, Any]) -> Sequence:
    """The ``Sequence`` model of a JSON document; ``SequenceSchemaError`` naming every problem."""
    if not isinstance(document, Mapping):
        raise SequenceSchemaError("sequence: the document must be a JSON object")
    return sq.parse_sequence(dict(document), "sequence")


def _limits(seq: Sequence) -> dict[str, float] | None:
    if seq.limits is None:
        return None
    return {k: float(v) for k, v in seq.limits.model_dump().items() if v is not None}


def _located(exc: SequenceError, loc: tuple[str | int, ...]) -> SequenceError:
    """The same error with every detail's ``loc`` under ``loc`` (where the document sits)."""
    if not loc:
        return exc
    details = [replace(d, loc=(*loc, *d.loc)) for d in exc.details]
    if not details:
        details = [ErrorDetail(type=f"sequence_{exc.kind}", msg=exc.message, loc=loc)]
    return (
        type(exc)(exc.message, details)
        if type(exc) is not SequenceError
        else SequenceError(exc.message, details, exc.kind)
    )


def check(
    document: Mapping[str, Any], ratings: Ratings, *, loc: tuple[str | int, ...] = ()
) -> Checked:
    """Parse, validate against ``ratings`` and expand; raises ``SequenceError`` whose details
    sit under ``loc`` (the document's place in the request body)."""
    try:
        return _check(document, ratings)
    except SequenceError as exc:
        raise _located(exc, loc) from None


def _check(document: Mapping[str, Any], ratings: Ratings) -> Checked:
    seq = parse(document)
    sq.validate(seq, ratings)
    steps = list(sq.expand(seq, ratings))
    points = sum(1 for s in steps if isinstance(s, BeginPoint))
    return Checked(seq, seq.model_dump(mode="json", exclude_none=True), steps, points, _limits(seq))


def expand_snapshot(
    snapshot: Mapping[str, Any], ratings: Ratings
) -> tuple[list[Any], dict[str, float] | None]:
    """The steps and own limits of a run's stored sequence snapshot (the worker's view)."""
    checked = check(snapshot, ratings)
    return checked.steps, checked.limits


def preview(
    document: Mapping[str, Any], ratings: Ratings, *, loc: tuple[str | int, ...] = ()
) -> dict[str, Any]:
    """What the sequence will do on a bench with ``ratings`` (points, estimated bench time)."""
    try:
        seq = parse(document)
        sq.validate(seq, ratings)
        result = sq.preview(seq, ratings)
    except SequenceError as exc:
        raise _located(exc, loc) from None
    if hasattr(result, "model_dump"):
        dumped: dict[str, Any] = result.model_dump(mode="json")
        return dumped
    if hasattr(result, "to_dict"):
        return dict(result.to_dict())
    return dict(result)


def library() -> dict[str, Sequence]:
    """The shipped sequences by name."""
    return dict(sq.library())


def library_document(name: str) -> dict[str, Any]:
    """The JSON document of the shipped sequence ``name``; ``SequenceError`` if unknown."""
    shipped = library()
    if name not in shipped:
        msg = f"library: no shipped sequence named {name!r}; shipped: {', '.join(sorted(shipped))}"
        raise SequenceError(
            msg,
            [
                ErrorDetail(
                    type="unknown_library", msg=msg, loc=("library",), field="library", value=name
                )
            ],
            "library",
        )
    return shipped[name].model_dump(mode="json", exclude_none=True)
