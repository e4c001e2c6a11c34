"""Operator requests to a running run: pause, resume, abort, stop.

The API (or a worker polling the database) sets a request; the runner reads it once per block
(abort) or between operating points (pause, stop). Abort wins over everything else.
"""

from __future__ import annotations

import threading
from typing import Literal

Request = Literal["pause", "abort", "stop"]

#: abort beats stop beats pause (the repository applies the same order to stored requests)
PRECEDENCE: dict[str, int] = {"pause": 0, "stop": 1, "abort": 2}


class RunControl:
    """Thread-safe holder of the pending operator request.

    Subclass and override ``poll()`` to also fetch requests from elsewhere (the database, when the
    worker runs in another process than the API); the runner calls it once per block.
    """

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

    def _set(self, request: Request, reason: str | None) -> None:
        with self._cond:
            if self._requested is not None and PRECEDENCE[request] < PRECEDENCE[self._requested]:
                return  # a weaker request never replaces a stronger one (abort > stop > pause)
            self._requested = request
            self._reason = reason
            self._cond.notify_all()

    def pause(self, reason: str = "paused by operator") -> None:
        self._set("pause", reason)

    def resume(self) -> None:
        with self._cond:
            if self._requested == "pause":
                self._requested = None
                self._reason = None
                self._cond.notify_all()

    def abort(self, reason: str = "aborted by operator") -> None:
        self._set("abort", reason)

    def stop(self, reason: str = "stopped by operator") -> None:
        self._set("stop", reason)

    def poll(self) -> None:
        """Hook for subclasses: refresh the request from an outside source."""

    def wait_for_change(self, timeout_s: float) -> None:
        """Block until a request changes or ``timeout_s`` passes (used only while paused: this
        waits for an operator, not for the bench)."""
        with self._cond:
            current = self._requested
            self._cond.wait_for(lambda: self._requested != current, timeout=timeout_s)
