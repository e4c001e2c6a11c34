"""Serialized points per run, for clients that poll ``GET /runs/{id}/points``.

Points are append-only (a committed point is never changed or removed), so a cached run only
reads the rows committed after the last one it has (``list_points(after_id=...)``) and keeps
each point's JSON, ready to join. An entry is re-read when this process's worker announces a new
point for the run (``on_message``, from the broker) and, for points committed by a worker in
another process, when it is older than ``max_age_s``; until then it is served without a
database read and without leaving the event loop (``fresh_json``). A few dozen runs are kept,
least recently used first out.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

from service.api.schemas import point_public
from service.live import Message
from service.store import Repository


@dataclass
class _Entry:
    lock: threading.Lock = field(default_factory=threading.Lock)
    last_id: int | None = None
    fragments: list[bytes] = field(default_factory=list)
    body: bytes = b"[]"
    read_at: float = -1e300  # clock time of the last database read
    stale: bool = True


class PointsCache:
    def __init__(
        self,
        repo: Repository,
        *,
        max_runs: int = 32,
        max_age_s: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._repo = repo
        self._max_runs = max_runs
        self._max_age_s = max_age_s
        self._clock = clock
        self._lock = threading.Lock()
        self._entries: OrderedDict[int, _Entry] = OrderedDict()

    def _entry(self, run_id: int) -> _Entry:
        with self._lock:
            entry = self._entries.get(run_id)
            if entry is None:
                entry = self._entries[run_id] = _Entry()
                while len(self._entries) > self._max_runs:
                    self._entries.popitem(last=False)
            else:
                self._entries.move_to_end(run_id)
            return entry

    def on_message(self, message: Message) -> None:
        """Broker listener: a new point (or the end of the run) makes the entry stale."""
        if message.type in ("point", "state"):
            with self._lock:
                entry = self._entries.get(message.run_id)
            if entry is not None:
                entry.stale = True

    def fresh_json(self, run_id: int) -> bytes | None:
        """The cached JSON of the run's points if it needs no database read, else None (then
        ``points_json``). Never blocks: the event loop may call it. An entry exists only for a
        run that was found (and runs are never deleted)."""
        with self._lock:
            entry = self._entries.get(run_id)
        if entry is None or entry.stale or self._clock() - entry.read_at >= self._max_age_s:
            return None
        return entry.body

    def points_json(self, run_id: int) -> bytes:
        """The JSON array of the run's points in commit order (``list[PointPublic]``)."""
        entry = self._entry(run_id)
        if not entry.stale and self._clock() - entry.read_at < self._max_age_s:
            return entry.body
        with entry.lock:
            if not entry.stale and self._clock() - entry.read_at < self._max_age_s:
                return entry.body  # another request refreshed it while we waited
            entry.stale = False  # cleared before reading: a point announced meanwhile re-marks
            entry.read_at = self._clock()
            new = self._repo.list_points(run_id, after_id=entry.last_id)
            if new:
                entry.fragments.extend(point_public(p).model_dump_json().encode() for p in new)
                entry.last_id = new[-1].id
                entry.body = b"[" + b",".join(entry.fragments) + b"]"
            return entry.body
