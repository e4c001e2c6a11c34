"""``drivebench emulate`` refuses a bad profile before it opens a bus, and fault options that
name no message of the profile or make no sense (the command serving a backend on the bus, and
the faults it injects, are in ``tests/integration/can/test_emulate_cli.py``)."""

from __future__ import annotations

import pytest

from service.cli import main


def test_emulate_rejects_a_bad_profile(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["emulate", "--profile", "no-such-profile"]) == 2
    err = capsys.readouterr().err
    assert "no-such-profile" in err and "drivebench-default" in err


def test_emulate_rejects_a_message_the_profile_does_not_have(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["emulate", "--profile", "drivebench-default", "--drop", "DB_DRIVE_STATUS"]) == 2
    err = capsys.readouterr().err
    assert "--drop DB_DRIVE_STATUS" in err
    assert "DB_DRIVE_STAT" in err and "DB_DYNO_CMD" in err  # what it could have been


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["--fault-for", "2"], "need a fault"),
        (["--fault-at", "3"], "need a fault"),
        (["--bus-off", "--fault-at", "-1"], "--fault-at must be >= 0"),
        (["--bus-off", "--fault-for", "0"], "--fault-for > 0"),
    ],
)
def test_emulate_rejects_fault_times_that_make_no_sense(
    argv: list[str], says: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["emulate", "--profile", "drivebench-default", *argv]) == 2
    assert says in capsys.readouterr().err
