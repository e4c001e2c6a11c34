"""Golden frames: bytes worked out by hand from the DBC files, per shipped profile.

An emulator built from the same profile would hide a scaling bug that is symmetric between
encoder and decoder; these bytes would not. Each expected payload is derived in the comment
next to it (raw = (physical - offset) / scale, two's complement, byte order).
"""

from __future__ import annotations

import pytest

from service.bench.canbus.codec import FrameError, ProfileCodec
from service.bench.canbus.profile import load_profile


@pytest.fixture(scope="module")
def default() -> ProfileCodec:
    return ProfileCodec(load_profile("drivebench-default"))


@pytest.fixture(scope="module")
def labx() -> ProfileCodec:
    return ProfileCodec(load_profile("labx-inverter-b"))


# ----------------------------------------------------------------------- drivebench-default
# little endian (Intel), 11-bit ids


def test_default_drive_command_bytes(default: ProfileCodec) -> None:
    c = default.tx["DB_DRIVE_CMD"]
    msg = c.frame({"drive_torque_nm": 12.34}, enabled=True)
    assert msg.arbitration_id == 0x100 and not msg.is_extended_id
    # TorqueCmd 12.34 / 0.01 = 1234 = 0x04D2 -> d2 04; DriveEnable bit 16 -> byte 2 = 01;
    # ControlMode constant 1 -> byte 3 = 01
    assert bytes(msg.data) == bytes.fromhex("d2040101")


def test_default_torque_is_clamped_to_the_rating_first(default: ProfileCodec) -> None:
    c = default.tx["DB_DRIVE_CMD"]
    # -60 N m exceeds max_torque_nm 52 (the signal itself allows -100): -52 / 0.01 = -5200
    # -> 65536 - 5200 = 60336 = 0xEBB0 -> b0 eb; disabled -> byte 2 = 00
    assert c.encode({"drive_torque_nm": -60.0}, enabled=False) == bytes.fromhex("b0eb0001")
    assert default.clamp_command("drive_torque_nm", 75.0) == pytest.approx(52.0)


def test_default_safe_frames(default: ProfileCodec) -> None:
    # safe values: torque 0, enable off, ControlMode 0 (profile transmit.DB_DRIVE_CMD.safe)
    assert default.tx["DB_DRIVE_CMD"].encode(
        {"drive_torque_nm": 30.0}, enabled=True, safe=True
    ) == bytes.fromhex("00000000")
    assert default.tx["DB_DYNO_CMD"].encode(
        {"speed_rpm": 900.0}, enabled=True, safe=True
    ) == bytes.fromhex("0000000000")


def test_default_dyno_command_bytes(default: ProfileCodec) -> None:
    c = default.tx["DB_DYNO_CMD"]
    # SpeedCmd 1500 / 0.1 = 15000 = 0x3A98 -> 98 3a; TorqueFF -12.34 / 0.01 = -1234
    # -> 0xFB2E -> 2e fb; DynoEnable bit 32 -> byte 4 = 01
    data = c.encode({"speed_rpm": 1500.0, "dyno_torque_ff_nm": -12.34}, enabled=True)
    assert data == bytes.fromhex("983a2efb01")
    # 2500 rpm exceeds max_speed_rpm 2000: 20000 = 0x4E20 -> 20 4e
    assert c.encode({"speed_rpm": 2500.0}, enabled=True)[:2] == bytes.fromhex("204e")


def test_default_measurement_decoding(default: ProfileCodec) -> None:
    # ShaftTorque 0x03E8 = 1000 -> 10.00 N m; ShaftSpeed 0xF637 = -2505 -> -250.5 rpm
    d = default.rx_by_id[0x210].decode(bytes.fromhex("e80337f6"))
    assert d.channels == pytest.approx({"torque_nm": 10.0, "speed_rpm": -250.5})
    # DcVoltage 0x9C40 = 40000 -> 400.00 V; DcCurrent 0x186A = 6250 * 0.002 -> 12.5 A;
    # DriveState 1; FaultCode 0
    d = default.rx_by_id[0x200].decode(bytes.fromhex("409c6a180100"))
    assert d.channels == pytest.approx(
        {"dc_voltage_v": 400.0, "dc_current_a": 12.5, "drive_state": 1.0, "fault_code": 0.0}
    )
    # DcCurrent 0xFA24 = -1500 -> -3.0 A (generating)
    assert default.rx_by_id[0x200].decode(bytes.fromhex("409c24fa0100")).channels[
        "dc_current_a"
    ] == pytest.approx(-3.0)
    # WindingTemp 0x0355 = 853 -> 85.3 C; HousingTemp 0x0190 = 400 -> 40.0 C
    d = default.rx_by_id[0x201].decode(bytes.fromhex("55039001"))
    assert d.channels == pytest.approx({"winding_temp_c": 85.3, "housing_temp_c": 40.0})


