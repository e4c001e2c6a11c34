"""The audit log: who did (or tried to do) what, on a session the caller holds, so an action and
its audit row commit together."""

from __future__ import annotations

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service.store.convert import audit_row
from service.store.rows import AuditRow, Page
from service.store.tables import OUTCOMES, AuditTable


def add_audit(
    s: Session,
    action: str,
    outcome: str,
    *,
    actor_name: str | None = None,
    actor_role: str | None = None,
    run_id: int | None = None,
    detail: str | None = None,
) -> AuditRow:
    """Append one row (``outcome``: "allowed" or "refused")."""
    if outcome not in OUTCOMES:
        raise ValueError(f"audit outcome {outcome!r} is not one of {', '.join(OUTCOMES)}")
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
    return audit_row(row)


def list_audit(
    s: Session, *, run_id: int | None = None, offset: int = 0, limit: int = 100
) -> Page[AuditRow]:
    where = [] if run_id is None else [AuditTable.run_id == run_id]
    total = s.scalar(select(func.count()).select_from(AuditTable).where(*where)) or 0
    rows = s.scalars(
        select(AuditTable).where(*where).order_by(AuditTable.id).offset(offset).limit(limit)
    )
    return Page([audit_row(r) for r in rows], total, offset, limit)
