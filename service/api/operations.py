"""What the routes do, one function per operation: resolve and check a sequence, start a run,
hand an operator request to the run. Routes validate the request, call one of these and map
domain errors to status codes (``service.api.errors``). Operator actions are audited here,
refusals included.
"""

from __future__ import annotations

import logging
from typing import Any

from service import sequencing
from service.api.app import Services
from service.api.auth import Principal
from service.api.errors import BenchBusy, UnknownBench
from service.api.schemas import RunCreate, SequenceCheck
from service.bench.port import Ratings
from service.engine.states import TERMINAL, InvalidTransition, RunState
from service.store.rows import RunRow

log = logging.getLogger(__name__)

#: a bench with a run in one of these states is busy (``start: "now"`` is refused)
ACTIVE = (RunState.QUEUED, RunState.RUNNING, RunState.PAUSED)


def resolve_document(services: Services, check: SequenceCheck) -> tuple[dict[str, Any], int | None]:
    """The sequence document a request names, and its stored id if it named one."""
    if check.sequence_id is not None:
        return dict(services.repo.get_sequence(check.sequence_id).body), check.sequence_id
    if check.library is not None:
        return sequencing.library_document(check.library), None
    assert check.sequence is not None  # SequenceCheck guarantees exactly one source
    return dict(check.sequence), None


def document_loc(check: SequenceCheck) -> tuple[str, ...]:
    """Where an inline document sits in the request body (for the errors' ``loc``)."""
    return ("sequence",) if check.sequence is not None else ()


def ratings_for(services: Services, bench_id: str | None) -> tuple[str, Ratings]:
    """The ratings of a bench of this process or, failing that, of a bench another process
    (sharing the database) registered with its profile."""
    if bench_id is None:
        bench_id = next(iter(services.benches))
    slot = services.benches.get(bench_id)
    if slot is not None:
        return bench_id, slot.ratings
    known = {b.id: b for b in services.repo.list_benches()}
    row = known.get(bench_id)
    ratings = row.profile.get("ratings") if row is not None else None
    if not isinstance(ratings, dict):
        raise UnknownBench(bench_id, sorted({*services.benches, *known}))
    return bench_id, Ratings.model_validate(ratings)


def audit(
    services: Services,
    who: Principal,
    action: str,
    run_id: int | None,
    outcome: str,
    detail: str | None = None,
) -> None:
    try:
        services.repo.audit(
            action,
            outcome,
            actor_name=who.name,
            actor_role=who.role.name,
            run_id=run_id,
            detail=detail,
        )
    except Exception:  # the audit must never turn an accepted abort into an error
        log.exception("audit of %s on run %s failed", action, run_id)


def start_run(services: Services, caller: Principal, body: RunCreate) -> RunRow:
    """Check the sequence against the bench, refuse ``start: "now"`` on a busy bench, store the
    sequence (content-hashed) and queue the run; the bench's worker is woken."""
    try:
        # a bench of this process, or one a worker elsewhere registered in the database
        bench_id, ratings = ratings_for(services, body.bench)
        document, sequence_id = resolve_document(services, body)
        checked = sequencing.check(document, ratings, loc=document_loc(body))
        if body.start == "now":
            busy = services.repo.list_runs(state=ACTIVE, bench_id=bench_id, limit=1)
            if busy.total:
                raise BenchBusy(bench_id, busy.items[0].id)
        if sequence_id is None:
            sequence_id = services.repo.put_sequence(checked.sequence.name, document).id
        slot = services.benches.get(bench_id)
        row = services.repo.create_run(
            bench_id=bench_id,
            sequence_snapshot=document,
            sequence_id=sequence_id,
            bench_snapshot=slot.snapshot if slot is not None else None,  # None: as registered
            created_by=caller.name,
            points_total=checked.points_total,
        )
    except Exception as exc:
        audit(services, caller, "start", None, "refused", f"bench {body.bench}: {exc}")
        raise
    audit(services, caller, "start", row.id, "allowed", f"bench {bench_id}")
    worker = services.workers.get(bench_id)
    if worker is not None:
        worker.wake()
    return row


def request_action(
    services: Services, caller: Principal, run_id: int, action: str, reason: str | None
) -> RunRow:
    """Pause, stop or abort: recorded on the run (a worker in any process reads it) and handed
    to this process's worker at once if it executes the run."""
    try:
        row = services.repo.request_action(run_id, action, requested_by=caller.name)
    except InvalidTransition as exc:
        audit(services, caller, action, run_id, "refused", str(exc))
        raise
    worker = services.workers.get(row.bench_id)
    if worker is not None:
        worker.notify(run_id, action, reason or f"{action} requested by {caller.name}")
    audit(services, caller, action, run_id, "allowed", reason)
    return row


def resume_run(services: Services, caller: Principal, run_id: int, reason: str | None) -> RunRow:
    """A paused run continues; an interrupted one is queued again (its worker skips the points
    that already have a committed result)."""
    try:
        row = services.repo.resume_run(run_id, requested_by=caller.name)
    except InvalidTransition as exc:
        audit(services, caller, "resume", run_id, "refused", str(exc))
        raise
    worker = services.workers.get(row.bench_id)
    if worker is not None:
        if row.state == RunState.QUEUED:
            worker.wake()
        else:
            worker.notify(run_id, None)
    audit(services, caller, "resume", run_id, "allowed", reason)
    return row


def signal_abort(services: Services, run_id: int, reason: str) -> bool:
    """Tell this process's worker executing the run, in memory, without waiting for anything
    (no database, no thread): call it first, from the event loop. True if one was."""
    return any(worker.notify(run_id, "abort", reason) for worker in services.workers.values())


def abort_run(
    services: Services, caller: Principal, run_id: int, reason: str
) -> tuple[RunRow, bool]:
    """Abort; never refused (a run that has ended already is returned as it is: ``True``).
    Records the request for a worker in any process and audits it (``signal_abort`` first)."""
    try:
        return request_action(services, caller, run_id, "abort", reason), False
    except InvalidTransition:
        row = services.repo.get_run(run_id)
        if row.state not in TERMINAL:
            raise
        return row, True
