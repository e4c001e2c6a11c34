"""The repository: the store's reads and simple writes, each in a short transaction of its own,
and ``transaction()`` for a use case that writes several things at once (``service.runs``).

Takes a ``sessionmaker``; safe to share between threads (each call opens its own session). The
same code runs on SQLite and PostgreSQL. The work itself is in the table modules (``catalog``,
``run_store``, ``results``, ``audit``, ``tokens``), which take the session of the caller's
transaction; this class only opens sessions around them.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from typing import Any

from sqlalchemy import Connection, Engine
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from service.engine.records import EventRecord, PointRecord, Progress, TraceRecord
from service.runs.states import RunState
from service.store import audit as audit_log
from service.store import catalog, results, run_store, tokens
from service.store.errors import TokenNameTaken, is_unique_violation
from service.store.rows import (
    AuditRow,
    BenchRow,
    EventRow,
    Page,
    RunDocuments,
    RunRow,
    SequenceRow,
    StoredPoint,
    TokenRow,
    TraceInfo,
    TraceRow,
)

#: how often a write that lost a race with another process (same new row) is retried
CONFLICT_RETRIES = 20


class Repository:
    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self._sessions = sessions

    @property
    def sessions(self) -> sessionmaker[Session]:
        return self._sessions

    @property
    def engine(self) -> Engine:
        bind = self._sessions.kw.get("bind")
        if not isinstance(bind, Engine):
            raise TypeError("the repository's sessionmaker is not bound to an Engine")
        return bind

    @contextmanager
    def transaction(self) -> Iterator[Session]:
        """One unit of work: everything done with the session commits together (or not)."""
        with self._sessions.begin() as s:
            yield s

    @contextmanager
    def reading(self) -> Iterator[Session]:
        """A session for reads only (nothing is committed)."""
        with self._sessions() as s:
            yield s

    @contextmanager
    def reading_rows(self) -> Iterator[Connection]:
        """A connection for Core reads only: a run polled by dozens of clients is read without
        a Session (its set-up and tear-down cost twice the query on SQLite)."""
        with self.engine.connect() as c:
            yield c

    # --- benches and sequences -----------------------------------------------------------

    def upsert_bench(self, bench_id: str, kind: str, profile: Mapping[str, Any]) -> BenchRow:
        """Register a bench (or refresh its kind and profile snapshot); returns the row."""
        for _ in range(CONFLICT_RETRIES):
            try:
                with self.transaction() as s:
                    return catalog.upsert_bench(s, bench_id, kind, profile)
            except IntegrityError as exc:
                if not is_unique_violation(exc):
                    raise
                continue  # another process registered it at the same moment: update it
        raise RuntimeError(f"could not register bench {bench_id!r}")  # pragma: no cover

    def get_bench(self, bench_id: str) -> BenchRow:
        with self.reading() as s:
            return catalog.get_bench(s, bench_id)

    def list_benches(self) -> list[BenchRow]:
        with self.reading() as s:
            return catalog.list_benches(s)

    def put_sequence(self, name: str, body: Mapping[str, Any]) -> SequenceRow:
        """Store a sequence body (content-hashed: the same body is always the same row)."""
        for _ in range(CONFLICT_RETRIES):
            try:
                with self.transaction() as s:
                    return catalog.put_sequence(s, name, body)
            except IntegrityError as exc:
                if not is_unique_violation(exc):
                    raise
                continue  # the same body or version was stored at the same moment: look again
        raise RuntimeError(f"could not store sequence {name!r}")  # pragma: no cover

    def get_sequence(self, sequence_id: int) -> SequenceRow:
        with self.reading() as s:
            return catalog.get_sequence(s, sequence_id)

    def list_sequences(
        self, *, name: str | None = None, offset: int = 0, limit: int = 100
    ) -> Page[SequenceRow]:
        with self.reading() as s:
            return catalog.list_sequences(s, name=name, offset=offset, limit=limit)

    # --- runs (reads; state changes are service.runs.operations) -----------------------------

    def get_run(self, run_id: int) -> RunRow:
        with self.reading_rows() as s:
            return run_store.get_run(s, run_id)

    def list_runs(
        self,
        *,
        state: RunState | str | Iterable[RunState | str] | None = None,
        bench_id: str | None = None,
        offset: int = 0,
        limit: int = 50,
    ) -> Page[RunRow]:
        with self.reading_rows() as s:
            return run_store.list_runs(
                s, state=state, bench_id=bench_id, offset=offset, limit=limit
            )

    def executing_runs(self, bench_id: str | None = None) -> list[RunRow]:
        with self.reading() as s:
            return run_store.executing_runs(s, bench_id)

    def get_run_documents(self, run_id: int) -> RunDocuments:
        """The run's sequence document, compiled plan and bench snapshot."""
        with self.reading() as s:
            return run_store.get_documents(s, run_id)

    def pending_request(self, run_id: int) -> tuple[str | None, str | None, str | None]:
        """(action, by, reason) of the run's pending operator request."""
        with self.reading() as s:
            return run_store.pending_request(s, run_id)

    def requested_action(self, run_id: int) -> str | None:
        """The pending operator request for the run ("pause", "abort", "stop") or None."""
        with self.reading() as s:
            return run_store.requested_action(s, run_id)

    def update_progress(self, run_id: int, progress: Progress) -> None:
        with self.transaction() as s:
            run_store.update_progress(s, run_id, progress)

    # --- results ---------------------------------------------------------------------------

    def add_point(self, run_id: int, record: PointRecord) -> StoredPoint:
        """Commit one measured point now (``DuplicatePoint`` if its index has a result)."""
        try:
            with self.transaction() as s:
                return results.add_point(s, run_id, record)
        except IntegrityError as exc:
            with self.reading() as s:
                why = results.explain_point_refusal(s, run_id, record.index)
            if why is None:
                raise
            raise why from exc

    def add_records(
        self,
        run_id: int,
        *,
        events: Iterable[EventRecord] = (),
        point: PointRecord | None = None,
        traces: Iterable[TraceRecord] = (),
        progress: Progress | None = None,
    ) -> None:
        """Commit a point with the events, traces and progress that came with it, in one
        transaction: all of them or none (``DuplicatePoint`` if the point's index has a
        result, and then nothing is written)."""
        try:
            with self.transaction() as s:
                for trace in traces:
                    results.add_trace(s, run_id, trace)
                results.add_point_records(s, run_id, point, events)
                if progress is not None:
                    run_store.update_progress(s, run_id, progress)
        except IntegrityError as exc:
            if point is None:
                raise
            with self.reading() as s:
                why = results.explain_point_refusal(s, run_id, point.index)
            if why is None:
                raise
            raise why from exc

    def committed_point_indices(self, run_id: int) -> frozenset[int]:
        with self.reading() as s:
            return results.committed_point_indices(s, run_id)

    def list_points(
        self, run_id: int, *, after_id: int | None = None, limit: int | None = None
    ) -> list[StoredPoint]:
        with self.reading() as s:
            return results.list_points(s, run_id, after_id=after_id, limit=limit)

    def add_trace(self, run_id: int, record: TraceRecord) -> TraceInfo:
        with self.transaction() as s:
            return results.add_trace(s, run_id, record)

    def list_traces(self, run_id: int) -> list[TraceInfo]:
        with self.reading() as s:
            return results.list_traces(s, run_id)

    def get_trace(self, run_id: int, name: str) -> TraceRow:
        with self.reading() as s:
            return results.get_trace(s, run_id, name)

    def add_event(self, run_id: int, record: EventRecord) -> EventRow:
        with self.transaction() as s:
            return results.add_event_record(s, run_id, record)

    def list_events(
        self,
        run_id: int,
        *,
        after_id: int | None = None,
        kinds: Iterable[str] | None = None,
        limit: int | None = None,
    ) -> list[EventRow]:
        with self.reading() as s:
            return results.list_events(s, run_id, after_id=after_id, kinds=kinds, limit=limit)

    # --- audit -----------------------------------------------------------------------------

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
        """Append to the audit log in a transaction of its own (a refusal: nothing else to
        commit with it)."""
        with self.transaction() as s:
            return audit_log.add_audit(
                s,
                action,
                outcome,
                actor_name=actor_name,
                actor_role=actor_role,
                run_id=run_id,
                detail=detail,
            )

    def list_audit(
        self, *, run_id: int | None = None, offset: int = 0, limit: int = 100
    ) -> Page[AuditRow]:
        with self.reading() as s:
            return audit_log.list_audit(s, run_id=run_id, offset=offset, limit=limit)

    # --- API tokens ------------------------------------------------------------------------

    def create_token(self, role: str, name: str | None = None) -> tuple[str, TokenRow]:
        """A new token: (secret, row). The secret cannot be shown again; only its hash is kept."""
        try:
            with self.transaction() as s:
                return tokens.create_token(s, role, name)
        except IntegrityError as exc:
            raise TokenNameTaken(name or role) from exc

    def verify_token(self, secret: str) -> TokenRow | None:
        with self.transaction() as s:
            return tokens.verify_token(s, secret)

    def list_tokens(self) -> list[TokenRow]:
        with self.reading() as s:
            return tokens.list_tokens(s)

    def revoke_token(self, name: str) -> TokenRow:
        with self.transaction() as s:
            return tokens.revoke_token(s, name)

    def count_tokens(self, *, role: str | None = None, active_only: bool = True) -> int:
        with self.reading() as s:
            return tokens.count_tokens(s, role=role, active_only=active_only)
