"""``drivebench emulate``: the emulator as a command, driven by a backend on the same bus, and the
faults it injects from the command line (judged by the frames a sniffer sees and by the faults
the backend latches)."""

from __future__ import annotations

import itertools
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from service.bench.canbus import CanBench, open_can_bench
from service.bench.canbus.codec import ProfileCodec
from service.bench.commands import CommandUpdate, Setpoint
from service.bench.port import BenchFault, StaleData
from service.cli import main
from tests.can_helpers import DRIVE_STAT, XDCR, Sniffer, relaxed_profile


@dataclass
class Cli:
    """``drivebench emulate`` running in a thread (the virtual bus is in-process)."""

    channel: str
    sniffer: Sniffer
    thread: threading.Thread
    rc: list[int] = field(default_factory=list)

    def join(self) -> int:
        self.thread.join(timeout=10.0)
        assert self.rc, "drivebench emulate did not end"
        return self.rc[0]


StartCli = Callable[..., Cli]


@pytest.fixture
def start_cli() -> Iterator[StartCli]:
    started: list[Cli] = []

    def start(*argv: str, first_frame: int = XDCR) -> Cli:
        channel = f"cli-{uuid.uuid4().hex[:8]}"
        sniffer = Sniffer(channel)
        rc: list[int] = []
        args = ["emulate", "--channel", channel, *argv]
        cli = Cli(channel, sniffer, threading.Thread(target=lambda: rc.append(main(args))), rc)
        started.append(cli)
        cli.thread.start()
        sniffer.wait_frames(first_frame, 1, timeout_s=10.0)  # the emulator is up
        return cli

    yield start
    for cli in started:
        cli.thread.join(timeout=10.0)
        cli.sniffer.close()


@pytest.fixture(scope="module")
def relaxed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # 0.25 s receive timeouts: the emulator runs in this test process (see tests/contract)
    return relaxed_profile(tmp_path_factory.mktemp("profiles"), 0.25)


def _read_until_fault(bench: CanBench, max_s: float = 5.0) -> BenchFault:
    t_end = time.monotonic() + max_s
    while time.monotonic() < t_end:
        try:
            bench.read(0.01)
        except BenchFault as exc:
            return exc
    raise AssertionError(f"no fault within {max_s} s")


def test_emulate_command_serves_a_backend(
    start_cli: StartCli, capsys: pytest.CaptureFixture[str]
) -> None:
    cli = start_cli(
        "--profile", "labx-inverter-b", "--duration-s", "1.2", "--every", "0.4", first_frame=0x401
    )
    with open_can_bench("labx-inverter-b", channel=cli.channel, emulate=False) as bench:
        bench.command(CommandUpdate(speed_rpm=Setpoint.ramp(400.0, 8000.0), enabled=True))
        bench.read(0.5)
        blk = bench.read(0.1)
        assert np.mean(blk["speed_rpm"]) == pytest.approx(400.0, abs=10.0)
    assert cli.join() == 0
    out = capsys.readouterr().out
    assert "emulating labx-inverter-b on virtual:" in out and "cmd_frames=" in out


