"""Faults injected on the virtual bus: silence, bus-off, error frames, send errors, a stalled
transmit loop, a dead receive thread, malformed frames; recovery only after an operator reset.

The fault-injecting bus (``service.bench.canbus.faultbus``) wraps the bench's or the emulator's
real virtual bus; a sniffer on the same channel sees what actually went on the wire.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from service.bench.canbus import Mode
from service.bench.commands import CommandUpdate, Setpoint
from service.bench.port import BenchFault, StaleData
from tests.can_helpers import (
    DRIVE_CMD,
    DRIVE_STAT,
    DYNO_CMD,
    XDCR,
    Rig,
    open_rig,
    relaxed_profile,
    retried_if_this_process_stalls,
)

STAT_PERIOD_S = 0.020  # receive.DB_DRIVE_STAT.period_s of drivebench-default
TX_PERIOD_S = 0.005


@pytest.fixture(scope="module")
def relaxed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return relaxed_profile(tmp_path_factory.mktemp("profiles"), timeout_s=1.0)


@pytest.fixture
def rig(relaxed: Path) -> Iterator[Rig]:
    """drivebench-default with relaxed (1 s) receive timeouts. The tests whose subject is a
    receive timeout as shipped get theirs from ``retried_if_this_process_stalls``."""
    r = open_rig(profile=relaxed)
    try:
        yield r
    finally:
        r.close()


@retried_if_this_process_stalls()
def test_silent_drive_stops_within_three_receive_periods_plus_ramp(shipped: Rig) -> None:
    rig = shipped  # drivebench-default as shipped (see the decorator)
    bench = rig.bench
    rig.running(torque_nm=10.0)
    rig.emulator_bus.drop_ids = {DRIVE_STAT}  # the inverter falls silent, the rest talks
    fault = rig.read_until_fault()
    assert isinstance(fault, StaleData) and "DB_DRIVE_STAT" in str(fault)
    # the bench's own evidence (a sniffer's time stamps would add this test's scheduling):
    # the silence is found within timeout_s plus one check period, which is 3 receive periods,
    # except for what the bench's loop itself ran late (reported; never excused)
    timeout_s = bench.profile.rx["DB_DRIVE_STAT"].timeout_s
    check_s = bench.profile.model.supervision.check_period_s
    assert timeout_s + check_s <= 3 * STAT_PERIOD_S
    late_s = bench.stats["tx_max_late_us"] * 1e-6
    assert fault.value is not None and fault.t_s is not None
    assert timeout_s < fault.value <= timeout_s + check_s + late_s + 0.001, bench.stats
    bench.safe_stop()
    assert bench.mode is Mode.STOPPED, (bench.fault, bench.stats)
    rig.sniffer.wait_frames(DYNO_CMD, 2)  # frames sent after the stop completed
    # on the wire (generous margins: the sniffer's clock is this busy process's): the ramp
    # starts at once and reaches zero torque after torque / torque_ramp_nm_per_s
    t_fault = time.monotonic() - bench.bench_now_s() + fault.t_s
    after = rig.torques(since=t_fault - 0.010)
    t_ramp = next(t for t, tq in after if tq < 10.0 - 1e-6)
    t_zero = next(t for t, tq in after if tq == 0.0)
    ramp_s = 10.0 / bench.profile.model.safe_stop.torque_ramp_nm_per_s
    assert t_ramp - t_fault < 0.050
    assert t_zero - t_ramp <= ramp_s + 0.050
    ramp = [tq for t, tq in after if t_ramp <= t <= t_zero]
    assert all(b <= a for a, b in itertools.pairwise(ramp))
    # the speed ramps down after the torque, then the drives are disabled
    dyno = rig.codec.tx["DB_DYNO_CMD"]
    last = dyno.decode(rig.sniffer.of(DYNO_CMD)[-1][1].data)
    assert last.channels["speed_rpm"] == 0.0 and last.enabled is False


@retried_if_this_process_stalls(drop_all_at_start=True)
def test_no_frame_before_the_first_is_stale_data(silent: Rig) -> None:
    with pytest.raises(StaleData, match="no frame yet"):
        silent.bench.read(0.01)


def assert_nothing_more_sent(rig: Rig) -> None:
    """No command frame is sent while a few measurement frames arrive (by count, not by the
    sniffer's clock: call once the drive's command timeout shows no frame is in flight)."""
    sent, on_wire = rig.bench.stats["frames_sent"], len(rig.sniffer.of(DRIVE_CMD))
    rig.sniffer.wait_frames(XDCR, 10)
    assert rig.bench.stats["frames_sent"] == sent
    assert len(rig.sniffer.of(DRIVE_CMD)) == on_wire


def test_bus_off_error_frame_latches_and_stops_commands(rig: Rig) -> None:
    rig.running()
    # SocketCAN reports bus-off as an error frame with CAN_ERR_BUSOFF (0x40) in its id
    rig.sniffer.send(can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8)))
    fault = rig.read_until_fault()
    assert fault.limit == "bus_off"
    assert rig.sniffer.wait_until(lambda: rig.emulator.command_timed_out, 2.0)
    assert_nothing_more_sent(rig)  # the drive's own timeout took over
    with pytest.raises(BenchFault, match="error frame 0x40"):
        rig.bench.read(0.01)


def test_bus_state_error_is_bus_off(rig: Rig) -> None:
    rig.running()
    rig.bench_bus.set_state(can.BusState.ERROR)
    assert rig.read_until_fault().limit == "bus_off"
    assert rig.sniffer.wait_until(lambda: rig.emulator.command_timed_out, 2.0)
    assert_nothing_more_sent(rig)


def test_error_frame_is_a_bus_error(rig: Rig) -> None:
    rig.running()
    rig.sniffer.send(can.Message(arbitration_id=0x04, is_error_frame=True, data=bytes(8)))
    assert rig.read_until_fault().limit == "bus_error"


def test_send_errors(rig: Rig) -> None:
    rig.running()
    rig.bench_bus.fail_sends = 1  # one transient error: counted, no fault
    rig.bench.read(0.05)
    assert rig.bench.stats["send_errors"] == 1 and rig.bench.fault is None
    rig.bench_bus.fail_sends = -1  # every send fails from now on
    fault = rig.read_until_fault()
    assert fault.limit == "send_error" and "3 send errors in a row" in str(fault)
    assert rig.bench.mode is Mode.SILENT


def test_an_exception_in_the_transmit_loop_latches_transmit_error(rig: Rig) -> None:
    rig.running(torque_nm=10.0)
    # an interface (or a frame) raising something no send error handler expects
    rig.bench_bus.raise_on_send(TypeError("driver bug: unexpected payload type"))
    fault = rig.read_until_fault()
    assert fault.limit == "transmit_error" and "driver bug" in str(fault)
    assert rig.bench.mode is Mode.SILENT
    sent = rig.bench.stats["frames_sent"]
    assert rig.sniffer.wait_until(lambda: rig.emulator.command_timed_out, 2.0)
    rig.sniffer.wait_frames(XDCR, 5)
    assert rig.bench.stats["frames_sent"] == sent  # the loop ended: nothing more is sent
    with pytest.raises(BenchFault, match="transmit loop failed"):
        rig.bench.read(0.01)
    rig.bench.reset()  # restarts the transmit thread
    assert rig.sniffer.wait_until(lambda: not rig.emulator.command_timed_out, 2.0)
    rig.bench.read(0.02)
    assert rig.bench.stats["frames_sent"] > sent


def test_stalled_transmit_loop_trips_the_drives_command_timeout(rig: Rig) -> None:
    rig.running(torque_nm=10.0)
    assert rig.emulator.latest["drive_torque_cmd_nm"] == pytest.approx(10.0, abs=0.02)
    rig.bench_bus.stall_sends()  # the transmit thread blocks inside send()
    assert rig.sniffer.wait_until(lambda: rig.emulator.command_timed_out, 2.0)
    rig.sniffer.wait_frames(XDCR, 2)
    assert rig.emulator.latest["drive_torque_cmd_nm"] == 0.0  # torque to zero by the drive
    assert rig.read_until_fault().limit == "transmit_stall"
    rig.bench_bus.release_sends()
    t_release = time.monotonic()
    rig.sniffer.wait_frames(XDCR, 10)
    # at most the one frame that was stuck in send(); then the bench stays silent and the
    # drive times out again
    assert len(rig.sniffer.of(DRIVE_CMD, since=t_release)) <= 1
    assert rig.sniffer.wait_until(lambda: rig.emulator.command_timed_out, 2.0)
    # operator reset: commands (safe values) flow again and the drive's timeout clears
    rig.bench.reset()
    assert rig.sniffer.wait_until(lambda: not rig.emulator.command_timed_out, 2.0)
    rig.bench.read(0.02)


def test_malformed_and_short_frames_are_counted_and_ignored(rig: Rig) -> None:
    rig.running()
    # payloads that would read as -2000 rpm (raw -20000 = 0xB1E0) if they were accepted
    bad = [
        can.Message(arbitration_id=XDCR, is_extended_id=False, data=bytes.fromhex("0000e0")),
        can.Message(arbitration_id=XDCR, is_extended_id=False, data=bytes.fromhex("0000e0b1ffff")),
        can.Message(arbitration_id=XDCR, is_extended_id=True, data=bytes.fromhex("0000e0b1")),
        can.Message(arbitration_id=DRIVE_STAT, is_extended_id=False, data=b""),
    ]
    for msg in bad * 3:
        rig.sniffer.send(msg)
    rig.sniffer.send(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8)))
    assert rig.sniffer.wait_until(lambda: rig.bench.stats["malformed_frames"] >= 12, 2.0)
    blk = rig.bench.read(0.05)
    assert rig.bench.stats["malformed_frames"] == 12
    assert rig.bench.stats["unknown_frames"] >= 1
    assert rig.bench.fault is None
    assert blk["speed_rpm"].min() > 100.0  # nothing of the bad frames got through


@retried_if_this_process_stalls()
def test_recovery_only_after_an_operator_reset(shipped: Rig) -> None:
    rig = shipped  # drivebench-default as shipped (see the decorator)
    rig.running()
    rig.emulator.silence()
    assert isinstance(rig.read_until_fault(), StaleData)
    rig.emulator.unsilence()
    rig.sniffer.wait_frames(XDCR, 10)
    with pytest.raises(StaleData):  # the data is back, the fault stays latched
        rig.bench.read(0.01)
    rig.bench.command(CommandUpdate(drive_torque_nm=Setpoint.step(5.0), enabled=True))
    assert rig.bench.mode is not Mode.RUN  # no commands while latched
    rig.bench.reset()
    assert rig.bench.fault is None and not rig.bench.commands.enabled
    rig.bench.read(0.05)
    rig.bench.command(CommandUpdate(speed_rpm=Setpoint.step(100.0), enabled=True))
    assert rig.bench.mode is Mode.RUN
    rig.bench.read(0.05)


@retried_if_this_process_stalls()
def test_after_a_reset_nothing_from_before_it_is_read(shipped: Rig) -> None:
    rig = shipped  # drivebench-default as shipped (see the decorator)
    rig.running(torque_nm=10.0)
    t_silent = rig.bench.bench_now_s()
    rig.emulator.silence()
    assert isinstance(rig.read_until_fault(), StaleData)
    rig.emulator.unsilence()
    rig.sniffer.wait_frames(XDCR, 5)
    t_reset = rig.bench.bench_now_s()
    rig.bench.reset()
    # the next block starts at the reset, not where the last read stopped (which would hold
    # the values of before the silence through it), and every value in it is a fresh frame's
    blk = rig.bench.read(0.05)
    assert blk.t_s[0] >= t_reset > t_silent
    assert all(np.isfinite(blk[ch]).all() for ch in ("speed_rpm", "dc_voltage_v", "winding_temp_c"))
    assert blk["drive_torque_cmd_nm"].max() == 0.0 and rig.bench.fault is None


def test_drive_fault_signal(rig: Rig) -> None:
    rig.running()
    rig.emulator.inject_fault(5)
    fault = rig.read_until_fault()
    assert fault.limit == "drive_fault" and fault.value == 5.0


def test_receive_error_is_latched(rig: Rig) -> None:
    rig.running()
    rig.bench_bus.raise_on_recv(can.CanOperationError("injected receive error"))
    fault = rig.read_until_fault()
    assert fault.limit == "receive_error"
    assert rig.bench._rx.alive()  # an interface error is handled; the thread lives on


class _ThreadKill(BaseException):
    """Escapes the Notifier's ``except Exception``: the receive thread dies."""


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_dead_receive_thread_found_within_half_a_second(rig: Rig) -> None:
    # receive timeouts are 1 s here: the 0.5 s can only be met by the liveness check
    assert min(s.timeout_s for s in rig.bench.profile.rx.values()) == 1.0
    rig.running()
    t_kill_s = rig.bench.bench_now_s()
    rig.bench_bus.raise_on_recv(_ThreadKill())
    fault = rig.read_until_fault(max_s=1.0)
    assert fault.limit == "receive_thread"
    # by the bench's clock: the thread dies at its next recv (frames every 5 ms), and is
    # found at the next check (every check_period_s, unless the loop ran late)
    assert fault.t_s is not None and fault.t_s - t_kill_s < 0.5
    rig.bench.reset()  # restarts the receive thread
    rig.bench.read(0.05)


