"""The sequence language: documents, validation against the bench ratings, expansion into steps.

Pure (pydantic and PyYAML only); the only I/O is reading sequence files. Typical use::

    from sequences import compile_sequence, load_sequence, preview_plan

    seq = load_sequence("sequences/library/efficiency_map.yaml")
    plan = compile_sequence(seq, bench.ratings)  # SequenceLimitError before anything moves
    plan.steps                                   # frozen values of sequences.steps
    print(preview_plan(plan).estimated_s)

``validate``, ``expand`` and ``preview`` do the same from the sequence (each compiles it once).
``plan_to_json`` / ``plan_from_json`` store a plan (with a run) and read it back.
"""

from sequences.codec import plan_from_json, plan_to_json
from sequences.compiler import compile_sequence
from sequences.envelope import Envelope, RatingsLike, ratings_of
from sequences.errors import (
    ErrorDetail,
    PlanFormatError,
    SequenceError,
    SequenceLimitError,
    SequenceParseError,
    SequenceSchemaError,
)
from sequences.expand import expand
from sequences.grid import ClippedPoint, ClipReason
from sequences.load import (
    library,
    library_names,
    library_sequence,
    library_text,
    load_sequence,
    parse_sequence,
)
from sequences.models import Limits, Sequence
from sequences.plan import Plan, PlannedPoint
from sequences.preview import (
    Preview,
    PreviewPoint,
    TimeBreakdown,
    format_preview,
    preview,
    preview_plan,
)
from sequences.validate import problems, validate

__all__ = [
    "ClipReason",
    "ClippedPoint",
    "Envelope",
    "ErrorDetail",
    "Limits",
    "Plan",
    "PlanFormatError",
    "PlannedPoint",
    "Preview",
    "PreviewPoint",
    "RatingsLike",
    "Sequence",
    "SequenceError",
    "SequenceLimitError",
    "SequenceParseError",
    "SequenceSchemaError",
    "TimeBreakdown",
    "compile_sequence",
    "expand",
    "format_preview",
    "library",
    "library_names",
    "library_sequence",
    "library_text",
    "load_sequence",
    "parse_sequence",
    "plan_from_json",
    "plan_to_json",
    "preview",
    "preview_plan",
    "problems",
    "ratings_of",
    "validate",
]
