"""Raw CAN logs: every frame of a run, sent and received, in a file Vector-style tools read.

The format follows the file name: ``.blf`` (Binary Logging Format, compact; the default) or
``.asc`` (text). Both are written by python-can's own writers (``can.BLFWriter``,
``can.ASCWriter``) and read back with ``can.LogReader``. The receive thread and the transmit
thread both log, so writes are serialised here.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import can

log = logging.getLogger(__name__)

SUFFIXES = (".blf", ".asc")


class RawLog:
    """One open log file; ``write`` is thread-safe; ``close`` is idempotent."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        suffix = self.path.suffix.lower()
        if suffix not in SUFFIXES:
            raise ValueError(
                f"raw CAN log {self.path}: suffix {suffix!r} is not one of {SUFFIXES} "
                "(BLF or ASC, which Vector-style tools read)"
            )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer: can.BLFWriter | can.ASCWriter | None = (
            can.BLFWriter(self.path) if suffix == ".blf" else can.ASCWriter(self.path)
        )
        self._lock = threading.Lock()
        self.frames = 0

    def write(self, msg: can.Message) -> None:
        with self._lock:
            if self._writer is None:
                return
            try:
                self._writer.on_message_received(msg)
                self.frames += 1
            except Exception:  # a full disk must not take the bench down; say it once
                log.exception("raw CAN log %s: write failed; logging stops", self.path)
                self._close_locked()

    def close(self) -> None:
        with self._lock:
            self._close_locked()

    def _close_locked(self) -> None:
        if self._writer is not None:
            writer, self._writer = self._writer, None
            try:
                writer.stop()
            except Exception:
                log.exception("raw CAN log %s: closing failed", self.path)


def read_log(path: Path | str) -> list[can.Message]:
    """All frames of a raw log (for tests and analysis)."""
    return list(can.LogReader(str(path)))
