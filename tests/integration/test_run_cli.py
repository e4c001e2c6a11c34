"""``drivebench run``: a sequence file to a CSV of points, with no server and no database."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from sequences import library_text
from service.cli import main
from tests.integration.test_store_exports import PINNED_HEADER


def test_run_writes_one_row_per_point_with_units_in_the_names(tmp_path: Path) -> None:
    seq = tmp_path / "steps.yaml"
    seq.write_text(library_text("step_torque"))
    csv, js = tmp_path / "points.csv", tmp_path / "all.json"
    assert main(["run", str(seq), "--csv", str(csv), "--json", str(js), "--seed", "2"]) == 0
    df = pd.read_csv(csv)
    # the columns of GET /runs/{id}/efficiency-map.csv: one export, derived from the point
    assert tuple(df.columns) == PINNED_HEADER
    assert list(df["point_index"]) == list(range(6))
    report = json.loads(js.read_text())
    assert report["outcome"]["state"] == "completed"
    assert len(report["traces"]) == 6 and len(report["points"]) == 6
    assert report["plan"]["name"] == "step_torque"  # the plan that ran
    assert {p["index"] for p in report["points"]} == set(range(6))


def test_an_invalid_sequence_exits_non_zero_and_says_why(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    seq = tmp_path / "bad.yaml"
    seq.write_text("name: bad\nversion: 1\nsteps:\n  - {type: set_point, speed_rpm: 2500}\n")
    assert main(["run", str(seq), "--csv", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err
    assert "speed_rpm" in err and "2500" in err and "2000" in err
    assert not (tmp_path / "x.csv").exists()


def test_run_takes_a_library_name_and_needs_no_csv(tmp_path: Path, capsys, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.chdir(tmp_path)  # no file named step_torque here: the shipped one
    assert main(["run", "step_torque", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("completed: 6/6 points")
    assert "wrote" not in out and list(tmp_path.iterdir()) == []
    csv = tmp_path / "points.csv"
    assert main(["run", "step_torque", "--csv", str(csv), "--no-progress"]) == 0
    assert list(pd.read_csv(csv)["point_index"]) == list(range(6))


def test_run_names_the_library_when_the_sequence_is_neither(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["run", str(tmp_path / "nothing.yaml")]) == 2
    err = capsys.readouterr().err
    assert "no such file, nor a library sequence" in err and "efficiency_map" in err
