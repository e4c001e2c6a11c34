"""``compile_sequence(sequence, ratings)``: a sequence checked and expanded once, as a ``Plan``.

One walk of the document (``sequences.planner``) both expands it and collects every problem;
with any problem the result is a ``SequenceLimitError`` listing all of them, else a ``Plan``
(``sequences.plan``) that carries what a run needs. Compile once (when a run is queued), store
the plan (``sequences.codec``), execute it: nothing walks the document again.
"""

from __future__ import annotations

from sequences.envelope import RatingsLike, ratings_of
from sequences.errors import ErrorDetail, SequenceLimitError
from sequences.models import Sequence
from sequences.plan import Plan
from sequences.planner import walk


def compile_sequence(sequence: Sequence, ratings: RatingsLike) -> Plan:
    """The plan of ``sequence`` on a bench with ``ratings``.

    Raises ``SequenceLimitError`` with every problem (the details ``validate`` reports) when the
    sequence commands anything outside the envelope or its settings contradict each other.
    """
    w = walk(sequence, ratings)
    if w.errors:
        raise limit_error(sequence, list(w.errors))
    return Plan(
        name=sequence.name,
        version=sequence.version,
        description=sequence.description,
        steps=w.steps,
        points=w.points,
        clipped=w.clipped,
        limits=sequence.limits.as_dict() if sequence.limits is not None else {},
        ratings=ratings_of(ratings),
        thermal_estimates_s=w.thermal_estimates_s,
    )


def limit_error(sequence: Sequence, errors: list[ErrorDetail]) -> SequenceLimitError:
    n = len(errors)
    return SequenceLimitError(
        f"sequence {sequence.name!r} v{sequence.version}: {n} problem{'s' if n != 1 else ''} "
        "against the bench ratings and the sequence's limits",
        errors,
    )
