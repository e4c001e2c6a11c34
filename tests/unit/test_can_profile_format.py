"""Issue 10, the profile format: several DBC files, ``include``, unavailable channels, fault
words with bit names, IEEE float / signed / multiplexed signals, periods from the DBC.

The DBC files and profiles are written by ``tests/can_fixtures.py``; the golden bytes below are
worked out by hand (``struct.pack('<f', x)`` for an IEEE float, two's complement otherwise).
"""

from __future__ import annotations

import copy
import struct
from pathlib import Path
from typing import Any

import pytest
import yaml

from service.bench.canbus.codec import FrameError, ProfileCodec
from service.bench.canbus.dbcs import signal_range
from service.bench.canbus.profile import Profile, ProfileError, load_profile
from tests.can_fixtures import DYNO_DBC, DYNO_PART, INV_DBC, LAB, write_lab


def _lab(tmp_path: Path, **kwargs: Any) -> Profile:
    return load_profile(write_lab(tmp_path, **kwargs))


def _error(tmp_path: Path, **kwargs: Any) -> ProfileError:
    path = write_lab(tmp_path, **kwargs)
    with pytest.raises(ProfileError) as info:
        load_profile(path)
    return info.value


def _edit(base: dict[str, Any], dotted: str, value: Any = None, *, drop: bool = False) -> Any:
    data = copy.deepcopy(base)
    node = data
    *parents, last = dotted.split(".")
    for p in parents:
        node = node[int(p)] if isinstance(node, list) else node[p]
    if drop:
        del node[last]
    else:
        node[last] = value
    return data


# ------------------------------------------------------------------ float and signed signals


def test_an_unsigned_declared_float_signal_holds_negative_values(tmp_path: Path) -> None:
    p = _lab(tmp_path)
    lo, hi = signal_range(p.commands["drive_torque_nm"].signal)
    assert lo == pytest.approx(-3.4028234663852886e38) and hi == pytest.approx(-lo)


def test_a_double_holds_its_own_range_and_the_dbc_bounds_narrow_it() -> None:
    from cantools.database.can import Signal
    from cantools.database.conversion import BaseConversion

    as_float = BaseConversion.factory(scale=1, offset=0, is_float=True)
    double = Signal("X", 0, 64, conversion=as_float)
    assert double.is_float
    assert signal_range(double) == (-1.7976931348623157e308, 1.7976931348623157e308)
    bounded = Signal("Y", 0, 32, conversion=as_float, minimum=-100.0, maximum=50.0)
    assert signal_range(bounded) == (-100.0, 50.0)


def test_float_and_signed_commands_go_on_the_bus_with_their_sign(tmp_path: Path) -> None:
    codec = ProfileCodec(_lab(tmp_path))
    assert codec.clamp_command("drive_torque_nm", -10.0) == -10.0
    assert codec.clamp_command("speed_rpm", -500.0) == -500.0
    # TorqueRef -10.0 as float32 LE = 00 00 20 c1; Enable bit 32 -> byte 4 = 01;
    # Mode constant 1 -> byte 5 = 01
    inv = codec.tx["INV_CMD"].encode({"drive_torque_nm": -10.0}, enabled=True)
    assert inv == struct.pack("<f", -10.0) + bytes.fromhex("01010000")
    assert inv == bytes.fromhex("000020c101010000")
    # SpeedRef -500 float32 = 00 00 fa c3; TorqueFF -25 / 0.01 = -2500 = 0xF63C -> 3c f6;
    # DynEnable bit 48 -> byte 6 = 01
    dyn = codec.tx["DYN_CMD"].encode(
        {"speed_rpm": -500.0, "dyno_torque_ff_nm": -25.0}, enabled=True
    )
    assert dyn == bytes.fromhex("0000fac33cf60100")
    # the torque rating still clamps first, both signs: -60 -> -52
    assert codec.clamp_command("drive_torque_nm", -60.0) == -52.0


def test_a_float32_command_is_reported_as_the_bus_carries_it(tmp_path: Path) -> None:
    codec = ProfileCodec(_lab(tmp_path))
    sent = codec.clamp_command("drive_torque_nm", 0.1)
    assert sent == struct.unpack("<f", struct.pack("<f", 0.1))[0] != 0.1


def test_signed_and_float_measurements_decode(tmp_path: Path) -> None:
    codec = ProfileCodec(_lab(tmp_path))
    # Speed -500.5 float32; Torque -9.5 / 0.001 = -9500 = 0xFFFFDAE4 -> e4 da ff ff
    data = struct.pack("<f", -500.5) + bytes.fromhex("e4daffff")
    frame = codec.rx["DYN_XDCR"].decode(data)
    assert frame.channels == {"speed_rpm": -500.5, "torque_nm": pytest.approx(-9.5)}


