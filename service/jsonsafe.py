"""The one JSON-safety helper: plain JSON values from what the service handles.

JSON has no NaN or Infinity (and PostgreSQL's JSON refuses them), so an undefined number is
``null`` wherever a value leaves the process: the database, the API, the live stream, the
exports, ``drivebench run --json``. Dataclasses and pydantic models become objects, tuples and
sets lists, numpy scalars and arrays numbers and lists, datetimes ISO 8601 text.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from datetime import datetime
from typing import Any


def finite_or_none(value: float | None) -> float | None:
    """``value`` as a float, or ``None`` if it is missing, NaN or infinite."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def json_safe(value: Any) -> Any:
    """``value`` as plain JSON (see the module doc); anything else becomes its ``str``."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: json_safe(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, list | tuple | set | frozenset):
        return [json_safe(v) for v in value]
    if hasattr(value, "model_dump"):  # pydantic models
        return json_safe(value.model_dump(mode="json"))
    if hasattr(value, "tolist"):  # numpy scalars and arrays
        return json_safe(value.tolist())
    if isinstance(value, datetime):
        return value.isoformat()
    return str(value)
