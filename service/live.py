"""Live run messages: the worker publishes, ``GET /runs/{id}/stream`` (SSE) subscribes.

The worker threads publish (``Broker.publish``, thread-safe, never blocks the worker); each SSE
client holds a bounded ``asyncio.Queue`` on the server's event loop. A slow client loses the
oldest progress messages first (progress is a snapshot, the next one supersedes it); points,
events and state changes are kept.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger(__name__)

#: message types a stream carries (the SSE ``event:`` field)
MESSAGE_TYPES: tuple[str, ...] = ("state", "progress", "point", "event", "trace")


@dataclass(frozen=True)
class Message:
    run_id: int
    type: str
    data: Mapping[str, Any]


@dataclass
class Subscription:
    run_id: int
    loop: asyncio.AbstractEventLoop
    queue: asyncio.Queue[Message] = field(default_factory=lambda: asyncio.Queue(maxsize=1000))

    def offer(self, message: Message) -> None:
        """Runs on the event loop: enqueue, dropping a queued progress message when full."""
        if self.queue.full():
            kept = [m for m in _drain(self.queue) if m.type != "progress"]
            for m in kept[-(self.queue.maxsize - 1) :]:
                self.queue.put_nowait(m)
        self.queue.put_nowait(message)


def _drain(queue: asyncio.Queue[Message]) -> list[Message]:
    items: list[Message] = []
    while not queue.empty():
        items.append(queue.get_nowait())
    return items


class Broker:
    """In-process publish/subscribe between the worker threads and the SSE responses."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subs: dict[int, list[Subscription]] = {}
        self._listeners: list[Callable[[Message], None]] = []

    def add_listener(self, listener: Callable[[Message], None]) -> None:
        """Call ``listener(message)`` for every message, in the publishing thread (keep it
        short and non-blocking)."""
        with self._lock:
            self._listeners.append(listener)

    def subscribe(self, run_id: int) -> Subscription:
        """Call from the event loop that will read the subscription."""
        sub = Subscription(run_id, asyncio.get_running_loop())
        with self._lock:
            self._subs.setdefault(run_id, []).append(sub)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        with self._lock:
            subs = self._subs.get(sub.run_id, [])
            if sub in subs:
                subs.remove(sub)
            if not subs:
                self._subs.pop(sub.run_id, None)

    def publish(self, run_id: int, type_: str, data: Mapping[str, Any]) -> None:
        """Thread-safe; hands the message to every subscriber's loop without waiting."""
        message = Message(run_id, type_, data)
        with self._lock:
            subs = list(self._subs.get(run_id, ()))
            listeners = list(self._listeners)
        for listener in listeners:
            try:
                listener(message)
            except Exception:
                log.exception("broker listener failed on %s for run %s", type_, run_id)
        for sub in subs:
            try:
                sub.loop.call_soon_threadsafe(sub.offer, message)
            except RuntimeError:  # the loop closed under us (server shutting down)
                log.debug("dropping message for a closed loop: run %s %s", run_id, type_)

    def subscriber_count(self, run_id: int) -> int:
        with self._lock:
            return len(self._subs.get(run_id, ()))
