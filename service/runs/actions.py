"""Operator actions on a run, what each asks the run to become, and their precedence.

A request is recorded on the run (the worker executing it reads it back); a later request
replaces a pending one only if it is at least as strong: abort beats stop beats pause. The
runner only ever sees the request in force (``service.engine.control``).
"""

from __future__ import annotations

from service.engine.control import Request
from service.runs.states import RunState

Action = Request
ACTIONS: tuple[Action, ...] = ("pause", "abort", "stop")

#: what each request asks the run to become (a stopped run ends completed)
TARGET: dict[Action, RunState] = {
    "pause": RunState.PAUSED,
    "stop": RunState.COMPLETED,
    "abort": RunState.ABORTED,
}

#: abort beats stop beats pause
PRECEDENCE: dict[Action, int] = {"pause": 0, "stop": 1, "abort": 2}


def default_reason(action: Action, by: str | None) -> str:
    """What a request means when the operator gave no words of their own."""
    verb = {"pause": "paused", "stop": "stopped", "abort": "aborted"}[action]
    return f"{verb} by {by or 'operator'}"


def replaces(new: Action, pending: Action | None) -> bool:
    """True if ``new`` may replace the ``pending`` request (it is at least as strong)."""
    return pending is None or PRECEDENCE[new] >= PRECEDENCE[pending]


def outcome(action: Action | str, state: RunState, pending: str | None, run_id: int) -> str:
    """What an operator's action did, in words, from the run as it is after it (the answer
    says it: an abort of a finished run did nothing, and says so)."""
    if state in (RunState.COMPLETED, RunState.FAILED) or (
        state == RunState.ABORTED and action != "abort"
    ):
        return f"nothing to {action}: run {run_id} had already ended {state.value}"
    if action == "abort":
        if state == RunState.ABORTED:
            return f"run {run_id} is aborted"
        return (
            f"abort requested: run {run_id} stops within one sample block of its bench (safe "
            "stop), then ends aborted"
        )
    if action == "resume":
        if state == RunState.QUEUED:
            return f"run {run_id} is queued again; it continues at its first point without a result"
        if pending in ("abort", "stop"):
            return f"nothing to resume: a {pending} is pending on run {run_id}"
        return f"run {run_id} continues"
    if pending is not None and pending != action:
        return f"nothing changed: a {pending} is pending on run {run_id} (it is stronger)"
    if action == "pause":
        if state == RunState.PAUSED and pending is None:
            return f"run {run_id} is paused"
        return f"pause requested: run {run_id} pauses at its next operating point"
    return f"stop requested: run {run_id} ends completed after its current operating point"
