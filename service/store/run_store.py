"""The runs table, on a session the caller holds.

State changes are compare-and-set updates (``UPDATE ... WHERE id = :id AND state = <what was
read>``): two processes racing on one run cannot both win. What a transition writes is decided by
``service.runs.transitions`` (pure); this module only writes it.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import fields
from typing import Any

from sqlalchemy import ColumnElement, Connection, bindparam, func, select, update
from sqlalchemy.orm import Session

from service.engine.records import Progress
from service.jsonsafe import finite_or_none, json_safe
from service.runs.states import EXECUTING, RunState
from service.store.convert import run_row
from service.store.errors import NotFound
from service.store.released import refuse_if_released
from service.store.rows import Page, RunDocuments, RunRow
from service.store.tables import BenchTable, RunTable, SequenceTable, utcnow


def _states(state: RunState | str | Iterable[RunState | str] | None) -> list[str] | None:
    if state is None:
        return None
    if isinstance(state, str):
        return [RunState(state).value]
    return [RunState(s).value for s in state]


def insert_run(
    s: Session,
    *,
    bench_id: str,
    sequence_snapshot: Mapping[str, Any],
    plan: Mapping[str, Any] | None,
    sequence_id: int | None,
    bench_snapshot: Mapping[str, Any] | None,
    created_by: str | None,
    points_total: int,
) -> RunRow:
    """A new run in state ``queued`` (``bench_snapshot`` defaults to the bench's profile)."""
    bench = s.get(BenchTable, bench_id)
    if bench is None:
        raise NotFound("bench", bench_id)
    if sequence_id is not None and s.get(SequenceTable, sequence_id) is None:
        raise NotFound("sequence", sequence_id)
    now = utcnow()
    name = sequence_snapshot.get("name")
    row = RunTable(
        bench_id=bench_id,
        sequence_id=sequence_id,
        sequence_name=str(name)[:200] if name is not None else None,
        sequence_snapshot=json_safe(sequence_snapshot),
        plan=json_safe(plan) if plan is not None else None,
        bench_snapshot=json_safe(bench_snapshot if bench_snapshot is not None else bench.profile),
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
    return run_row(row)


#: the columns a ``RunRow`` is made of: a run is read with one Core select of these (no ORM
#: object, no identity map), never with its deferred documents
RUN_COLUMNS = tuple(RunTable.__table__.c[f.name] for f in fields(RunRow))


#: built once: building a select of 21 columns costs more than running it
_GET_RUN = select(*RUN_COLUMNS).where(RunTable.id == bindparam("run_id"))


def get_run(s: Session | Connection, run_id: int) -> RunRow:
    row = s.execute(_GET_RUN, {"run_id": run_id}).first()
    if row is None:
        raise NotFound("run", run_id)
    return run_row(row)


def get_documents(s: Session, run_id: int) -> RunDocuments:
    row = s.execute(
        select(RunTable.sequence_snapshot, RunTable.plan, RunTable.bench_snapshot).where(
            RunTable.id == run_id
        )
    ).first()
    if row is None:
        raise NotFound("run", run_id)
    return RunDocuments(row[0], row[1], row[2])


def pending_request(s: Session, run_id: int) -> tuple[str | None, str | None, str | None]:
    """(requested_action, requested_by, request_reason) of the run: what the worker polls."""
    row = s.execute(
        select(RunTable.requested_action, RunTable.requested_by, RunTable.request_reason).where(
            RunTable.id == run_id
        )
    ).first()
    if row is None:
        raise NotFound("run", run_id)
    return row[0], row[1], row[2]


def list_runs(
    s: Session | Connection,
    *,
    state: RunState | str | Iterable[RunState | str] | None = None,
    bench_id: str | None = None,
    offset: int = 0,
    limit: int = 50,
) -> Page[RunRow]:
    """Runs, newest first, filtered by state(s) and bench; ``total`` counts all matches.

    The count is run only when the page cannot tell it: a page shorter than ``limit`` that
    holds at least one run (or starts at 0) ends the matches, so ``total`` is ``offset`` plus
    its length; a full page, or an empty one past the start, counts."""
    where: list[ColumnElement[bool]] = []
    states = _states(state)
    if states is not None:
        where.append(RunTable.state.in_(states))
    if bench_id is not None:
        where.append(RunTable.bench_id == bench_id)
    rows = s.execute(
        select(*RUN_COLUMNS).where(*where).order_by(RunTable.id.desc()).offset(offset).limit(limit)
    )
    items = [run_row(r) for r in rows]
    if len(items) < limit and (items or offset == 0):
        total = offset + len(items)
    else:
        total = s.scalar(select(func.count()).select_from(RunTable).where(*where)) or 0
    return Page(items, total, offset, limit)


def executing_runs(s: Session, bench_id: str | None = None) -> list[RunRow]:
    """Runs left ``running`` or ``paused`` (of ``bench_id``, or all), oldest first."""
    where: list[ColumnElement[bool]] = [RunTable.state.in_([st.value for st in EXECUTING])]
    if bench_id is not None:
        where.append(RunTable.bench_id == bench_id)
    return [run_row(r) for r in s.execute(select(*RUN_COLUMNS).where(*where).order_by(RunTable.id))]


def next_queued_id(s: Session, bench_id: str) -> int | None:
    """The oldest queued run of the bench, its row locked on PostgreSQL (``SKIP LOCKED``: two
    workers never wait for each other); SQLite relies on the compare-and-set."""
    return s.scalars(
        select(RunTable.id)
        .where(RunTable.bench_id == bench_id, RunTable.state == RunState.QUEUED.value)
        .order_by(RunTable.queued_at, RunTable.id)
        .limit(1)
        .with_for_update(skip_locked=True)
    ).first()


_ANY: Any = object()


def compare_and_set(
    s: Session,
    run_id: int,
    expected: RunState,
    values: Mapping[str, Any],
    *,
    expected_request: str | None = _ANY,
) -> bool:
    """Write ``values`` if the run is still in state ``expected`` (and, when given, still has
    the pending request ``expected_request``); False if it is not. ``RunReleased`` if the run's
    report was released."""
    refuse_if_released(s, run_id, f"changing the run ({', '.join(sorted(values))})")
    where = [RunTable.id == run_id, RunTable.state == expected.value]
    if expected_request is not _ANY:
        where.append(
            RunTable.requested_action.is_(None)
            if expected_request is None
            else RunTable.requested_action == expected_request
        )
    result = s.execute(
        update(RunTable).where(*where).values(**values).execution_options(synchronize_session=False)
    )
    return bool(result.rowcount == 1)  # type: ignore[attr-defined]


def lock_bench(s: Session, bench_id: str) -> None:
    """Take the bench row's write lock for the rest of the transaction (an UPDATE: a row lock on
    PostgreSQL, the database's write lock on SQLite), so that use cases that check the bench's
    queue and then add to it are serialised. ``NotFound`` if there is no such bench."""
    result = s.execute(
        update(BenchTable)
        .where(BenchTable.id == bench_id)
        .values(updated_at=BenchTable.updated_at)
        .execution_options(synchronize_session=False)
    )
    if result.rowcount != 1:  # type: ignore[attr-defined]
        raise NotFound("bench", bench_id)


def requested_action(s: Session, run_id: int) -> str | None:
    row = s.execute(
        select(RunTable.requested_action, RunTable.id).where(RunTable.id == run_id)
    ).first()
    if row is None:
        raise NotFound("run", run_id)
    return row[0]


def update_progress(s: Session, run_id: int, progress: Progress) -> None:
    refuse_if_released(s, run_id, "changing the run's progress")
    s.execute(
        update(RunTable)
        .where(RunTable.id == run_id)
        .values(
            points_done=progress.points_done,
            points_total=progress.points_total,
            bench_time_s=finite_or_none(progress.bench_time_s) or 0.0,
            eta_bench_s=finite_or_none(progress.eta_bench_s),
            current_label=progress.current_label,
            progress_thermal=json_safe(progress.thermal) if progress.thermal else None,
            updated_at=utcnow(),
        )
        .execution_options(synchronize_session=False)
    )
