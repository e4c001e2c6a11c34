"""The repository: every database read and write of the service, one short transaction each.

Takes a ``sessionmaker``; safe to share between threads (each call opens its own session). The
same code runs on SQLite and PostgreSQL. State changes are compare-and-set updates
(``UPDATE ... WHERE state = <what we read>``), so two processes racing on one run cannot both win;
claiming a queued run also locks the candidate row with ``FOR UPDATE SKIP LOCKED`` on PostgreSQL.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
from collections.abc import Iterable, Mapping
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import ColumnElement, func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from service.engine.records import EventRecord, PointRecord, Progress, TraceRecord
from service.engine.states import TERMINAL, InvalidTransition, RunState, check_transition
from service.store import tokens as tok
from service.store.errors import (
    DuplicatePoint,
    InvalidActionRequest,
    NotFound,
    TokenNameTaken,
)
from service.store.rows import (
    AuditRow,
    BenchRow,
    EventRow,
    Page,
    PointRow,
    RunRow,
    SequenceRow,
    TokenRow,
    TraceInfo,
    TraceRow,
)
from service.store.tables import (
    ACTIONS,
    ApiTokenTable,
    AuditTable,
    BenchTable,
    EventTable,
    PointTable,
    RunTable,
    SequenceTable,
    TraceTable,
    utcnow,
)

log = logging.getLogger(__name__)

#: a trace longer than this is decimated (every k-th row, the last row kept) before storing
MAX_TRACE_ROWS = 2000
#: ``verify_token`` refreshes ``last_used_at`` at most this often (a write per request would
#: serialise readers on SQLite)
TOKEN_TOUCH_INTERVAL = timedelta(seconds=60)
#: what each operator request asks the run to become
ACTION_TARGET: dict[str, RunState] = {
    "pause": RunState.PAUSED,
    "abort": RunState.ABORTED,
    "stop": RunState.COMPLETED,
}
#: a later request replaces an earlier one only if it is at least as strong
ACTION_PRECEDENCE: dict[str, int] = {"pause": 0, "stop": 1, "abort": 2}
_CAS_RETRIES = 20


# --- JSON values --------------------------------------------------------------------------


def json_safe(value: Any) -> Any:
    """``value`` as plain JSON: NaN/Infinity become null, dataclasses and tuples become dicts/lists.

    NaN is not JSON and PostgreSQL refuses it, so no JSON column ever holds one.
    """
    if isinstance(value, float | int) and not isinstance(value, bool):
        if isinstance(value, float) and not math.isfinite(value):
            return None
        return value
    if value is None or isinstance(value, str | bool):
        return value
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: json_safe(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, list | tuple | set | frozenset):
        return [json_safe(v) for v in value]
    if hasattr(value, "model_dump"):  # pydantic models
        return json_safe(value.model_dump(mode="json"))
    if hasattr(value, "tolist"):  # numpy scalars and arrays
        return json_safe(value.tolist())
    if isinstance(value, datetime):
        return value.isoformat()
    return str(value)


def _finite(value: float | None) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def content_hash(body: Mapping[str, Any]) -> str:
    """SHA-256 of the canonical JSON of ``body`` (sorted keys, no whitespace)."""
    canonical = json.dumps(json_safe(body), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def decimate_columns(
    columns: Mapping[str, Iterable[float]], max_rows: int = MAX_TRACE_ROWS
) -> dict[str, list[float | None]]:
    """Every k-th row so that at most ``max_rows`` remain; the first and last rows are kept."""
    cols = {name: [_finite(v) for v in values] for name, values in columns.items()}
    n = max((len(v) for v in cols.values()), default=0)
    if n <= max_rows:
        return cols
    step = math.ceil((n - 1) / (max_rows - 1))
    keep = list(range(0, n, step))
    if keep[-1] != n - 1:
        keep.append(n - 1)
    return {name: [v[i] for i in keep if i < len(v)] for name, v in cols.items()}


# --- row conversion -------------------------------------------------------------------------


def _bench(t: BenchTable) -> BenchRow:
    return BenchRow(t.id, t.kind, t.profile, t.created_at, t.updated_at)


def _sequence(t: SequenceTable) -> SequenceRow:
    return SequenceRow(t.id, t.name, t.version, t.content_hash, t.body, t.created_at)


def _run(t: RunTable) -> RunRow:
    return RunRow(
        id=t.id,
        bench_id=t.bench_id,
        sequence_id=t.sequence_id,
        sequence_snapshot=t.sequence_snapshot,
        bench_snapshot=t.bench_snapshot,
        state=RunState(t.state),
        requested_action=t.requested_action,
        requested_by=t.requested_by,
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
    )


#: PointRow field -> points column, where the names differ
_POINT_COLUMN = {"index": "point_index"}


def _point_from_row(r: Mapping[Any, Any]) -> PointRow:
    """A point from a result row (the columns of the points table, by name)."""
    values = {f.name: r[_POINT_COLUMN.get(f.name, f.name)] for f in dataclasses.fields(PointRow)}
    values["steady"] = bool(values["steady"])
    return PointRow(**values)


def _point(t: PointTable) -> PointRow:
    return _point_from_row({col.key: getattr(t, col.key) for col in PointTable.__table__.columns})


def _trace(t: TraceTable) -> TraceRow:
    return TraceRow(t.id, t.run_id, t.name, t.point_index, t.columns, t.metrics, t.created_at)


def _trace_info(t: TraceTable) -> TraceInfo:
    n = max((len(v) for v in t.columns.values()), default=0)
    return TraceInfo(
        t.id, t.run_id, t.name, t.point_index, n, list(t.columns), t.metrics, t.created_at
    )


def _event(t: EventTable) -> EventRow:
    return EventRow(t.id, t.run_id, t.t_s, t.wall_at, t.kind, t.message, t.data)


def _audit(t: AuditTable) -> AuditRow:
    return AuditRow(t.id, t.at, t.actor_name, t.actor_role, t.action, t.run_id, t.outcome, t.detail)


def _token(t: ApiTokenTable) -> TokenRow:
    return TokenRow(t.id, t.name, t.role, t.created_at, t.last_used_at, t.revoked_at)


def _states(state: RunState | str | Iterable[RunState | str] | None) -> list[str] | None:
    if state is None:
        return None
    if isinstance(state, str):
        return [RunState(state).value]
    return [RunState(s).value for s in state]


class Repository:
    """All reads and writes of the service. Each method is one transaction and commits."""

    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self._sessions = sessions

    @property
    def sessions(self) -> sessionmaker[Session]:
        return self._sessions

    # --- benches --------------------------------------------------------------------------

    def upsert_bench(self, bench_id: str, kind: str, profile: Mapping[str, Any]) -> BenchRow:
        """Register a bench (or refresh its kind and profile snapshot); returns the row."""
        for _ in range(_CAS_RETRIES):
            try:
                with self._sessions.begin() as s:
                    row = s.get(BenchTable, bench_id)
                    if row is None:
                        row = BenchTable(id=bench_id, kind=kind, profile=json_safe(profile))
                        s.add(row)
                    else:
                        row.kind = kind
                        row.profile = json_safe(profile)
                        row.updated_at = utcnow()
                    s.flush()
                    return _bench(row)
            except IntegrityError:
                continue  # another process registered it at the same moment: update it
        raise RuntimeError(f"could not register bench {bench_id!r}")  # pragma: no cover

    def get_bench(self, bench_id: str) -> BenchRow:
        with self._sessions() as s:
            row = s.get(BenchTable, bench_id)
            if row is None:
                raise NotFound("bench", bench_id)
            return _bench(row)

    def list_benches(self) -> list[BenchRow]:
        with self._sessions() as s:
            return [_bench(r) for r in s.scalars(select(BenchTable).order_by(BenchTable.id))]

    # --- sequences ------------------------------------------------------------------------

    def put_sequence(self, name: str, body: Mapping[str, Any]) -> SequenceRow:
        """Store a sequence body; the same body (by content hash) is always the same row.

        A new body under an existing name gets the next version number.
        """
        clean = json_safe(body)
        digest = content_hash(clean)
        for _ in range(_CAS_RETRIES):
            with self._sessions() as s:
                found = s.scalars(
                    select(SequenceTable).where(SequenceTable.content_hash == digest)
                ).first()
                if found is not None:
                    return _sequence(found)
                latest = s.scalar(
                    select(func.max(SequenceTable.version)).where(SequenceTable.name == name)
                )
                row = SequenceTable(
                    name=name, version=(latest or 0) + 1, content_hash=digest, body=clean
                )
                s.add(row)
                try:
                    s.commit()
                except IntegrityError:
                    s.rollback()  # same body or same version stored concurrently: look again
                    continue
                return _sequence(row)
        raise RuntimeError(f"could not store sequence {name!r}")  # pragma: no cover

    def get_sequence(self, sequence_id: int) -> SequenceRow:
        with self._sessions() as s:
            row = s.get(SequenceTable, sequence_id)
            if row is None:
                raise NotFound("sequence", sequence_id)
            return _sequence(row)

    def list_sequences(
        self, *, name: str | None = None, offset: int = 0, limit: int = 100
    ) -> Page[SequenceRow]:
        where = [] if name is None else [SequenceTable.name == name]
        with self._sessions() as s:
            total = s.scalar(select(func.count()).select_from(SequenceTable).where(*where)) or 0
            rows = s.scalars(
                select(SequenceTable)
                .where(*where)
                .order_by(SequenceTable.id)
                .offset(offset)
                .limit(limit)
            )
            return Page([_sequence(r) for r in rows], total, offset, limit)

    # --- runs -----------------------------------------------------------------------------

    def create_run(
        self,
        *,
        bench_id: str,
        sequence_snapshot: Mapping[str, Any],
        sequence_id: int | None = None,
        bench_snapshot: Mapping[str, Any] | None = None,
        created_by: str | None = None,
        points_total: int = 0,
    ) -> RunRow:
        """A new run in state ``queued``. ``bench_snapshot`` defaults to the bench's profile."""
        with self._sessions.begin() as s:
            bench = s.get(BenchTable, bench_id)
            if bench is None:
                raise NotFound("bench", bench_id)
            if sequence_id is not None and s.get(SequenceTable, sequence_id) is None:
                raise NotFound("sequence", sequence_id)
            now = utcnow()
            row = RunTable(
                bench_id=bench_id,
                sequence_id=sequence_id,
                sequence_snapshot=json_safe(sequence_snapshot),
                bench_snapshot=json_safe(
                    bench_snapshot if bench_snapshot is not None else bench.profile
                ),
                state=RunState.QUEUED.value,
                created_by=created_by,
                created_at=now,
                queued_at=now,
                updated_at=now,
                points_done=0,
                points_total=points_total,
                bench_time_s=0.0,
            )
            s.add(row)
            s.flush()
            s.add(
                EventTable(
                    run_id=row.id,
                    t_s=None,
                    kind="state",
                    message=f"run queued on {bench_id}",
                    data={"from": None, "to": RunState.QUEUED.value, "by": created_by},
                )
            )
            return _run(row)

    def get_run(self, run_id: int) -> RunRow:
        with self._sessions() as s:
            row = s.get(RunTable, run_id)
            if row is None:
                raise NotFound("run", run_id)
            return _run(row)

    def list_runs(
        self,
        *,
        state: RunState | str | Iterable[RunState | str] | None = None,
        bench_id: str | None = None,
        offset: int = 0,
        limit: int = 50,
    ) -> Page[RunRow]:
        """Runs, newest first, filtered by state(s) and bench; ``total`` counts all matches."""
        where: list[ColumnElement[bool]] = []
        states = _states(state)
        if states is not None:
            where.append(RunTable.state.in_(states))
        if bench_id is not None:
            where.append(RunTable.bench_id == bench_id)
        with self._sessions() as s:
            total = s.scalar(select(func.count()).select_from(RunTable).where(*where)) or 0
            rows = s.scalars(
                select(RunTable)
                .where(*where)
                .order_by(RunTable.id.desc())
                .offset(offset)
                .limit(limit)
            )
            return Page([_run(r) for r in rows], total, offset, limit)

    def active_run(self, bench_id: str) -> RunRow | None:
        """The run executing on ``bench_id`` (running or paused), if any."""
        with self._sessions() as s:
            row = s.scalars(
                select(RunTable)
                .where(
                    RunTable.bench_id == bench_id,
                    RunTable.state.in_([RunState.RUNNING.value, RunState.PAUSED.value]),
                )
                .order_by(RunTable.id)
                .limit(1)
            ).first()
            return _run(row) if row is not None else None

    def claim_next_run(self, bench_id: str) -> RunRow | None:
        """Atomically take the oldest queued run of ``bench_id`` and make it ``running``.

        Two workers (threads or processes) calling this at once never get the same run. Returns
        None if nothing is queued for the bench.
        """
        for _ in range(_CAS_RETRIES):
            with self._sessions.begin() as s:
                candidate = s.scalars(
                    select(RunTable.id)
                    .where(
                        RunTable.bench_id == bench_id,
                        RunTable.state == RunState.QUEUED.value,
                    )
                    .order_by(RunTable.queued_at, RunTable.id)
                    .limit(1)
                    .with_for_update(skip_locked=True)  # PostgreSQL; SQLite relies on the CAS
                ).first()
                if candidate is None:
                    return None
                if self._cas_state(s, candidate, RunState.QUEUED, RunState.RUNNING, None):
                    return _run(s.get_one(RunTable, candidate, populate_existing=True))
        return None  # pragma: no cover (lost the race _CAS_RETRIES times in a row)

    def transition_run(
        self,
        run_id: int,
        to: RunState | str,
        *,
        reason: str | None = None,
        expected: RunState | str | None = None,
        record_event: bool = True,
        t_s: float | None = None,
    ) -> RunRow:
        """Move a run to state ``to`` if the table in ``service.engine.states`` allows it.

        Raises ``InvalidTransition`` (API: 409) if not, ``NotFound`` if the run does not exist.
        ``expected``: also refuse (InvalidTransition) unless the run is in that state now.
        ``reason`` is stored on the run if given. ``record_event`` adds a ``state`` event
        (turn it off where the engine's own state event is stored through the sink).
        """
        target = RunState(to)
        for _ in range(_CAS_RETRIES):
            with self._sessions.begin() as s:
                row = s.get(RunTable, run_id)
                if row is None:
                    raise NotFound("run", run_id)
                current = RunState(row.state)
                if expected is not None and current != RunState(expected):
                    raise _refusal(
                        current,
                        target,
                        f"run {run_id} is {current.value}, not {RunState(expected).value}; "
                        f"not moved to {target.value}",
                    )
                check_transition(current, target)
                if self._cas_state(s, run_id, current, target, reason, record_event, t_s):
                    return _run(s.get_one(RunTable, run_id, populate_existing=True))
        raise RuntimeError(f"run {run_id}: state kept changing")  # pragma: no cover

    def _cas_state(
        self,
        s: Session,
        run_id: int,
        current: RunState,
        target: RunState,
        reason: str | None,
        record_event: bool = True,
        t_s: float | None = None,
    ) -> bool:
        now = utcnow()
        values: dict[str, Any] = {"state": target.value, "updated_at": now}
        if reason is not None or target == RunState.QUEUED:
            values["reason"] = reason
        if target == RunState.RUNNING and current == RunState.QUEUED:
            values["started_at"] = func.coalesce(RunTable.started_at, now)
            values["requested_action"] = None
            values["requested_by"] = None
        if target == RunState.QUEUED:  # resumed after interruption: back in the queue
            values["queued_at"] = now
            values["ended_at"] = None
            values["requested_action"] = None
            values["requested_by"] = None
        if target in TERMINAL:
            values["ended_at"] = now
            values["requested_action"] = None
        if target == RunState.INTERRUPTED:
            values["requested_action"] = None
        result = s.execute(
            update(RunTable)
            .where(RunTable.id == run_id, RunTable.state == current.value)
            .values(**values)
            .execution_options(synchronize_session=False)
        )
        if result.rowcount != 1:  # type: ignore[attr-defined]
            s.rollback()
            return False
        if record_event:
            message = f"{current.value} -> {target.value}"
            if reason:
                message += f": {reason}"
            s.add(
                EventTable(
                    run_id=run_id,
                    t_s=t_s,
                    kind="state",
                    message=message,
                    data={"from": current.value, "to": target.value, "reason": reason},
                )
            )
        return True

    def request_action(
        self, run_id: int, action: str, *, requested_by: str | None = None
    ) -> RunRow:
        """Record an operator request (pause/abort/stop) for the worker executing the run.

        Refused with ``InvalidTransition`` (409) if the run's state does not allow the state the
        action leads to (pause of a finished run, for example). A run nobody executes (queued or
        interrupted) is aborted here and now. A weaker request never replaces a stronger one
        (abort > stop > pause).
        """
        if action not in ACTIONS:
            raise InvalidActionRequest(f"action {action!r} is not one of {', '.join(ACTIONS)}")
        target = ACTION_TARGET[action]
        for _ in range(_CAS_RETRIES):
            with self._sessions.begin() as s:
                row = s.get(RunTable, run_id)
                if row is None:
                    raise NotFound("run", run_id)
                current = RunState(row.state)
                if not (action == "pause" and current == RunState.PAUSED):  # pause is idempotent
                    check_transition(current, target)
                if current in (RunState.QUEUED, RunState.INTERRUPTED):
                    reason = f"aborted by {requested_by or 'operator'} before it ran"
                    if current == RunState.INTERRUPTED:
                        reason = f"aborted by {requested_by or 'operator'} after interruption"
                    if self._cas_state(s, run_id, current, target, reason):
                        return _run(s.get_one(RunTable, run_id, populate_existing=True))
                    continue
                pending = row.requested_action
                if pending is not None and ACTION_PRECEDENCE[pending] > ACTION_PRECEDENCE[action]:
                    return _run(row)
                result = s.execute(
                    update(RunTable)
                    .where(RunTable.id == run_id, RunTable.state == current.value)
                    .values(requested_action=action, requested_by=requested_by, updated_at=utcnow())
                    .execution_options(synchronize_session=False)
                )
                if result.rowcount != 1:  # type: ignore[attr-defined]
                    s.rollback()
                    continue
                return _run(s.get_one(RunTable, run_id, populate_existing=True))
        raise RuntimeError(f"run {run_id}: state kept changing")  # pragma: no cover

    def resume_run(self, run_id: int, *, requested_by: str | None = None) -> RunRow:
        """Resume: a paused run (or one with a pending pause) loses its pause request;
        an interrupted run goes back to ``queued`` and continues at its first point without a
        committed result. Anything else: ``InvalidTransition``.
        """
        for _ in range(_CAS_RETRIES):
            with self._sessions.begin() as s:
                row = s.get(RunTable, run_id)
                if row is None:
                    raise NotFound("run", run_id)
                current = RunState(row.state)
                if current == RunState.INTERRUPTED:
                    reason = f"resumed by {requested_by or 'operator'}"
                    if self._cas_state(s, run_id, current, RunState.QUEUED, None):
                        s.add(
                            EventTable(
                                run_id=run_id,
                                t_s=None,
                                kind="info",
                                message=reason,
                                data={"by": requested_by},
                            )
                        )
                        return _run(s.get_one(RunTable, run_id, populate_existing=True))
                    continue
                if current == RunState.PAUSED or (
                    current == RunState.RUNNING and row.requested_action == "pause"
                ):
                    result = s.execute(
                        update(RunTable)
                        .where(
                            RunTable.id == run_id,
                            RunTable.state == current.value,
                            RunTable.requested_action.is_(None)
                            | (RunTable.requested_action == "pause"),
                        )
                        .values(
                            requested_action=None, requested_by=requested_by, updated_at=utcnow()
                        )
                        .execution_options(synchronize_session=False)
                    )
                    if result.rowcount != 1:  # type: ignore[attr-defined]
                        s.rollback()
                        fresh = self.get_run(run_id)
                        if fresh.requested_action in ("abort", "stop"):
                            return fresh  # a stronger request is pending: nothing to resume
                        continue
                    return _run(s.get_one(RunTable, run_id, populate_existing=True))
                raise _refusal(
                    current,
                    RunState.RUNNING,
                    f"run {run_id} is {current.value}; only a paused or interrupted run can be "
                    "resumed",
                )
        raise RuntimeError(f"run {run_id}: state kept changing")  # pragma: no cover

    def requested_action(self, run_id: int) -> str | None:
        """The pending operator request for the run ("pause", "abort", "stop") or None."""
        with self._sessions() as s:
            row = s.execute(
                select(RunTable.requested_action, RunTable.id).where(RunTable.id == run_id)
            ).first()
            if row is None:
                raise NotFound("run", run_id)
            return row[0]

    def clear_requested_action(self, run_id: int, action: str | None = None) -> None:
        """Forget the pending request (only if it is still ``action``, when given)."""
        with self._sessions.begin() as s:
            stmt = update(RunTable).where(RunTable.id == run_id)
            if action is not None:
                stmt = stmt.where(RunTable.requested_action == action)
            s.execute(
                stmt.values(requested_action=None).execution_options(synchronize_session=False)
            )

    def update_progress(self, run_id: int, progress: Progress) -> None:
        with self._sessions.begin() as s:
            s.execute(
                update(RunTable)
                .where(RunTable.id == run_id)
                .values(
                    points_done=progress.points_done,
                    points_total=progress.points_total,
                    bench_time_s=_finite(progress.bench_time_s) or 0.0,
                    eta_bench_s=_finite(progress.eta_bench_s),
                    current_label=progress.current_label,
                    updated_at=utcnow(),
                )
                .execution_options(synchronize_session=False)
            )

    def mark_interrupted(self, reason: str, *, bench_id: str | None = None) -> list[RunRow]:
        """At start-up: every ``running`` or ``paused`` run (of ``bench_id``, or all) becomes
        ``interrupted`` with ``reason``. Returns the runs changed."""
        where: list[ColumnElement[bool]] = [
            RunTable.state.in_([RunState.RUNNING.value, RunState.PAUSED.value])
        ]
        if bench_id is not None:
            where.append(RunTable.bench_id == bench_id)
        with self._sessions() as s:
            candidates = [
                (r.id, RunState(r.state), r.requested_action)
                for r in s.scalars(select(RunTable).where(*where).order_by(RunTable.id))
            ]
        changed: list[RunRow] = []
        for run_id, state, pending in candidates:
            why = reason if pending is None else f"{reason} (pending operator request: {pending})"
            with self._sessions.begin() as s:
                if self._cas_state(s, run_id, state, RunState.INTERRUPTED, why):
                    changed.append(_run(s.get_one(RunTable, run_id, populate_existing=True)))
                    log.warning("run %d was %s: now interrupted (%s)", run_id, state.value, why)
        return changed

    # --- results --------------------------------------------------------------------------

    def add_point(self, run_id: int, record: PointRecord) -> PointRow:
        """Commit one measured point now. Raises ``DuplicatePoint`` if the run already has a
        result for ``record.index`` (the stored one is kept)."""
        row = PointTable(
            run_id=run_id,
            point_index=record.index,
            kind=record.kind,
            label=record.label,
            speed_target_rpm=_finite(record.speed_target_rpm),
            torque_target_nm=_finite(record.torque_target_nm),
            quadrant=record.quadrant,
            stats=json_safe(record.stats),
            p_mech_w=_finite(record.p_mech_w),
            p_elec_w=_finite(record.p_elec_w),
            efficiency=_finite(record.efficiency),
            steady=bool(record.steady),
            settle_s=_finite(record.settle_s),
            measure_s=_finite(record.measure_s),
            t_start_s=_finite(record.t_start_s),
            t_end_s=_finite(record.t_end_s),
            evidence=json_safe(record.evidence),
        )
        with self._sessions() as s:
            s.add(row)
            try:
                s.commit()
            except IntegrityError as exc:
                s.rollback()
                if s.get(RunTable, run_id) is None:
                    raise NotFound("run", run_id) from exc
                raise DuplicatePoint(run_id, record.index) from exc
            return _point(row)

    def committed_point_indices(self, run_id: int) -> frozenset[int]:
        """Indices of the points of the run that have a committed result (resume skips them)."""
        with self._sessions() as s:
            return frozenset(
                s.scalars(select(PointTable.point_index).where(PointTable.run_id == run_id))
            )

    def list_points(
        self, run_id: int, *, after_id: int | None = None, limit: int | None = None
    ) -> list[PointRow]:
        """Points of the run in the order they were committed; ``after_id`` for streaming.

        Reads plain rows (no ORM objects): this is the query clients poll."""
        table = PointTable.__table__
        stmt = select(table).where(table.c.run_id == run_id)
        if after_id is not None:
            stmt = stmt.where(table.c.id > after_id)
        stmt = stmt.order_by(table.c.id)
        if limit is not None:
            stmt = stmt.limit(limit)
        with self._sessions() as s:
            return [_point_from_row(r) for r in s.execute(stmt).mappings()]

    def add_trace(self, run_id: int, record: TraceRecord) -> TraceInfo:
        """Store a trace, decimated to at most ``MAX_TRACE_ROWS`` rows."""
        with self._sessions.begin() as s:
            row = TraceTable(
                run_id=run_id,
                name=record.name,
                point_index=record.point_index,
                columns=decimate_columns(record.columns),
                metrics=json_safe(record.metrics),
            )
            s.add(row)
            s.flush()
            return _trace_info(row)

    def list_traces(self, run_id: int) -> list[TraceInfo]:
        with self._sessions() as s:
            return [
                _trace_info(r)
                for r in s.scalars(
                    select(TraceTable).where(TraceTable.run_id == run_id).order_by(TraceTable.id)
                )
            ]

    def get_trace(self, run_id: int, name: str) -> TraceRow:
        """The trace called ``name`` of the run (the latest, if one was stored twice)."""
        with self._sessions() as s:
            row = s.scalars(
                select(TraceTable)
                .where(TraceTable.run_id == run_id, TraceTable.name == name)
                .order_by(TraceTable.id.desc())
                .limit(1)
            ).first()
            if row is None:
                raise NotFound("trace", f"{run_id}/{name}")
            return _trace(row)

    def add_event(self, run_id: int, record: EventRecord) -> EventRow:
        with self._sessions.begin() as s:
            row = EventTable(
                run_id=run_id,
                t_s=_finite(record.t_s),
                kind=record.kind,
                message=record.message,
                data=json_safe(record.data),
            )
            s.add(row)
            s.flush()
            return _event(row)

    def list_events(
        self,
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
        with self._sessions() as s:
            return [_event(r) for r in s.scalars(stmt)]

    # --- audit ----------------------------------------------------------------------------

    def audit(
        self,
        action: str,
        outcome: str,
        *,
        actor_name: str | None = None,
        actor_role: str | None = None,
        run_id: int | None = None,
        detail: str | None = None,
    ) -> AuditRow:
        """Append to the audit log (``outcome``: "allowed" or "refused")."""
        if outcome not in ("allowed", "refused"):
            raise ValueError(f"audit outcome {outcome!r} is not 'allowed' or 'refused'")
        with self._sessions.begin() as s:
            row = AuditTable(
                actor_name=actor_name,
                actor_role=actor_role,
                action=action,
                run_id=run_id,
                outcome=outcome,
                detail=detail,
            )
            s.add(row)
            s.flush()
            return _audit(row)

    def list_audit(
        self, *, run_id: int | None = None, offset: int = 0, limit: int = 100
    ) -> Page[AuditRow]:
        where = [] if run_id is None else [AuditTable.run_id == run_id]
        with self._sessions() as s:
            total = s.scalar(select(func.count()).select_from(AuditTable).where(*where)) or 0
            rows = s.scalars(
                select(AuditTable).where(*where).order_by(AuditTable.id).offset(offset).limit(limit)
            )
            return Page([_audit(r) for r in rows], total, offset, limit)

    # --- API tokens -----------------------------------------------------------------------

    def create_token(self, role: str, name: str | None = None) -> tuple[str, TokenRow]:
        """A new token: returns (secret, row). The secret is not stored and cannot be shown
        again; only its SHA-256 is."""
        tok.check_role(role)
        name = name or tok.default_name(role)
        secret = tok.new_secret()
        with self._sessions() as s:
            if s.scalars(select(ApiTokenTable.id).where(ApiTokenTable.name == name)).first():
                raise TokenNameTaken(name)
            row = ApiTokenTable(name=name, role=role, token_hash=tok.hash_secret(secret))
            s.add(row)
            try:
                s.commit()
            except IntegrityError as exc:
                s.rollback()
                raise TokenNameTaken(name) from exc
            return secret, _token(row)

    def verify_token(self, secret: str) -> TokenRow | None:
        """The active token whose hash matches ``secret``, or None (unknown or revoked)."""
        digest = tok.hash_secret(secret)
        with self._sessions() as s:
            row = s.scalars(
                select(ApiTokenTable).where(
                    ApiTokenTable.token_hash == digest, ApiTokenTable.revoked_at.is_(None)
                )
            ).first()
            if row is None:
                return None
            now = utcnow()
            if row.last_used_at is None or now - row.last_used_at > TOKEN_TOUCH_INTERVAL:
                row.last_used_at = now
                s.commit()
            return _token(row)

    def list_tokens(self) -> list[TokenRow]:
        with self._sessions() as s:
            return [_token(r) for r in s.scalars(select(ApiTokenTable).order_by(ApiTokenTable.id))]

    def revoke_token(self, name: str) -> TokenRow:
        with self._sessions.begin() as s:
            row = s.scalars(select(ApiTokenTable).where(ApiTokenTable.name == name)).first()
            if row is None:
                raise NotFound("token", name)
            if row.revoked_at is None:
                row.revoked_at = utcnow()
            s.flush()
            return _token(row)

    def count_tokens(self, *, role: str | None = None, active_only: bool = True) -> int:
        where: list[ColumnElement[bool]] = []
        if role is not None:
            where.append(ApiTokenTable.role == role)
        if active_only:
            where.append(ApiTokenTable.revoked_at.is_(None))
        with self._sessions() as s:
            return s.scalar(select(func.count()).select_from(ApiTokenTable).where(*where)) or 0


def _refusal(current: RunState, wanted: RunState, message: str) -> InvalidTransition:
    """An ``InvalidTransition`` (API: 409) with a message fitted to the request."""
    exc = InvalidTransition(current, wanted)
    exc.args = (message,)
    return exc
