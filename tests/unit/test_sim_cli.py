"""``drivebench sim``: parameters, step, hold and rga, and the errors a user sees."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from service.cli import main


def test_params_prints_the_defaults_as_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "params"]) == 0
    values = json.loads(capsys.readouterr().out)
    assert values["j_m"] == 0.042 and values["kp"] == 2.0 and values["dec_j_m"] is None


def test_torque_step_writes_the_csv_and_prints_the_metrics(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, png = tmp_path / "step.csv", tmp_path / "step.png"
    argv = [
        "sim",
        "step",
        "--kind",
        "torque",
        "--from",
        "0",
        "--to",
        "26",
        "--at",
        "0.1",
        "--duration",
        "1.0",
        "--speed-rpm",
        "1000",
        "--decoupling",
        "p12",
        "--csv",
        str(out),
        "--png",
        str(png),
    ]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "peak-to-peak" in printed and "regulation time" in printed
    with out.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 1000
    for column in (
        "t_s",
        "speed_rpm",
        "torque_nm",
        "drive_torque_nm",
        "dyno_torque_nm",
        "speed_cmd_rpm",
        "drive_torque_cmd_nm",
    ):
        assert column in rows[0]
    assert float(rows[0]["drive_torque_cmd_nm"]) == 0.0
    assert float(rows[-1]["drive_torque_cmd_nm"]) == 26.0
    assert png.stat().st_size > 10_000


def test_hold_writes_one_row_every_interval_and_heats_up(tmp_path: Path) -> None:
    out = tmp_path / "hold.csv"
    argv = [
        "sim",
        "hold",
        "--speed-rpm",
        "1500",
        "--torque-nm",
        "30",
        "--duration-s",
        "600",
        "--every",
        "10",
        "--csv",
        str(out),
    ]
    assert main(argv) == 0
    with out.open() as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["t_s"]) for r in rows[:2]] == [10.0, 20.0] and len(rows) == 60
    assert float(rows[-1]["winding_temp_c"]) > float(rows[0]["winding_temp_c"]) + 5.0
    assert 0.8 < float(rows[-1]["efficiency"]) < 1.0


def test_rga_prints_lambda_11_at_the_requested_frequencies(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["sim", "rga", "--freq-hz", "0.001", "100"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 4
    assert float(lines[-1].split()[1]) == pytest.approx(0.055 / 0.097, abs=1e-4)


@pytest.mark.parametrize(
    ("text", "suffix", "name"),
    [
        ('{"j_m": -0.1}', ".json", "j_m"),
        ("tau_m_s: 0\n", ".yaml", "tau_m_s"),
        ('{"inertia": 1}', ".json", "inertia"),
    ],
)
def test_bad_parameter_files_exit_non_zero_naming_the_parameter(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, suffix: str, name: str
) -> None:
    f = tmp_path / f"bench{suffix}"
    f.write_text(text)
    for argv in (
        ["sim", "params"],
        ["sim", "rga"],
        [
            "sim",
            "step",
            "--kind",
            "speed",
            "--from",
            "0",
            "--to",
            "100",
            "--decoupling",
            "none",
            "--csv",
            str(tmp_path / "x.csv"),
        ],
    ):
        assert main([*argv, "--params", str(f)]) == 2
        err = capsys.readouterr().err
        assert f"'{name}'" in err and str(f) in err


def test_a_step_that_cannot_start_at_steady_state_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [
        "sim",
        "step",
        "--kind",
        "speed",
        "--from",
        "1000",
        "--to",
        "1100",
        "--torque-nm",
        "200",
        "--decoupling",
        "p12",
        "--csv",
        str(tmp_path / "x.csv"),
    ]
    assert main(argv) == 2
    assert "cannot be held" in capsys.readouterr().err
