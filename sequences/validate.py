"""Validation against the bench ratings, before anything moves.

Every commanded point must satisfy |torque| <= max torque, |speed| <= max speed and
|torque * omega| <= max power (omega = speed_rpm * 2 pi / 60), against the ratings and against the
sequence's own (tighter) limits. Efficiency maps are clipped to that envelope by design; explicit
points (``set_point``, ``thermal_hold``, ``step_response``, a map's reference point) are rejected.
The document itself (types, NaN, infinities, unknown fields, negative windows) is checked when it
is parsed (``sequences.load``); this module checks what depends on the bench.
"""

from __future__ import annotations

from sequences.envelope import RatingsLike
from sequences.errors import ErrorDetail, SequenceLimitError
from sequences.models import Sequence
from sequences.plan import build_plan


def problems(sequence: Sequence, ratings: RatingsLike) -> list[ErrorDetail]:
    """Every reason ``sequence`` cannot run on a bench with ``ratings`` (empty: it can)."""
    return list(build_plan(sequence, ratings).errors)


def validate(sequence: Sequence, ratings: RatingsLike) -> None:
    """Raise ``SequenceLimitError`` listing every problem; return quietly when there is none."""
    errors = problems(sequence, ratings)
    if errors:
        raise limit_error(sequence, errors)


def limit_error(sequence: Sequence, errors: list[ErrorDetail]) -> SequenceLimitError:
    n = len(errors)
    return SequenceLimitError(
        f"sequence {sequence.name!r} v{sequence.version}: {n} problem{'s' if n != 1 else ''} "
        "against the bench ratings and the sequence's limits",
        errors,
    )
