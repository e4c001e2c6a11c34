"""Shared helpers for the CAN tests: a sniffer on the same virtual channel, and shipped
profiles with relaxed receive timeouts."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import yaml

from service.bench.canbus.profile import PROFILES_DIR


def relaxed_profile(directory: Path, timeout_s: float, profile: str = "drivebench-default") -> Path:
    """A shipped profile with every receive timeout set to ``timeout_s``: for tests whose
    subject is not a timeout, so a loaded machine's scheduling gaps (the emulator runs in the
    test process) cannot trip one."""
    data = yaml.safe_load((PROFILES_DIR / f"{profile}.yaml").read_text())
    data["dbc"] = str(PROFILES_DIR / data["dbc"])
    for spec in data["receive"].values():
        spec["timeout_s"] = timeout_s
    path = directory / f"{profile}-relaxed-{timeout_s:g}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


class Sniffer:
    """Records every frame on a virtual channel, with its arrival (monotonic) time.

    ``wait_until`` blocks until a condition holds, re-checking on every frame that arrives (the
    emulator sends every few milliseconds), so tests wait for events, not for wall-clock time.
    """

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frames: list[tuple[float, can.Message]] = []
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            with self._cond:
                if msg is not None:
                    self.frames.append((time.monotonic(), msg))
                self._cond.notify_all()

    def of(self, arbitration_id: int, since: float = 0.0) -> list[tuple[float, can.Message]]:
        with self._cond:
            return [
                (t, m) for t, m in self.frames if m.arbitration_id == arbitration_id and t >= since
            ]

    def wait_until(self, condition: Callable[[], bool], timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(condition, timeout_s)

    def wait_frames(self, arbitration_id: int, n: int, timeout_s: float = 2.0) -> float:
        """Wait until ``n`` more frames with this id arrived; returns the time of the last."""
        start = len(self.of(arbitration_id))
        assert self.wait_until(lambda: len(self.of(arbitration_id)) >= start + n, timeout_s)
        return self.of(arbitration_id)[-1][0]

    def send(self, msg: can.Message) -> None:
        self.bus.send(msg)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.bus.shutdown()
