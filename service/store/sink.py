"""``DbSink``: the engine's ``Sink`` over the database, for one run. It stores; it changes no
state (state changes are the run lifecycle's, ``service.runs.operations``).

Every point is committed the moment the engine reports it, so a crash loses at most the point
being measured. Without ``hold`` every trace, event and progress update is committed as it
comes, each in a transaction of its own. With ``hold=True`` they are held and committed with
the next point, in its transaction (the point, the events and traces that came before it, and
the latest progress: one transaction per point instead of four), or by ``flush()``. A crash
then loses what is held together with the point it belongs to, never a part of a point: the
store holds a point's steady event and progress if and only if it holds the point, and a
resumed run measures the point again, with its events.
"""

from __future__ import annotations

from service.engine.records import EventRecord, PointRecord, Progress, TraceRecord
from service.store.repository import Repository


class DbSink:
    """Implements ``service.engine.records.Sink`` for run ``run_id``."""

    def __init__(self, repository: Repository, run_id: int, *, hold: bool = False) -> None:
        self.repository = repository
        self.run_id = run_id
        self.hold = hold
        self._events: list[EventRecord] = []
        self._traces: list[TraceRecord] = []
        self._progress: Progress | None = None

    @property
    def held(self) -> int:
        """How many records wait for the next point or ``flush()`` (progress counts once)."""
        return len(self._events) + len(self._traces) + (self._progress is not None)

    def point(self, record: PointRecord) -> None:
        # raises DuplicatePoint if the index already has a result (the runner must skip it);
        # what was held stays held then: the point's transaction wrote nothing
        self._write(record)

    def trace(self, record: TraceRecord) -> None:
        self._traces.append(record)
        if not self.hold:
            self._write(None)

    def event(self, record: EventRecord) -> None:
        self._events.append(record)
        if not self.hold:
            self._write(None)

    def progress(self, progress: Progress) -> None:
        self._progress = progress  # only the latest is stored: each replaces the one before
        if not self.hold:
            self._write(None)

    def flush(self) -> None:
        """Commit what is held (nothing to do when nothing is)."""
        if self.held:
            self._write(None)

    def _write(self, point: PointRecord | None) -> None:
        self.repository.add_records(
            self.run_id,
            events=self._events,
            traces=self._traces,
            point=point,
            progress=self._progress,
        )
        # cleared only once committed: a write the database did not take is retried whole
        self._events, self._traces, self._progress = [], [], None
