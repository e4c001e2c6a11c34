"""``DbRunControl``: the run's operator channel over the database.

``poll()`` (the runner calls it once per block) reads the run's pending request at most every
``poll_interval_s`` of wall time; ``paused()``/``resumed()`` record the state change through the
run lifecycle (one transaction with its event). Requests made in this process may also arrive at
once (``apply``).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

from service.engine.control import Request, RunControl
from service.runs import operations
from service.store import Repository

log = logging.getLogger(__name__)

#: how often (wall clock) a run's control re-reads operator requests from the database
CONTROL_POLL_S = 0.2


class DbRunControl(RunControl):
    def __init__(
        self,
        repo: Repository,
        run_id: int,
        *,
        poll_interval_s: float = CONTROL_POLL_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__()
        self._repo = repo
        self._run_id = run_id
        self._interval_s = poll_interval_s
        self._clock = clock
        self._next_poll = 0.0

    def poll(self) -> None:
        now = self._clock()
        if now < self._next_poll:
            return
        self._next_poll = now + self._interval_s
        try:
            run = self._repo.get_run(self._run_id)
        except Exception:  # the database hiccuped: keep running, try again at the next poll
            log.warning("run %d: could not read operator requests", self._run_id, exc_info=True)
            return
        action = run.requested_action
        reason = run.request_reason or (
            f"{action} requested by {run.requested_by}" if action and run.requested_by else None
        )
        self.apply(action, reason)  # type: ignore[arg-type]

    def apply(self, action: Request | None, reason: str | None = None) -> None:
        """Put what the store says in force: a cleared request ends a pause."""
        if action is None:
            self.resume()
        elif action != self.requested:
            self.request(action, reason or _DEFAULT_REASON[action])

    def paused(self, t_s: float) -> None:
        operations.paused(self._repo, self._run_id, reason=self.reason, t_s=t_s)

    def resumed(self, t_s: float) -> None:
        operations.resumed(self._repo, self._run_id, t_s=t_s)


_DEFAULT_REASON: dict[str, str] = {
    "pause": "paused by operator",
    "stop": "stopped by operator",
    "abort": "aborted by operator",
}
