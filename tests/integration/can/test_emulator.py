"""The emulated devices as devices: their own command timeouts (the dynamometer ramps down when
the service dies), and the faults the emulator injects (a command message dropped, a frozen
drive, bus-off). Judged by the frames a sniffer sees and by the bench's latched faults."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from service.bench.commands import CommandUpdate, Setpoint
from service.bench.port import StaleData
from tests.can_helpers import DRIVE_STAT, DYNO_CMD, XDCR, Rig, open_rig, relaxed_profile

DRIVE_TEMP = 0x201
COMMAND_TIMEOUT = 2.0  # drive_state code


@pytest.fixture(scope="module")
def profiles(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    directory = tmp_path_factory.mktemp("profiles")
    # 1 s receive timeouts: the subject here is the devices, not the bench's supervision
    return {
        p: relaxed_profile(directory, 1.0, p) for p in ("drivebench-default", "labx-inverter-b")
    }


@pytest.fixture
def rig(profiles: dict[str, Path]) -> Iterator[Rig]:
    r = open_rig(profile=profiles["drivebench-default"])
    try:
        yield r
    finally:
        r.close()


def _drive_states(rig: Rig, since: float) -> list[float]:
    c = rig.codec.rx["DB_DRIVE_STAT"]
    return [c.decode(m.data).channels["drive_state"] for _, m in rig.sniffer.of(DRIVE_STAT, since)]


def _near_zero(rig: Rig, since: float) -> bool:
    return any(abs(v) < 2.0 for _, v in rig.speeds(since))


def test_the_dynamometer_ramps_down_when_the_service_dies(rig: Rig) -> None:
    rig.running(torque_nm=10.0, speed_rpm=500.0)
    rig.bench.read(0.3)
    rig.bench_bus.drop_all = True  # the service is gone: not one more command frame
    t_cut = time.monotonic()
    # before issue 9 only the drive's torque went to zero and the shaft kept turning at 500 rpm
    assert rig.sniffer.wait_until(lambda: _near_zero(rig, t_cut), 3.0), rig.speeds(t_cut)[-1]
    rig.sniffer.wait_frames(XDCR, 200)  # a second of what follows
    assert rig.emulator.timed_out == {"drive": True, "dyno": True}
    t_last = rig.sniffer.of(DYNO_CMD)[-1][0]
    speeds = rig.speeds(t_last)
    timeout_s = rig.bench.profile.model.emulator.command_timeout_s
    ramp = rig.bench.profile.model.emulator.dyno_stop_ramp_rpm_per_s
    # (sniffer time stamps: this busy process's; margins of tens of ms)
    t_leave = next(t for t, v in speeds if v < 480.0) - t_last  # the ramp starts at the timeout
    t_450 = next(t for t, v in speeds if v < 450.0)
    t_50 = next(t for t, v in speeds if v < 50.0)
    assert timeout_s - 0.02 <= t_leave <= timeout_s + 0.1
    assert 0.6 * 400.0 / ramp <= t_50 - t_450 <= 400.0 / ramp + 0.15  # at its own rate
    tail = [v for t, v in speeds if t >= t_50 + 0.6]
    assert tail and max(abs(v) for v in tail) < 15.0  # and stays at rest
    # the drive reports its command timeout
    assert _drive_states(rig, t_last + timeout_s + 0.05)[-1] == COMMAND_TIMEOUT


def test_a_dropped_command_message_times_out_only_its_device(rig: Rig) -> None:
    rig.running(torque_nm=10.0, speed_rpm=500.0)
    rig.bench.read(0.3)
    rig.emulator.ignore(["DB_DYNO_CMD"])  # the dynamometer hears nothing more
    t_drop = time.monotonic()
    assert rig.sniffer.wait_until(lambda: _near_zero(rig, t_drop), 3.0)
    assert rig.emulator.timed_out == {"drive": False, "dyno": True}
    assert _drive_states(rig, t_drop)[-1] == 1.0  # the drive goes on (enabled)
    rig.emulator.ignore(None)  # it hears them again, and follows
    t_back = time.monotonic()
    assert rig.sniffer.wait_until(lambda: any(v > 450.0 for _, v in rig.speeds(t_back)), 3.0)
    assert rig.emulator.timed_out == {"drive": False, "dyno": False}
    rig.sniffer.wait_frames(XDCR, 200)  # let its speed regulator settle
    rig.emulator.ignore(["DB_DRIVE_CMD"])  # now the drive: its torque goes, the speed stays
    t_drop = time.monotonic()
    assert rig.sniffer.wait_until(lambda: _drive_states(rig, t_drop)[-1:] == [2.0], 2.0)
    rig.sniffer.wait_frames(XDCR, 40)
    assert rig.emulator.timed_out == {"drive": True, "dyno": False}
    c = rig.codec.rx["DB_XDCR"]
    last = [c.decode(m.data).channels for _, m in rig.sniffer.of(XDCR)[-20:]]
    assert abs(np.mean([f["torque_nm"] for f in last])) < 3.0  # not the 10 N m commanded
    assert np.mean([f["speed_rpm"] for f in last]) == pytest.approx(500.0, abs=15.0)


def test_a_frozen_drive_repeats_its_frames_and_stops_reacting(rig: Rig) -> None:
    rig.running(torque_nm=10.0, speed_rpm=500.0)
    rig.bench.read(0.3)
    rig.emulator.freeze()
    t_freeze = rig.sniffer.wait_frames(DRIVE_STAT, 1)
    rig.bench.command(CommandUpdate(drive_torque_nm=Setpoint.step(20.0)))
    blk = rig.bench.read(0.4)
    for fid in (DRIVE_STAT, DRIVE_TEMP):
        payloads = {bytes(m.data) for _, m in rig.sniffer.of(fid, t_freeze + 0.001)}
        assert len(payloads) == 1, fid  # the same bytes, frame after frame
    assert len({bytes(m.data) for _, m in rig.sniffer.of(XDCR, t_freeze)}) > 10  # it measures
    # the drive no longer reacts: the shaft torque stays near 10 N m, not 20
    assert np.mean(blk["torque_nm"][-100:]) == pytest.approx(10.0 - 0.16, abs=1.0)
    assert not rig.emulator.command_timed_out
    rig.emulator.freeze(False)
    rig.bench.read(0.3)
    assert np.mean(rig.bench.read(0.1)["torque_nm"]) == pytest.approx(20.0 - 0.16, abs=1.0)


def test_a_frozen_drive_with_rolling_counters_is_stale_data(profiles: dict[str, Path]) -> None:
    r = open_rig(profile=profiles["labx-inverter-b"])
    try:
        r.running(torque_nm=10.0, speed_rpm=500.0)
        r.emulator.freeze()
        t_freeze_s = r.bench.bench_now_s()
        fault = r.read_until_fault(max_s=3.0)
        # its counter stopped: the repeated frames are not taken as a sign of life
        assert isinstance(fault, StaleData) and "INVB_STAT" in str(fault), fault
        assert fault.t_s is not None and fault.t_s - t_freeze_s < 1.0 + 0.3
        assert r.bench.stats["stale_counter_frames"] > 10
    finally:
        r.close()


def test_bus_off(rig: Rig) -> None:
    rig.running()
    assert rig.emulator.bus_off() is True  # the virtual bus carries the error frame
    assert rig.read_until_fault().limit == "bus_off"
    sent = rig.emulator.stats["frames_sent"]
    assert rig.sniffer.wait_until(lambda: rig.emulator.command_timed_out, 2.0)
    assert rig.emulator.stats["frames_sent"] == sent  # off the bus: nothing more
    rig.emulator.bus_off(False)
    rig.sniffer.wait_frames(XDCR, 5)
    rig.bench.reset()
    rig.bench.read(0.05)
    assert rig.bench.fault is None