# ------------------------------------------------------------------ multiplexed messages


def test_a_multiplexed_frame_yields_the_channels_of_its_page(tmp_path: Path) -> None:
    codec = ProfileCodec(_lab(tmp_path)).rx["INV_STAT"]
    # page 1: DcVoltage 400.0 / 0.1 = 4000 = 0x0FA0 -> a0 0f; DcCurrent -1.5 / 0.01 = -150
    # = 0xFF6A -> 6a ff; State 1 at byte 7
    page1 = codec.decode(bytes.fromhex("01a00f6aff000001"))
    assert page1.channels == {
        "dc_voltage_v": pytest.approx(400.0),
        "dc_current_a": pytest.approx(-1.5),
        "drive_state": 1.0,
    }
    # page 2: WindingTemp -12.5 / 0.1 = -125 = 0xFF83 -> 83 ff; FaultWord1 0x0009; FaultWord2 0
    page2 = codec.decode(bytes.fromhex("0283ff0900000001"))
    assert page2.channels == {
        "winding_temp_c": pytest.approx(-12.5),
        "fault_code": 9.0,
        "fault_code_2": 0.0,
        "drive_state": 1.0,
    }
    with pytest.raises(FrameError, match="multiplexer"):  # a page the DBC does not have
        codec.decode(bytes.fromhex("0500000000000000"))


def test_the_emulator_side_sends_the_pages_in_turn(tmp_path: Path) -> None:
    codec = ProfileCodec(_lab(tmp_path)).rx["INV_STAT"]
    values = {"dc_voltage_v": 400.0, "dc_current_a": -1.5, "winding_temp_c": 30.0}
    pages = [codec.encode(values)[0] for _ in range(4)]
    assert pages == [1, 2, 1, 2]
    assert codec.decode(codec.encode(values)).channels["dc_current_a"] == pytest.approx(-1.5)


def test_a_multiplexed_signal_needs_its_page(tmp_path: Path) -> None:
    lab = _edit(LAB, "measurements.dc_voltage_v.mux", drop=True)
    err = _error(tmp_path, lab=lab)
    assert err.key == "measurements.dc_voltage_v.mux" and err.name == "DcVoltage"
    assert "page(s) 1 of multiplexer Page" in str(err) and str(tmp_path / "lab.yaml") in str(err)
    err = _error(tmp_path, lab=_edit(LAB, "measurements.dc_voltage_v.mux", 2))
    assert err.key == "measurements.dc_voltage_v.mux" and "mux 2" in str(err)


def test_mux_on_a_plain_signal_is_refused(tmp_path: Path) -> None:
    lab = _edit(LAB, "commands.drive_torque_nm.mux", 1)
    err = _error(tmp_path, lab=lab)
    assert err.key == "commands.drive_torque_nm.mux" and "not multiplexed" in str(err)


def test_a_multiplexed_message_cannot_be_sent(tmp_path: Path) -> None:
    inv = INV_DBC.replace(
        ' SG_ Enable : 32|1@1+ (1,0) [0|1] "" INV',
        ' SG_ Sel M : 56|8@1+ (1,0) [0|0] "" INV\n SG_ Enable m1 : 32|1@1+ (1,0) [0|1] "" INV',
    )
    err = _error(tmp_path, inv_dbc=inv)
    assert err.key == "transmit.INV_CMD" and "multiplexed" in str(err)


# ------------------------------------------------------------------ periods from the DBC


def test_periods_default_to_the_dbc_cycle_time(tmp_path: Path) -> None:
    p = _lab(tmp_path)
    assert p.tx["INV_CMD"].period_s == 0.005 and p.tx["INV_CMD"].period_from_dbc
    assert p.rx["INV_STAT"].period_s == 0.010 and p.rx["INV_STAT"].period_from_dbc
    lab = _edit(LAB, "transmit.INV_CMD.period_s", 0.002)
    assert _lab(tmp_path, lab=lab).tx["INV_CMD"].period_s == 0.002


def test_no_period_and_no_cycle_time_is_an_error(tmp_path: Path) -> None:
    inv = INV_DBC.replace('BA_ "GenMsgCycleTime" BO_ 768 5;\n', "")
    err = _error(tmp_path, inv_dbc=inv)
    assert err.key == "transmit.INV_CMD.period_s" and "GenMsgCycleTime" in str(err)
    assert "inv.dbc" in str(err)


def test_the_timeout_must_exceed_the_dbc_cycle_time(tmp_path: Path) -> None:
    err = _error(tmp_path, lab=_edit(LAB, "receive.INV_STAT.timeout_s", 0.01))
    assert err.key == "receive.INV_STAT" and "the DBC's cycle time" in str(err)


# ------------------------------------------------------------------ several DBC files, include


