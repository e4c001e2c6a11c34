"""``expand(sequence, ratings)``: the frozen steps (``sequences.steps``) the engine executes.

Deterministic: the same sequence and ratings give the same list, with no bench. The sequence is
validated first (``SequenceLimitError`` before the first step is yielded). How document steps
group into operating points, and why every point is self-contained, is in ``sequences.planner``.
The steps are ``compile_sequence(sequence, ratings).steps``: a caller that needs more of the plan
(points, limits, the preview) compiles once and keeps the ``Plan``.
"""

from __future__ import annotations

from collections.abc import Iterator

from sequences.compiler import compile_sequence
from sequences.envelope import RatingsLike
from sequences.models import Sequence
from sequences.steps import Step


def expand(sequence: Sequence, ratings: RatingsLike) -> Iterator[Step]:
    """Set-up steps, then each operating point: ``BeginPoint`` and the steps that belong to it.

    Raises ``SequenceLimitError`` (at the call, not at the first ``next``) when the sequence
    commands anything outside the envelope.
    """
    return iter(compile_sequence(sequence, ratings).steps)
