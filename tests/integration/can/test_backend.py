"""The CAN backend with the emulator on python-can's virtual bus: end to end."""

from __future__ import annotations

import math
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest
import yaml

from service.bench.canbus import CanBench, Mode, load_profile, open_can_bench
from service.bench.canbus.codec import ProfileCodec
from service.bench.canbus.rawlog import read_log
from service.bench.commands import CommandUpdate, Setpoint
from service.bench.port import CHANNELS, Bench, BenchError
from tests.can_helpers import Sniffer, relaxed_profile

PROFILES = ("drivebench-default", "labx-inverter-b")


@pytest.fixture(scope="module")
def relaxed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The shipped profiles with 1 s receive timeouts: no test here is about a timeout
    (``test_faults.py`` tests those on the profiles as shipped)."""
    directory = tmp_path_factory.mktemp("profiles")
    return {p: relaxed_profile(directory, 1.0, p) for p in PROFILES}


@pytest.fixture(params=PROFILES)
def rig(
    request: pytest.FixtureRequest, relaxed: dict[str, Path]
) -> Iterator[tuple[CanBench, Sniffer, ProfileCodec]]:
    channel = f"test-{uuid.uuid4().hex[:8]}"
    sniffer = Sniffer(channel)
    profile = relaxed[request.param]
    codec = ProfileCodec(load_profile(profile))  # before: bench time runs from the opening
    bench = open_can_bench(profile, channel=channel, seed=1)
    try:
        yield bench, sniffer, codec
    finally:
        bench.close()
        sniffer.close()


def _torque_cmds(sniffer: Sniffer, codec: ProfileCodec, since: float = 0.0) -> list[float]:
    c = codec.tx[codec.profile.commands["drive_torque_nm"].message.name]
    return [c.decode(m.data).channels["drive_torque_nm"] for _, m in sniffer.of(c.frame_id, since)]


def test_runs_a_point_and_stops(rig: tuple[CanBench, Sniffer, ProfileCodec]) -> None:
    bench, sniffer, codec = rig
    assert isinstance(bench, Bench)
    bench.command(CommandUpdate(speed_rpm=Setpoint.ramp(600.0, 6000.0), enabled=True))
    bench.command(CommandUpdate(drive_torque_nm=Setpoint.ramp(10.0, 500.0), decoupling="p12"))
    a = bench.read(0.6)
    b = bench.read(0.1)
    # regular 1 kHz grid, continuing without gap or overlap, every channel present and finite
    assert len(a) == 600 and len(b) == 100
    assert np.allclose(np.diff(np.concatenate([a.t_s, b.t_s])), 1e-3)
    assert b.t_s[0] == pytest.approx(a.t_s[-1] + 1e-3) and bench.time_s == pytest.approx(b.t_end_s)
    assert set(CHANNELS) <= set(b.channels)
    assert all(np.isfinite(b[ch]).all() for ch in CHANNELS)
    # the emulated bed follows: speed held by the dynamometer, shaft torque = T_M - B_M*omega
    assert np.mean(b["speed_rpm"]) == pytest.approx(600.0, abs=15.0)
    assert np.mean(b["torque_nm"]) == pytest.approx(10.0 - 0.003 * 600 * np.pi / 30, abs=0.5)
    assert b["drive_torque_cmd_nm"][-1] == pytest.approx(10.0, abs=0.02)
    p_elec = np.mean(b["dc_voltage_v"] * b["dc_current_a"])
    # 628 W shaft power + copper 22 W + hysteresis 19 W + eddy 8 W + P_0 30 W (issue 2 losses)
    assert p_elec == pytest.approx(707.0, abs=25.0)
    bench.safe_stop()
    assert bench.mode is Mode.STOPPED and not bench.commands.enabled
    bench.safe_stop()  # idempotent
    # every frame sent after the stop completed carries the safe values: torque 0, drives
    # disabled. Selected by the bench's count (the sniffer saw all its frames, in order),
    # not by the sniffer's clock, which may stamp a frame sent just before the stop late.
    tx_ids = {c.frame_id for c in codec.tx.values()}

    def sent_on_wire() -> list[can.Message]:
        return [m for _, m in sniffer.frames if m.arbitration_id in tx_ids]

    n_stopped = bench.stats["frames_sent"]
    assert bench.read(0.03)["drive_torque_cmd_nm"].max() == 0.0  # what the bench sent
    assert sniffer.wait_until(lambda: len(sent_on_wire()) >= n_stopped + 4, 2.0)
    c = codec.tx[codec.profile.commands["drive_torque_nm"].message.name]
    after = [c.decode(m.data) for m in sent_on_wire()[n_stopped:] if m.arbitration_id == c.frame_id]
    assert after and all(f.channels["drive_torque_nm"] == 0.0 for f in after)
    assert all(f.enabled is False for f in after)


def test_torque_on_the_bus_never_exceeds_the_rating(
    rig: tuple[CanBench, Sniffer, ProfileCodec],
) -> None:
    bench, sniffer, codec = rig
    bench.command(CommandUpdate(speed_rpm=Setpoint.step(300.0), enabled=True))
    bench.command(CommandUpdate(drive_torque_nm=Setpoint.step(80.0)))  # rating: 52 N m
    blk = bench.read(0.1)
    assert blk["drive_torque_cmd_nm"].max() == pytest.approx(52.0, abs=0.05)
    sent = _torque_cmds(sniffer, codec)
    assert sent and max(sent) <= 52.0 + 1e-9 and max(sent) == pytest.approx(52.0, abs=0.05)


@pytest.mark.parametrize("digits", [False, True], ids=["name-channel", "digit-channel"])
@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_raw_log_keeps_every_frame(
    tmp_path: Path, suffix: str, digits: bool, relaxed: dict[str, Path]
) -> None:
    # a channel name ending in digits is read as channel 91234567..., which BLF cannot store
    # in its 16-bit channel field: the frames are logged without a channel
    tail = f"9{uuid.uuid4().int % 10**10:010d}" if digits else f"{uuid.uuid4().hex[:8]}x"
    channel = f"test-{tail}"

    def counts(bench: CanBench) -> tuple[int, int]:
        return bench.stats["frames_sent"], bench.stats["frames_received"]

    with open_can_bench(relaxed["drivebench-default"], channel=channel) as bench:
        before_start = counts(bench)
        path = bench.start_raw_log(tmp_path / f"run{suffix}")
        after_start = counts(bench)
        bench.command(CommandUpdate(speed_rpm=Setpoint.step(200.0), enabled=True))
        bench.read(0.2)
        before_stop = counts(bench)
        assert bench.stop_raw_log() == path
        after_stop = counts(bench)
        assert bench.raw_log_path == path
        assert bench.raw_log_error is None
    frames = read_log(path)
    ids = {m.arbitration_id for m in frames}
    assert {0x100, 0x101, 0x200, 0x201, 0x210} <= ids
    tx = [m for m in frames if m.arbitration_id in (0x100, 0x101)]
    logged = (len(tx), len(frames) - len(tx))
    # every frame counted while the log was surely open is in it, and nothing from outside
    # the span (one frame per thread may be in flight at either end: counted, not yet logged)
    for k in (0, 1):
        inner, outer = before_stop[k] - after_start[k], after_stop[k] - before_start[k]
        assert inner - 1 <= logged[k] <= outer + 1, (k, inner, logged[k], outer)
    assert logged[0] > 20  # 2 messages every 5 ms for 0.2 s, unless the machine is busy


def test_a_raw_log_that_stops_says_so(tmp_path: Path, relaxed: dict[str, Path]) -> None:
    full = tmp_path / "full.asc"
    full.symlink_to("/dev/full")  # every flush fails with ENOSPC: a full disk
    channel = f"test-{uuid.uuid4().hex[:8]}"
    with open_can_bench(relaxed["drivebench-default"], channel=channel) as bench:
        bench.start_raw_log(full)
        bench.command(CommandUpdate(speed_rpm=Setpoint.step(200.0), enabled=True))
        for _ in range(100):  # ~50 frames (4 KB of text) per 0.1 s until the buffer flushes
            blk = bench.read(0.1)
            if bench.raw_log_error is not None:
                break
        assert bench.raw_log_error is not None and "No space left" in bench.raw_log_error
        assert bench.fault is None and len(blk) == 100  # the bench goes on
        assert bench.read(0.05)["speed_rpm"].size == 50
        bench.stop_raw_log()
        assert bench.raw_log_error is not None and str(full) in bench.raw_log_error
        bench.start_raw_log(tmp_path / "next.asc")
        assert bench.raw_log_error is None


def test_process_wide_tuning_happens_once_per_process(relaxed: dict[str, Path]) -> None:
    import gc
    import sys

    from service.bench.canbus import tune_for_realtime

    tune_for_realtime()  # tuned now, if no bench before did it
    assert tune_for_realtime() is False
    marker = [object()]  # created after the tuning: the collector still scans it
    interval = sys.getswitchinterval()
    sys.setswitchinterval(0.005)  # the process chose otherwise since
    try:
        channel = f"test-{uuid.uuid4().hex[:8]}"
        with open_can_bench(relaxed["drivebench-default"], channel=channel) as b:
            b.read(0.01)
        assert sys.getswitchinterval() == pytest.approx(0.005)
    finally:
        sys.setswitchinterval(interval)
    # gc.get_objects() leaves out what gc.freeze() moved to the permanent generation
    assert any(o is marker for o in gc.get_objects())


def test_a_torque_ramp_in_flight_survives_a_decoupling_and_a_speed_change(
    rig: tuple[CanBench, Sniffer, ProfileCodec],
) -> None:
    bench = rig[0]
    bench.command(
        CommandUpdate(
            speed_rpm=Setpoint.ramp(300.0, 6000.0),
            drive_torque_nm=Setpoint.ramp(20.0, 20.0),  # 1 s to 20 N m
            enabled=True,
        )
    )
    first = bench.read(0.2)
    before = first["drive_torque_cmd_nm"]
    bench.command(CommandUpdate(decoupling="p12"))
    during = bench.read(0.2)["drive_torque_cmd_nm"]
    bench.command(CommandUpdate(speed_rpm=Setpoint.step(400.0)))
    last = bench.read(0.2)
    after = last["drive_torque_cmd_nm"]
    assert bench.commands.drive_torque_nm == Setpoint(20.0, 20.0)
    # a transmit frame late by a loaded machine's 10-30 ms moves the ramp 0.2-0.6 N m at
    # 20 N m/s; by the bench's own account of its lateness, more if it was later
    late_nm = 20.0 * bench.stats["tx_max_late_us"] * 1e-6
    for prev, blk in ((before, during), (during, after)):
        # no jump at the update (a jump to the target would be 8-16 N m), and the ramp goes on
        # at 20 N m/s (4 N m per 0.2 s block)
        assert abs(blk[0] - prev[-1]) < 1.0 + late_nm
        assert blk[-1] - blk[0] == pytest.approx(4.0, abs=0.3 + 2 * late_nm)
    # 20 N m/s from where the ramp began in bench time (the first frame with torque: this
    # thread may have commanded it some time after the bench opened)
    t_start = first.t_s[np.flatnonzero(before > 0.0)[0]]
    expected = 20.0 * (last.t_s[-1] - t_start)
    assert after[-1] == pytest.approx(expected, abs=0.3 + late_nm) and after.max() < 20.0


def test_a_refused_update_stores_nothing(tmp_path: Path, relaxed: dict[str, Path]) -> None:
    # a profile that maps no dynamometer torque feed-forward cannot decouple
    data = yaml.safe_load(relaxed["drivebench-default"].read_text())
    del data["commands"]["dyno_torque_ff_nm"]
    data["transmit"]["DB_DYNO_CMD"]["constants"] = {"TorqueFF": 0}
    path = tmp_path / "no-feed-forward.yaml"
    path.write_text(yaml.safe_dump(data))
    with open_can_bench(path, channel=f"test-{uuid.uuid4().hex[:8]}") as bench:
        bench.command(CommandUpdate(speed_rpm=Setpoint.step(300.0), enabled=True))
        with pytest.raises(
            BenchError,
            match=r"decoupling 'p12' cannot be realised: .* no commands.dyno_torque_ff_nm",
        ):
            bench.command(CommandUpdate(speed_rpm=Setpoint.step(100.0), decoupling="p12"))
        assert bench.commands.speed_rpm == Setpoint.step(300.0)  # nothing of it was stored
        assert bench.commands.decoupling == "none"
        # a value that is not finite never makes an update
        with pytest.raises(ValueError, match="set point value must be a finite number, not inf"):
            bench.command(CommandUpdate(drive_torque_nm=Setpoint.step(math.inf)))
        assert bench.read(0.05)["speed_cmd_rpm"][-1] == pytest.approx(300.0)
