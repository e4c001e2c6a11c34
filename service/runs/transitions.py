"""What a state transition changes on a run: a pure function, no database.

``changes(run, target, now=..., reason=...)`` checks the transition against the table and returns
the column values to write (the state, timestamps, cleared requests, the reason). The operations
(``service.runs.operations``) write them with a compare-and-set on the state they read, together
with the state event and the audit row, in one transaction.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, Final

from service.runs.states import TERMINAL, RunState, check_transition
from service.store.rows import RunRow

#: ``changes(..., reason=KEEP_REASON)``: leave the stored reason as it is
KEEP_REASON: Final = object()


def changes(
    run: RunRow,
    target: RunState,
    *,
    now: datetime,
    reason: str | object | None = KEEP_REASON,
) -> dict[str, Any]:
    """Column values of ``run`` after ``run.state -> target`` (``InvalidTransition`` if the
    table does not allow it). ``reason`` is stored when given; a run going back to the queue
    loses its old reason and any pending request."""
    check_transition(run.state, target)
    values: dict[str, Any] = {"state": target.value, "updated_at": now}
    if reason is not KEEP_REASON:
        values["reason"] = reason
    if run.state == RunState.QUEUED and target == RunState.RUNNING:
        if run.started_at is None:  # a resumed run keeps its first start
            values["started_at"] = now
        values["requested_action"] = None
        values["requested_by"] = None
        values["request_reason"] = None
    if target == RunState.QUEUED:  # resumed after an interruption: back in the queue
        values.setdefault("reason", None)
        values["queued_at"] = now
        values["ended_at"] = None
        values["requested_action"] = None
        values["requested_by"] = None
        values["request_reason"] = None
    if target in TERMINAL or target == RunState.INTERRUPTED:
        values["requested_action"] = None
        values["request_reason"] = None
    if target in TERMINAL:
        values["ended_at"] = now
    # PAUSED keeps its pending "pause": the worker stays paused until resume clears it
    return values
