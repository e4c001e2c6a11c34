"""The device protocol over python-can's virtual bus, played by the emulator: the start-up
sequence against the enable lockout, a violated lockout and a start-up wait that times out
(both a ``protocol`` fault naming the signal and its value), the direction bit in the raw
frames, polled messages answered only when asked, the fault clear on a reset, the shut-down
sequence in the safe stop, and the emulator's transport latency."""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from service.bench.canbus import CanBench, open_can_bench
from service.bench.canbus.codec import ProfileCodec
from service.bench.canbus.profile import PROFILES_DIR
from service.bench.commands import CommandUpdate, Setpoint
from service.bench.port import BenchFault
from tests.can_helpers import Sniffer

PMA_COMMAND, PMA_PARAM_CMD, PMA_STATES = 0x2C0, 0x2C1, 0x2AA
ODX_BUS_VI, ODX_TEMPERATURE = 0x77, 0x75
XDCR = 0x210
#: receive timeouts here: the subject is the protocol, not a loaded machine's gaps
RX_TIMEOUT_S = 1.0


def _profile(
    tmp_path: Path, name: str, edit: Callable[[dict[str, Any]], None] | None = None
) -> Path:
    data = yaml.safe_load((PROFILES_DIR / f"{name}.yaml").read_text())
    data["dbc"] = str(PROFILES_DIR / data["dbc"])
    for spec in data["receive"].values():
        spec["timeout_s"] = RX_TIMEOUT_S
    if edit is not None:
        edit(data)
    path = tmp_path / f"{name}-{uuid.uuid4().hex[:6]}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


class Rig:
    def __init__(self, path: Path, **kwargs: Any) -> None:
        self.channel = f"proto-{uuid.uuid4().hex[:8]}"
        self.sniffer = Sniffer(self.channel)
        self.bench: CanBench = open_can_bench(path, channel=self.channel, seed=2, **kwargs)
        assert self.bench.emulator is not None
        self.emulator = self.bench.emulator
        self.codec = ProfileCodec(self.bench.profile)

    def close(self) -> None:
        self.bench.close()
        self.sniffer.close()


@pytest.fixture
def rigs() -> Iterator[Callable[..., Rig]]:
    opened: list[Rig] = []

    def make(path: Path, **kwargs: Any) -> Rig:
        opened.append(Rig(path, **kwargs))
        return opened[-1]

    yield make
    for r in opened:
        r.close()


def _states(rig: Rig, since: float = 0.0) -> list[tuple[float, dict[str, float]]]:
    c = rig.bench.profile.db.get_message_by_name("PMA_INTERNAL_STATES")
    return [
        (t, c.decode(m.data, decode_choices=False))  # type: ignore[misc]
        for t, m in rig.sniffer.of(PMA_STATES, since)
    ]


def test_startup_clears_faults_and_waits_out_the_enable_lockout(
    rigs: Callable[..., Rig], tmp_path: Path
) -> None:
    rig = rigs(_profile(tmp_path, "cm-pm-inverter"))
    assert rig.bench.fault is None
    assert rig.emulator.device.state == "ready" and not rig.emulator.device.locked
    # the fault clear went out once, before the enable = 0 frames of the hold
    clears = rig.sniffer.of(PMA_PARAM_CMD)
    assert len(clears) == 1 and clears[0][1].data[:3] == bytes([20, 0, 1])
    states = _states(rig)
    locked = [t for t, s in states if s["InverterEnableLockout"] == 1]
    ready = [t for t, s in states if s["VsmState"] == 5 and s["InverterEnableLockout"] == 0]
    assert locked and ready and ready[0] - locked[0] >= 0.45  # 0.5 s of enable off
    rig.bench.command(CommandUpdate(speed_rpm=Setpoint.ramp(300.0, 3000.0), enabled=True))
    assert rig.bench.fault is None and rig.emulator.device.state == "running"
    assert rig.emulator.device.refused == 0


