"""``drivebench can check PROFILE`` and ``drivebench run --bench PROFILE --emulate``."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
import yaml

from service.cli import main
from tests.can_fixtures import LAB, write_lab

ONE_POINT = """name: one-point
version: 1
steps:
  - {type: set_decoupling, mode: p12}
  - type: efficiency_map
    speeds_rpm: [600]
    torques_nm: [15]
    steady: {max_s: 4, min_s: 0.5}
    measure: {window_s: 0.5}
"""


def test_check_prints_the_mapping_and_every_warning(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["can", "check", str(write_lab(tmp_path))]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    header = next(line for line in lines if line.startswith("dir"))
    assert header.split() == [
        "dir", "channel", "message", "id", "signal", "mux", "scale", "offset", "unit", "period"
    ]  # fmt: skip
    tx = next(line for line in lines if line.startswith("tx") and "drive_torque_nm" in line)
    assert tx.split() == [
        "tx", "drive_torque_nm", "INV_CMD", "0x300", "TorqueRef", "(float)", "-", "1", "0", "Nm",
        "5", "ms", "(DBC)",
    ]  # fmt: skip
    rx = next(line for line in lines if line.startswith("rx") and "dc_current_a" in line)
    assert rx.split()[:9] == [
        "rx", "dc_current_a", "INV_STAT", "0x301", "DcCurrent", "1", "1", "0", "A"
    ]  # fmt: skip
    assert "10 ms (DBC), timeout 250 ms" in rx
    assert "fault word fault_code: INV_STAT.FaultWord1 (16 bits; 0: OverCurrent, 3: " in out
    assert "unavailable: housing_temp_c" in out
    assert "warning: " in out and "housing_temp_c unavailable" in out
    assert str(tmp_path / "inv.dbc") in out and str(tmp_path / "dyno.dbc") in out


def test_check_prints_the_device_protocol(capsys: pytest.CaptureFixture[str]) -> None:
    """The shipped PM-style inverter: the torque's sign signal, every start-up, enable and
    shut-down step in order, and on the float drive the messages it polls."""
    assert main(["can", "check", "cm-pm-inverter"]) == 0
    out = capsys.readouterr().out
    assert (
        "direction: drive_torque_nm's sign in PMA_COMMAND.DirectionCmd (positive 1, negative 0)"
        in out
    )
    steps = [
        line for line in out.splitlines() if line.startswith(("startup step:", "enable step:"))
    ]
    assert steps[0] == (
        "startup step: send once PMA_PARAM_CMD {'ParamAddress': 20.0, 'ParamWrite': 1.0, "
        "'ParamData': 0.0}"
    )
    assert "startup step: hold PMA_COMMAND {'InverterEnable': 0.0} for 0.6 s" in steps
    assert any("wait until PMA_INTERNAL_STATES.VsmState equals 5 (VSM_READY)" in s for s in steps)
    assert "shutdown step: wait until PMA_INTERNAL_STATES.VsmState equals 5" in out
    assert main(["can", "check", "odx-float-drive"]) == 0
    assert "polled: " in capsys.readouterr().out


def test_check_of_a_bad_profile_exits_non_zero_with_the_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lab = copy.deepcopy(LAB)
    lab["receive"]["INV_STAT"]["timeout_s"] = 0.004
    path = write_lab(tmp_path, lab=lab)
    assert main(["can", "check", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert str(path) in captured.err and "receive.INV_STAT" in captured.err
    assert "0.004" in captured.err and "0.01" in captured.err


def test_check_of_a_shipped_profile() -> None:
    assert main(["can", "check", "drivebench-default"]) == 0


def test_run_on_a_profile_with_the_emulator(tmp_path: Path) -> None:
    seq = tmp_path / "one.yaml"
    seq.write_text(ONE_POINT)
    csv, js = tmp_path / "points.csv", tmp_path / "all.json"
    path = write_lab(tmp_path / "lab")
    args = ["run", str(seq), "--bench", str(path), "--emulate", "--csv", str(csv)]
    assert main([*args, "--json", str(js), "--no-progress"]) == 0
    report = json.loads(js.read_text())
    assert report["outcome"]["state"] == "completed"
    (point,) = report["points"]
    assert 0.8 < point["efficiency"] < 0.95
    assert csv.read_text().count("\n") == 2


def test_run_refuses_a_plan_that_needs_a_missing_channel(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    doc = yaml.safe_load(ONE_POINT)
    doc["limits"] = {"max_housing_temp_c": 80}
    seq = tmp_path / "limited.yaml"
    seq.write_text(yaml.safe_dump(doc))
    path = write_lab(tmp_path / "lab")
    csv = tmp_path / "x.csv"
    assert main(["run", str(seq), "--bench", str(path), "--emulate", "--csv", str(csv)]) == 2
    err = capsys.readouterr().err
    assert "limits.max_housing_temp_c" in err and "housing_temp_c" in err
    assert not csv.exists()


def test_run_refuses_a_bad_profile(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    seq = tmp_path / "one.yaml"
    seq.write_text(ONE_POINT)
    code = main(["run", str(seq), "--bench", str(tmp_path / "no.yaml"), "--csv", "x.csv"])
    assert code == 2 and "no such file" in capsys.readouterr().err


def test_serve_logs_the_profile_warnings(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    from service.composition import build_benches
    from service.settings import Settings

    with caplog.at_level("WARNING", logger="service.composition"):
        (slot,) = build_benches(Settings(benches=[str(write_lab(tmp_path))], emulate=True))
    assert slot.snapshot["profile"]["unavailable"] == ["housing_temp_c"]
    assert any("housing_temp_c unavailable" in r.getMessage() for r in caplog.records)