def test_drop_a_receive_message_for_a_while(
    start_cli: StartCli, relaxed: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["--profile", str(relaxed), "--drop", "DB_DRIVE_STAT", "--fault-at", "0.8"]
    cli = start_cli(*args, "--fault-for", "0.6", "--duration-s", "2.5", "--every", "0.5")
    with open_can_bench(relaxed, channel=cli.channel, emulate=False) as bench:
        bench.command(CommandUpdate(speed_rpm=Setpoint.ramp(300.0, 6000.0), enabled=True))
        fault = _read_until_fault(bench)
        assert isinstance(fault, StaleData) and "DB_DRIVE_STAT" in str(fault), fault
    assert cli.join() == 0
    # on the wire, by the virtual bus's send stamps: DB_DRIVE_STAT (every 20 ms) paused for
    # the 0.6 s, then came back; the transducer (every 5 ms) went on meanwhile
    stat = [m.timestamp for _, m in cli.sniffer.of(DRIVE_STAT)]
    gaps = [b - a for a, b in itertools.pairwise(stat)]
    assert 0.5 < max(gaps) < 0.9, max(gaps)
    t_gap = stat[int(np.argmax(gaps))]
    assert stat[-1] > t_gap + 0.6  # it came back
    xdcr = [m.timestamp for _, m in cli.sniffer.of(XDCR) if t_gap < m.timestamp < t_gap + 0.5]
    assert len(xdcr) > 50, len(xdcr)  # 100 in 0.5 s, fewer if this process is starved
    out = capsys.readouterr().out
    assert "fault injected: drop DB_DRIVE_STAT" in out and "fault healed" in out
    assert "FAULT(drop DB_DRIVE_STAT)" in out


def test_drop_a_command_message_times_out_its_device(start_cli: StartCli, relaxed: Path) -> None:
    args = ["--profile", str(relaxed), "--drop", "DB_DYNO_CMD", "--fault-at", "1.0"]
    cli = start_cli(*args, "--duration-s", "3.0")
    with open_can_bench(relaxed, channel=cli.channel, emulate=False) as bench:
        bench.command(CommandUpdate(speed_rpm=Setpoint.ramp(400.0, 8000.0), enabled=True))
        assert np.mean(bench.read(0.6)["speed_rpm"][-100:]) == pytest.approx(400.0, abs=20.0)
        codec = ProfileCodec(bench.profile).rx["DB_XDCR"]

        def stopped() -> bool:
            last = cli.sniffer.of(XDCR)[-10:]
            return all(abs(codec.decode(m.data).channels["speed_rpm"]) < 5.0 for _, m in last)

        # the dynamometer no longer hears its speed command: its own timeout ramps it down,
        # though the bench still commands 400 rpm
        assert cli.sniffer.wait_until(stopped, 2.5)
        assert bench.commands.speed_rpm.value == 400.0
    assert cli.join() == 0


def test_freeze_the_drive(start_cli: StartCli, tmp_path: Path) -> None:
    profile = relaxed_profile(tmp_path, 0.25, "labx-inverter-b")
    args = ["--profile", str(profile), "--freeze-drive", "--fault-at", "0.8"]
    cli = start_cli(*args, "--duration-s", "2.5", first_frame=0x401)
    with open_can_bench(profile, channel=cli.channel, emulate=False) as bench:
        bench.command(CommandUpdate(speed_rpm=Setpoint.ramp(300.0, 6000.0), enabled=True))
        fault = _read_until_fault(bench)
        # its messages repeat the same bytes, rolling counter included: not a sign of life
        assert isinstance(fault, StaleData) and "INVB_STAT" in str(fault), fault
        assert bench.stats["stale_counter_frames"] > 0
    assert cli.join() == 0
    stat_id = ProfileCodec(bench.profile).rx["INVB_STAT"].frame_id
    frames = [bytes(m.data) for _, m in cli.sniffer.of(stat_id)]
    assert len(frames) > 20 and len(set(frames[-10:])) == 1  # sent on, but frozen


def test_bus_off(start_cli: StartCli, relaxed: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["--profile", str(relaxed), "--bus-off", "--fault-at", "0.8", "--duration-s", "2.0"]
    cli = start_cli(*args, "--every", "0.25")
    with open_can_bench(relaxed, channel=cli.channel, emulate=False) as bench:
        bench.command(CommandUpdate(speed_rpm=Setpoint.ramp(300.0, 6000.0), enabled=True))
        assert _read_until_fault(bench).limit == "bus_off"  # the error frame
    assert cli.join() == 0
    # the emulator's own count: off the bus, it sent nothing more
    lines = [ln for ln in capsys.readouterr().out.splitlines() if "FAULT(bus-off)" in ln]
    sent = {ln.split("sent=")[1].split()[0] for ln in lines}
    assert len(lines) >= 2 and len(sent) == 1, lines
