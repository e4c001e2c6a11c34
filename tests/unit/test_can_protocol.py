"""The device protocol (``protocol:``): what a profile may declare, what loading refuses (the
error names the file, the key, the value and the limit), the steps executed against a fake port
(no bus, no wall clock), the direction bit in the frames (bytes worked out from the DBC) and the
emulated inverter's state machine."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cantools
import pytest
import yaml
from cantools.database.can import Database, Message

from service.bench.canbus.codec import MessageCodec, ProfileCodec
from service.bench.canbus.emulated_devices import InverterProtocol
from service.bench.canbus.profile import PROFILES_DIR, ChannelSignal, ProfileError, load_profile
from service.bench.canbus.protocol import Direction, Hold, ProtocolFault, run_sequence

CMPM = "cm-pm-inverter"


def _variant(tmp_path: Path, edit: Any, profile: str = CMPM) -> Path:
    data = yaml.safe_load((PROFILES_DIR / f"{profile}.yaml").read_text())
    data["dbc"] = str(PROFILES_DIR / data["dbc"])
    edit(data)
    path = tmp_path / "lab.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _refused(tmp_path: Path, edit: Any) -> ProfileError:
    with pytest.raises(ProfileError) as info:
        load_profile(_variant(tmp_path, edit))
    assert info.value.file.endswith("lab.yaml")
    return info.value


# --- loading ----------------------------------------------------------------------------------


def test_the_shipped_protocol_resolves() -> None:
    p = load_profile(CMPM).protocol
    assert [type(s).__name__ for s in p.startup] == ["SendOnce", "Hold", "WaitUntil", "WaitUntil"]
    assert p.watched == {"PMA_INTERNAL_STATES"}
    assert p.emulated is not None and p.emulated.enable_lockout_s == 0.5
    odx = load_profile("odx-float-drive").protocol
    assert odx.polled_names == {"ODX_GET_BUS_VI", "ODX_GET_TEMPERATURE"}


def test_a_misspelt_wait_signal_names_file_key_and_a_suggestion(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["protocol"]["startup"][3]["wait"] = "PMA_INTERNAL_STATES.VsmStat"

    err = _refused(tmp_path, edit)
    assert err.key == "protocol.startup.3.wait"
    assert "'VsmStat'" in str(err) and "did you mean 'VsmState'" in str(err)


def test_a_wait_value_outside_the_signal_range_names_value_and_range(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["protocol"]["enable"][1]["equals"] = 16

    err = _refused(tmp_path, edit)
    assert err.key == "protocol.enable.1.equals"
    assert "value 16" in str(err) and "[0.0, 15.0]" in str(err)


def test_a_hold_may_not_set_a_command_channel(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["protocol"]["startup"][1]["hold"] = {"PMA_COMMAND.TorqueCmd": 5}

    err = _refused(tmp_path, edit)
    assert err.key == "protocol.startup.1.hold.PMA_COMMAND.TorqueCmd"
    assert "command channel" in str(err)


def test_a_one_shot_frame_gives_every_signal(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        del d["protocol"]["startup"][0]["send_once"]["PMA_PARAM_CMD.ParamData"]

    err = _refused(tmp_path, edit)
    assert err.key == "protocol.startup.0.send_once" and "ParamData" in str(err)


def test_a_wait_needs_a_received_message(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        del d["receive"]["PMA_INTERNAL_STATES"]
        del d["measurements"]["drive_state"]

    err = _refused(tmp_path, edit)
    assert err.key == "protocol.startup.2.wait" and "not listed under receive" in str(err)


def test_a_wait_takes_one_condition(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["protocol"]["startup"][2]["within"] = [0, 1]

    err = _refused(tmp_path, edit)
    assert err.key.startswith("protocol.startup.2")


def test_a_polled_message_is_a_receive_message(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["protocol"]["polled"] = {"PMA_PARAM_CMD": {"period_s": 0.1}}

    err = _refused(tmp_path, edit)
    assert err.key == "protocol.polled.PMA_PARAM_CMD"


def test_without_its_direction_the_direction_signal_gets_no_value(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        del d["protocol"]["direction"]

    err = _refused(tmp_path, edit)
    assert "'DirectionCmd'" in str(err) and "gets no value" in str(err)


# --- the steps, against a fake port -----------------------------------------------------------


class FakePort:
    """Bench time advanced by ``pause``; signal values scripted by time."""

    def __init__(self, script: Mapping[str, list[tuple[float, float]]]) -> None:
        self.t = 0.0
        self.script = script
        self.log: list[tuple[float, str, object]] = []

    def now_s(self) -> float:
        return self.t

    def pause(self, seconds: float) -> None:
        self.t += seconds

    def hold(self, message: str, values: Mapping[str, float] | None) -> None:
        self.log.append((self.t, f"hold {message}", None if values is None else dict(values)))

    def send_once(self, message: Message, values: Mapping[str, float]) -> None:
        self.log.append((self.t, f"send {message.name}", dict(values)))

    def signal(self, message: str, signal: str) -> float | None:
        value = None
        for t, v in self.script.get(f"{message}.{signal}", []):
            if t <= self.t:
                value = v
        return value


def test_startup_clears_holds_the_lockout_time_then_waits_for_ready() -> None:
    p = load_profile(CMPM)
    port = FakePort(
        {
            "PMA_INTERNAL_STATES.InverterEnableLockout": [(0.0, 1.0), (0.55, 0.0)],
            "PMA_INTERNAL_STATES.VsmState": [(0.0, 4.0), (0.62, 5.0)],
        }
    )
    run_sequence(p.protocol.startup, port, bench="b", profile="p.yaml")
    assert port.log[0] == (
        0.0,
        "send PMA_PARAM_CMD",
        {"ParamAddress": 20, "ParamWrite": 1, "ParamData": 0},
    )
    assert port.log[1] == (0.0, "hold PMA_COMMAND", {"InverterEnable": 0.0})
    assert port.log[2][1:] == ("hold PMA_COMMAND", None)
    assert port.log[2][0] == pytest.approx(0.6)  # enable = 0 for the whole for_s
    assert 0.62 <= port.t < 0.7


def test_a_startup_wait_that_times_out_names_signal_value_and_key() -> None:
    p = load_profile(CMPM)
    port = FakePort(
        {
            "PMA_INTERNAL_STATES.InverterEnableLockout": [(0.0, 0.0)],
            "PMA_INTERNAL_STATES.VsmState": [(0.0, 2.0)],  # stuck in precharge
        }
    )
    with pytest.raises(ProtocolFault) as info:
        run_sequence(p.protocol.startup, port, bench="b", profile="/lab/p.yaml")
    fault = info.value
    assert fault.limit == "protocol" and fault.value == 2.0 and fault.key == "protocol.startup.3"
    text = str(fault)
    assert "/lab/p.yaml: protocol.startup.3: PMA_INTERNAL_STATES.VsmState is 2 " in text
    assert "(PRECHARGE_ACTIVE) after 0.5 s" in text and "expected equals 5 (VSM_READY)" in text
    assert port.t == pytest.approx(0.6 + 0.5, abs=0.01)


def test_a_signal_never_received_is_said_so() -> None:
    p = load_profile(CMPM)
    with pytest.raises(ProtocolFault, match="InverterEnableLockout was never received"):
        run_sequence(p.protocol.enable, FakePort({}), bench="b", profile="p.yaml")


def test_a_hold_is_released_when_its_pause_raises() -> None:
    class Faulting(FakePort):
        def pause(self, seconds: float) -> None:
            raise ProtocolFault("stale", key="k", value=None, t_s=None)

    port = Faulting({})
    with pytest.raises(ProtocolFault):
        run_sequence((Hold("k", "M", {"S": 0.0}, 1.0),), port, bench="b", profile="p")
    assert [e[2] for e in port.log] == [{"S": 0.0}, None]


# --- the direction bit, in bytes ---------------------------------------------------------------


def test_negative_torque_is_a_magnitude_and_a_direction_bit() -> None:
    codec = ProfileCodec(load_profile(CMPM)).tx["PMA_COMMAND"]
    reverse = codec.encode({"drive_torque_nm": -12.3}, enabled=True)
    forward = codec.encode({"drive_torque_nm": 12.3}, enabled=True)
    # TorqueCmd 0|16@1+ (0.1): 123 = 0x7B; DirectionCmd bit 32 (byte 4); enable bit 40
    assert reverse[:2] == bytes([0x7B, 0x00]) == forward[:2]
    assert reverse[4] == 0x00 and forward[4] == 0x01
    assert reverse[5] & 1 == forward[5] & 1 == 1
    assert codec.decode(reverse).channels["drive_torque_nm"] == pytest.approx(-12.3)
    assert codec.decode(forward).channels["drive_torque_nm"] == pytest.approx(12.3)
    assert codec.clamp("drive_torque_nm", -60.0) == pytest.approx(-52.0)  # rating, both signs


def test_without_a_direction_bit_a_negative_magnitude_would_be_lost(tmp_path: Path) -> None:
    """The unsigned torque signal of this DBC carries no sign: what the direction bit fixes."""

    def edit(d: dict[str, Any]) -> None:
        del d["protocol"]["direction"]
        d["transmit"]["PMA_COMMAND"]["constants"]["DirectionCmd"] = 1

    codec = ProfileCodec(load_profile(_variant(tmp_path, edit))).tx["PMA_COMMAND"]
    assert codec.clamp("drive_torque_nm", -12.3) == 0.0


# --- the emulated inverter ---------------------------------------------------------------------


def test_the_inverter_refuses_to_enable_until_it_saw_enable_off_for_the_lockout_time() -> None:
    inv = InverterProtocol(load_profile(CMPM).protocol)
    assert inv.state == "locked" and inv.locked
    assert not inv.gate(False, True, False, 0.0)
    assert not inv.gate(True, True, False, 0.3)  # too early: refused, the off time starts over
    assert inv.refused == 1 and inv.state == "locked"
    assert not inv.gate(False, True, False, 0.4)
    assert not inv.gate(False, True, False, 0.8) and inv.locked  # 0.4 s off only
    assert not inv.gate(False, True, False, 0.9) and not inv.locked and inv.state == "ready"
    assert inv.gate(True, True, False, 1.0) and inv.state == "running"
    assert inv.overrides("PMA_INTERNAL_STATES") == {"VsmState": 6.0, "InverterEnableLockout": 0.0}
    assert not inv.gate(True, True, True, 1.1) and inv.state == "fault" and inv.locked
    assert not inv.gate(False, False, False, 1.2) and inv.locked  # silence is not "enable off"
    assert not inv.gate(False, False, False, 2.0) and inv.locked


def test_a_measured_magnitude_gets_its_sign_back_from_its_direction_signal() -> None:
    db = cantools.database.load_string(
        'VERSION ""\nNS_ :\nBS_:\nBU_: A B\nBO_ 16 M: 3 A\n'
        ' SG_ Mag : 0|16@1+ (0.01,0) [0|600] "A" B\n'
        ' SG_ Dir : 16|1@1+ (1,0) [0|1] "" B\n',
        strict=True,
    )
    assert isinstance(db, Database)
    msg = db.get_message_by_name("M")
    mag = msg.get_signal_by_name("Mag")
    cs = ChannelSignal("dc_current_a", msg, mag, 1.0, 0.0, 0.0, 600.0)
    codec = MessageCodec(msg, (cs,), directions=(Direction("dc_current_a", "M", "Dir", 0, 1),))
    data = codec.encode({"dc_current_a": -3.5})  # as the emulated drive sends it
    assert data == bytes([0x5E, 0x01, 0x01])  # 350 = 0x015E, Dir = 1 (negative)
    assert codec.decode(data).channels["dc_current_a"] == pytest.approx(-3.5)
    assert codec.decode(bytes([0x5E, 0x01, 0x00])).channels["dc_current_a"] == pytest.approx(3.5)
