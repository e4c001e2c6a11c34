"""Run states and the one table of allowed transitions (STYLE 3).

queued -> running <-> paused -> completed | failed | aborted;
running/paused -> interrupted (the process executing it stopped; found at start-up);
interrupted -> queued (an operator resumes it; it continues at the first point without
a result); queued, interrupted -> aborted (nobody executes them: aborted at once).
"""

from __future__ import annotations

from enum import StrEnum


class RunState(StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    PAUSED = "paused"
    COMPLETED = "completed"
    FAILED = "failed"
    ABORTED = "aborted"
    INTERRUPTED = "interrupted"


ALLOWED: dict[RunState, frozenset[RunState]] = {
    RunState.QUEUED: frozenset({RunState.RUNNING, RunState.ABORTED}),
    RunState.RUNNING: frozenset(
        {
            RunState.PAUSED,
            RunState.COMPLETED,
            RunState.FAILED,
            RunState.ABORTED,
            RunState.INTERRUPTED,
        }
    ),
    RunState.PAUSED: frozenset(
        {
            RunState.RUNNING,
            RunState.COMPLETED,
            RunState.FAILED,
            RunState.ABORTED,
            RunState.INTERRUPTED,
        }
    ),
    RunState.COMPLETED: frozenset(),
    RunState.FAILED: frozenset(),
    RunState.ABORTED: frozenset(),
    RunState.INTERRUPTED: frozenset({RunState.QUEUED, RunState.ABORTED}),
}

TERMINAL: frozenset[RunState] = frozenset(s for s, nxt in ALLOWED.items() if not nxt)
#: a run a worker executes (the bench is moving or held)
EXECUTING: frozenset[RunState] = frozenset({RunState.RUNNING, RunState.PAUSED})
#: a run that occupies its bench's queue (``start: "now"`` is refused while one exists)
ACTIVE: frozenset[RunState] = frozenset({RunState.QUEUED, *EXECUTING})


class InvalidTransition(Exception):
    """A state change the table does not allow (the API maps it to 409)."""

    def __init__(self, current: RunState, wanted: RunState) -> None:
        allowed = ", ".join(sorted(ALLOWED[current])) or "none (terminal state)"
        super().__init__(
            f"run is {current.value}; cannot go to {wanted.value} (allowed from {current.value}: "
            f"{allowed})"
        )
        self.current = current
        self.wanted = wanted


def check_transition(current: RunState | str, wanted: RunState | str) -> RunState:
    """Return ``wanted`` as a RunState if the table allows ``current -> wanted``, else raise."""
    cur, new = RunState(current), RunState(wanted)
    if new not in ALLOWED[cur]:
        raise InvalidTransition(cur, new)
    return new