@retried_if_this_process_stalls()
def test_engine_run_over_can_aborts_on_stale_data(shipped: Rig) -> None:
    from sequences.steps import BeginPoint, ChannelCriterion, SetPoint, SteadyCriteria, WaitSteady
    from service.engine.records import MemorySink
    from service.engine.runner import Runner

    rig = shipped  # drivebench-default as shipped (see the decorator)

    criteria = SteadyCriteria(
        channels=(ChannelCriterion("speed_rpm", max_slope_per_s=0.001, band=0.001),), window_s=0.5
    )  # never steady: the run is still waiting when the drive falls silent
    steps = [
        BeginPoint(
            index=0,
            kind="setpoint",
            label="500 rpm 10 N m",
            speed_rpm=500.0,
            torque_nm=10.0,
            quadrant="motoring",
        ),
        SetPoint(
            speed_rpm=500.0, torque_nm=10.0, speed_ramp_rpm_per_s=5000.0, torque_ramp_nm_per_s=200.0
        ),
        WaitSteady(criteria, min_s=0.1, max_s=30.0),
    ]
    rig.bench.inject_stale_data(after_s=rig.bench.time_s + 0.4)
    outcome = Runner(rig.bench, steps, MemorySink(), block_s=0.05).run()
    assert outcome.state == "aborted"  # the engine's Ending; the run lifecycle maps it
    assert outcome.reason is not None and "stale_data" in outcome.reason
    assert not rig.bench.commands.enabled and rig.bench.mode is Mode.STOPPED


