"""The ``bench_leases`` rows: what a bench's owner says about itself (who, since when, its
heartbeat, what the bench is doing). The lease itself is a lock that dies with its holder
(``service.worker.lease``); a row only describes it, and only the holder of ``token`` writes it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from service.jsonsafe import finite_or_none, json_safe
from service.store.tables import BenchLeaseTable, utcnow


@dataclass(frozen=True, slots=True)
class LeaseRow:
    bench_id: str
    token: str
    holder_host: str
    holder_pid: int
    since: datetime
    heartbeat_at: datetime
    released_at: datetime | None
    state: str
    run_id: int | None
    last_sample: dict[str, Any] | None
    last_sample_t_s: float | None
    stopped_at: datetime | None
    stop_reason: str | None
    stop_sample: dict[str, Any] | None = None
    stop_sample_t_s: float | None = None

    def heartbeat_age_s(self, now: datetime | None = None) -> float:
        return ((now or utcnow()) - self.heartbeat_at).total_seconds()

    def describe(self) -> str:
        """``host pid 1234 since 2026-12-15 09:00:00 UTC (last heartbeat 0.4 s ago)``."""
        since = self.since.strftime("%Y-%m-%d %H:%M:%S UTC")
        gone = "; released" if self.released_at is not None else ""
        return (
            f"{self.holder_host} pid {self.holder_pid} since {since} "
            f"(last heartbeat {self.heartbeat_age_s():.1f} s ago{gone})"
        )


def _row(t: BenchLeaseTable) -> LeaseRow:
    return LeaseRow(
        t.bench_id,
        t.token,
        t.holder_host,
        t.holder_pid,
        t.since,
        t.heartbeat_at,
        t.released_at,
        t.state,
        t.run_id,
        t.last_sample,
        t.last_sample_t_s,
        t.stopped_at,
        t.stop_reason,
        t.stop_sample,
        t.stop_sample_t_s,
    )


def get(s: Session, bench_id: str) -> LeaseRow | None:
    row = s.get(BenchLeaseTable, bench_id, populate_existing=True)
    return None if row is None else _row(row)


def all_rows(s: Session) -> list[LeaseRow]:
    return [_row(r) for r in s.scalars(select(BenchLeaseTable).order_by(BenchLeaseTable.bench_id))]


def take(s: Session, bench_id: str, token: str, host: str, pid: int) -> LeaseRow:
    """The new holder's row (called by the process that just acquired the lock)."""
    now = utcnow()
    row = s.get(BenchLeaseTable, bench_id)
    if row is None:
        row = BenchLeaseTable(bench_id=bench_id)
        s.add(row)
    row.token, row.holder_host, row.holder_pid = token, host, pid
    row.since = row.heartbeat_at = now
    row.released_at = None
    row.state = "idle"
    row.run_id = None
    s.flush()
    return _row(row)


def beat(
    s: Session,
    bench_id: str,
    token: str,
    *,
    state: str,
    run_id: int | None,
    last_sample: Mapping[str, Any] | None,
    last_sample_t_s: float | None,
) -> bool:
    """The holder's heartbeat; False if the row is another holder's now (we lost the lease)."""
    values: dict[str, Any] = {"heartbeat_at": utcnow(), "state": state, "run_id": run_id}
    if last_sample is not None:
        values["last_sample"] = json_safe(dict(last_sample))
        values["last_sample_t_s"] = finite_or_none(last_sample_t_s)
    result = s.execute(
        update(BenchLeaseTable)
        .where(BenchLeaseTable.bench_id == bench_id, BenchLeaseTable.token == token)
        .values(**values)
        .execution_options(synchronize_session=False)
    )
    return bool(result.rowcount == 1)  # type: ignore[attr-defined]


def record_stop(
    s: Session,
    bench_id: str,
    token: str,
    *,
    reason: str,
    last_sample: Mapping[str, Any] | None,
    last_sample_t_s: float | None,
) -> None:
    """The bench came to a safe stop: when, why, and the sample after it (at rest), kept as the
    stop's evidence (``stop_sample``) and as the newest sample."""
    sample = json_safe(dict(last_sample)) if last_sample is not None else None
    t_s = finite_or_none(last_sample_t_s)
    s.execute(
        update(BenchLeaseTable)
        .where(BenchLeaseTable.bench_id == bench_id, BenchLeaseTable.token == token)
        .values(
            stopped_at=utcnow(),
            stop_reason=reason,
            last_sample=sample,
            last_sample_t_s=t_s,
            stop_sample=sample,
            stop_sample_t_s=t_s,
        )
        .execution_options(synchronize_session=False)
    )


def release(s: Session, bench_id: str, token: str) -> None:
    """The holder let go cleanly (a newcomer need not wait for it to stop)."""
    s.execute(
        update(BenchLeaseTable)
        .where(BenchLeaseTable.bench_id == bench_id, BenchLeaseTable.token == token)
        .values(released_at=utcnow(), state="offline", run_id=None)
        .execution_options(synchronize_session=False)
    )
