"""Bodies that can refuse nothing: an abort's and a bench stop's. The body is read for at most
``BODY_WAIT_S`` and parsed by a function that cannot fail; whatever it holds, the action is
recorded. A usable text ``reason`` is kept, anything else ignored.
"""

from __future__ import annotations

import asyncio
import json

from fastapi import Request

#: how long an abort or a bench stop waits for its body (for the reason)
BODY_WAIT_S = 1.0


def reason_in(raw: bytes) -> str | None:
    """The reason in a body, if there is a usable one; never an error, whatever the body (not
    UTF-8, not JSON, nested too deep to parse, a reason with a NUL in it)."""
    reason: object = None
    try:
        body = json.loads(raw) if raw.strip() else None
        reason = body.get("reason") if isinstance(body, dict) else None
    except Exception:  # ValueError, RecursionError, MemoryError...: there is no reason, then
        reason = None
    if isinstance(reason, str):
        # text the database can store: a NUL or a lone surrogate becomes U+FFFD
        text = "".join(
            "\ufffd" if c == "\x00" or "\ud800" <= c <= "\udfff" else c for c in reason[:2000]
        ).strip()[:500]
        if text:
            return text
    return None


async def body_or_nothing(request: Request) -> bytes:
    """The body if it arrives within ``BODY_WAIT_S``; else (a slow or vanished client) nothing:
    the action is recorded without a reason rather than late."""
    try:
        return await asyncio.wait_for(request.body(), timeout=BODY_WAIT_S)
    except Exception:  # TimeoutError, the client went away mid-body...
        return b""
