"""Bench stops asked for through the database (``POST /benches/{id}/stop``), for the bench's
worker to carry out: the API counts requests (``stop_requests``), the worker the ones it served
(``stops_served``). A stop is pending while more were asked for than served; a request the
worker has not seen yet is never lost, and two requests before it looks are served by one stop.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime

from sqlalchemy import update
from sqlalchemy.orm import Session

from service.store.errors import NotFound
from service.store.tables import BenchTable, utcnow


@dataclass(frozen=True, slots=True)
class StopRequest:
    bench_id: str
    number: int  # the request's count: serve(..., number) marks it and every earlier one done
    served: int
    at: datetime | None
    by: str | None
    reason: str | None

    @property
    def pending(self) -> bool:
        return self.number > self.served

    def describe(self) -> str:
        """``bench stop by alice: smoke`` (the reason of the runs it aborts, and of the stop)."""
        words = f"bench stop by {self.by or 'operator'}"
        return f"{words}: {self.reason}" if self.reason else words


def request(s: Session, bench_id: str, by: str | None, reason: str | None) -> StopRequest:
    """Count one more stop request for ``bench_id`` (``NotFound`` if no such bench)."""
    now = utcnow()
    result = s.execute(
        update(BenchTable)
        .where(BenchTable.id == bench_id)
        .values(
            stop_requests=BenchTable.stop_requests + 1,
            stop_requested_at=now,
            stop_requested_by=by,
            stop_request_reason=reason,
            updated_at=now,
        )
        .execution_options(synchronize_session=False)
    )
    if result.rowcount != 1:  # type: ignore[attr-defined]
        raise NotFound("bench", bench_id)
    found = get(s, bench_id)
    assert found is not None
    return found


def get(s: Session, bench_id: str) -> StopRequest | None:
    row = s.get(BenchTable, bench_id, populate_existing=True)
    if row is None:
        return None
    return StopRequest(
        row.id,
        row.stop_requests,
        row.stops_served,
        row.stop_requested_at,
        row.stop_requested_by,
        row.stop_request_reason,
    )


def serve(s: Session, bench_id: str, number: int) -> None:
    """The worker carried out the stop requests up to ``number``."""
    s.execute(
        update(BenchTable)
        .where(BenchTable.id == bench_id, BenchTable.stops_served < number)
        .values(stops_served=number)
        .execution_options(synchronize_session=False)
    )
