"""Shared helpers for the CAN tests: a sniffer on the same virtual channel, shipped profiles
with relaxed receive timeouts, and a rig (bench + emulator, each on a fault-injecting bus, and a
sniffer)."""

from __future__ import annotations

import functools
import inspect
import logging
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import yaml

from service.bench.canbus import CanBench, open_can_bench
from service.bench.canbus.codec import ProfileCodec
from service.bench.canbus.emulator import Emulator
from service.bench.canbus.faultbus import FaultInjectingBus
from service.bench.canbus.profile import PROFILES_DIR
from service.bench.commands import CommandUpdate, Setpoint
from service.bench.port import BenchFault

#: the ids of drivebench-default
DRIVE_CMD, DYNO_CMD, DRIVE_STAT, XDCR = 0x100, 0x101, 0x200, 0x210

log = logging.getLogger(__name__)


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


@dataclass
class Rig:
    """A bench with its in-process emulator, each on a :class:`FaultInjectingBus`, and a
    sniffer on their channel (``drivebench-default`` or a variant of it)."""

    bench: CanBench
    emulator: Emulator
    sniffer: Sniffer
    bench_bus: FaultInjectingBus
    emulator_bus: FaultInjectingBus
    codec: ProfileCodec

    def torques(self, since: float = 0.0) -> list[tuple[float, float]]:
        c = self.codec.tx["DB_DRIVE_CMD"]
        return [
            (t, c.decode(m.data).channels["drive_torque_nm"])
            for t, m in self.sniffer.of(DRIVE_CMD, since)
        ]

    def speeds(self, since: float = 0.0) -> list[tuple[float, float]]:
        """The shaft speed the transducer reported, by the sniffer's clock."""
        c = self.codec.rx["DB_XDCR"]
        return [
            (t, c.decode(m.data).channels["speed_rpm"]) for t, m in self.sniffer.of(XDCR, since)
        ]

    def read_until_fault(self, max_s: float = 2.0) -> BenchFault:
        t_end = time.monotonic() + max_s
        while time.monotonic() < t_end:
            try:
                self.bench.read(0.005)
            except BenchFault as exc:
                return exc
        raise AssertionError(f"no fault within {max_s} s")

    def running(self, torque_nm: float = 10.0, speed_rpm: float = 300.0) -> None:
        self.bench.command(CommandUpdate(speed_rpm=Setpoint.ramp(speed_rpm, 6000.0), enabled=True))
        self.bench.command(CommandUpdate(drive_torque_nm=Setpoint.step(torque_nm)))
        self.bench.read(0.1)

    def close(self) -> None:
        self.bench_bus.release_sends()
        self.bench.close()
        self.sniffer.close()


def open_rig(drop_all_at_start: bool = False, profile: Path | str = "drivebench-default") -> Rig:
    channel = f"fault-{uuid.uuid4().hex[:8]}"
    sniffer = Sniffer(channel)
    wrapped: dict[str, FaultInjectingBus] = {}

    def wrap(key: str) -> Callable[[can.BusABC], FaultInjectingBus]:
        def _wrap(bus: can.BusABC) -> FaultInjectingBus:
            wrapped[key] = FaultInjectingBus(bus)
            wrapped[key].drop_all = key == "emulator" and drop_all_at_start
            return wrapped[key]

        return _wrap

    bench = open_can_bench(
        profile,
        channel=channel,
        bus_wrapper=wrap("bench"),
        emulator_bus_wrapper=wrap("emulator"),
    )
    assert bench.emulator is not None
    return Rig(
        bench,
        bench.emulator,
        sniffer,
        wrapped["bench"],
        wrapped["emulator"],
        ProfileCodec(bench.profile),
    )


def retried_if_this_process_stalls(
    profile: Path | str = "drivebench-default", attempts: int = 3, **rig_options: Any
) -> Callable[[Callable[..., None]], Callable[..., None]]:
    """For tests whose subject is a receive timeout as shipped (tens of milliseconds): the test
    gets a fresh rig (``open_rig(profile, **rig_options)``) as its first argument (its other
    arguments are fixtures), and runs again on a fresh one, at most ``attempts`` times, only if
    it failed while the bench itself reported a stall of this process
    (``stats["process_stalls"]``): the emulator and the test run in this process, so that
    attempt measured the machine, not the bench."""

    def decorate(test: Callable[..., None]) -> Callable[..., None]:
        params = list(inspect.signature(test).parameters.values())[1:]

        @functools.wraps(test)
        def run(**fixtures: Any) -> None:
            for attempt in range(1, attempts + 1):
                rig = open_rig(profile=profile, **rig_options)
                try:
                    test(rig, **fixtures)
                    return
                except Exception:
                    stalls = rig.bench.stats["process_stalls"]
                    if not stalls or attempt == attempts:
                        raise
                    log.warning(
                        "attempt %d: this process stalled (%s); again", attempt, rig.bench.fault
                    )
                finally:
                    rig.close()

        run.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
        return run

    return decorate