def test_dbc_takes_a_list_of_files(tmp_path: Path) -> None:
    part = _edit(DYNO_PART, "dbc", drop=True)
    lab = _edit(LAB, "dbc", ["inv.dbc", "dyno.dbc"])
    p = _lab(tmp_path, lab=lab, dyno=part)
    assert [d.name for d in p.dbc_paths] == ["inv.dbc", "dyno.dbc"]
    assert {m.name for m in p.db.messages} == {"INV_CMD", "INV_STAT", "DYN_CMD", "DYN_XDCR"}
    assert [f["path"] for f in p.snapshot()["dbc_files"]] == [str(d) for d in p.dbc_paths]  # type: ignore[index]


def test_a_frame_id_in_two_dbc_files_is_an_error_naming_both(tmp_path: Path) -> None:
    dyno = DYNO_DBC.replace(" 1025 ", " 769 ")
    err = _error(tmp_path, dyno_dbc=dyno)
    assert err.key == "dbc" and "inv.dbc" in str(err) and "dyno.dbc" in str(err)
    assert "0x301" in str(err) and "INV_STAT" in str(err) and "DYN_XDCR" in str(err)


def test_a_message_name_in_two_dbc_files_is_an_error_naming_both(tmp_path: Path) -> None:
    dyno = DYNO_DBC.replace("DYN_XDCR", "INV_STAT")
    err = _error(tmp_path, dyno_dbc=dyno)
    assert err.key == "dbc" and "'INV_STAT'" in str(err)
    assert "inv.dbc" in str(err) and "dyno.dbc" in str(err)


def test_include_takes_the_dynamometer_part(tmp_path: Path) -> None:
    p = _lab(tmp_path)
    assert p.commands["speed_rpm"].message.name == "DYN_CMD"
    assert p.measurements["torque_nm"].message.name == "DYN_XDCR"
    assert [e.signal.name for e in p.enables] == ["Enable", "DynEnable"]
    assert set(p.tx) == {"INV_CMD", "DYN_CMD"} and set(p.rx) == {"INV_STAT", "DYN_XDCR"}


def test_the_including_profile_wins(tmp_path: Path) -> None:
    lab = _edit(LAB, "receive.DYN_XDCR", {"timeout_s": 0.5})
    assert _lab(tmp_path, lab=lab).rx["DYN_XDCR"].timeout_s == 0.5


def test_an_error_in_an_included_entry_names_the_included_file(tmp_path: Path) -> None:
    part = _edit(DYNO_PART, "measurements.torque_nm.signal", "Torqe")
    err = _error(tmp_path, dyno=part)
    assert err.file == str(tmp_path / "dyno.yaml") and err.key == "measurements.torque_nm.signal"
    assert "did you mean 'Torque'" in str(err) and "included by" in str(err)


def test_an_include_cycle_is_an_error(tmp_path: Path) -> None:
    err = _error(tmp_path, dyno={**DYNO_PART, "include": "lab.yaml"})
    assert err.key == "include" and "cycle" in str(err)


def test_keys_an_include_does_not_take_are_a_warning(tmp_path: Path) -> None:
    p = _lab(tmp_path, dyno={**DYNO_PART, "ratings": {"max_torque_nm": 10.0}})
    assert p.ratings.max_torque_nm == 52.0
    assert any("ratings are not used" in w for w in p.warnings)


# ------------------------------------------------------------------ unavailable channels


def test_an_unmapped_channel_must_be_declared_unavailable(tmp_path: Path) -> None:
    lab = _edit(LAB, "measurements.unavailable", [])
    err = _error(tmp_path, lab=lab)
    assert err.key == "measurements.housing_temp_c" and err.name == "housing_temp_c"
    assert "measurements.unavailable" in str(err)


def test_a_channel_both_mapped_and_unavailable_is_an_error(tmp_path: Path) -> None:
    lab = _edit(LAB, "measurements.unavailable", ["housing_temp_c", "dc_current_a"])
    err = _error(tmp_path, lab=lab)
    assert err.key == "measurements.unavailable" and err.name == "dc_current_a"


def test_speed_and_torque_cannot_be_unavailable(tmp_path: Path) -> None:
    lab = _edit(LAB, "measurements.unavailable", ["housing_temp_c", "torque_nm"])
    err = _error(tmp_path, lab=lab)
    assert err.key == "measurements.unavailable.1" and "torque_nm" in str(err)


def test_unavailable_channels_are_known_and_warned_about(tmp_path: Path) -> None:
    p = _lab(tmp_path)
    assert p.unavailable == {"housing_temp_c"} and "housing_temp_c" not in p.measurements
    assert any("housing_temp_c unavailable" in w for w in p.warnings)


# ------------------------------------------------------------------ fault words


