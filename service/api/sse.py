"""Server-sent events framing for ``GET /runs/{id}/stream`` (messages: ``service.live``)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from service.live import json_safe


def format_sse(type_: str, data: Mapping[str, Any], event_id: str | None = None) -> str:
    """One server-sent event: ``event:``, optional ``id:``, one ``data:`` line of JSON."""
    lines = [f"event: {type_}"]
    if event_id is not None:
        lines.append(f"id: {event_id}")
    lines.append(
        "data: " + json.dumps(json_safe(data), allow_nan=False, default=str, separators=(",", ":"))
    )
    return "\n".join(lines) + "\n\n"