@retried_if_this_process_stalls()
def test_a_slow_transmit_loop_does_not_delay_stale_data(shipped: Rig) -> None:
    """Every send takes 12 ms, so the transmit loop wakes late all the time, while the receive
    thread keeps receiving: that is no process stall, and no timeout is extended by it."""
    rig = shipped  # drivebench-default as shipped (see the decorator)
    rig.running(torque_nm=10.0)
    rig.bench_bus.send_delay_s = 0.012
    rig.sniffer.wait_frames(DRIVE_STAT, 2)
    rig.emulator_bus.drop_ids = {DRIVE_STAT}
    fault = rig.read_until_fault()
    assert isinstance(fault, StaleData) and "DB_DRIVE_STAT" in str(fault)
    assert fault.t_s is not None
    t_fault = time.monotonic() - rig.bench.bench_now_s() + fault.t_s
    t_last = rig.sniffer.of(DRIVE_STAT)[-1][0]
    timeout_s = rig.bench.profile.rx["DB_DRIVE_STAT"].timeout_s
    # detection: the timeout, plus one loop pass (two 12 ms sends), plus a margin for this
    # busy process (nothing is excused: before issue 5 every late pass was, and the silent
    # drive was found after ~600 ms)
    assert t_fault - t_last < timeout_s + 4 * 0.012 + 0.050


def test_the_emulators_command_timeout_fires_though_its_loop_runs_late(rig: Rig) -> None:
    rig.running(torque_nm=10.0)
    rig.emulator_bus.send_delay_s = 0.012  # the emulator's loop wakes late all the time
    rig.sniffer.wait_frames(XDCR, 2)
    rig.bench_bus.stall_sends()  # command frames stop
    assert rig.sniffer.wait_until(lambda: rig.emulator.command_timed_out, 2.0)
    t_seen = time.monotonic()
    t_last = rig.sniffer.of(DRIVE_CMD)[-1][0]
    timeout_s = rig.bench.profile.model.emulator.command_timeout_s
    # the timeout (nothing excused), one loop pass (three 12 ms sends), a margin for this busy
    # process (the sniffer's and this thread's scheduling)
    assert t_seen - t_last < timeout_s + 3 * 0.012 + 0.05
