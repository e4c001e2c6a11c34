"""Issue 10 end to end, on python-can's virtual bus against the emulator: a bench in two DBC
files (one included), IEEE float, signed and multiplexed signals, periods from the DBC, two
fault words with bit names, channels the drive does not have."""

from __future__ import annotations

import copy
import math
import struct
import uuid
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from sequences import compile_sequence, parse_sequence
from service.bench.canbus import CanBench, open_can_bench
from service.bench.canbus.faultbus import FaultInjectingBus
from service.bench.commands import CommandUpdate, Setpoint
from service.bench.port import BenchFault, SampleBlock, StaleData
from service.engine.execute import execute
from service.engine.records import MemorySink
from tests.can_fixtures import LAB, write_lab
from tests.can_helpers import Sniffer

ONE_POINT: dict[str, Any] = {
    "name": "one-point",
    "version": 1,
    "steps": [
        {"type": "set_decoupling", "mode": "p12"},
        {
            "type": "efficiency_map",
            "speeds_rpm": [600],
            "torques_nm": [15],
            "steady": {"max_s": 4, "min_s": 0.5},
            "measure": {"window_s": 0.5},
        },
    ],
}


def _open(path: Path) -> CanBench:
    return open_can_bench(path, interface="virtual", emulate=True, seed=2)


def test_negative_float_and_signed_values_and_multiplexed_pages(tmp_path: Path) -> None:
    channel = f"drivebench-{uuid.uuid4().hex[:8]}"
    sniffer = Sniffer(channel)
    bench = open_can_bench(write_lab(tmp_path), channel=channel, emulate=True, seed=2)
    with bench:
        bench.command(
            CommandUpdate(
                speed_rpm=Setpoint.step(-500.0),
                drive_torque_nm=Setpoint.step(-10.0),
                enabled=True,
            )
        )
        bench.read(1.0)
        block = bench.read(0.3)
        stats = dict(bench.stats)
        sniffer.wait_frames(0x301, 4)
    sniffer.close()
    # on the bus: TorqueRef -10.0 as float32, SpeedRef -500.0 as float32 (before: 0.0), both
    # pages of the multiplexed status
    inv = [bytes(m.data) for _, m in sniffer.of(0x300)]
    dyn = [bytes(m.data) for _, m in sniffer.of(0x400)]
    assert struct.pack("<f", -10.0) + bytes.fromhex("0101") in {d[:6] for d in inv}
    assert struct.pack("<f", -500.0) in {d[:4] for d in dyn}
    assert {m.data[0] for _, m in sniffer.of(0x301)} == {1, 2}
    ch = block.channels
    # the commands went on the bus with their sign (before: as 0.0) and the emulated bed
    # followed them
    assert np.all(ch["drive_torque_cmd_nm"] == -10.0) and np.all(ch["speed_cmd_rpm"] == -500.0)
    assert float(np.mean(ch["speed_rpm"])) == pytest.approx(-500.0, abs=10.0)
    assert float(np.mean(ch["torque_nm"])) < -8.0
    # both pages of the multiplexed status arrive and decode; nothing is malformed
    for name in ("dc_voltage_v", "dc_current_a", "winding_temp_c"):
        assert np.isfinite(ch[name]).all(), name
    assert stats["malformed_frames"] == 0 and stats["frames_received"] > 100
    # the channel the drive does not have is NaN, every sample
    assert np.isnan(ch["housing_temp_c"]).all()


def test_fault_words_and_their_bits_reach_the_runs_events(tmp_path: Path) -> None:
    with _open(write_lab(tmp_path)) as bench:
        plan = compile_sequence(parse_sequence(ONE_POINT), bench.ratings)
        emulator = bench.emulator
        assert emulator is not None

        def fault_once(block: SampleBlock) -> None:
            if block.t_end_s > 0.3 and not emulator.command_timed_out:
                emulator.inject_fault(0b1001, 0)  # OverCurrent, DcLinkOverVoltage
                emulator.inject_fault(0x8000, 1)  # Watchdog

        sink = MemorySink()
        outcome = execute(bench, plan, sink, on_block=fault_once)
    assert outcome.state == "aborted" and "drive_fault" in (outcome.reason or "")
    fault = next(e for e in sink.events if e.kind == "fault")
    assert fault.data["limit"] == "drive_fault"
    assert fault.data["fault_words"] == {"INV_STAT.FaultWord1": 9, "INV_STAT.FaultWord2": 0x8000}
    assert fault.data["fault_bits"] == {
        "INV_STAT.FaultWord1": ["OverCurrent", "DcLinkOverVoltage"],
        "INV_STAT.FaultWord2": ["Watchdog"],
    }
    assert "FaultWord1=0x0009 (OverCurrent, DcLinkOverVoltage)" in fault.message


def test_a_bench_without_dc_current_measures_with_efficiency_nan_and_says_why(
    tmp_path: Path,
) -> None:
    lab = copy.deepcopy(LAB)
    del lab["measurements"]["dc_current_a"]
    lab["measurements"]["unavailable"] = ["dc_current_a", "housing_temp_c"]
    with _open(write_lab(tmp_path, lab=lab)) as bench:
        plan = compile_sequence(parse_sequence(ONE_POINT), bench.ratings)
        sink = MemorySink()
        outcome = execute(bench, plan, sink)
    # no stale-data alarm on the missing channels, no crash: the point is measured
    assert outcome.state == "completed", outcome.reason
    (point,) = sink.points
    assert math.isnan(point.efficiency) and math.isnan(point.p_elec_w)
    assert point.p_mech_w > 0 and point.steady
    assert point.evidence["efficiency"].startswith("NaN: the bench does not measure dc_current_a")
    assert "dc_current_a" not in point.stats and "housing_temp_c" not in point.stats
    # the default steady criterion on dc_current_a was dropped, and the run says so
    assert any(e.kind == "info" and "dc_current_a not judged" in e.message for e in sink.events)


def test_a_fault_word_set_while_the_bench_runs_latches_drive_fault(tmp_path: Path) -> None:
    with _open(write_lab(tmp_path)) as bench:
        bench.read(0.1)
        assert bench.emulator is not None
        bench.emulator.inject_fault(0b0100, 0)
        with pytest.raises(BenchFault) as info:
            for _ in range(20):
                bench.read(0.05)
    assert info.value.limit == "drive_fault"
    assert info.value.details["fault_bits"] == {"INV_STAT.FaultWord1": ["bit 2"]}


class _DropPage(FaultInjectingBus):
    """The emulated inverter's bus, losing one page of a multiplexed message on demand."""

    drop: tuple[int, int] | None = None  # (frame id, page)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.drop is not None and (msg.arbitration_id, msg.data[0]) == self.drop:
            return
        super().send(msg, timeout)


def test_a_page_that_stops_while_the_others_go_on_is_stale_data(tmp_path: Path) -> None:
    buses: list[_DropPage] = []

    def wrap(bus: Any) -> _DropPage:
        buses.append(_DropPage(bus))
        return buses[-1]

    path = write_lab(tmp_path)
    with open_can_bench(path, emulate=True, seed=2, emulator_bus_wrapper=wrap) as bench:
        bench.read(0.3)  # both pages arrive: no fault
        t_drop = bench.bench_now_s()
        buses[0].drop = (0x301, 2)  # the page with the temperature and the fault words
        with pytest.raises(StaleData) as info:
            for _ in range(40):
                bench.read(0.05)
    # page 1 went on: a timeout per message would have held the last temperature for ever
    assert "INV_STAT[2]" in str(info.value)
    assert info.value.t_s is not None and info.value.t_s - t_drop < 0.25 + 0.15
