"""``full`` decoupling over CAN (issue 10, item 7): P21 computed on the host from the
dynamometer's regulator output, checked on the raw frames against an independent closed form,
and the shaft-torque disturbance of a speed step against the simulator's ``full`` (paper
Fig. 6)."""

from __future__ import annotations

import math
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
import yaml

from sequences import compile_sequence, parse_sequence
from service.bench.canbus import Mode, load_profile, open_can_bench
from service.bench.canbus.codec import ProfileCodec
from service.bench.commands import AT_REST, CommandUpdate, Setpoint
from service.bench.port import Bench, BenchError, SampleBlock
from service.bench.simulated import SimulatedBench
from service.engine.execute import PlanMismatch, execute
from service.engine.records import MemorySink
from tests.can_helpers import DRIVE_CMD, Sniffer, relaxed_profile

DYNO_STAT = 0x202
#: P21 estimates with a fast pole (B_D/J_DN = 9.1 1/s): the lead-lag's decay shows in 0.3 s
FAST_P21 = {"j_m": 0.042, "b_m": 0.003, "j_dn": 0.055, "b_d": 0.5}


def _profile(tmp_path: Path, **decoupling: float) -> Path:
    path = relaxed_profile(tmp_path, 1.0)
    if decoupling:
        data = yaml.safe_load(path.read_text())
        data["decoupling"] = decoupling
        path.write_text(yaml.safe_dump(data))
    return path


def _p21_frames(
    frames: list[tuple[float, can.Message]], codec: ProfileCodec, p: dict[str, float]
) -> tuple[np.ndarray, np.ndarray]:
    """The drive torque of every frame from the first enabled one on (mu_c1 = 0: it is the
    P21 contribution alone), and the same computed here from the regulator frames the host
    had: P21 = (J_M s + B_M)/(J_DN s + B_D), eq. (12), with the regulator output held between
    the drive frames, solved in closed form over each interval (send time stamps):

        x(t + h) = x e^(-B_D h / J_DN) + (u / B_D)(1 - e^(-B_D h / J_DN))
        y = (J_M / J_DN) u + (B_M - B_D J_M / J_DN) x

    The host uses the newest regulator frame its receive thread had when it built the drive
    frame: the newest one sent before it, or (if the drive frame was built while it was in
    flight) the one before; the closer of the two is taken."""
    drive, stat = codec.tx["DB_DRIVE_CMD"], codec.rx["DB_DYNO_STAT"]
    regulator: list[float] = []
    sent: list[float] = []
    want: list[float] = []
    x = u = 0.0
    t_prev: float | None = None
    a, d = p["b_d"] / p["j_dn"], p["j_m"] / p["j_dn"]
    c = p["b_m"] - p["b_d"] * d
    for _, msg in frames:
        if msg.arbitration_id == DYNO_STAT:
            regulator.append(stat.decode(msg.data).channels["dyno_regulator_nm"])
        elif msg.arbitration_id == DRIVE_CMD:
            frame = drive.decode(msg.data)
            if t_prev is None and not frame.enabled:
                continue
            y = frame.channels["drive_torque_nm"]
            if t_prev is not None:
                decay = math.exp(-a * (msg.timestamp - t_prev))
                x = x * decay + u / p["b_d"] * (1.0 - decay)
            t_prev = msg.timestamp
            candidates = (regulator[-2:] or [0.0])[::-1]
            u = min(candidates, key=lambda v: abs(d * v + c * x - y))
            sent.append(y)
            want.append(d * u + c * x)
    return np.array(sent), np.array(want)


def test_drive_torque_frames_carry_p21_of_the_regulator_output(tmp_path: Path) -> None:
    channel = f"test-{uuid.uuid4().hex[:8]}"
    sniffer = Sniffer(channel)
    path = _profile(tmp_path, **FAST_P21)
    codec = ProfileCodec(load_profile(path))
    try:
        with open_can_bench(path, channel=channel, seed=1, noise=False) as bench:
            bench.command(CommandUpdate(decoupling="full"))  # at rest: P21 starts at x = 0
            bench.command(CommandUpdate(enabled=True, speed_rpm=Setpoint.ramp(500.0, 2000.0)))
            bench.read(1.0)
            bench.command(CommandUpdate(speed_rpm=Setpoint.step(700.0)))
            bench.read(0.4)
            with sniffer._cond:
                n_frames = len(sniffer.frames)  # the P21 frames, not the safe stop's
            bench.safe_stop()
    finally:
        sniffer.close()
    sent, want = _p21_frames(sniffer.frames[:n_frames], codec, FAST_P21)
    assert len(sent) > 200
    # the ramp and the step drive the regulator: a P21 contribution of tens of N m, which the
    # fast pole takes back within a few tenths of a second
    assert np.max(np.abs(sent)) > 10.0
    err = np.abs(sent - want)
    # 0.01 N m signal resolution; a frame sent a little after it was built (the time stamp is
    # the send's) adds that delay times the lead-lag's slope, up to about 140 N m/s here
    assert np.quantile(err, 0.95) < 0.01, np.sort(err)[-10:]
    assert err.max() < 0.3, np.sort(err)[-10:]


