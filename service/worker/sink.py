"""``RunSink``: the runner's sink for one run. It stores (``DbSink``) and changes no state.

A write the database does not take (it restarted, the connection was cut, a SQLite writer held
the file past its busy timeout) is retried, reconnecting, for ``retry_s``; past that the sink
raises ``RecordingLost`` and the runner brings the bench to a safe stop: the run ends
``interrupted``, resumable at its first point without a result once the database is back. While
a write is retried the runner waits for it: the bench holds its last commands (a steady point),
its own supervision (CAN: receive timeouts, drive faults) still runs.

A point is committed with the events, traces and progress that came since the last write, in one
transaction (``DbSink(hold=True)``): one transaction per point on a bench faster than real time.
What comes ``HOLD_MAX_S`` of wall time or more after the last write is written at once (with what
was held), so a real bench's progress and a long hold's reports reach the database as they come;
the worker ``flush()``es what is left when the run ends.

In a process that serves the API too (tests), a ``Broker`` hears of each record when it is
stored, so an open stream reads it at once; across processes streams follow the database.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import TypeVar

from sqlalchemy.exc import DBAPIError, OperationalError

from service.engine.records import EventRecord, PointRecord, Progress, RecordingLost, TraceRecord
from service.jsonsafe import json_safe
from service.live import Broker
from service.store import DbSink, Repository
from service.store.errors import DatabaseUnavailable

log = logging.getLogger(__name__)

T = TypeVar("T")

#: how long a point, event, trace or progress write is retried before the run is stopped
STORE_RETRY_S = 2.0

#: a record that comes this long (wall time) after the last write is written at once
HOLD_MAX_S = 1.0


def _lost(exc: BaseException) -> bool:
    """The database is unreachable (retry), not refusing the write itself (a bug: raise)."""
    if isinstance(exc, DatabaseUnavailable | OperationalError):
        return True
    return isinstance(exc, DBAPIError) and bool(exc.connection_invalidated)


class RunSink:
    def __init__(
        self,
        repo: Repository,
        run_id: int,
        *,
        broker: Broker | None = None,
        retry_s: float = STORE_RETRY_S,
        hold_max_s: float = HOLD_MAX_S,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self._db = DbSink(repo, run_id, hold=True)
        self._broker = broker
        self._run_id = run_id
        self._retry_s = retry_s
        self._hold_max_s = hold_max_s
        self._clock = clock
        self._sleep = sleep
        self._last_write = clock()
        #: stream messages of the held records, published when they are stored
        self._unpublished: list[tuple[str, dict[str, object]]] = []

    def point(self, record: PointRecord) -> None:
        self._store(
            f"point {record.index}",
            lambda: self._db.point(record),
            then=("point", {"index": record.index}),
        )

    def trace(self, record: TraceRecord) -> None:
        self._db.trace(record)
        message = {"name": record.name, "point_index": record.point_index}
        self._unpublished.append(("trace", {**message, "metrics": json_safe(record.metrics)}))
        self._store_if_due(f"trace {record.name!r}")

    def event(self, record: EventRecord) -> None:
        self._db.event(record)
        self._unpublished.append(("event", {"kind": record.kind}))
        self._store_if_due(f"{record.kind} event")

    def progress(self, progress: Progress) -> None:
        self._db.progress(progress)
        self._unpublished.append(("progress", json_safe(progress)))
        self._store_if_due("progress")

    def flush(self) -> None:
        """Store what is held (the run's ending events, its last progress)."""
        if self._db.held:
            self._store("held records", self._db.flush)

    def _store_if_due(self, what: str) -> None:
        if self._clock() - self._last_write >= self._hold_max_s:
            self._store(what, self._db.flush)

    def _store(
        self, what: str, write: Callable[[], T], then: tuple[str, dict[str, object]] | None = None
    ) -> T:
        """``write``, retried while the database is away; then the stream hears of what it
        stored (the held records, and ``then``)."""
        deadline = self._clock() + self._retry_s
        delay_s = 0.05
        while True:
            try:
                result = write()
            except Exception as exc:
                if not _lost(exc):
                    raise
                if self._clock() >= deadline:
                    raise RecordingLost(
                        f"run {self._run_id}: the {what} could not be stored: the database did "
                        f"not answer for {self._retry_s:g} s ({exc})"
                    ) from exc
                log.warning("run %d: storing the %s failed, retrying: %s", self._run_id, what, exc)
                self._sleep(delay_s)
                delay_s = min(2.0 * delay_s, 0.5)
                continue
            self._last_write = self._clock()
            published, self._unpublished = self._unpublished, []
            if then is not None:
                published.append(then)
            for kind, data in published:
                self._publish(kind, data)
            return result

    def _publish(self, kind: str, data: dict[str, object]) -> None:
        if self._broker is not None:
            self._broker.publish(self._run_id, kind, data)
