"""The service's use of the sequence language: parse a JSON document, compile it for a bench
(once: the plan is stored with the run and the worker executes it), preview it, list the shipped
library. Every problem is a ``SequenceError`` with structured details (API: 422).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import sequences as sq
from sequences.channels import MissingChannel, decoupling_refusal, fit_to_channels
from sequences.errors import ErrorDetail, SequenceError, SequenceLimitError, SequenceSchemaError
from sequences.models import Sequence
from service.bench.port import Ratings


@dataclass(frozen=True)
class Compiled:
    """A sequence that fits a bench: the model, the document as submitted, its compiled plan."""

    sequence: Sequence
    document: dict[str, Any]
    plan: sq.Plan

    @property
    def points_total(self) -> int:
        return self.plan.points_total


def parse(document: Mapping[str, Any]) -> Sequence:
    """The ``Sequence`` model of a JSON document; ``SequenceSchemaError`` naming every problem."""
    if not isinstance(document, Mapping):
        raise SequenceSchemaError("sequence: the document must be a JSON object")
    return sq.parse_sequence(dict(document), "sequence")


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


def compile_document(
    document: Mapping[str, Any],
    ratings: Ratings,
    *,
    loc: tuple[str | int, ...] = (),
    unavailable: frozenset[str] = frozenset(),
    bench: str = "the bench",
    decoupling_missing: Mapping[str, list[str]] | None = None,
) -> Compiled:
    """Parse and compile against ``ratings``, once; raises ``SequenceError`` whose details sit
    under ``loc`` (the document's place in the request body). A plan that needs a channel in
    ``unavailable`` (one the bench does not measure: a limit, a thermal hold or a cool-down on
    it), or sets a decoupling mode the bench lacks something for (``decoupling_missing``: mode
    -> what), is a ``SequenceLimitError`` naming it (``sequences.channels``)."""
    try:
        seq = parse(document)
        plan = sq.compile_sequence(seq, ratings)
        try:
            fit_to_channels(plan.steps, plan.limits, unavailable, bench)
        except MissingChannel as exc:
            detail = ErrorDetail(
                type="sequence_limit", msg=str(exc), loc=exc.loc, field=exc.channel
            )
            raise SequenceLimitError(f"sequence: needs {exc.channel}", [detail]) from None
        why = decoupling_refusal(plan.steps, decoupling_missing or {}, bench)
        if why is not None:
            detail = ErrorDetail(type="sequence_limit", msg=why, loc=(), field="mode")
            raise SequenceLimitError(f"sequence: {why}", [detail])
        return Compiled(seq, dict(document), plan)
    except SequenceError as exc:
        raise _located(exc, loc) from None


def refuse_clipped(compiled: Compiled, *, loc: tuple[str | int, ...] = ()) -> None:
    """``SequenceError`` (API: 422) listing every efficiency-map point the bench's envelope
    clips, each with its reasons (limit, value), unless there is none: a run would silently
    measure fewer points than the document asks for. ``accept_clipped`` lets them go."""
    clipped = compiled.plan.clipped
    if not clipped:
        return
    kept = compiled.points_total
    details = []
    for c in clipped:
        why = "; ".join(r.msg for r in c.reasons)
        first = c.reasons[0] if c.reasons else None
        details.append(
            ErrorDetail(
                type="point_clipped",
                msg=f"steps[{c.step}]: the point {c.speed_rpm:g} rpm {c.torque_nm:g} N m "
                f"({c.quadrant}) lies outside the bench's envelope and would not be measured: "
                f"{why}; send accept_clipped: true to run the {kept} other points",
                loc=(*loc, "steps", c.step),
                step=c.step,
                field="speed_rpm, torque_nm",
                value={"speed_rpm": c.speed_rpm, "torque_nm": c.torque_nm},
                limit=first.limit if first else None,
                limit_name=first.limit_name if first else None,
            )
        )
    raise SequenceError(
        f"{len(clipped)} points of {compiled.sequence.name!r} are clipped to the bench's envelope",
        details,
        "clipped",
    )


def preview(
    document: Mapping[str, Any],
    ratings: Ratings,
    *,
    loc: tuple[str | int, ...] = (),
    unavailable: frozenset[str] = frozenset(),
    bench: str = "the bench",
    resolution: Mapping[str, Any] | None = None,
    decoupling_missing: Mapping[str, list[str]] | None = None,
) -> dict[str, Any]:
    """What the sequence will do on a bench with ``ratings`` (points, estimated bench time) and,
    given the bench's ``resolution``, where its signals are coarse for it; refused as
    :func:`compile_document` refuses it."""
    compiled = compile_document(
        document,
        ratings,
        loc=loc,
        unavailable=unavailable,
        bench=bench,
        decoupling_missing=decoupling_missing,
    )
    result: dict[str, Any] = sq.preview_plan(compiled.plan, resolution=resolution).model_dump(
        mode="json"
    )
    return result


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
