"""``GET /runs/{id}/stream``: server-sent events of one run, and their text/event-stream framing.

A stream first sends what is stored (state, progress, points, events), then what happens until
the run ends: this process's worker wakes it through the broker (``service.live``); a worker in
another process is followed by reading the database every ``STREAM_POLL_S``.
"""

from __future__ import annotations

import asyncio
import json
import threading
from collections.abc import AsyncIterator, Mapping
from typing import Any

from fastapi import Request

from service.api.schemas import EventPublic, point_public
from service.jsonsafe import json_safe
from service.live import Broker
from service.runs.states import TERMINAL
from service.store import Repository
from service.store.rows import RunRow

#: how often an open stream re-reads the run from the database (the worker is in another
#: process: the database is how its points reach the stream)
STREAM_POLL_S = 0.5
STREAM_KEEPALIVE_S = 15.0


def format_sse(type_: str, data: Mapping[str, Any], event_id: str | None = None) -> str:
    """One server-sent event: ``event:``, optional ``id:``, one ``data:`` line of JSON."""
    lines = [f"event: {type_}"]
    if event_id is not None:
        lines.append(f"id: {event_id}")
    lines.append(
        "data: " + json.dumps(json_safe(data), allow_nan=False, default=str, separators=(",", ":"))
    )
    return "\n".join(lines) + "\n\n"


async def run_stream(
    repo: Repository,
    broker: Broker,
    run: RunRow,
    request: Request,
    stop: threading.Event | None = None,
) -> AsyncIterator[str]:
    """The events of ``GET /runs/{id}/stream`` until the run ends (or the client leaves)."""
    run_id = run.id
    sub = broker.subscribe(run_id)
    # what is stored already, then what happens; each point and each event is sent once.
    # Points and events are read from the database, so a worker in another process is
    # followed too (at the poll rate); this process's worker wakes the stream at once.
    last = {"point": 0, "event": 0}
    sent_points: set[int] = set()

    async def stored(kind: str) -> AsyncIterator[str]:
        if kind == "point":
            for p in await asyncio.to_thread(repo.list_points, run_id, after_id=last["point"]):
                last["point"] = p.id
                if p.index not in sent_points:
                    sent_points.add(p.index)
                    yield format_sse("point", point_public(p).model_dump(mode="json"))
        else:
            for e in await asyncio.to_thread(repo.list_events, run_id, after_id=last["event"]):
                last["event"] = e.id
                yield format_sse("event", EventPublic.model_validate(e).model_dump(mode="json"))

    sent_state: tuple[str, str | None] | None = None

    def state_change(row: RunRow) -> str | None:
        """The state message for ``row``, unless the client has it already."""
        nonlocal sent_state
        key = (row.state.value, row.reason)
        if key == sent_state:
            return None
        sent_state = key
        return format_sse("state", run_message(row))

    try:
        current = run
        progress = _progress(current)
        yield state_change(current) or ""
        yield format_sse("progress", progress)
        for kind in ("point", "event"):
            async for chunk in stored(kind):
                yield chunk
        idle_s = 0.0
        while current.state not in TERMINAL:
            if await request.is_disconnected() or (stop is not None and stop.is_set()):
                return
            try:
                msg = await asyncio.wait_for(sub.queue.get(), STREAM_POLL_S)
            except TimeoutError:
                idle_s += STREAM_POLL_S
                current = await asyncio.to_thread(repo.get_run, run_id)
                for kind in ("point", "event"):
                    async for chunk in stored(kind):
                        idle_s = 0.0
                        yield chunk
                if _progress(current) != progress:
                    progress = _progress(current)
                    idle_s = 0.0
                    yield format_sse("progress", progress)
                changed = state_change(current)
                if changed:
                    idle_s = 0.0
                    yield changed
                if idle_s >= STREAM_KEEPALIVE_S:
                    idle_s = 0.0
                    yield ": keep-alive\n\n"
                continue
            idle_s = 0.0
            if msg.type in ("point", "event"):
                async for chunk in stored(msg.type):
                    yield chunk
            elif msg.type == "progress":
                progress = dict(msg.data)
                yield format_sse("progress", progress)
            elif msg.type == "state":
                current = await asyncio.to_thread(repo.get_run, run_id)
                async for chunk in stored("point"):  # everything before the change first
                    yield chunk
                changed = state_change(current)
                if changed:
                    yield changed
            else:
                yield format_sse(msg.type, msg.data)
    finally:
        broker.unsubscribe(sub)


def run_message(row: RunRow) -> dict[str, Any]:
    """The ``state`` message of a stream."""
    return {
        "id": row.id,
        "state": row.state.value,
        "reason": row.reason,
        "points_done": row.points_done,
        "points_total": row.points_total,
        "bench_time_s": row.bench_time_s,
    }


def _progress(row: RunRow) -> dict[str, Any]:
    return {
        "points_done": row.points_done,
        "points_total": row.points_total,
        "bench_time_s": row.bench_time_s,
        "eta_bench_s": row.eta_bench_s,
        "current_label": row.current_label,
        "thermal": row.progress_thermal,
    }