def test_a_violated_enable_lockout_faults_naming_the_lockout_flag(
    rigs: Callable[..., Rig], tmp_path: Path
) -> None:
    def too_short(d: dict[str, Any]) -> None:  # enable = 0 for 0.1 s only, no wait after it
        d["protocol"]["startup"] = [{"hold": {"PMA_COMMAND.InverterEnable": 0}, "for_s": 0.1}]

    rig = rigs(_profile(tmp_path, "cm-pm-inverter", too_short))
    assert rig.bench.fault is None
    with pytest.raises(BenchFault) as info:
        rig.bench.command(CommandUpdate(drive_torque_nm=Setpoint.step(10.0), enabled=True))
    fault = info.value
    assert fault.limit == "protocol" and fault.value == 1.0
    assert "protocol.enable.0: PMA_INTERNAL_STATES.InverterEnableLockout is 1" in str(fault)
    assert "expected equals 0" in str(fault)
    assert rig.bench.fault is fault  # latched: the run stops through the safe stop
    assert rig.emulator.device.refused >= 1
    assert abs(rig.emulator.latest.get("drive_torque_cmd_nm", 0.0)) < 1e-9  # no torque


def test_a_startup_wait_that_times_out_faults_naming_signal_and_value(
    rigs: Callable[..., Rig], tmp_path: Path
) -> None:
    def running_at_startup(d: dict[str, Any]) -> None:  # a state the disabled drive never has
        d["protocol"]["startup"][3]["equals"] = 6

    rig = rigs(_profile(tmp_path, "cm-pm-inverter", running_at_startup))
    fault = rig.bench.fault
    assert fault is not None and fault.limit == "protocol" and fault.value == 5.0
    assert "protocol.startup.3: PMA_INTERNAL_STATES.VsmState is 5 (VSM_READY) after 0.5 s" in (
        str(fault)
    )
    assert "expected equals 6 (MOTOR_RUNNING)" in str(fault)
    with pytest.raises(BenchFault, match="VsmState is 5"):
        rig.bench.read(0.01)


def test_the_direction_bit_carries_the_sign_of_the_torque_on_the_bus(
    rigs: Callable[..., Rig], tmp_path: Path
) -> None:
    rig = rigs(_profile(tmp_path, "cm-pm-inverter"))
    bench = rig.bench
    bench.command(CommandUpdate(speed_rpm=Setpoint.ramp(500.0, 5000.0), enabled=True))
    bench.read(0.3)
    for torque_nm, direction in ((-15.0, 0), (15.0, 1)):
        bench.command(CommandUpdate(drive_torque_nm=Setpoint.step(torque_nm)))
        t0 = time.monotonic()
        blk = bench.read(0.5)
        frames = [m for t, m in rig.sniffer.of(PMA_COMMAND, t0 + 0.05)]
        assert frames
        for m in frames:  # raw bytes: TorqueCmd 0|16 (0.1 N m), DirectionCmd bit 32
            assert int.from_bytes(m.data[0:2], "little") == 150
            assert m.data[4] & 1 == direction
        # the shaft follows the sign: the emulated inverter read it back from the bit
        assert blk["torque_nm"][-100:].mean() == pytest.approx(torque_nm, abs=0.6)
    bench.safe_stop()


def test_polled_messages_are_sent_only_when_asked_by_remote_frame(
    rigs: Callable[..., Rig], tmp_path: Path
) -> None:
    rig = rigs(_profile(tmp_path, "odx-float-drive"))
    bench = rig.bench
    bench.command(CommandUpdate(speed_rpm=Setpoint.ramp(400.0, 4000.0), enabled=True))
    bench.read(0.5)
    t0 = time.monotonic()
    blk = bench.read(0.5)
    frames = rig.sniffer.of(ODX_BUS_VI, t0)
    asks = [t for t, m in frames if m.is_remote_frame]
    assert 35 <= len(asks) <= 60  # every 10 ms
    # the answer to a remote frame sent just before t0 may arrive after it: it was asked for
    answers = [t for t, m in frames if not m.is_remote_frame and t >= asks[0]]
    assert 0 <= len(asks) - len(answers) <= 3  # one answer per remote frame, none unasked
    temps = rig.sniffer.of(ODX_TEMPERATURE, t0)
    assert 3 <= sum(m.is_remote_frame for _, m in temps) <= 7  # every 100 ms
    assert blk["dc_voltage_v"].mean() == pytest.approx(400.0, abs=5.0)  # float, polled
    assert rig.emulator.stats["polls_answered"] > 0
    bench.safe_stop()


