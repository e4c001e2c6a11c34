"""What a run produced: points, traces and events, on a session the caller holds."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any, cast

from sqlalchemy import Table, insert, select
from sqlalchemy.orm import Session

from service.engine.records import EventRecord, PointRecord, TraceRecord
from service.jsonsafe import finite_or_none, json_safe
from service.store import calibrations
from service.store.convert import event_row, stored_point, trace_info, trace_row
from service.store.errors import DuplicatePoint, NotFound
from service.store.released import refuse_if_released
from service.store.rows import EventRow, StoredPoint, TraceInfo, TraceRow
from service.store.tables import EventTable, PointTable, RunTable, TraceTable

#: a trace longer than this is decimated (every k-th row, the last row kept) before storing
MAX_TRACE_ROWS = 2000


def decimate_columns(
    columns: Mapping[str, Iterable[float]], max_rows: int = MAX_TRACE_ROWS
) -> dict[str, list[float | None]]:
    """Every k-th row so that at most ``max_rows`` remain; the first and last rows are kept."""
    cols = {name: [finite_or_none(v) for v in values] for name, values in columns.items()}
    n = max((len(v) for v in cols.values()), default=0)
    if n <= max_rows:
        return cols
    step = math.ceil((n - 1) / (max_rows - 1))
    keep = list(range(0, n, step))
    if keep[-1] != n - 1:
        keep.append(n - 1)
    return {name: [v[i] for i in keep if i < len(v)] for name, v in cols.items()}


def add_point(s: Session, run_id: int, record: PointRecord) -> StoredPoint:
    """Store one point. A point index stored already (or an unknown run) raises
    ``IntegrityError`` at the flush and fails the caller's transaction; ``explain_point_refusal``
    says which. ``RunReleased`` if the run's report was released."""
    refuse_if_released(s, run_id, f"storing point {record.index}")
    row = PointTable(run_id=run_id, point_index=record.index, record=record.to_json())
    s.add(row)
    s.flush()
    if record.identified is not None:  # an identify point is a bench calibration too
        calibrations.add_for_run(s, run_id, record.index, record.identified)
    return StoredPoint(row.id, run_id, row.created_at, record)


#: the tables themselves, for Core statements that bypass the ORM
_EVENTS = cast(Table, EventTable.__table__)
_POINTS = cast(Table, PointTable.__table__)


def add_point_records(
    s: Session, run_id: int, record: PointRecord | None, events: Iterable[EventRecord] = ()
) -> None:
    """Store a point (if any) and events with Core inserts that return nothing: one statement
    for the events, one for the point (no ORM object, no ``RETURNING``; on PostgreSQL each row
    the ORM inserts is a round trip of its own). Refusals as ``add_point``; an identify point
    is a bench calibration too, as there."""
    if record is not None:
        refuse_if_released(s, run_id, f"storing point {record.index}")
    elif events:
        refuse_if_released(s, run_id, "storing events")
    rows = [
        {
            "run_id": run_id,
            "t_s": finite_or_none(e.t_s),
            "kind": e.kind,
            "message": e.message,
            "data": json_safe(dict(e.data or {})),
        }
        for e in events
    ]
    if rows:
        s.execute(insert(_EVENTS), rows)
    if record is not None:
        s.execute(
            insert(_POINTS),
            {"run_id": run_id, "point_index": record.index, "record": record.to_json()},
        )
        if record.identified is not None:
            calibrations.add_for_run(s, run_id, record.index, record.identified)


def explain_point_refusal(s: Session, run_id: int, index: int) -> Exception | None:
    """Why ``add_point`` was refused: ``DuplicatePoint`` (the index has a result), ``NotFound``
    (no such run), or ``None`` (neither: the original error stands)."""
    if index in committed_point_indices(s, run_id):
        return DuplicatePoint(run_id, index)
    if s.get(RunTable, run_id) is None:
        return NotFound("run", run_id)
    return None


def committed_point_indices(s: Session, run_id: int) -> frozenset[int]:
    """Indices of the points of the run that have a committed result (resume skips them)."""
    return frozenset(s.scalars(select(PointTable.point_index).where(PointTable.run_id == run_id)))


def list_points(
    s: Session, run_id: int, *, after_id: int | None = None, limit: int | None = None
) -> list[StoredPoint]:
    """Points of the run in the order they were committed; ``after_id`` for streaming. Reads
    plain rows (no ORM objects): this is the query clients poll."""
    table = PointTable.__table__
    stmt = select(table).where(table.c.run_id == run_id)
    if after_id is not None:
        stmt = stmt.where(table.c.id > after_id)
    stmt = stmt.order_by(table.c.id)
    if limit is not None:
        stmt = stmt.limit(limit)
    return [stored_point(r) for r in s.execute(stmt).mappings()]


def add_trace(s: Session, run_id: int, record: TraceRecord) -> TraceInfo:
    """Store a trace, decimated to at most ``MAX_TRACE_ROWS`` rows (``RunReleased`` if the
    run's report was released)."""
    refuse_if_released(s, run_id, f"storing trace {record.name!r}")
    row = TraceTable(
        run_id=run_id,
        name=record.name,
        point_index=record.point_index,
        columns=decimate_columns(record.columns),
        metrics=json_safe(record.metrics),
    )
    s.add(row)
    s.flush()
    return trace_info(row)


def list_traces(s: Session, run_id: int) -> list[TraceInfo]:
    stmt = select(TraceTable).where(TraceTable.run_id == run_id).order_by(TraceTable.id)
    return [trace_info(r) for r in s.scalars(stmt)]


def get_trace(s: Session, run_id: int, name: str) -> TraceRow:
    """The trace called ``name`` of the run (the latest, if one was stored twice)."""
    row = s.scalars(
        select(TraceTable)
        .where(TraceTable.run_id == run_id, TraceTable.name == name)
        .order_by(TraceTable.id.desc())
        .limit(1)
    ).first()
    if row is None:
        raise NotFound("trace", f"{run_id}/{name}")
    return trace_row(row)


def add_event(
    s: Session,
    run_id: int,
    kind: str,
    message: str,
    data: Mapping[str, Any] | None = None,
    *,
    t_s: float | None = None,
) -> EventRow:
    """Store an event (``RunReleased`` if the run's report was released)."""
    refuse_if_released(s, run_id, f"adding a {kind} event")
    row = EventTable(
        run_id=run_id,
        t_s=finite_or_none(t_s),
        kind=kind,
        message=message,
        data=json_safe(dict(data or {})),
    )
    s.add(row)
    s.flush()
    return event_row(row)


def add_event_record(s: Session, run_id: int, record: EventRecord) -> EventRow:
    return add_event(s, run_id, record.kind, record.message, record.data, t_s=record.t_s)


def list_events(
    s: Session,
    run_id: int,
    *,
    after_id: int | None = None,
    kinds: Iterable[str] | None = None,
    limit: int | None = None,
) -> list[EventRow]:
    """Events of the run in order; ``after_id`` to fetch only newer ones (streaming)."""
    stmt = select(EventTable).where(EventTable.run_id == run_id)
    if after_id is not None:
        stmt = stmt.where(EventTable.id > after_id)
    if kinds is not None:
        stmt = stmt.where(EventTable.kind.in_(list(kinds)))
    stmt = stmt.order_by(EventTable.id)
    if limit is not None:
        stmt = stmt.limit(limit)
    return [event_row(r) for r in s.scalars(stmt)]
