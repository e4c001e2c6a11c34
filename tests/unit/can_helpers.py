"""Shared helpers for the CAN tests: a sniffer on the same virtual channel."""

from __future__ import annotations

import threading
import time

import can


class Sniffer:
    """Records every frame on a virtual channel, with its arrival (monotonic) time."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frames: list[tuple[float, can.Message]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is not None:
                with self._lock:
                    self.frames.append((time.monotonic(), msg))

    def of(self, arbitration_id: int, since: float = 0.0) -> list[tuple[float, can.Message]]:
        with self._lock:
            return [
                (t, m) for t, m in self.frames if m.arbitration_id == arbitration_id and t >= since
            ]

    def send(self, msg: can.Message) -> None:
        self.bus.send(msg)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.bus.shutdown()
