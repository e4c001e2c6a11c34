"""Bench calibrations: each ``identify`` result, versioned per bench, with the run that made it.

A calibration is stored in the transaction that commits its ``identify`` point
(``results.add_point``), so a point and its calibration exist together or not at all. Versions
count 1, 2, ... per bench. An operator *applies* one (``apply``: the row's ``applied_at`` and
``applied_by``, and an audit row, in one transaction); the bench's worker sets the decoupler's
estimates (P21, eq. 12) of the most recently applied calibration on the bench before every run
(``in_force``). Applying is a decision kept in the database, not a command to a bench: benches are
opened per run by their worker, and the API never touches a bench.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service.jsonsafe import json_safe
from service.store import audit
from service.store.errors import NotFound
from service.store.tables import CalibrationTable, RunTable, utcnow


@dataclass(frozen=True, slots=True)
class CalibrationRow:
    bench_id: str
    version: int
    run_id: int | None
    point_index: int | None
    identified: dict[str, Any]
    created_at: datetime
    applied_at: datetime | None
    applied_by: str | None

    @property
    def estimates(self) -> dict[str, float]:
        """The decoupler's estimates this calibration gives (J_M, B_M, J_DN, B_D)."""
        return {k: float(self.identified[k]) for k in ("j_m", "b_m", "j_dn", "b_d")}


def _row(r: CalibrationTable) -> CalibrationRow:
    return CalibrationRow(
        r.bench_id,
        r.version,
        r.run_id,
        r.point_index,
        dict(r.identified),
        r.created_at,
        r.applied_at,
        r.applied_by,
    )


def add_for_run(
    s: Session, run_id: int, point_index: int, identified: dict[str, Any]
) -> CalibrationRow:
    """The next version of the run's bench's calibration (on the caller's transaction)."""
    run = s.get(RunTable, run_id)
    if run is None:
        raise NotFound("run", run_id)
    last = s.scalar(
        select(func.max(CalibrationTable.version)).where(CalibrationTable.bench_id == run.bench_id)
    )
    row = CalibrationTable(
        bench_id=run.bench_id,
        version=(last or 0) + 1,
        run_id=run_id,
        point_index=point_index,
        identified=json_safe(identified),
    )
    s.add(row)
    s.flush()
    return _row(row)


def list_for(s: Session, bench_id: str) -> list[CalibrationRow]:
    """The bench's calibrations, oldest version first."""
    rows = s.scalars(
        select(CalibrationTable)
        .where(CalibrationTable.bench_id == bench_id)
        .order_by(CalibrationTable.version)
    )
    return [_row(r) for r in rows]


def get(s: Session, bench_id: str, version: int) -> CalibrationRow:
    row = _table_row(s, bench_id, version)
    return _row(row)


def _table_row(s: Session, bench_id: str, version: int) -> CalibrationTable:
    row = s.scalars(
        select(CalibrationTable).where(
            CalibrationTable.bench_id == bench_id, CalibrationTable.version == version
        )
    ).first()
    if row is None:
        raise NotFound("calibration", f"{bench_id} v{version}")
    return row


def apply(
    s: Session,
    bench_id: str,
    version: int,
    *,
    actor_name: str | None,
    actor_role: str | None,
    request_id: str | None = None,
) -> CalibrationRow:
    """Make ``version`` the bench's calibration in force, with its audit row (the caller's
    transaction commits both). ``NotFound`` if there is no such calibration."""
    row = _table_row(s, bench_id, version)
    row.applied_at = utcnow()
    row.applied_by = actor_name
    s.flush()
    est = _row(row).estimates
    audit.add_audit(
        s,
        "calibration_apply",
        "allowed",
        actor_name=actor_name,
        actor_role=actor_role,
        target=f"bench {bench_id}",
        detail=f"calibration v{version} (run {row.run_id}) to the decoupler: "
        + ", ".join(f"{k} = {v:.5g}" for k, v in est.items()),
        request_id=request_id,
    )
    return _row(row)


def in_force(s: Session, bench_id: str) -> CalibrationRow | None:
    """The most recently applied calibration of the bench, if any."""
    row = s.scalars(
        select(CalibrationTable)
        .where(CalibrationTable.bench_id == bench_id, CalibrationTable.applied_at.is_not(None))
        .order_by(CalibrationTable.applied_at.desc(), CalibrationTable.version.desc())
        .limit(1)
    ).first()
    return None if row is None else _row(row)
