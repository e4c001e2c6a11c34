"""``drivebench emulate`` refuses a bad profile before it opens a bus (the command serving a
backend on the bus is in ``tests/integration/can/test_emulate_cli.py``)."""

from __future__ import annotations

import pytest

from service.cli import main


def test_emulate_rejects_a_bad_profile(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["emulate", "--profile", "no-such-profile"]) == 2
    err = capsys.readouterr().err
    assert "no-such-profile" in err and "drivebench-default" in err
