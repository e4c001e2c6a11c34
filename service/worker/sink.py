"""``RunSink``: the runner's sink for one run. The database first (``DbSink``: it stores, it
changes no state), then a notification on the live broker so an open stream of this process
reads the new rows at once (streams follow other processes' workers from the database)."""

from __future__ import annotations

from service.engine.records import EventRecord, PointRecord, Progress, TraceRecord
from service.jsonsafe import json_safe
from service.live import Broker
from service.store import DbSink, Repository


class RunSink:
    def __init__(self, repo: Repository, broker: Broker, run_id: int) -> None:
        self._db = DbSink(repo, run_id)
        self._broker = broker
        self._run_id = run_id

    def point(self, record: PointRecord) -> None:
        self._db.point(record)
        self._broker.publish(self._run_id, "point", {"index": record.index})

    def trace(self, record: TraceRecord) -> None:
        self._db.trace(record)
        self._broker.publish(
            self._run_id,
            "trace",
            {
                "name": record.name,
                "point_index": record.point_index,
                "metrics": json_safe(record.metrics),
            },
        )

    def event(self, record: EventRecord) -> None:
        self._db.event(record)
        self._broker.publish(self._run_id, "event", {"kind": record.kind})

    def progress(self, progress: Progress) -> None:
        self._db.progress(progress)
        self._broker.publish(self._run_id, "progress", json_safe(progress))
