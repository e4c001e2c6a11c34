"""The freeze of a released run, at the store level: every write to a run's results or record
asks ``refuse_if_released`` first (``results``, ``run_store``), on the caller's session.

The database says the same with triggers (migration 0009) for any write that does not come
through these functions; this check comes first so that the refusal names the release.
"""

from __future__ import annotations

from sqlalchemy import Connection, select
from sqlalchemy.orm import Session

from service.store.errors import RunReleased
from service.store.tables import RunReleaseTable

_RELEASE = RunReleaseTable.__table__


def refuse_if_released(s: Session | Connection, run_id: int, what: str) -> None:
    """``RunReleased`` if the run's report has been released (``what``: the change refused,
    for the message: ``"storing point 3"``)."""
    row = s.execute(
        select(_RELEASE.c.approver, _RELEASE.c.released_at, _RELEASE.c.record_sha256).where(
            _RELEASE.c.run_id == run_id
        )
    ).first()
    if row is not None:
        approver, released_at, sha = row
        when = f"{released_at:%Y-%m-%d %H:%M:%S} UTC" if released_at else "an unknown time"
        raise RunReleased(run_id, what, approver, when, sha)
