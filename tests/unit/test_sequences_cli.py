"""``drivebench preview``: prints points and time; an invalid sequence exits non-zero."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from service.cli import main


def test_preview_of_a_library_sequence(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["preview", "efficiency_map"]) == 0
    out = capsys.readouterr().out
    assert "105 points" in out and "estimated bench time" in out and "2000 rpm 50 N m" in out


def test_preview_json(capsys: pytest.CaptureFixture[str]) -> None:
    path = Path(__file__).parents[2] / "sequences" / "library" / "step_speed.yaml"
    assert main(["preview", str(path), "--json"]) == 0
    body = json.loads(capsys.readouterr().out)
    assert body["n_points"] == 6 and body["estimated_s"] > 0


def test_invalid_sequence_exits_non_zero_with_the_message(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nversion: 1\nsteps:\n  - {type: set_point, speed_rpm: 2600}\n")
    assert main(["preview", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "steps[0] (set_point): speed_rpm = 2600 rpm exceeds ratings.max_speed_rpm" in err
    bad.write_text("name: bad\nversion: 1\nsteps:\n  - {type: hold, duration_s: .nan}\n")
    assert main(["preview", str(bad)]) == 1
    assert "finite" in capsys.readouterr().err


def test_params_give_the_simulated_bench_ratings(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    params = tmp_path / "sim.yaml"
    params.write_text("t_max_nm: 25.0\n")  # a drive motor limited to 25 N m
    assert main(["preview", "step_torque", "--params", str(params)]) == 1
    err = capsys.readouterr().err
    assert "torque_to_nm = 30 N m exceeds ratings.max_torque_nm = 25 N m" in err
    assert main(["preview", "temperature_rise", "--params", str(params)]) == 0


COARSE_PROFILE = Path(__file__).resolve().parents[1] / "profiles" / "coarse-dc.yaml"


def test_preview_against_a_profile_warns_where_its_resolution_is_coarse(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The coarse test profile's 0.1 A current against the map: warnings naming the channel,
    the DBC signal, the resolution and the points; the shipped profile's 2 mA gives none."""
    assert main(["preview", "efficiency_map", "--bench", str(COARSE_PROFILE)]) == 0
    out = capsys.readouterr().out
    assert "signal resolution:" in out
    assert "warning: dc_current_a (DB_DRIVE_STAT.DcCurrent): resolution 0.1 A" in out
    assert "#1 200 rpm 5 N m" in out
    argv = ["preview", "efficiency_map", "--bench", str(COARSE_PROFILE), "--dc-voltage-v", "400"]
    assert main([*argv, "--json"]) == 0
    warnings = json.loads(capsys.readouterr().out)["resolution_warnings"]
    assert any("efficiency" in w and "42 points" in w for w in warnings)
    assert main(["preview", "efficiency_map", "--bench", "drivebench-default"]) == 0
    assert "signal resolution:" not in capsys.readouterr().out


def test_preview_with_an_unknown_profile_names_it(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["preview", "efficiency_map", "--bench", "no-such-profile"]) == 2
    assert "--bench no-such-profile" in capsys.readouterr().err
