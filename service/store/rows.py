"""What the repository returns: plain frozen values, detached from any session.

The API builds its pydantic schemas from these; nothing here lazily touches the database.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Generic, TypeVar

from service.engine.records import PointRecord
from service.runs.states import TERMINAL, RunState

T = TypeVar("T")


@dataclass(frozen=True, slots=True)
class Page(Generic[T]):
    items: list[T]
    total: int  # rows matching the filter, over all pages
    offset: int
    limit: int


@dataclass(frozen=True, slots=True)
class BenchRow:
    id: str
    kind: str
    profile: dict[str, Any]
    created_at: datetime
    updated_at: datetime


@dataclass(frozen=True, slots=True)
class SequenceRow:
    id: int
    name: str
    version: int
    content_hash: str
    body: dict[str, Any]
    created_at: datetime


@dataclass(frozen=True, slots=True)
class RunRow:
    id: int
    bench_id: str
    sequence_id: int | None
    sequence_name: str | None
    state: RunState
    requested_action: str | None  # "pause" | "abort" | "stop" | None
    requested_by: str | None
    request_reason: str | None
    created_by: str | None
    created_at: datetime
    queued_at: datetime
    started_at: datetime | None
    ended_at: datetime | None
    updated_at: datetime
    reason: str | None
    points_done: int
    points_total: int
    bench_time_s: float
    current_label: str | None
    eta_bench_s: float | None
    progress_thermal: dict[str, Any] | None = None

    @property
    def terminal(self) -> bool:
        return self.state in TERMINAL


@dataclass(frozen=True, slots=True)
class RunDocuments:
    """What a run keeps beside its row: the sequence document as submitted, the compiled plan it
    executes (``sequences.codec``; ``None`` for runs that ended before plans were stored) and the
    bench snapshot it ran with."""

    sequence_snapshot: dict[str, Any]
    plan: dict[str, Any] | None
    bench_snapshot: dict[str, Any]


@dataclass(frozen=True, slots=True)
class StoredPoint:
    """A committed point: its row id, run and commit time, and the point itself."""

    id: int
    run_id: int
    created_at: datetime
    record: PointRecord

    @property
    def index(self) -> int:
        return self.record.index


@dataclass(frozen=True, slots=True)
class TraceRow:
    id: int
    run_id: int
    name: str
    point_index: int | None
    columns: dict[str, list[float | None]]
    metrics: dict[str, Any]
    created_at: datetime


@dataclass(frozen=True, slots=True)
class TraceInfo:
    """A trace without its data (for listings)."""

    id: int
    run_id: int
    name: str
    point_index: int | None
    n_rows: int
    column_names: list[str]
    metrics: dict[str, Any]
    created_at: datetime


@dataclass(frozen=True, slots=True)
class EventRow:
    id: int
    run_id: int
    t_s: float | None
    wall_at: datetime
    kind: str
    message: str
    data: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class AuditRow:
    id: int
    at: datetime
    actor_name: str | None
    actor_role: str | None
    action: str
    run_id: int | None
    outcome: str  # "allowed" | "refused"
    detail: str | None


@dataclass(frozen=True, slots=True)
class TokenRow:
    id: int
    name: str
    role: str  # "viewer" | "operator" | "admin"
    created_at: datetime
    last_used_at: datetime | None
    revoked_at: datetime | None

    @property
    def active(self) -> bool:
        return self.revoked_at is None
