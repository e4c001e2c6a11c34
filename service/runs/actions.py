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