def test_short_and_long_frames_are_errors(default: ProfileCodec) -> None:
    with pytest.raises(FrameError, match="DB_XDCR: payload of 3 bytes, the DBC says 4"):
        default.rx_by_id[0x210].decode(bytes.fromhex("e80337"))
    with pytest.raises(FrameError):
        default.rx_by_id[0x210].decode(bytes(8))


# -------------------------------------------------------------------------- labx-inverter-b
# big endian (Motorola), 29-bit and 11-bit ids, current command via k_t = 0.13 N m/A,
# rolling counters


def test_labx_current_command_and_counter(labx: ProfileCodec) -> None:
    c = labx.tx["INVB_CTRL"]
    c._counter = 0
    first = c.frame({"drive_torque_nm": 13.0}, enabled=True)
    assert first.arbitration_id == 0x18FF1001 and first.is_extended_id
    # 13 N m / 0.13 N m/A = 100 A; IqRef 100 / 0.05 = 2000 = 0x07D0, big endian from bit 7:
    # 07 d0; RunReq start bit 23 = MSB of byte 2 -> 80; CtrlWord 0x21 in byte 3;
    # AliveCtr start 59, 4 bits = low nibble of byte 7: 0, then 1
    assert bytes(first.data) == bytes.fromhex("07d0802100000000")
    assert c.encode({"drive_torque_nm": 13.0}, enabled=True) == bytes.fromhex("07d0802100000001")
    # the counter wraps at 16
    for _ in range(14):
        c.encode({}, enabled=False)
    assert c.encode({}, enabled=False)[7] == 0x00


def test_labx_current_clamped_by_torque_rating(labx: ProfileCodec) -> None:
    c = labx.tx["INVB_CTRL"]
    c._counter = 0
    # 60 N m -> rating 52 N m -> 400 A -> 8000 = 0x1F40
    assert c.encode({"drive_torque_nm": 60.0}, enabled=True)[:2] == bytes.fromhex("1f40")
    # -52 N m -> -400 A -> -8000 = 0xE0C0
    assert c.encode({"drive_torque_nm": -52.0}, enabled=True)[:2] == bytes.fromhex("e0c0")


def test_labx_dyno_reference(labx: ProfileCodec) -> None:
    c = labx.tx["DYNO_REF"]
    c._counter = 0
    # SpeedRef 1500 / 0.25 = 6000 = 0x1770; TorqueFfwd -13 / 0.02 = -650 = 0xFD76;
    # DynoRun start 39 = MSB of byte 4 -> 80; DynoCtr start 63 = high nibble of byte 7
    v = {"speed_rpm": 1500.0, "dyno_torque_ff_nm": -13.0}
    assert c.encode(v, enabled=True) == bytes.fromhex("1770fd7680000000")
    assert c.encode(v, enabled=True) == bytes.fromhex("1770fd7680000010")


def test_labx_measurement_decoding(labx: ProfileCodec) -> None:
    # Udc 12 bits from bit 7: 0x7D0 = 2000 * 0.2 = 400 V -> byte 0 = 7d, high nibble of
    # byte 1 = 0; Idc (12.5 + 80) / 0.0025 = 37000 = 0x9088; InvState high nibble of byte 4
    # = 1, InvFault low nibble = 5; StatCtr high nibble of byte 7 = 3
    d = labx.rx_by_id[0x18FF2001].decode(bytes.fromhex("7d00908815000030"))
    assert d.channels == pytest.approx(
        {"dc_voltage_v": 400.0, "dc_current_a": 12.5, "drive_state": 1.0, "fault_code": 5.0}
    )
    assert d.counter == 3
    # TStator (85.3 + 40) / 0.1 = 1253 = 0x4E5 -> 4e 5_; TCase (40 + 40) / 0.1 = 800 = 0x320
    d = labx.rx_by_id[0x18FF2101].decode(bytes.fromhex("4e50320000000000"))
    assert d.channels == pytest.approx({"winding_temp_c": 85.3, "housing_temp_c": 40.0})
    # Torque 0x07D0 = 2000 * 0.005 = 10 N m; Omega 0xF5C6 = -2618 * 0.01 = -26.18 rad/s
    # = -250.0006 rpm
    d = labx.rx_by_id[0x401].decode(bytes.fromhex("07d0f5c600000070"))
    assert d.channels["torque_nm"] == pytest.approx(10.0)
    assert d.channels["speed_rpm"] == pytest.approx(-26.18 * 60 / (2 * 3.141592653589793))
    assert d.counter == 7


def test_emulator_side_encoding_matches_golden(labx: ProfileCodec) -> None:
    # the emulator encodes measurements with the same codec; check against the bytes above
    c = labx.rx["INVB_STAT"]
    c._counter = 3
    data = c.encode(
        {"dc_voltage_v": 400.0, "dc_current_a": 12.5, "drive_state": 1.0, "fault_code": 5.0}
    )
    assert data == bytes.fromhex("7d00908815000030")
