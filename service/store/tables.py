"""SQLAlchemy 2.0 tables (typed declarative). The API's pydantic schemas are separate.

The Alembic migrations in ``migrations/versions/`` must describe exactly these tables;
``tests/integration/test_store.py`` compares them on SQLite and PostgreSQL.

Conventions: times are UTC wall-clock (``*_at``) and bench time in seconds (``*_s``); floats are
double precision; JSON columns never hold NaN or Infinity (the repository stores null instead).
"""

from __future__ import annotations

from datetime import UTC, date, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    CheckConstraint,
    Date,
    DateTime,
    Dialect,
    Double,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
    false,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

from service.bench.sensors import SENSOR_CHANNELS
from service.runs.actions import ACTIONS as _ACTIONS
from service.runs.states import RunState

ROLES: tuple[str, ...] = ("viewer", "operator", "admin", "engineer")
ACTIONS: tuple[str, ...] = tuple(_ACTIONS)
OUTCOMES: tuple[str, ...] = ("allowed", "refused")
#: a sequence version's review: submitted (awaiting an engineer), approved (frozen), rejected
APPROVAL_STATES: tuple[str, ...] = ("submitted", "approved", "rejected")
STATES: tuple[str, ...] = tuple(s.value for s in RunState)

NAMING = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def _in(column: str, values: tuple[str, ...]) -> str:
    return f"{column} IN ({', '.join(repr(v) for v in values)})"


def utcnow() -> datetime:
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator[datetime]):
    """A timezone-aware UTC datetime on both backends (SQLite keeps no offset; we add it back)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError(f"naive datetime {value!r}: store times as aware UTC datetimes")
        value = value.astimezone(UTC)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=UTC)
        return value.astimezone(UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)
    type_annotation_map = {  # noqa: RUF012 (SQLAlchemy reads this class attribute)
        float: Double(),
        datetime: UTCDateTime(),
        dict[str, Any]: JSON(),
        list[Any]: JSON(),
    }


class BenchTable(Base):
    """A bench a worker drives, with the profile (ratings, parameters) it last registered."""

    __tablename__ = "benches"

    id: Mapped[str] = mapped_column(String(64), primary_key=True)  # the bench name, e.g. sim-1
    kind: Mapped[str] = mapped_column(String(32))  # "sim" or "can"
    profile: Mapped[dict[str, Any]]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)
    #: bench stops asked for (``POST /benches/{id}/stop``) and carried out by the bench's worker:
    #: one is pending while ``stop_requests > stops_served`` (migration 0006)
    stop_requests: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    stops_served: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    stop_requested_at: Mapped[datetime | None]
    stop_requested_by: Mapped[str | None] = mapped_column(String(200))
    stop_request_reason: Mapped[str | None] = mapped_column(Text)
    #: the bench's policy: a run may start only with a sequence version an engineer approved
    #: (``service.store.approvals``; migration 0009)
    approval_required: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false())


class BenchLeaseTable(Base):
    """Who owns a bench now: the live holder of its lease, its heartbeat and what it sees.

    The lease itself is not this row: it is a PostgreSQL session advisory lock, or an OS file
    lock beside a SQLite file (``service.worker.lease``), which dies with its holder. This row
    says who took it (host, pid, since), when it last beat, and what the bench is doing, for
    ``/benches`` and for the message a refused process prints. ``token`` is unique per
    acquisition; ``released_at`` is set by a holder that let go cleanly.
    """

    __tablename__ = "bench_leases"

    bench_id: Mapped[str] = mapped_column(ForeignKey("benches.id"), primary_key=True)
    token: Mapped[str] = mapped_column(String(32))
    holder_host: Mapped[str] = mapped_column(String(255))
    holder_pid: Mapped[int] = mapped_column(Integer)
    since: Mapped[datetime] = mapped_column(default=utcnow)
    heartbeat_at: Mapped[datetime] = mapped_column(default=utcnow)
    released_at: Mapped[datetime | None]
    state: Mapped[str] = mapped_column(String(16))  # idle, running, paused, stopped, faulted
    run_id: Mapped[int | None] = mapped_column(Integer)
    last_sample: Mapped[dict[str, Any] | None]
    last_sample_t_s: Mapped[float | None]
    #: the last safe stop of the bench: when, and the sample after it (the bench at rest)
    stopped_at: Mapped[datetime | None]
    stop_reason: Mapped[str | None] = mapped_column(Text)
    #: the sample read after that stop (``last_sample`` moves on with the heartbeat)
    stop_sample: Mapped[dict[str, Any] | None]
    stop_sample_t_s: Mapped[float | None]


class SequenceTable(Base):
    """A sequence body, content-hashed: the same body is always the same row."""

    __tablename__ = "sequences"
    __table_args__ = (UniqueConstraint("name", "version"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    version: Mapped[int] = mapped_column(Integer)  # 1, 2, ... per name, in order of first storage
    content_hash: Mapped[str] = mapped_column(String(64), unique=True)  # sha256 of canonical JSON
    body: Mapped[dict[str, Any]]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class SequenceApprovalTable(Base):
    """The review of one sequence version (``service.store.approvals``; migration 0009).

    ``content_hash`` is the hash of the body that was submitted: once ``approved`` the row is
    frozen (never changed again), and a run starts on a bench that requires approval only with a
    body whose hash is this one. A changed body is another sequence version, unreviewed.
    """

    __tablename__ = "sequence_approvals"
    __table_args__ = (CheckConstraint(_in("state", APPROVAL_STATES), name="state"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    sequence_id: Mapped[int] = mapped_column(ForeignKey("sequences.id"), unique=True)
    content_hash: Mapped[str] = mapped_column(String(64))
    state: Mapped[str] = mapped_column(String(16))
    submitted_by: Mapped[str | None] = mapped_column(String(200))
    submitted_at: Mapped[datetime] = mapped_column(default=utcnow)
    submit_note: Mapped[str | None] = mapped_column(Text)
    reviewed_by: Mapped[str | None] = mapped_column(String(200))
    reviewed_role: Mapped[str | None] = mapped_column(String(16))
    reviewed_at: Mapped[datetime | None]
    review_note: Mapped[str | None] = mapped_column(Text)


class RunReleaseTable(Base):
    """A run's released report: who approved it, when, and the SHA-256 of the run's canonical
    JSON record at that moment (``service.store.releases``; migration 0009). One per run; once
    it exists the run's results and record cannot change."""

    __tablename__ = "run_releases"

    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id"), primary_key=True)
    approver: Mapped[str] = mapped_column(String(200))
    role: Mapped[str] = mapped_column(String(16))
    released_at: Mapped[datetime] = mapped_column(default=utcnow)
    record_sha256: Mapped[str] = mapped_column(String(64))
    note: Mapped[str | None] = mapped_column(Text)