def test_fault_words_with_bit_names(tmp_path: Path) -> None:
    p = _lab(tmp_path)
    w1, w2 = p.fault_words
    assert (w1.channel.channel, w2.channel.channel) == ("fault_code", "fault_code_2")
    assert w1.set_bits(0b1001) == ["OverCurrent", "DcLinkOverVoltage"]
    assert w1.set_bits(0b0110) == ["bit 1", "bit 2"]
    assert w2.set_bits(0x8000) == ["Watchdog"]


def test_a_bit_beyond_the_word_is_an_error(tmp_path: Path) -> None:
    lab = _edit(LAB, "measurements.fault_code.1.bits", {16: "Beyond"})
    err = _error(tmp_path, lab=lab)
    assert err.key == "measurements.fault_code.1.bits.16" and "16 bits" in str(err)


def test_one_fault_signal_is_still_accepted() -> None:
    p = load_profile("drivebench-default")
    assert [w.name for w in p.fault_words] == ["DB_DRIVE_STAT.FaultCode"]
    assert not p.unavailable and not p.warnings
    text = (Path(p.path)).read_text()
    assert isinstance(yaml.safe_load(text)["measurements"]["fault_code"], dict)


def test_include_errors_name_the_included_file(tmp_path: Path) -> None:
    err = _error(tmp_path, dyno={**DYNO_PART, "commands": ["speed_rpm"]})
    assert err.file == str(tmp_path / "dyno.yaml") and err.key == "commands"
    lab = _edit(LAB, "include", "missing.yaml")
    err = _error(tmp_path, lab=lab)
    assert err.file == str(tmp_path / "lab.yaml") and err.key == "include"
    assert "missing.yaml" in str(err) and "No such file" in str(err)


def test_an_included_file_may_include_another(tmp_path: Path) -> None:
    # the transducer in a file of its own, included by the dynamometer part
    xdcr = {
        "dbc": "dyno.dbc",
        "measurements": {
            "speed_rpm": DYNO_PART["measurements"]["speed_rpm"],
            "torque_nm": {"message": "DYN_XDCR", "signal": "Torqe", "unit": "Nm"},
        },
        "receive": DYNO_PART["receive"],
    }
    sub = tmp_path / "xdcr"
    sub.mkdir(parents=True)
    (sub / "xdcr.yaml").write_text(yaml.safe_dump(xdcr))
    (sub / "dyno.dbc").write_text(DYNO_DBC)
    dyno = {k: v for k, v in DYNO_PART.items() if k not in ("measurements", "receive", "dbc")}
    dyno["include"] = "xdcr/xdcr.yaml"
    err = _error(tmp_path, dyno=dyno)  # the typo sits two files down
    assert err.file == str(sub / "xdcr.yaml") and err.key == "measurements.torque_nm.signal"
    xdcr["measurements"]["torque_nm"]["signal"] = "Torque"  # type: ignore[index]
    (sub / "xdcr.yaml").write_text(yaml.safe_dump(xdcr))
    (tmp_path / "dyno.yaml").write_text(yaml.safe_dump(dyno))
    p = load_profile(tmp_path / "lab.yaml")
    assert [d.name for d in p.dbc_paths] == ["inv.dbc", "dyno.dbc"]
    assert p.dbc_paths[1] == (sub / "dyno.dbc").resolve()
    assert p.measurements["torque_nm"].message.name == "DYN_XDCR"


# ------------------------------------------------------------------ declared sensors


def test_declared_sensors_reach_the_bench_and_their_absence_is_a_warning(tmp_path: Path) -> None:
    p = _lab(tmp_path)
    assert not p.model.sensors and p.model.calibration_policy == "refuse"
    assert any("sensors: none declared" in w for w in p.warnings)
    lab = {
        **LAB,
        "sensors": {"torque_nm": {"accuracy_class_pct": 0.05, "full_scale": 100.0}},
        "calibration_policy": "deviation",
    }
    p = _lab(tmp_path, lab=lab)
    assert p.model.sensors["torque_nm"].class_bound() == pytest.approx(0.05)
    assert p.model.calibration_policy == "deviation"
    assert not any("sensors: none declared" in w for w in p.warnings)
    assert p.snapshot()["profile"]["sensors"]["torque_nm"]["full_scale"] == 100.0  # type: ignore[index]


def test_a_sensor_on_a_channel_without_one_is_an_error_naming_it(tmp_path: Path) -> None:
    err = _error(tmp_path, lab={**LAB, "sensors": {"winding_temp_c": {"offset": 0.5}}})
    assert err.key.startswith("sensors") and "winding_temp_c" in str(err)
    err = _error(tmp_path, lab={**LAB, "sensors": {"torque_nm": {"offset": -0.5}}})
    assert "sensors.torque_nm.offset" in err.key and "-0.5" in str(err)
    err = _error(tmp_path, lab={**LAB, "calibration_policy": "ignore"})
    assert err.key == "calibration_policy"
