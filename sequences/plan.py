"""A compiled sequence: everything a run needs, computed once from the document.

``compile_sequence(sequence, ratings)`` (``sequences.compiler``) walks the document once and
returns a ``Plan``, or raises ``SequenceLimitError`` listing every problem. ``expand``,
``validate`` and ``preview_plan`` are views of a plan; ``sequences.codec`` stores it as plain
JSON and reads it back, so that a plan compiled when a run is queued is the plan the run executes.

The plan's ``steps`` are the frozen values of ``sequences.steps``; its ``points`` are the
operating points in order, ``points[k].begin`` being the ``k``-th ``BeginPoint`` of ``steps``.
"""

from __future__ import annotations

from dataclasses import dataclass

from sequences.grid import ClippedPoint
from sequences.steps import BeginPoint, DecouplingMode, Step


@dataclass(frozen=True)
class PlannedPoint:
    """One operating point: its marker, the document step behind it, its decoupling mode."""

    begin: BeginPoint  # the same value as in ``Plan.steps``
    source_step: int  # index of the document step that produced the point
    decoupling: DecouplingMode  # in force when the point begins


@dataclass(frozen=True)
class Plan:
    """A sequence compiled against a bench's ratings.

    ``limits``: the sequence's own limits that are set (``Limits.as_dict()``, empty without
    limits), for the engine's supervisor. ``ratings``: the five ratings it was compiled against
    (``sequences.ratings_of``): a plan is valid for a bench whose ratings are these.
    ``clipped``: the efficiency-map points left out, with the reasons.
    ``thermal_estimates_s``: each ``ThermalHold``'s ``estimate_s`` from the document, in the order
    of the steps (``None``: not given), for the preview.
    """

    name: str
    version: int
    description: str
    steps: tuple[Step, ...]
    points: tuple[PlannedPoint, ...]
    clipped: tuple[ClippedPoint, ...]
    limits: dict[str, float]
    ratings: dict[str, float]
    thermal_estimates_s: tuple[float | None, ...]

    @property
    def points_total(self) -> int:
        """The number of operating points (each ``BeginPoint`` of ``steps``)."""
        return len(self.points)