class RunTable(Base):
    __tablename__ = "runs"
    __table_args__ = (
        CheckConstraint(_in("state", STATES), name="state"),
        CheckConstraint(
            f"requested_action IS NULL OR {_in('requested_action', ACTIONS)}",
            name="requested_action",
        ),
        Index(None, "bench_id", "state", "queued_at"),
        Index(None, "state"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    bench_id: Mapped[str] = mapped_column(ForeignKey("benches.id"))
    sequence_id: Mapped[int | None] = mapped_column(ForeignKey("sequences.id"))
    sequence_name: Mapped[str | None] = mapped_column(String(200))
    # the documents a run keeps, loaded only when asked for (a plan is ~1 kB per point; the API
    # lists and polls runs without them): repository.get_run_documents
    sequence_snapshot: Mapped[dict[str, Any]] = mapped_column(deferred=True)  # as submitted
    plan: Mapped[dict[str, Any] | None] = mapped_column(deferred=True)  # what the worker executes
    bench_snapshot: Mapped[dict[str, Any]] = mapped_column(deferred=True)
    state: Mapped[str] = mapped_column(String(16))
    requested_action: Mapped[str | None] = mapped_column(String(16))
    requested_by: Mapped[str | None] = mapped_column(String(200))
    request_reason: Mapped[str | None] = mapped_column(Text)  # the operator's words, if any
    created_by: Mapped[str | None] = mapped_column(String(200))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    queued_at: Mapped[datetime] = mapped_column(default=utcnow)  # re-set when a run is resumed
    started_at: Mapped[datetime | None]
    ended_at: Mapped[datetime | None]
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)
    reason: Mapped[str | None] = mapped_column(Text)
    points_done: Mapped[int] = mapped_column(Integer, default=0)
    points_total: Mapped[int] = mapped_column(Integer, default=0)
    bench_time_s: Mapped[float] = mapped_column(default=0.0)
    current_label: Mapped[str | None] = mapped_column(String(200))
    eta_bench_s: Mapped[float | None]
    #: a thermal hold's progress (``Progress.thermal``), null outside one (migration 0006)
    progress_thermal: Mapped[dict[str, Any] | None]


class PointTable(Base):
    """One measured operating point, committed when it is measured.

    ``record`` is the point as ``service.engine.records.PointRecord.to_json()`` gives it: the one
    definition of a point, so a new measured quantity needs no new column (nor a migration).
    ``point_index`` is a column of its own: a point is stored once per run (resume skips it).
    """

    __tablename__ = "points"
    __table_args__ = (UniqueConstraint("run_id", "point_index"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    point_index: Mapped[int] = mapped_column(Integer)
    record: Mapped[dict[str, Any]]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class TraceTable(Base):
    """A named curve (step response, thermal hold), decimated; the first column is time."""

    __tablename__ = "traces"
    __table_args__ = (Index(None, "run_id", "name"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(200))
    point_index: Mapped[int | None] = mapped_column(Integer)
    columns: Mapped[dict[str, Any]]  # column name (with unit) -> list of values
    metrics: Mapped[dict[str, Any]]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class EventTable(Base):
    __tablename__ = "events"
    __table_args__ = (Index(None, "run_id", "id"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    t_s: Mapped[float | None]  # bench time; null for events raised outside the engine
    wall_at: Mapped[datetime] = mapped_column(default=utcnow)
    kind: Mapped[str] = mapped_column(String(32))
    message: Mapped[str] = mapped_column(Text)
    data: Mapped[dict[str, Any]]


class AuditTable(Base):
    """Who did (or tried to do) what, to what, when, in which request: one row per attempt.

    ``run_id`` has no foreign key: refusals may name no run. ``target`` names what the action
    was on (``run 3``, ``token alice``, ``bench sim-1``); ``request_id`` is the request's
    ``X-Request-ID`` (``cli:...`` for the command line). Append-only: on PostgreSQL a trigger
    refuses UPDATE, DELETE and TRUNCATE (migration 0005), on SQLite UPDATE and DELETE.
    """

    __tablename__ = "audit"
    __table_args__ = (
        CheckConstraint(_in("outcome", OUTCOMES), name="outcome"),
        Index(None, "run_id"),
        Index(None, "request_id"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    at: Mapped[datetime] = mapped_column(default=utcnow)
    actor_name: Mapped[str | None] = mapped_column(String(200))
    actor_role: Mapped[str | None] = mapped_column(String(16))
    action: Mapped[str] = mapped_column(String(64))
    target: Mapped[str | None] = mapped_column(String(300))
    run_id: Mapped[int | None] = mapped_column(Integer)
    outcome: Mapped[str] = mapped_column(String(16))
    detail: Mapped[str | None] = mapped_column(Text)
    request_id: Mapped[str | None] = mapped_column(String(128))


class ApiTokenTable(Base):
    """A bearer token: only the SHA-256 of the secret is stored, never the secret. It works
    until it is revoked or, if it has one, until ``expires_at``."""

    __tablename__ = "api_tokens"
    __table_args__ = (CheckConstraint(_in("role", ROLES), name="role"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    role: Mapped[str] = mapped_column(String(16))
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    last_used_at: Mapped[datetime | None]
    revoked_at: Mapped[datetime | None]
    expires_at: Mapped[datetime | None]  # None: never (the default)


class SensorTable(Base):
    """A sensor of one channel of a bench with its calibration certificate (migration 0008):
    ``service.store.sensors``. A newer registration for the channel retires this one
    (``retired_at``); retired rows stay, for the runs that used them."""

    __tablename__ = "sensors"
    __table_args__ = (
        CheckConstraint(_in("channel", SENSOR_CHANNELS), name="channel"),
        CheckConstraint("due_on > calibrated_on", name="due_after_calibration"),
        Index(None, "bench_id", "channel"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    bench_id: Mapped[str] = mapped_column(ForeignKey("benches.id"))
    channel: Mapped[str] = mapped_column(String(32))
    model: Mapped[str] = mapped_column(String(200), default="")
    serial: Mapped[str] = mapped_column(String(200))
    certificate: Mapped[str] = mapped_column(String(300))  # the certificate's reference
    calibrated_on: Mapped[date] = mapped_column(Date)
    due_on: Mapped[date] = mapped_column(Date)
    #: the error bounds the certificate states (``service.bench.sensors.SensorSpec``)
    terms: Mapped[dict[str, Any]]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    created_by: Mapped[str | None] = mapped_column(String(200))
    retired_at: Mapped[datetime | None]


class CalibrationTable(Base):
    """A bench calibration: one ``identify`` result (``PointRecord.identified``), versioned per
    bench (1, 2, ... in order of identification), with the run and point that produced it.
    ``applied_at``/``applied_by``: when an operator last applied it to the decoupler; the bench's
    worker sets the estimates of the most recently applied calibration before every run
    (migration 0007)."""

    __tablename__ = "calibrations"
    __table_args__ = (UniqueConstraint("bench_id", "version"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    bench_id: Mapped[str] = mapped_column(ForeignKey("benches.id"))
    version: Mapped[int] = mapped_column(Integer)
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="SET NULL"))
    point_index: Mapped[int | None] = mapped_column(Integer)
    identified: Mapped[dict[str, Any]]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    applied_at: Mapped[datetime | None]
    applied_by: Mapped[str | None] = mapped_column(String(200))
