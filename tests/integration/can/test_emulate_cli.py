"""``drivebench emulate``: the emulator as a command, driven by a backend on the same bus."""

from __future__ import annotations

import threading
import uuid

import numpy as np
import pytest

from service.bench.canbus import open_can_bench
from service.bench.commands import CommandUpdate, Setpoint
from service.cli import main
from tests.can_helpers import Sniffer


def test_emulate_command_serves_a_backend(capsys: pytest.CaptureFixture[str]) -> None:
    channel = f"cli-{uuid.uuid4().hex[:8]}"
    rc: list[int] = []
    argv = [
        "emulate",
        "--profile",
        "labx-inverter-b",
        "--channel",
        channel,
        "--duration-s",
        "1.2",
        "--every",
        "0.4",
    ]
    sniffer = Sniffer(channel)
    cli = threading.Thread(target=lambda: rc.append(main(argv)))
    cli.start()
    try:
        sniffer.wait_frames(0x401, 1, timeout_s=10.0)  # the emulator is up: TQS_DATA arrives
        with open_can_bench("labx-inverter-b", channel=channel, emulate=False) as bench:
            bench.command(CommandUpdate(speed_rpm=Setpoint.ramp(400.0, 8000.0), enabled=True))
            bench.read(0.5)
            blk = bench.read(0.1)
            assert np.mean(blk["speed_rpm"]) == pytest.approx(400.0, abs=10.0)
    finally:
        cli.join(timeout=5.0)
        sniffer.close()
    assert rc == [0]
    out = capsys.readouterr().out
    assert "emulating labx-inverter-b on virtual:" in out and "cmd_frames=" in out
