"""The use cases that change a run, each one transaction: the change, its state event and (for an
operator's action) its audit row commit together or not at all.

* ``start``: store the sequence, queue the run with its compiled plan (API);
* ``request`` (pause, stop, abort), ``resume``, ``abort``: an operator's requests (API);
* ``claim_next``, ``paused``, ``resumed``, ``finish``: what the worker reports;
* ``mark_interrupted``: runs whose owner is gone.

A refused request is audited in a transaction of its own (nothing else happened) and re-raised.
State changes are compare-and-set on the state read in the same transaction; a lost race is
retried from a fresh read.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any, TypeVar

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.engine.records import Ending
from service.runs import transitions
from service.runs.actions import TARGET, Action, default_reason, replaces
from service.runs.states import ACTIVE, EXECUTING, TERMINAL, InvalidTransition, RunState
from service.store import approvals, audit, bench_stops, catalog, results, run_store, sensors
from service.store.bench_stops import StopRequest
from service.store.errors import is_unique_violation
from service.store.repository import Repository
from service.store.rows import RunRow
from service.store.tables import utcnow

log = logging.getLogger(__name__)

T = TypeVar("T")
_RETRIES = 20


@dataclass(frozen=True)
class Actor:
    """Who asks: a token's name and role, or the worker of a bench; ``request_id`` is the
    request the audit row belongs to (the API's ``X-Request-ID``)."""

    name: str | None
    role: str | None
    request_id: str | None = None

    @staticmethod
    def worker(bench_id: str) -> Actor:
        return Actor(f"worker:{bench_id}", "worker")


class BenchBusy(Exception):
    """``start: "now"`` asked for a bench whose queue holds other runs (API: 409). The message
    names the run that holds the bench and its state, then the runs queued behind it."""

    def __init__(self, bench_id: str, holder: RunRow | None, queued: list[RunRow]) -> None:
        if holder is not None:
            doing = {
                RunState.RUNNING: "running",
                RunState.PAUSED: "paused: resume or abort it first",
            }.get(holder.state, holder.state.value)
            text = f"run {holder.id} holds it ({doing})"
            if queued:
                text += f"; {_runs(queued)} queued behind it"
        else:
            text = f"{_runs(queued)} queued, waiting for the bench's worker to claim it"
        super().__init__(
            f"bench {bench_id!r} is busy: {text}; send start='queue' to queue behind them"
        )
        self.bench_id = bench_id
        self.run = holder or queued[0]


def _runs(rows: list[RunRow]) -> str:
    """``run 3`` / ``2 runs (3, 4)``, oldest first."""
    ids = sorted(r.id for r in rows)
    if len(ids) == 1:
        return f"run {ids[0]}"
    return f"{len(ids)} runs ({', '.join(str(i) for i in ids)})"


#: what a run must be for an operator's action, in words (the 409 says it)
NEEDS: dict[str, str] = {
    "pause": "only a running run can be paused",
    "stop": "only a running or paused run can be stopped after its point",
    "abort": "a run that has ended has nothing to abort",
    "resume": "only a paused or interrupted run can be resumed",
}


def refused_text(run: RunRow, action: str) -> str:
    """``cannot pause run 3: it is completed (only a running run can be paused)``."""
    return f"cannot {action} run {run.id}: it is {run.state.value} ({NEEDS[action]})"


class _Conflict(Exception):
    """The run changed between our read and our compare-and-set: read again."""


def _retrying(repo: Repository, work: Callable[[Session], T]) -> T:
    """``work`` in one transaction, again from a fresh read when it lost a race: a run moved
    under its compare-and-set, or another process inserted the same new row (a sequence)."""
    for _ in range(_RETRIES):
        try:
            with repo.transaction() as s:
                return work(s)
        except _Conflict:
            continue
        except IntegrityError as exc:
            if not is_unique_violation(exc):
                raise
            continue
    raise RuntimeError("a run kept changing under this request; try again")  # pragma: no cover


def _transition(
    s: Session,
    run: RunRow,
    target: RunState,
    *,
    message: str | None = None,
    reason: str | object | None = transitions.KEEP_REASON,
    by: str | None = None,
    t_s: float | None = None,
) -> RunRow:
    """``run -> target`` in ``s`` with its state event (``_Conflict`` if the run moved)."""
    values = transitions.changes(run, target, now=utcnow(), reason=reason)
    if not run_store.compare_and_set(s, run.id, run.state, values):
        raise _Conflict
    text = message or f"{run.state.value} -> {target.value}"
    shown = None if reason is transitions.KEEP_REASON else reason
    if shown and not message:
        text += f": {shown}"
    data: dict[str, Any] = {"from": run.state.value, "to": target.value, "reason": shown}
    if by is not None:
        data["by"] = by
    results.add_event(s, run.id, "state", text, data, t_s=t_s)
    return run_store.get_run(s, run.id)


def _set_request(
    s: Session, run: RunRow, action: Action | None, actor: Actor, reason: str | None
) -> None:
    """Record (or, with ``None``, clear) the pending request (``_Conflict`` if the run moved)."""
    values = {
        "requested_action": action,
        "requested_by": actor.name,
        "request_reason": reason,
        "updated_at": utcnow(),
    }
    if not run_store.compare_and_set(
        s, run.id, run.state, values, expected_request=run.requested_action
    ):
        raise _Conflict  # the state or the pending request moved: read again, decide again


def _audit(
    s: Session, actor: Actor, action: str, run_id: int | None, outcome: str, detail: str | None
) -> None:
    audit.add_audit(
        s,
        action,
        outcome,
        actor_name=actor.name,
        actor_role=actor.role,
        run_id=run_id,
        detail=detail,
        request_id=actor.request_id,
    )


def refuse(repo: Repository, actor: Actor, action: str, run_id: int | None, detail: str) -> None:
    """Audit a refused request (its own transaction: nothing else happened)."""
    try:
        with repo.transaction() as s:
            _audit(s, actor, action, run_id, "refused", detail)
    except Exception:  # the refusal itself must still reach the caller
        log.exception("could not audit the refused %s on run %s", action, run_id)


# --- the API's use cases ---------------------------------------------------------------------


def start(
    repo: Repository,
    actor: Actor,
    *,
    bench_id: str,
    document: Mapping[str, Any],
    sequence_name: str,
    plan: Mapping[str, Any],
    points_total: int,
    sequence_id: int | None = None,
    bench_snapshot: Mapping[str, Any] | None = None,
    now: bool = False,
) -> RunRow:
    """Queue a run: the sequence stored (content-hashed) unless it is a stored one, the run
    with its document and compiled plan, its "queued" event and the audit row. ``now``: refuse
    (``BenchBusy``) if the bench's queue holds another run."""

    def work(s: Session) -> RunRow:
        run_store.lock_bench(s, bench_id)  # two starts on one bench: one after the other
        if now:
            holder = run_store.list_runs(s, state=EXECUTING, bench_id=bench_id, limit=1).items
            queued = run_store.list_runs(s, state=RunState.QUEUED, bench_id=bench_id, limit=100)
            if holder or queued.items:
                raise BenchBusy(bench_id, holder[0] if holder else None, queued.items)
        approvals.check_start(s, bench_id, sequence_id, document)  # the bench's approval gate
        seq_id = sequence_id
        if seq_id is None:
            seq_id = catalog.put_sequence(s, sequence_name, document).id
        run = run_store.insert_run(
            s,
            bench_id=bench_id,
            sequence_snapshot=document,
            plan=plan,
            sequence_id=seq_id,
            bench_snapshot=bench_snapshot,
            created_by=actor.name,
            points_total=points_total,
        )
        sensors.admit_run(s, run.id)  # a sensor past its due date: refused, or a deviation
        results.add_event(
            s,
            run.id,
            "state",
            f"run queued on {bench_id}",
            {"from": None, "to": RunState.QUEUED.value, "by": actor.name},
        )
        _audit(s, actor, "start", run.id, "allowed", f"bench {bench_id}")
        return run

    try:
        return _retrying(repo, work)
    except Exception as exc:
        refuse(repo, actor, "start", None, f"bench {bench_id}: {exc}")
        raise


def request(
    repo: Repository, actor: Actor, run_id: int, action: Action, reason: str | None = None
) -> RunRow:
    """Record an operator request (pause, stop, abort) for the worker executing the run.

    A run nobody executes (queued, interrupted) is aborted here and now; pause, stop on it are
    refused. A pending request is replaced only by one at least as strong. ``InvalidTransition``
    (API: 409) when the run's state does not allow what the action leads to."""
    target = TARGET[action]

    def work(s: Session) -> RunRow:
        run = run_store.get_run(s, run_id)
        if not (action == "pause" and run.state == RunState.PAUSED):  # pause is idempotent
            try:
                transitions.changes(run, target, now=utcnow())
            except InvalidTransition as exc:
                exc.args = (refused_text(run, action),)
                raise
        if run.state in (RunState.QUEUED, RunState.INTERRUPTED):
            why = reason or (
                f"aborted by {actor.name or 'operator'} "
                + ("before it ran" if run.state == RunState.QUEUED else "after interruption")
            )
            row = _transition(s, run, target, reason=why, by=actor.name)
        else:
            if replaces(action, run.requested_action):  # type: ignore[arg-type]
                _set_request(s, run, action, actor, reason)
            row = run_store.get_run(s, run_id)
        _audit(s, actor, action, run_id, "allowed", reason)
        return row

    try:
        return _retrying(repo, work)
    except InvalidTransition as exc:
        refuse(repo, actor, action, run_id, str(exc))
        raise


def abort(
    repo: Repository, actor: Actor, run_id: int, reason: str | None = None
) -> tuple[RunRow, bool]:
    """Abort; never refused. Returns the run and whether it had ended already (then nothing
    changed, and the audit row says so)."""

    def ended(s: Session) -> RunRow | None:
        run = run_store.get_run(s, run_id)
        if run.state not in TERMINAL:
            return None
        _audit(s, actor, "abort", run_id, "allowed", f"nothing to abort: the run is {run.state}")
        return run

    done = _retrying(repo, ended)
    if done is not None:
        return done, True
    try:
        return request(repo, actor, run_id, "abort", reason), False
    except InvalidTransition:  # it ended between the two transactions
        row = repo.get_run(run_id)
        if row.state not in TERMINAL:
            raise
        return row, True


def resume(repo: Repository, actor: Actor, run_id: int, reason: str | None = None) -> RunRow:
    """A paused run (or one with a pause pending) loses its pause request and the worker goes
    on; an interrupted run is queued again and continues at its first point without a result.
    Anything else: ``InvalidTransition``."""

    def work(s: Session) -> RunRow:
        run = run_store.get_run(s, run_id)
        if run.state == RunState.INTERRUPTED:
            row = _transition(
                s,
                run,
                RunState.QUEUED,
                message=f"resumed by {actor.name or 'operator'}",
                by=actor.name,
            )
        elif run.state == RunState.PAUSED or (
            run.state == RunState.RUNNING and run.requested_action == "pause"
        ):
            if run.requested_action in ("abort", "stop"):
                row = run  # a stronger request is pending: nothing to resume
            else:
                _set_request(s, run, None, actor, None)
                row = run_store.get_run(s, run_id)
        else:
            exc = InvalidTransition(run.state, RunState.RUNNING)
            exc.args = (refused_text(run, "resume"),)
            raise exc
        _audit(s, actor, "resume", run_id, "allowed", reason)
        return row

    try:
        return _retrying(repo, work)
    except InvalidTransition as exc:
        refuse(repo, actor, "resume", run_id, str(exc))
        raise


@dataclass(frozen=True)
class BenchStop:
    """What ``stop_bench`` did: the stop request recorded for the bench's worker, and the runs
    it aborted (the executing one, by its abort request; queued ones at once)."""

    request: StopRequest
    aborted: tuple[RunRow, ...]


def stop_bench(repo: Repository, actor: Actor, bench_id: str, reason: str | None) -> BenchStop:
    """Bring a bench to a safe stop, whatever runs: one transaction records the stop request
    for the bench's worker (which safe-stops the bench, idle or not, and records the stop with
    the sample after it), aborts every run of the bench that has not ended (the executing one
    through its abort request, within one sample block; the queued ones at once: a stopped bench
    does not start the next run by itself), and the audit row. Never refused to an operator
    (``NotFound`` only for a bench that does not exist)."""

    def work(s: Session) -> BenchStop:
        run_store.lock_bench(s, bench_id)  # serialised with starts: nothing slips in between
        stop = bench_stops.request(s, bench_id, actor.name, reason)
        why = stop.describe()
        aborted: list[RunRow] = []
        active = run_store.list_runs(s, state=ACTIVE, bench_id=bench_id, limit=1000).items
        for run in active:
            if run.state == RunState.QUEUED:
                aborted.append(_transition(s, run, RunState.ABORTED, reason=why, by=actor.name))
            elif run.state in (RunState.RUNNING, RunState.PAUSED):
                if run.requested_action != "abort":
                    _set_request(s, run, "abort", actor, why)
                aborted.append(run_store.get_run(s, run.id))
        done = ", ".join(f"run {r.id}" for r in aborted) or "no run"
        audit.add_audit(
            s,
            "bench_stop",
            "allowed",
            actor_name=actor.name,
            actor_role=actor.role,
            target=f"bench {bench_id}",
            detail=f"{why} (aborts {done})",
            request_id=actor.request_id,
        )
        return BenchStop(stop, tuple(aborted))

    return _retrying(repo, work)


def pending_stop(repo: Repository, bench_id: str) -> StopRequest | None:
    """The bench's stop request not yet carried out, if any (the worker asks)."""
    with repo.transaction() as s:
        stop = bench_stops.get(s, bench_id)
    return stop if stop is not None and stop.pending else None


# --- the worker's use cases ----------------------------------------------------------------


def claim_next(repo: Repository, bench_id: str) -> RunRow | None:
    """Take the oldest queued run of ``bench_id`` and make it ``running``; None if none is
    queued. Two workers (threads or processes) never get the same run."""

    def work(s: Session) -> RunRow | None:
        run_id = run_store.next_queued_id(s, bench_id)
        if run_id is None:
            return None
        run = run_store.get_run(s, run_id)
        if run.state != RunState.QUEUED:  # another worker claimed it since we looked
            raise _Conflict
        return _transition(s, run, RunState.RUNNING)

    return _retrying(repo, work)


def paused(repo: Repository, run_id: int, *, reason: str | None, t_s: float | None) -> RunRow:
    """The worker's run paused (the drive torque is ramping to zero, speed held)."""

    def work(s: Session) -> RunRow:
        run = run_store.get_run(s, run_id)
        return _transition(s, run, RunState.PAUSED, message=reason or "paused", t_s=t_s)

    return _retrying(repo, work)


def resumed(repo: Repository, run_id: int, *, t_s: float | None) -> RunRow:
    """The worker's run left its pause."""

    def work(s: Session) -> RunRow:
        run = run_store.get_run(s, run_id)
        return _transition(s, run, RunState.RUNNING, message="resumed", t_s=t_s)

    return _retrying(repo, work)


#: the run state an engine ending becomes
ENDING_STATE: dict[str, RunState] = {
    "completed": RunState.COMPLETED,
    "failed": RunState.FAILED,
    "aborted": RunState.ABORTED,
    "interrupted": RunState.INTERRUPTED,
}


def finish(
    repo: Repository,
    run_id: int,
    state: Ending | RunState,
    reason: str | None,
    *,
    t_s: float | None = None,
    attempt: datetime | None = None,
) -> RunRow:
    """End the run in ``state`` (an engine ending, or ``interrupted``) with its event. A run that
    ended already stays as it is; an ending the table refuses from the current state still ends
    the run, as aborted, with what happened as the reason. ``attempt``: the ``queued_at`` of the
    execution being ended; a run queued again since (resumed, perhaps executing again) is left
    as it is."""
    target = (
        ENDING_STATE[state] if isinstance(state, str) and state in ENDING_STATE else RunState(state)
    )

    def work(s: Session) -> RunRow:
        run = run_store.get_run(s, run_id)
        if run.state not in (RunState.RUNNING, RunState.PAUSED):
            return run  # ended, or already interrupted (and perhaps resumed) by the lifecycle
        if attempt is not None and run.queued_at != attempt:
            return run  # a later execution of the run: not ours to end
        try:
            return _transition(s, run, target, reason=reason, t_s=t_s)
        except InvalidTransition:
            why = f"{target.value} while {run.state.value}: {reason or 'no reason given'}"
            return _transition(s, run, RunState.ABORTED, reason=why, t_s=t_s)

    return _retrying(repo, work)


def mark_interrupted(repo: Repository, reason: str, *, bench_id: str | None = None) -> list[RunRow]:
    """Every ``running`` or ``paused`` run (of ``bench_id``, or all) becomes ``interrupted`` with
    ``reason`` (and the pending request, if any, named in it); one with an abort pending becomes
    ``aborted`` (the operator's abort is carried out: nothing to resume). Call only for benches
    whose owner is known to be gone (their lease is free). Returns the runs changed."""
    changed: list[RunRow] = []
    for run in repo.executing_runs(bench_id):

        def work(s: Session, run_id: int = run.id) -> RunRow | None:
            fresh = run_store.get_run(s, run_id)
            if fresh.state in TERMINAL or fresh.state not in (RunState.RUNNING, RunState.PAUSED):
                return None
            pending = fresh.requested_action
            if pending == "abort":
                words = fresh.request_reason or default_reason("abort", fresh.requested_by)
                why = f"{words} ({reason.split(';')[0]})"
                return _transition(s, fresh, RunState.ABORTED, reason=why)
            why = reason if pending is None else f"{reason} (pending operator request: {pending})"
            return _transition(s, fresh, RunState.INTERRUPTED, reason=why)

        row = _retrying(repo, work)
        if row is not None:
            log.warning("run %d was executing: now interrupted (%s)", row.id, row.reason)
            changed.append(row)
    return changed
