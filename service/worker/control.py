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
from service.runs.actions import default_reason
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
        on_state: Callable[[str], None] | None = None,
    ) -> None:
        super().__init__()
        self._on_state = on_state
        self._repo = repo
        self._run_id = run_id
        self._interval_s = poll_interval_s
        self._clock = clock
        self._next_poll = 0.0

    def refresh(self) -> None:
        """Read the database at the next poll, whatever the interval (a wake-up came)."""
        self._next_poll = 0.0

    def poll(self) -> None:
        now = self._clock()
        if now < self._next_poll:
            return
        self._next_poll = now + self._interval_s
        try:
            action, by, reason = self._repo.pending_request(self._run_id)
        except Exception:  # the database hiccuped: keep running, try again at the next poll
            log.warning("run %d: could not read operator requests", self._run_id, exc_info=True)
            return
        self.apply(action, reason, by)  # type: ignore[arg-type]

    def apply(
        self, action: Request | None, reason: str | None = None, by: str | None = None
    ) -> None:
        """Put the request in force that the store holds (precedence was applied when it was
        recorded): a cleared request ends a pause."""
        if action is None:
            self.resume()
        elif action != self.requested:
            self.request(action, reason or default_reason(action, by))

    def paused(self, t_s: float) -> None:
        try:
            operations.paused(self._repo, self._run_id, reason=self.reason, t_s=t_s)
        except Exception:  # the bench is paused either way; the record follows the state
            log.exception("run %d: could not record the pause", self._run_id)
        if self._on_state is not None:
            self._on_state("paused")

    def resumed(self, t_s: float) -> None:
        try:
            operations.resumed(self._repo, self._run_id, t_s=t_s)
        except Exception:
            log.exception("run %d: could not record the resume", self._run_id)
        if self._on_state is not None:
            self._on_state("running")