def test_a_polled_device_that_stops_answering_is_stale(
    rigs: Callable[..., Rig], tmp_path: Path
) -> None:
    def tight(d: dict[str, Any]) -> None:
        d["receive"]["ODX_GET_BUS_VI"]["timeout_s"] = 0.2

    rig = rigs(_profile(tmp_path, "odx-float-drive", tight))
    rig.bench.read(0.05)
    rig.emulator.silence(["ODX_GET_BUS_VI"])
    with pytest.raises(BenchFault, match="ODX_GET_BUS_VI") as info:
        for _ in range(100):
            rig.bench.read(0.02)
    assert info.value.limit == "stale_data"


def test_a_reset_runs_the_startup_again_and_its_fault_clear_clears_the_drive(
    rigs: Callable[..., Rig], tmp_path: Path
) -> None:
    rig = rigs(_profile(tmp_path, "cm-pm-inverter"))
    rig.emulator.inject_fault(0x0040)
    with pytest.raises(BenchFault) as info:
        for _ in range(100):
            rig.bench.read(0.02)
    assert info.value.limit == "drive_fault"
    assert rig.emulator.device.state == "fault"
    rig.bench.reset()  # the start-up sequence: fault clear, enable lockout, ready
    assert rig.bench.fault is None
    assert len(rig.sniffer.of(PMA_PARAM_CMD)) == 2
    assert rig.emulator.device.state == "ready"
    rig.bench.command(CommandUpdate(enabled=True))
    assert rig.emulator.device.state == "running"
    rig.bench.read(0.1)


def test_the_safe_stop_runs_the_shutdown_sequence_and_never_raises(
    rigs: Callable[..., Rig], tmp_path: Path
) -> None:
    def never_ready(d: dict[str, Any]) -> None:
        d["protocol"]["shutdown"][0]["equals"] = 7  # BLINK_FAULT: never comes

    good = rigs(_profile(tmp_path, "cm-pm-inverter"))
    good.bench.command(CommandUpdate(speed_rpm=Setpoint.ramp(300.0, 3000.0), enabled=True))
    good.bench.read(0.2)
    good.bench.safe_stop()
    assert good.bench.fault is None and good.emulator.device.state == "ready"
    # the next enable runs the start-up again (the lockout wait included) before enabling
    n_clear = len(good.sniffer.of(PMA_PARAM_CMD))
    good.bench.command(CommandUpdate(enabled=True))
    assert len(good.sniffer.of(PMA_PARAM_CMD)) == n_clear + 1
    assert good.emulator.device.state == "running"

    bad = rigs(_profile(tmp_path, "cm-pm-inverter", never_ready))
    bad.bench.command(CommandUpdate(enabled=True))
    bad.bench.safe_stop()  # does not raise
    bad.bench.safe_stop()
    fault = bad.bench.fault
    assert fault is not None and fault.limit == "protocol"
    assert "protocol.shutdown.0: PMA_INTERNAL_STATES.VsmState is 5" in str(fault)
    assert bad.emulator.device.state == "ready"  # the drives were disabled all the same


def _response_s(rig: Rig) -> float:
    """From the first frame of a torque step to the first transducer frame that shows it."""
    bench = rig.bench
    bench.command(CommandUpdate(speed_rpm=Setpoint.ramp(300.0, 3000.0), enabled=True))
    bench.read(0.4)
    t0 = time.monotonic()
    bench.command(CommandUpdate(drive_torque_nm=Setpoint.step(20.0)))
    bench.read(0.3)
    codec = rig.codec.rx["DB_XDCR"]
    cmd = next(t for t, m in rig.sniffer.of(0x2C0, t0) if m.data[0] > 0)
    seen = next(
        t for t, m in rig.sniffer.of(XDCR, cmd) if codec.decode(m.data).channels["torque_nm"] > 5.0
    )
    return seen - cmd