def _speed_step(bench: Bench, mode: str) -> np.ndarray:
    """Shaft torque from 20 ms before to 300 ms after a 500 -> 600 rpm step of the speed
    command at zero drive torque, minus its value before; aligned on the first sample where
    the shaft speed moved (0.5 rpm), as the bench's sampling of the command is not the
    instant the dynamometer acts. The decoupling is switched on once the shaft runs steadily at
    500 rpm, so P21 starts bumplessly from the same steady state on both benches (its 11 s pole
    would otherwise carry a start inside the ramp's transient, which the two benches time a
    frame apart, into the step)."""
    bench.command(
        CommandUpdate(
            enabled=True,
            decoupling="p12",
            speed_rpm=Setpoint.ramp(500.0, 2000.0),
            drive_torque_nm=Setpoint.step(0.0),
        )
    )
    bench.read(1.0)
    bench.command(CommandUpdate(decoupling=mode))  # type: ignore[arg-type]
    bench.read(0.5)
    before = bench.read(0.1)
    bench.command(CommandUpdate(speed_rpm=Setpoint.step(600.0)))
    after = bench.read(0.5)

    def joined(ch: str, blocks: tuple[SampleBlock, ...] = (before, after)) -> np.ndarray:
        return np.concatenate([b[ch] for b in blocks])

    cmd, speed, torque = joined("speed_cmd_rpm"), joined("speed_rpm"), joined("torque_nm")
    i0 = int(np.argmax(cmd > 550.0))
    i = i0 + int(np.argmax(speed[i0:] > speed[i0 - 20 : i0].mean() + 0.5))
    bench.safe_stop()
    return torque[i - 20 : i + 300] - torque[i - 20 : i].mean()


def _bins(trace: np.ndarray, width: int = 10, shift: int = 0) -> np.ndarray:
    """Means over 10 ms from the step (``shift`` samples later), 280 ms: the CAN trace is the
    transducer's 5 ms frames held."""
    body = trace[20 + shift : 300 + shift]
    return body.reshape(-1, width).mean(axis=1)


def _diff(can_trace: np.ndarray, sim_trace: np.ndarray) -> np.ndarray:
    """CAN minus simulator in 10 ms bins, the CAN trace shifted by up to 5 ms to where it fits
    best (RMS): the instant the step is found in a trace sampled every 5 ms is uncertain by up
    to a frame. One shift for the whole trace, so a lag of P21 behind P12 is not hidden."""
    sim_bins = _bins(sim_trace)
    diffs = [_bins(can_trace, shift=k) - sim_bins for k in range(-5, 6)]
    return min(diffs, key=lambda d: float(np.sum(d**2)))


def test_speed_step_disturbance_over_can_follows_the_simulator(tmp_path: Path) -> None:
    """Paper Fig. 6: the shaft torque a speed step puts on the torque-controlled drive. Over
    CAN with ``full`` it is the simulator's ``full`` trace (within what the 2 ms regulator
    frames and the 5 ms transducer frames leave), far from ``p12``'s."""
    path = _profile(tmp_path)
    traces = {}
    for mode in ("p12", "full"):
        with SimulatedBench(noise=False) as sim:
            traces["sim", mode] = _speed_step(sim, mode)
        with open_can_bench(path, seed=1, noise=False) as can_bench:
            traces["can", mode] = _speed_step(can_bench, mode)
    can_full, can_p12 = _bins(traces["can", "full"]), _bins(traces["can", "p12"])
    scale = np.max(np.abs(_bins(traces["sim", "p12"])))  # about 9 N m
    # over CAN, p12 is the simulator's p12 (the check that the comparison is fair), and full is
    # the simulator's full, bin by bin: in the first 10 ms within what the transducer's 5 ms
    # frames can show of the first milliseconds (they sample them), after it within 8 % of the
    # p12 disturbance (about what P21 takes away: a P21 missing or a frame late fails)
    for mode in ("p12", "full"):
        diff = np.abs(_diff(traces["can", mode], traces["sim", mode]))
        assert diff[0] < 0.2 * scale, (mode, diff)
        assert np.max(diff[1:]) < 0.08 * scale, (mode, diff)
        assert np.sqrt(np.mean(diff**2)) < 0.05 * scale, (mode, diff)
    # the disturbance itself: a small fraction of p12's, as on the simulator
    assert np.sqrt(np.mean(can_full**2)) < 0.25 * np.sqrt(np.mean(can_p12**2))
    assert np.max(np.abs(can_full[1:])) < 0.1 * scale


