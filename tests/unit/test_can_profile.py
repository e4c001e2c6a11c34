"""Profile errors name the file, the key and the name that did not resolve."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from service.bench.canbus.profile import PROFILES_DIR, ProfileError, load_profile


def _write(
    tmp_path: Path,
    edit: dict[str, object] | None = None,
    drop: str | None = None,
    text: str | None = None,
) -> Path:
    data = yaml.safe_load((PROFILES_DIR / "drivebench-default.yaml").read_text())
    data["dbc"] = str(PROFILES_DIR / "drivebench_default.dbc")
    for dotted, value in (edit or {}).items():
        node = data
        *parents, last = dotted.split(".")
        for p in parents:
            node = node[p]
        node[last] = value
    if drop:
        node = data
        *parents, last = drop.split(".")
        for p in parents:
            node = node[p]
        del node[last]
    path = tmp_path / "lab.yaml"
    path.write_text(text if text is not None else yaml.safe_dump(data))
    return path


def _error(path: Path) -> ProfileError:
    with pytest.raises(ProfileError) as info:
        load_profile(path)
    assert str(path) in str(info.value)
    return info.value


def test_shipped_profiles_load() -> None:
    for name in ("drivebench-default", "labx-inverter-b"):
        p = load_profile(name)
        assert set(p.commands) == {"drive_torque_nm", "speed_rpm", "dyno_torque_ff_nm"}
        # the default also reports the dynamometer's regulator output (for ``full``)
        assert len(p.measurements) == (9 if name == "drivebench-default" else 8)


def test_signal_typo(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        {
            "commands.drive_torque_nm": {
                "message": "DB_DRIVE_CMD",
                "signal": "TorqCmd",
                "unit": "Nm",
            }
        },
    )
    err = _error(path)
    assert err.key == "commands.drive_torque_nm.signal" and err.name == "TorqCmd"
    assert "did you mean 'TorqueCmd'" in str(err)


def test_message_typo_under_receive(tmp_path: Path) -> None:
    data_path = _write(tmp_path)
    data = yaml.safe_load(data_path.read_text())
    data["receive"]["DB_XDCRR"] = data["receive"].pop("DB_XDCR")
    data_path.write_text(yaml.safe_dump(data))
    err = _error(data_path)
    assert err.key == "receive.DB_XDCRR" and err.name == "DB_XDCRR"


def test_transmit_signal_without_value(tmp_path: Path) -> None:
    err = _error(_write(tmp_path, drop="transmit.DB_DRIVE_CMD.constants"))
    assert err.key == "transmit.DB_DRIVE_CMD" and err.name == "ControlMode"
    assert "gets no value" in str(err)


def test_unit_mismatch(tmp_path: Path) -> None:
    err = _error(_write(tmp_path, {"measurements.speed_rpm.unit": "rad/s"}))
    assert err.key == "measurements.speed_rpm.unit"
    assert "'rad/s'" in str(err) and "'rpm'" in str(err)


def test_unknown_key_is_rejected(tmp_path: Path) -> None:
    err = _error(_write(tmp_path, {"transmit.DB_DYNO_CMD.perod_s": 0.01}))
    assert err.key == "transmit.DB_DYNO_CMD.perod_s"


def test_command_message_not_transmitted(tmp_path: Path) -> None:
    err = _error(_write(tmp_path, drop="transmit.DB_DYNO_CMD"))
    assert err.key.startswith("commands.") and err.name == "DB_DYNO_CMD"


def test_constant_outside_signal_range(tmp_path: Path) -> None:
    err = _error(_write(tmp_path, {"transmit.DB_DRIVE_CMD.constants": {"ControlMode": 9}}))
    assert err.key == "transmit.DB_DRIVE_CMD.constants.ControlMode"
    assert "[0.0, 3.0]" in str(err)


def test_timeout_must_exceed_period(tmp_path: Path) -> None:
    err = _error(_write(tmp_path, {"receive.DB_XDCR": {"period_s": 0.01, "timeout_s": 0.01}}))
    assert err.key == "receive.DB_XDCR"


def test_missing_dbc(tmp_path: Path) -> None:
    err = _error(_write(tmp_path, {"dbc": "nowhere.dbc"}))
    assert err.key == "dbc" and err.name == "nowhere.dbc"
