"""The sequence language: documents, validation against the bench ratings, expansion into steps.

Pure (pydantic and PyYAML only); the only I/O is reading sequence files. Typical use::

    from sequences import load_sequence, validate, expand, preview

    seq = load_sequence("sequences/library/efficiency_map.yaml")
    validate(seq, bench.ratings)             # SequenceLimitError before anything moves
    steps = list(expand(seq, bench.ratings))  # frozen values of sequences.steps
    print(preview(seq, bench.ratings).estimated_s)
"""

from sequences.envelope import Envelope, RatingsLike
from sequences.errors import (
    ErrorDetail,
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
from sequences.preview import Preview, PreviewPoint, TimeBreakdown, format_preview, preview
from sequences.validate import problems, validate

__all__ = [
    "ClipReason",
    "ClippedPoint",
    "Envelope",
    "ErrorDetail",
    "Limits",
    "Preview",
    "PreviewPoint",
    "RatingsLike",
    "Sequence",
    "SequenceError",
    "SequenceLimitError",
    "SequenceParseError",
    "SequenceSchemaError",
    "TimeBreakdown",
    "expand",
    "format_preview",
    "library",
    "library_names",
    "library_sequence",
    "library_text",
    "load_sequence",
    "parse_sequence",
    "preview",
    "problems",
    "validate",
]