def _torque_step(bench: Bench, mode: str) -> tuple[np.ndarray, float]:
    """Shaft speed from 20 ms before to 300 ms after a 0 -> 15 N m step of the drive torque
    command at 500 rpm, minus its value before (aligned on the first sample where the shaft
    torque moved, 0.5 N m), and the shaft torque over the last 50 ms."""
    bench.command(
        CommandUpdate(
            enabled=True,
            decoupling=mode,  # type: ignore[arg-type]
            speed_rpm=Setpoint.ramp(500.0, 2000.0),
            drive_torque_nm=Setpoint.step(0.0),
        )
    )
    bench.read(1.4)
    before = bench.read(0.1)
    bench.command(CommandUpdate(drive_torque_nm=Setpoint.step(15.0)))
    after = bench.read(0.5)
    bench.safe_stop()
    speed = np.concatenate([before["speed_rpm"], after["speed_rpm"]])
    torque = np.concatenate([before["torque_nm"], after["torque_nm"]])
    i = int(np.argmax(np.abs(torque - torque[:100].mean()) > 0.5))
    return speed[i - 20 : i + 300] - speed[i - 20 : i].mean(), float(torque[-50:].mean())


def test_torque_step_over_can_follows_the_simulator(tmp_path: Path) -> None:
    """Paper Fig. 5: the speed disturbance a drive torque step puts on the speed-controlled
    dynamometer. With mu_c1 != 0 the drive's frame carries mu_c1 + P21 mu_c2 and the
    feed-forward -mu_c1 (which the emulated dynamometer adds through its torque lag): CAN and
    the simulator agree under p12 and under full, and full delivers the commanded shaft torque
    (P21(0) = B_M/B_D makes up the drive's own friction, as on the simulator)."""
    path = _profile(tmp_path)
    speed, end = {}, {}
    for mode in ("p12", "full"):
        with SimulatedBench(noise=False) as sim:
            speed["sim", mode], end["sim", mode] = _torque_step(sim, mode)
        with open_can_bench(path, seed=1, noise=False) as can_bench:
            speed["can", mode], end["can", mode] = _torque_step(can_bench, mode)
    for mode in ("p12", "full"):
        scale = np.max(np.abs(_bins(speed["sim", mode])))  # about 3 rpm
        diff = np.abs(_diff(speed["can", mode], speed["sim", mode]))
        # within about 0.1 rpm in 10 ms bins when run here: the transducer's 0.1 rpm steps
        assert diff[0] < 0.2 * scale
        assert np.max(diff[1:]) < 0.1 * scale
        assert end["can", mode] == pytest.approx(end["sim", mode], abs=0.05)
    assert end["can", "full"] == pytest.approx(15.0, abs=0.05)  # p12: 15 - B_M omega = 14.84
    assert end["can", "p12"] == pytest.approx(15.0 - 0.003 * 500 * math.pi / 30, abs=0.05)


def test_full_is_refused_naming_the_missing_channel(tmp_path: Path) -> None:
    data = yaml.safe_load(_profile(tmp_path).read_text())
    del data["measurements"]["dyno_regulator_nm"]
    del data["receive"]["DB_DYNO_STAT"]
    path = tmp_path / "no-regulator.yaml"
    path.write_text(yaml.safe_dump(data))
    with open_can_bench(path, seed=1) as bench:
        bench.command(CommandUpdate(decoupling="p12"))  # P12 needs only the feed-forward
        with pytest.raises(BenchError) as err:
            bench.command(CommandUpdate(decoupling="full"))
        assert "measurements.dyno_regulator_nm" in str(err.value)
        assert "decoupling:" not in str(err.value)  # the parameters are there
        assert bench.commands.decoupling == "p12"  # refused: nothing changed


def test_a_plan_that_sets_full_is_refused_before_anything_moves(tmp_path: Path) -> None:
    data = yaml.safe_load(_profile(tmp_path).read_text())
    del data["decoupling"]
    path = tmp_path / "no-p21.yaml"
    path.write_text(yaml.safe_dump(data))
    doc = {
        "name": "fig6",
        "version": 1,
        "steps": [
            {"type": "set_decoupling", "mode": "full"},
            {"type": "set_point", "speed_rpm": 500, "torque_nm": 0},
        ],
    }
    with open_can_bench(path, seed=1) as bench:
        plan = compile_sequence(parse_sequence(doc), bench.ratings)
        with pytest.raises(PlanMismatch) as err:
            execute(bench, plan, MemorySink())
        assert "step 0 sets decoupling 'full'" in str(err.value)
        assert "decoupling: {j_m, b_m, j_dn, b_d}" in str(err.value)
        assert bench.commands == AT_REST and bench.mode is Mode.STOPPED
