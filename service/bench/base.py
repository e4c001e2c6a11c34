"""``BenchBase``: the policy every adapter shares, written once.

* ``command``, ``read`` refuse a closed bench (``BenchClosed``); ``read`` refuses a span that is
  not a positive finite number;
* ``command`` merges the update with ``Commands.apply`` (the one meaning of "keep", "step",
  "ramp"), lets the adapter refuse it (nothing is stored then) and hands it over;
* ``safe_stop`` never raises: a failing stop is logged and the adapter's ``_force_off`` runs;
* ``close`` is idempotent: the first call stops safely, then releases the adapter's resources;
  a context manager closes on exit.

An adapter implements ``_read``, ``_applied`` (the update was stored: act on it),
``_safe_stop``, ``snapshot`` and ``time_s``/``command_period_s``; optionally ``_check`` (refuse
an update), ``_force_off`` and ``_release``.
"""

from __future__ import annotations

import logging
import math
import threading
from abc import ABC, abstractmethod
from typing import Any, Self

from service.bench.commands import AT_REST, Commands, CommandUpdate
from service.bench.port import BenchClosed, Ratings, SampleBlock

log = logging.getLogger(__name__)


class BenchBase(ABC):
    kind: str = "bench"

    def __init__(self, name: str, ratings: Ratings) -> None:
        self.name = name
        self._ratings = ratings
        self._commands: Commands = AT_REST
        #: held while an update is stored and handed to the adapter (adapters with threads that
        #: read the commands take it too)
        self._command_lock = threading.RLock()
        self._closed = False

    # --- the port -----------------------------------------------------------------------

    @property
    def ratings(self) -> Ratings:
        return self._ratings

    @property
    def commands(self) -> Commands:
        return self._commands

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    @abstractmethod
    def time_s(self) -> float: ...

    @property
    @abstractmethod
    def command_period_s(self) -> float: ...

    def command(self, update: CommandUpdate) -> None:
        self._check_open()
        with self._command_lock:
            new = self._commands.apply(update)
            self._check(new, update)
            self._commands = new
            self._applied(update)

    def read(self, duration_s: float) -> SampleBlock:
        self._check_open()
        ok = isinstance(duration_s, int | float) and math.isfinite(duration_s) and duration_s > 0
        if not ok:
            raise ValueError(f"duration_s must be a positive finite number, not {duration_s!r}")
        return self._read(float(duration_s))

    def safe_stop(self) -> None:
        """Drive torque to zero, then speed to zero, then the drives off. Idempotent; never
        raises."""
        if self._closed:
            return
        try:
            self._safe_stop()
        except Exception:
            log.exception("%s: safe stop failed; forcing the drives off", self.name)
            try:
                self._force_off()
            except Exception:
                log.exception("%s: could not force the drives off", self.name)

    def close(self) -> None:
        if self._closed:
            return
        try:
            self.safe_stop()
        finally:
            self._closed = True
            try:
                self._release()
            except Exception:
                log.exception("%s: releasing the bench failed", self.name)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @abstractmethod
    def snapshot(self) -> dict[str, Any]: ...

    # --- for adapters --------------------------------------------------------------------

    def _check(self, new: Commands, update: CommandUpdate) -> None:  # noqa: B027 (optional)
        """Raise (``BenchError``, ``ValueError``) to refuse ``update``; nothing is stored then."""

    @abstractmethod
    def _applied(self, update: CommandUpdate) -> None:
        """``update`` was stored in ``self._commands`` (lock held): make the bench follow it."""

    @abstractmethod
    def _read(self, duration_s: float) -> SampleBlock: ...

    @abstractmethod
    def _safe_stop(self) -> None: ...

    def _force_off(self) -> None:
        """Last resort when ``_safe_stop`` raised: drives off, whatever it takes."""
        self._commands = AT_REST

    def _release(self) -> None:  # noqa: B027 (optional)
        """Free the adapter's resources (threads, bus); called once, after the safe stop."""

    def _check_open(self) -> None:
        if self._closed:
            raise BenchClosed(f"bench {self.name} is closed")
