"""``RunSink``: the runner's sink for one run. It stores (``DbSink``) and changes no state.

A write the database does not take (it restarted, the connection was cut, a SQLite writer held
the file past its busy timeout) is retried, reconnecting, for ``retry_s``; past that the sink
raises ``RecordingLost`` and the runner brings the bench to a safe stop: the run ends
``interrupted``, resumable at its first point without a result once the database is back. While
a write is retried the runner waits for it: the bench holds its last commands (a steady point),
its own supervision (CAN: receive timeouts, drive faults) still runs.

In a process that serves the API too (tests), a ``Broker`` hears of each record so an open stream
reads it at once; across processes streams follow the database.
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
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self._db = DbSink(repo, run_id)
        self._broker = broker
        self._run_id = run_id
        self._retry_s = retry_s
        self._clock = clock
        self._sleep = sleep

    def point(self, record: PointRecord) -> None:
        self._store(f"point {record.index}", lambda: self._db.point(record))
        self._publish("point", {"index": record.index})

    def trace(self, record: TraceRecord) -> None:
        self._store(f"trace {record.name!r}", lambda: self._db.trace(record))
        message = {"name": record.name, "point_index": record.point_index}
        self._publish("trace", {**message, "metrics": json_safe(record.metrics)})

    def event(self, record: EventRecord) -> None:
        self._store(f"{record.kind} event", lambda: self._db.event(record))
        self._publish("event", {"kind": record.kind})

    def progress(self, progress: Progress) -> None:
        self._store("progress", lambda: self._db.progress(progress))
        self._publish("progress", json_safe(progress))

    def _store(self, what: str, write: Callable[[], T]) -> T:
        deadline = self._clock() + self._retry_s
        delay_s = 0.05
        while True:
            try:
                return write()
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

    def _publish(self, kind: str, data: dict[str, object]) -> None:
        if self._broker is not None:
            self._broker.publish(self._run_id, kind, data)
