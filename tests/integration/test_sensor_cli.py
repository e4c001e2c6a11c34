"""``drivebench sensor add|list`` on a real SQLite file: a registration, the listing with the
due state, a refused registration naming the field, and the audit row."""

from __future__ import annotations

import json
from datetime import timedelta
from pathlib import Path

import pytest

from service.cli import main
from service.store import Repository, catalog, connect
from service.store import sensors as store
from service.store.migrations import migrate
from service.store.tables import utcnow


@pytest.fixture
def url(tmp_path: Path) -> str:
    url = f"sqlite:///{tmp_path / 'db.sqlite3'}"
    migrate(url)
    _engine, sessions = connect(url)
    with Repository(sessions).transaction() as s:
        catalog.ensure_bench(s, "sim-1", "sim", {"kind": "simulated"})
    return url


def test_add_then_list(url: str, capsys: pytest.CaptureFixture[str]) -> None:
    today = utcnow().date()
    args = ["sensor", "--database-url", url, "add", "sim-1", "--channel", "dc_current_a"]
    args += ["--serial", "LEM-77", "--certificate", "C-2026-9", "--offset", "0.02"]
    args += ["--calibrated-on", str(today - timedelta(days=400))]
    assert main([*args, "--due-on", str(today - timedelta(days=35))]) == 0
    assert "registered on sim-1" in capsys.readouterr().err
    assert main(["sensor", "--database-url", url, "list", "sim-1", "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert (row["serial"], row["certificate"], row["past_due"]) == ("LEM-77", "C-2026-9", True)
    assert row["terms"]["offset"] == 0.02
    assert main(["sensor", "--database-url", url, "list", "sim-1"]) == 0
    assert "PAST DUE" in capsys.readouterr().out
    _engine, sessions = connect(url)
    repo = Repository(sessions)
    with repo.reading() as s:
        assert [r.serial for r in store.list_sensors(s, "sim-1")] == ["LEM-77"]
    assert [a.action for a in repo.list_audit().items] == ["register_sensor"]


def test_a_bad_registration_names_the_field(url: str, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["sensor", "--database-url", url, "add", "sim-1", "--channel", "torque_nm"]
    args += ["--serial", "T40B-1", "--certificate", "C-1", "--calibrated-on", "2026-05-01"]
    assert main([*args, "--due-on", "2026-04-01"]) == 2
    assert (
        "due_on = 2026-04-01: must be after calibrated_on = 2026-05-01" in capsys.readouterr().err
    )
    assert main([*args, "--due-on", "2027-05-01", "--gain-error", "-1"]) == 2
    assert "gain_error" in capsys.readouterr().err
    assert main(["sensor", "--database-url", url, "list", "nope"]) == 2
    assert "nope" in capsys.readouterr().err
