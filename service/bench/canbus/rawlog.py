"""Raw CAN logs: every frame of a run, sent and received, in a file Vector-style tools read.

The format follows the file name: ``.blf`` (Binary Logging Format, compact; the default) or
``.asc`` (text). Both are written by python-can's own writers (``can.BLFWriter``,
``can.ASCWriter``) and read back with ``can.LogReader``. The receive thread and the transmit
thread both log, so writes are serialised here.

Channels: BLF stores a frame's channel as an unsigned 16-bit number, and python-can's writers
turn a channel *name* into a number by its trailing digits (``channel2int``), so a name such as
``drivebench-12345678`` overflows it. A bench has one bus, so frames are logged without a
channel unless theirs is already a small integer.

A write that fails (a full disk, say) closes the log and latches :attr:`RawLog.error`; the
bench shows it as ``raw_log_error`` so the run can record that its log is incomplete.

:class:`RawLogSlot` is a bench's current log: started and stopped from the engine's thread,
written from the transmit and receive threads.
"""

from __future__ import annotations

import copy
import logging
import threading
import time
from pathlib import Path

import can

log = logging.getLogger(__name__)

SUFFIXES = (".blf", ".asc")
#: BLF stores ``channel + 1`` as an unsigned 16-bit number
MAX_CHANNEL = 0xFFFE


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
        #: why logging stopped early (``None`` while it works); latched until the log is closed
        self.error: str | None = None

    def write(self, msg: can.Message) -> None:
        with self._lock:
            if self._writer is None:
                return
            try:
                self._writer.on_message_received(_loggable(msg))
                self.frames += 1
            except Exception as exc:  # a full disk must not take the bench down; say it once
                log.exception("raw CAN log %s: write failed; logging stops", self.path)
                self.error = (
                    f"raw CAN log {self.path}: writing frame {self.frames + 1} failed, "
                    f"logging stopped: {exc!r}"
                )
                self._close_locked()

    def close(self) -> None:
        with self._lock:
            self._close_locked()

    def _close_locked(self) -> None:
        if self._writer is not None:
            writer, self._writer = self._writer, None
            try:
                writer.stop()
            except Exception as exc:
                log.exception("raw CAN log %s: closing failed", self.path)
                if self.error is None:
                    self.error = f"raw CAN log {self.path}: closing failed: {exc!r}"


class RawLogSlot:
    """The current raw log of a bench, if any, and what became of the last one."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._current: RawLog | None = None
        self._path: Path | None = None
        self._error: str | None = None

    @property
    def path(self) -> Path | None:
        """The file of the current (or, after ``stop``, the last) log."""
        return self._path

    @property
    def error(self) -> str | None:
        """Why the current (or last) log stopped early, ``None`` while it records every frame.
        Latched until the next ``start``: a run whose log stopped can say so."""
        current = self._current
        return current.error if current is not None else self._error

    def start(self, path: Path | str) -> Path:
        """Record every frame from now on to ``path`` (``.blf``/``.asc``); closes the last log."""
        new = RawLog(path)
        with self._lock:
            old, self._current = self._current, new
            self._path = new.path
            self._error = None
        if old is not None:
            old.close()
        return new.path

    def stop(self) -> Path | None:
        with self._lock:
            old, self._current = self._current, None
        if old is not None:
            old.close()
            with self._lock:
                self._error = old.error
        return self._path

    def received(self, msg: can.Message) -> None:
        current = self._current
        if current is not None:
            current.write(msg)

    def sent(self, msg: can.Message) -> None:
        """Log a frame this bench sent (stamped now, marked as transmitted)."""
        current = self._current
        if current is not None:
            msg.timestamp = time.time()
            msg.is_rx = False
            current.write(msg)


def _loggable(msg: can.Message) -> can.Message:
    """``msg``, or a copy without its channel where the channel is not a small integer."""
    channel = msg.channel
    if channel is None or (isinstance(channel, int) and 0 <= channel <= MAX_CHANNEL):
        return msg
    out = copy.copy(msg)
    out.channel = None
    return out


def read_log(path: Path | str) -> list[can.Message]:
    """All frames of a raw log (for tests and analysis)."""
    return list(can.LogReader(str(path)))
