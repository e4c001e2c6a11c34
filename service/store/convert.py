"""Table rows -> the plain frozen values of ``service.store.rows`` (detached from any session)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from sqlalchemy import Row

from service.engine.records import PointRecord
from service.runs.states import RunState
from service.store.rows import (
    AuditRow,
    BenchRow,
    EventRow,
    RunRow,
    SequenceRow,
    StoredPoint,
    TokenRow,
    TraceInfo,
    TraceRow,
)
from service.store.tables import (
    ApiTokenTable,
    AuditTable,
    BenchTable,
    EventTable,
    RunTable,
    SequenceTable,
    TraceTable,
)


def bench_row(t: BenchTable) -> BenchRow:
    return BenchRow(t.id, t.kind, t.profile, t.created_at, t.updated_at)


def sequence_row(t: SequenceTable) -> SequenceRow:
    return SequenceRow(t.id, t.name, t.version, t.content_hash, t.body, t.created_at)


def run_row(t: RunTable | Row[Any]) -> RunRow:
    """From the ORM object or a row of ``run_store.RUN_COLUMNS`` (same names)."""
    return RunRow(
        id=t.id,
        bench_id=t.bench_id,
        sequence_id=t.sequence_id,
        sequence_name=t.sequence_name,
        state=RunState(t.state),
        requested_action=t.requested_action,
        requested_by=t.requested_by,
        request_reason=t.request_reason,
        created_by=t.created_by,
        created_at=t.created_at,
        queued_at=t.queued_at,
        started_at=t.started_at,
        ended_at=t.ended_at,
        updated_at=t.updated_at,
        reason=t.reason,
        points_done=t.points_done,
        points_total=t.points_total,
        bench_time_s=t.bench_time_s,
        current_label=t.current_label,
        eta_bench_s=t.eta_bench_s,
        progress_thermal=t.progress_thermal,
    )


def stored_point(r: Mapping[Any, Any]) -> StoredPoint:
    """A point from a row of the points table (a mapping of its columns)."""
    return StoredPoint(r["id"], r["run_id"], r["created_at"], PointRecord.from_json(r["record"]))


def trace_row(t: TraceTable) -> TraceRow:
    return TraceRow(t.id, t.run_id, t.name, t.point_index, t.columns, t.metrics, t.created_at)


def trace_info(t: TraceTable) -> TraceInfo:
    n = max((len(v) for v in t.columns.values()), default=0)
    return TraceInfo(
        t.id, t.run_id, t.name, t.point_index, n, list(t.columns), t.metrics, t.created_at
    )


def event_row(t: EventTable) -> EventRow:
    return EventRow(t.id, t.run_id, t.t_s, t.wall_at, t.kind, t.message, t.data)


def audit_row(t: AuditTable) -> AuditRow:
    return AuditRow(t.id, t.at, t.actor_name, t.actor_role, t.action, t.run_id, t.outcome, t.detail)


def token_row(t: ApiTokenTable) -> TokenRow:
    return TokenRow(t.id, t.name, t.role, t.created_at, t.last_used_at, t.revoked_at)
