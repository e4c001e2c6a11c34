"""The audit log: who did (or tried to do) what, to what, when, in which request; on a session the
caller holds, so an action and its audit row commit together.

The log is append-only: rows are added here and never changed (migration 0005 installs triggers
that refuse UPDATE and DELETE on the table).
"""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service.store.convert import audit_row
from service.store.rows import AuditRow, Page
from service.store.tables import OUTCOMES, AuditTable

#: the widths of the columns a caller's text goes into (longer text is cut, never refused)
_TARGET_LEN = 300
_REQUEST_ID_LEN = 128


def add_audit(
    s: Session,
    action: str,
    outcome: str,
    *,
    actor_name: str | None = None,
    actor_role: str | None = None,
    run_id: int | None = None,
    detail: str | None = None,
    target: str | None = None,
    request_id: str | None = None,
) -> AuditRow:
    """Append one row (``outcome``: "allowed" or "refused")."""
    if outcome not in OUTCOMES:
        raise ValueError(f"audit outcome {outcome!r} is not one of {', '.join(OUTCOMES)}")
    if target is None and run_id is not None:
        target = f"run {run_id}"
    row = AuditTable(
        actor_name=actor_name,
        actor_role=actor_role,
        action=action[:64],
        target=target[:_TARGET_LEN] if target is not None else None,
        run_id=run_id,
        outcome=outcome,
        detail=detail,
        request_id=request_id[:_REQUEST_ID_LEN] if request_id is not None else None,
    )
    s.add(row)
    s.flush()
    return audit_row(row)


def has_request(s: Session, request_id: str, since: datetime) -> bool:
    """True if the request ``request_id`` that began at ``since`` has its audit row already (a
    client may send the same id twice: rows from before ``since`` are another request's)."""
    found = s.scalars(
        select(AuditTable.id)
        .where(AuditTable.request_id == request_id[:_REQUEST_ID_LEN], AuditTable.at >= since)
        .limit(1)
    ).first()
    return found is not None


def list_audit(
    s: Session, *, run_id: int | None = None, offset: int = 0, limit: int = 100
) -> Page[AuditRow]:
    where = [] if run_id is None else [AuditTable.run_id == run_id]
    total = s.scalar(select(func.count()).select_from(AuditTable).where(*where)) or 0
    rows = s.scalars(
        select(AuditTable).where(*where).order_by(AuditTable.id).offset(offset).limit(limit)
    )
    return Page([audit_row(r) for r in rows], total, offset, limit)
