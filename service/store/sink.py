"""``DbSink``: the engine's ``Sink`` over the database, for one run. It stores; it changes no
state (state changes are the run lifecycle's, ``service.runs.operations``).

Every point is committed in its own transaction the moment the engine reports it, so a crash
loses at most the point being measured. Traces, events and progress are committed as they come.
"""

from __future__ import annotations

from service.engine.records import EventRecord, PointRecord, Progress, TraceRecord
from service.store.repository import Repository


class DbSink:
    """Implements ``service.engine.records.Sink`` for run ``run_id``."""

    def __init__(self, repository: Repository, run_id: int) -> None:
        self.repository = repository
        self.run_id = run_id

    def point(self, record: PointRecord) -> None:
        # raises DuplicatePoint if the index already has a result: the runner must skip it
        self.repository.add_point(self.run_id, record)

    def trace(self, record: TraceRecord) -> None:
        self.repository.add_trace(self.run_id, record)

    def event(self, record: EventRecord) -> None:
        self.repository.add_event(self.run_id, record)

    def progress(self, progress: Progress) -> None:
        self.repository.update_progress(self.run_id, progress)
