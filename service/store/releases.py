"""Released reports: an engineer approves a run's report, and the run is frozen from then on.

A release records who approved it, in which role, when, and the SHA-256 of the run's *canonical
record* (``run_record``: the run row's fields, its sequence as submitted, its plan, its bench
snapshot, every point, trace and event, as canonical JSON: sorted keys, no whitespace). After it,
every write to the run's results or record is refused, by ``service.store.released`` with a
message naming the release and by database triggers (migration 0009) for any other path; the
release itself is append-only. ``verify_release`` recomputes the hash: a report renderer can say
that what it shows is what was released.

``release_of(session, run_id)`` is the mapping a report renderer takes (``release=``): run id,
approver, role, time (ISO 8601, UTC), record SHA-256 and the approver's note; None before it.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.jsonsafe import json_safe
from service.runs.states import TERMINAL
from service.store import audit
from service.store.approvals import Who
from service.store.catalog import content_hash
from service.store.errors import NotFound, ReviewRefused
from service.store.tables import EventTable, PointTable, RunReleaseTable, RunTable, TraceTable

#: the run row's fields in its canonical record (what the report shows of the run itself)
RECORD_FIELDS = (
    "id",
    "bench_id",
    "sequence_id",
    "sequence_name",
    "state",
    "created_by",
    "created_at",
    "queued_at",
    "started_at",
    "ended_at",
    "reason",
    "points_done",
    "points_total",
    "bench_time_s",
    "sequence_snapshot",
    "plan",
    "bench_snapshot",
)


def run_record(s: Session, run_id: int) -> dict[str, Any]:
    """The run's canonical record: its row (``RECORD_FIELDS``), its points in index order, its
    traces and events in the order they were stored. ``NotFound`` if no such run."""
    run = s.get(RunTable, run_id)
    if run is None:
        raise NotFound("run", run_id)
    points = s.scalars(
        select(PointTable.record)
        .where(PointTable.run_id == run_id)
        .order_by(PointTable.point_index)
    )
    traces = s.scalars(
        select(TraceTable).where(TraceTable.run_id == run_id).order_by(TraceTable.id)
    )
    events = s.scalars(
        select(EventTable).where(EventTable.run_id == run_id).order_by(EventTable.id)
    )
    record: dict[str, Any] = json_safe(
        {
            "run": {name: getattr(run, name) for name in RECORD_FIELDS},
            "points": list(points),
            "traces": [
                {
                    "name": t.name,
                    "point_index": t.point_index,
                    "columns": t.columns,
                    "metrics": t.metrics,
                }
                for t in traces
            ],
            "events": [
                {
                    "t_s": e.t_s,
                    "wall_at": e.wall_at,
                    "kind": e.kind,
                    "message": e.message,
                    "data": e.data,
                }
                for e in events
            ],
        }
    )
    return record


def record_sha256(s: Session, run_id: int) -> str:
    """SHA-256 of the canonical JSON of ``run_record`` (``catalog.content_hash``)."""
    return content_hash(run_record(s, run_id))


def _mapping(row: RunReleaseTable) -> dict[str, Any]:
    return {
        "run_id": row.run_id,
        "approver": row.approver,
        "role": row.role,
        "released_at": row.released_at.isoformat(),
        "record_sha256": row.record_sha256,
        "note": row.note,
    }


def release_of(s: Session, run_id: int) -> dict[str, Any] | None:
    """The run's release as a plain mapping (run_id, approver, role, released_at, record_sha256,
    note), or None if its report has not been released."""
    row = s.get(RunReleaseTable, run_id)
    return _mapping(row) if row is not None else None


def release(s: Session, run_id: int, who: Who, note: str | None = None) -> dict[str, Any]:
    """Release the run's report: it must have ended and not have been released. Records the
    hash of its canonical record and the audit row; from then on the run cannot change."""
    run = s.get(RunTable, run_id)
    if run is None:
        raise NotFound("run", run_id)
    before = s.get(RunReleaseTable, run_id)
    if before is not None:
        raise ReviewRefused(
            f"run {run_id} was released already, by {before.approver} at "
            f"{before.released_at:%Y-%m-%d %H:%M:%S} UTC (record sha256 "
            f"{before.record_sha256[:12]}): a released report cannot change"
        )
    if run.state not in {state.value for state in TERMINAL}:
        raise ReviewRefused(
            f"cannot release the report of run {run_id}: it is {run.state} (only a run that has "
            "ended, completed, failed or aborted, has a report to release)"
        )
    digest = record_sha256(s, run_id)
    row = RunReleaseTable(
        run_id=run_id,
        approver=who.name or "unknown",
        role=who.role or "unknown",
        record_sha256=digest,
        note=note,
    )
    s.add(row)
    s.flush()
    audit.add_audit(
        s,
        "release_report",
        "allowed",
        actor_name=who.name,
        actor_role=who.role,
        run_id=run_id,
        detail=f"report of run {run_id} ({run.state}) released, record sha256 {digest}",
        request_id=who.request_id,
    )
    return _mapping(row)


def verify_release(s: Session, run_id: int) -> tuple[str, str] | None:
    """(the hash released, the hash of the record now) or None if not released: equal unless
    the record was changed behind the store's back."""
    row = s.get(RunReleaseTable, run_id)
    if row is None:
        return None
    return row.record_sha256, record_sha256(s, run_id)