def test_the_emulator_s_transport_latency_delays_the_response(
    rigs: Callable[..., Rig], tmp_path: Path
) -> None:
    path = _profile(tmp_path, "cm-pm-inverter")
    direct = _response_s(rigs(path))
    slow = _response_s(rigs(path, emulator_latency_s=0.030))
    assert slow - direct >= 0.050, (direct, slow)


def test_a_polled_message_answered_to_a_request_message(
    rigs: Callable[..., Rig], tmp_path: Path
) -> None:
    """``mode: request``: the bench sends a request message of its own, the device answers."""
    dbc = (PROFILES_DIR / "odx_float_drive.dbc").read_text()
    request = (
        "BO_ 127 ODX_REQUEST: 2 HOST\n"
        ' SG_ ReqIndex : 0|8@1+ (1,0) [0|255] "" ODX\n'
        ' SG_ ReqPad : 8|8@1+ (1,0) [0|255] "" ODX\n\n'
    )
    at = dbc.index("CM_ ")
    (tmp_path / "odx_req.dbc").write_text(dbc[:at] + request + dbc[at:])

    def by_request(d: dict[str, Any]) -> None:
        d["dbc"] = str(tmp_path / "odx_req.dbc")
        d["protocol"]["polled"]["ODX_GET_TEMPERATURE"] = {
            "period_s": 0.05,
            "mode": "request",
            "request": {"ODX_REQUEST.ReqIndex": 21, "ODX_REQUEST.ReqPad": 0},
        }

    rig = rigs(_profile(tmp_path, "odx-float-drive", by_request))
    t0 = time.monotonic()
    blk = rig.bench.read(0.5)
    requests = rig.sniffer.of(127, t0)
    answers = rig.sniffer.of(ODX_TEMPERATURE, t0)
    assert 7 <= len(requests) <= 13 and all(m.data == bytes([21, 0]) for _, m in requests)
    assert not any(m.is_remote_frame for _, m in answers)
    assert 0 <= len(requests) - len(answers) <= 2
    assert blk["winding_temp_c"].mean() == pytest.approx(25.0, abs=2.0)


def test_the_cia402_protocol_runs_on_a_drive_without_dc_current(
    rigs: Callable[..., Rig], tmp_path: Path
) -> None:
    """co402-drive as shipped: it measures no DC current (``measurements.unavailable``), and
    its protocol (NMT start, fault reset and shutdown by controlword, enable operation) runs;
    the missing channel is NaN in every block."""
    rig = rigs(_profile(tmp_path, "co402-drive"))
    assert rig.bench.fault is None
    nmt = rig.sniffer.of(0x000)
    assert len(nmt) == 1 and nmt[0][1].data == bytes([1, 5])  # start node 5
    words = [int.from_bytes(m.data[:2], "little") for _, m in rig.sniffer.of(0x205)]
    assert 128 in words and words[-1] == 6  # fault reset, then shutdown (ready to switch on)
    rig.bench.command(CommandUpdate(speed_rpm=Setpoint.ramp(500.0, 5000.0), enabled=True))
    assert rig.emulator.device.state == "running"
    rig.bench.command(CommandUpdate(drive_torque_nm=Setpoint.step(-20.0)))  # -500 per mille
    rig.bench.read(0.5)
    blk = rig.bench.read(0.3)
    assert blk["torque_nm"].mean() == pytest.approx(-20.0, abs=0.6)
    assert np.isnan(blk["dc_current_a"]).all()
    t0 = time.monotonic()
    rig.bench.read(0.05)
    last = rig.sniffer.of(0x205, t0)[-1][1].data
    assert int.from_bytes(last[:2], "little") == 15  # enable operation
    assert int.from_bytes(last[2:4], "little", signed=True) == -500
