"""The channel between an operator and a run in progress.

The runner reads ``requested`` once per block (``abort``) and between operating points
(``pause``, ``stop``), after calling ``poll()``; it reports what took effect through ``paused()``
and ``resumed()``. Which request is in force when several were made is the run lifecycle's rule
(``service.runs.actions``: abort beats stop beats pause), applied where requests are recorded;
this channel only carries the result. One thing it guards itself: an abort is never taken back.

Subclass and override ``poll()`` to fetch the request from elsewhere (the worker reads the
database), and ``paused()``/``resumed()`` to record those state changes.
"""

from __future__ import annotations

import threading
from typing import Literal

#: what the runner reacts to (``service.runs.actions`` defines their precedence)
Request = Literal["pause", "abort", "stop"]


class RunControl:
    """Thread-safe holder of the request in force."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._requested: Request | None = None
        self._reason: str | None = None

    @property
    def requested(self) -> Request | None:
        with self._cond:
            return self._requested

    @property
    def reason(self) -> str | None:
        with self._cond:
            return self._reason

    def request(self, action: Request | None, reason: str | None = None) -> None:
        """Put ``action`` in force (``None``: nothing is requested); an abort stays."""
        with self._cond:
            if self._requested == "abort":
                return
            if (action, reason) != (self._requested, self._reason):
                self._requested, self._reason = action, reason
                self._cond.notify_all()

    def pause(self, reason: str = "paused by operator") -> None:
        self.request("pause", reason)

    def stop(self, reason: str = "stopped by operator") -> None:
        self.request("stop", reason)

    def abort(self, reason: str = "aborted by operator") -> None:
        self.request("abort", reason)

    def resume(self) -> None:
        """Clear a pause (and only a pause)."""
        with self._cond:
            if self._requested == "pause":
                self._requested, self._reason = None, None
                self._cond.notify_all()

    # --- hooks ------------------------------------------------------------------------------

    def poll(self) -> None:
        """Refresh the request from an outside source (the runner calls it once per block)."""

    def paused(self, t_s: float) -> None:
        """The run paused at bench time ``t_s`` (the drive torque is ramping to zero)."""

    def resumed(self, t_s: float) -> None:
        """The run resumed at bench time ``t_s``."""

    def wait_for_change(self, timeout_s: float) -> None:
        """Block until the request changes or ``timeout_s`` passes (used only while paused:
        this waits for an operator, not for the bench)."""
        with self._cond:
            current = (self._requested, self._reason)
            self._cond.wait_for(
                lambda: (self._requested, self._reason) != current, timeout=timeout_s
            )
