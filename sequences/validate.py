"""Validation against the bench ratings, before anything moves.

Every commanded point must satisfy |torque| <= max torque, |speed| <= max speed and
|torque * omega| <= max power (omega = speed_rpm * 2 pi / 60), against the ratings and against the
sequence's own (tighter) limits. Efficiency maps are clipped to that envelope by design; explicit
points (``set_point``, ``thermal_hold``, ``step_response``, a map's reference point) are rejected.
The document itself (types, NaN, infinities, unknown fields, negative windows) is checked when it
is parsed (``sequences.load``); this module checks what depends on the bench. Both functions walk
the document once; a caller that will run the sequence compiles it instead
(``compile_sequence``), which checks the same.
"""

from __future__ import annotations

from sequences.compiler import compile_sequence
from sequences.envelope import RatingsLike
from sequences.errors import ErrorDetail
from sequences.models import Sequence
from sequences.planner import walk


def problems(sequence: Sequence, ratings: RatingsLike) -> list[ErrorDetail]:
    """Every reason ``sequence`` cannot run on a bench with ``ratings`` (empty: it can)."""
    return list(walk(sequence, ratings).errors)


def validate(sequence: Sequence, ratings: RatingsLike) -> None:
    """Raise ``SequenceLimitError`` listing every problem; return quietly when there is none."""
    compile_sequence(sequence, ratings)
