"""What the routes do, one function per operation: find the sequence and the bench's ratings,
compile once, then one use case of the run lifecycle (``service.runs.operations``: the change, its
event and its audit row in one transaction). Routes validate the request, call one of these and
map domain errors to status codes (``service.api.errors``).
"""

from __future__ import annotations

import logging
from typing import Any

from sequences import plan_to_json
from service import sequencing
from service.api.auth import Principal
from service.api.errors import UnknownBench
from service.api.schemas import RunCreate, SequenceCheck
from service.api.services import Services
from service.bench.port import Ratings
from service.runs import operations
from service.runs.actions import Action
from service.runs.operations import Actor
from service.store.errors import NotFound
from service.store.rows import RunRow

log = logging.getLogger(__name__)


def actor(who: Principal) -> Actor:
    """The run lifecycle's actor for a caller: its token's name and role, and the request id
    its audit row carries."""
    return Actor(who.name, who.role.value, who.request_id)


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


def _profile_snapshot(services: Services, bench_id: str) -> dict[str, Any]:
    """The bench's profile snapshot (a CAN bench's; empty for another), from its slot in this
    process or the snapshot another process registered."""
    slot = services.benches.get(bench_id)
    if slot is not None:
        snapshot: Any = slot.snapshot
    else:
        row = {b.id: b for b in services.repo.list_benches()}.get(bench_id)
        snapshot = row.profile if row is not None else {}
    profile = snapshot.get("profile") if isinstance(snapshot, dict) else None
    return profile if isinstance(profile, dict) else {}


def unavailable_for(services: Services, bench_id: str) -> frozenset[str]:
    """The channels the bench does not measure (its profile's ``measurements.unavailable``)."""
    names = _profile_snapshot(services, bench_id).get("unavailable")
    return frozenset(str(n) for n in names) if isinstance(names, list) else frozenset()


def decoupling_missing_for(services: Services, bench_id: str) -> dict[str, list[str]]:
    """Decoupling mode -> what the bench's profile lacks for it (modes it can realise absent)."""
    missing = _profile_snapshot(services, bench_id).get("decoupling_missing")
    if not isinstance(missing, dict):
        return {}
    return {str(m): [str(w) for w in ws] for m, ws in missing.items() if isinstance(ws, list)}


def start_run(services: Services, caller: Principal, body: RunCreate) -> RunRow:
    """Compile the sequence for the bench (once), refuse it if the bench's envelope clips
    points and the request does not accept that, then queue the run with its plan; with
    ``start: "now"`` refuse a busy bench. The bench's worker is woken."""
    who = actor(caller)
    try:
        bench_id, ratings = ratings_for(services, body.bench)
        document, sequence_id = resolve_document(services, body)
        compiled = sequencing.compile_document(
            document,
            ratings,
            loc=document_loc(body),
            unavailable=unavailable_for(services, bench_id),
            decoupling_missing=decoupling_missing_for(services, bench_id),
            bench=bench_id,
        )
        if not body.accept_clipped:
            sequencing.refuse_clipped(compiled, loc=document_loc(body))
    except Exception as exc:
        operations.refuse(services.repo, who, "start", None, f"bench {body.bench}: {exc}")
        raise
    slot = services.benches.get(bench_id)
    row = operations.start(
        services.repo,
        who,
        bench_id=bench_id,
        document=compiled.document,
        sequence_name=compiled.sequence.name,
        plan=plan_to_json(compiled.plan),
        points_total=compiled.points_total,
        sequence_id=sequence_id,
        bench_snapshot=slot.snapshot if slot is not None else None,  # None: as registered
        now=body.start == "now",
    )
    services.wakeup.wake(bench_id)
    return row


def request_action(
    services: Services, caller: Principal, run_id: int, action: Action, reason: str | None
) -> RunRow:
    """Pause, stop or abort: recorded on the run (its worker, in any process, reads it), and
    the worker woken so that it reads it now."""
    row = operations.request(services.repo, actor(caller), run_id, action, reason)
    services.wakeup.wake(row.bench_id)
    return row


def resume_run(services: Services, caller: Principal, run_id: int, reason: str | None) -> RunRow:
    """A paused run continues; an interrupted one is queued again (its worker skips the points
    that already have a committed result)."""
    row = operations.resume(services.repo, actor(caller), run_id, reason)
    services.wakeup.wake(row.bench_id)
    return row


def abort_run(
    services: Services, caller: Principal, run_id: int, reason: str
) -> tuple[RunRow, bool]:
    """Abort; never refused (a run that has ended already is returned as it is: ``True``)."""
    row, ended = operations.abort(services.repo, actor(caller), run_id, reason)
    if not ended:
        services.wakeup.wake(row.bench_id)
    return row, ended


def stop_bench(
    services: Services, caller: Principal, bench_id: str, reason: str | None
) -> operations.BenchStop:
    """Bring a bench to a safe stop whatever runs (``operations.stop_bench``: the request, the
    runs' aborts and the audit row in one transaction), then wake the bench's worker, which
    does the stop. The API never touches the bench."""
    try:
        stop = operations.stop_bench(services.repo, actor(caller), bench_id, reason)
    except NotFound:
        known = {*services.benches, *(b.id for b in services.repo.list_benches())}
        raise UnknownBench(bench_id, sorted(known)) from None
    services.wakeup.wake(bench_id)
    return stop
