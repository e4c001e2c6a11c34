"""What every Bench adapter promises the engine (service/bench/port.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sequences.steps import (
    BeginPoint,
    ChannelCriterion,
    Measure,
    SetPoint,
    SteadyCriteria,
    WaitSteady,
)
from service.bench.features import (
    DecouplerTuning,
    Resolution,
    decoupling_missing,
    unavailable_channels,
)
from service.bench.port import (
    AT_REST,
    CHANNELS,
    RPM_TO_RAD_S,
    Bench,
    BenchClosed,
    CommandUpdate,
    Ratings,
    SampleBlock,
    Setpoint,
)
from service.bench.simulated import SimulatedBench
from service.engine.records import MemorySink
from service.engine.runner import Runner

from .conftest import BenchFactory


def test_is_a_bench_with_ratings_and_snapshot(bench: Bench) -> None:
    assert isinstance(bench, Bench)
    assert isinstance(bench.ratings, Ratings)
    snap = bench.snapshot()
    assert snap["kind"] and snap["ratings"]["max_torque_nm"] == bench.ratings.max_torque_nm


def test_blocks_cover_the_span_without_gap_or_overlap(bench: Bench) -> None:
    bench.command(CommandUpdate(enabled=True))
    a = bench.read(0.2)
    b = bench.read(0.3)
    for blk in (a, b):
        assert set(CHANNELS) <= set(blk.channels)
        for name in CHANNELS:
            assert blk[name].dtype == np.float64 and blk[name].shape == blk.t_s.shape
        assert np.all(np.diff(blk.t_s) > 0)
    dt = float(np.median(np.diff(a.t_s)))
    assert b.t_s[0] - a.t_s[-1] == pytest.approx(dt, rel=0.2)  # continues, no gap, no overlap
    assert b.t_s[-1] - a.t_s[-1] == pytest.approx(0.3, abs=2 * dt)
    assert bench.time_s == pytest.approx(b.t_s[-1])


def test_fresh_samples_arrive_at_the_reported_period_and_are_held_between(bench: Bench) -> None:
    """Every measured channel says which samples arrived (``SampleBlock.fresh``): about one per
    period of its resolution (a CAN message's period, the simulator's every sample), with the
    samples between them holding the last arrival; statistics are taken over the arrivals."""
    assert isinstance(bench, Resolution)
    resolution = bench.resolution
    measured = set(CHANNELS) - {"drive_torque_cmd_nm", "speed_cmd_rpm"}
    assert set(resolution) == measured - unavailable_channels(bench)  # none for what is absent
    bench.command(CommandUpdate(speed_rpm=Setpoint.step(300.0), enabled=True))
    bench.read(0.1)
    blk = SampleBlock.concat([bench.read(0.1) for _ in range(10)])
    span_s = blk.t_s[-1] - blk.t_s[0] + float(np.median(np.diff(blk.t_s)))
    for ch, r in resolution.items():
        mask = blk.fresh_mask(ch)
        expected = span_s / r.period_s
        assert abs(int(mask.sum()) - expected) <= max(2.0, 0.25 * expected), (ch, r)
        values = blk[ch]
        held = ~mask[1:]
        np.testing.assert_array_equal(values[1:][held], values[:-1][held])
        assert r.step >= 0 and r.period_s > 0


def test_follows_speed_and_torque_commands(bench: Bench) -> None:
    bench.command(CommandUpdate(enabled=True, speed_rpm=Setpoint.ramp(600.0, 3000.0)))
    bench.read(1.0)
    bench.command(CommandUpdate(drive_torque_nm=Setpoint.ramp(10.0, 100.0)))
    bench.read(0.8)
    blk = bench.read(0.5)
    assert blk["speed_rpm"].mean() == pytest.approx(600.0, abs=3.0)
    assert blk["speed_cmd_rpm"][-1] == pytest.approx(600.0)
    assert blk["drive_torque_cmd_nm"][-1] == pytest.approx(10.0, abs=0.05)  # as encoded
    # shaft torque at steady speed: T_M - B_M * omega (eq. 1 with domega/dt = 0)
    assert blk["torque_nm"].mean() == pytest.approx(10.0, abs=0.3)
    p_mech = float(np.mean(blk["torque_nm"] * blk["speed_rpm"] * RPM_TO_RAD_S))
    missing = unavailable_channels(bench) & {"dc_voltage_v", "dc_current_a"}
    if missing:  # a drive without that measurement: the port says so, the block is NaN
        assert all(np.isnan(blk[ch]).all() for ch in missing)
        return
    p_elec = float(np.mean(blk["dc_voltage_v"] * blk["dc_current_a"]))
    assert 0.5 < p_mech / p_elec < 1.0  # a motor, with losses


def test_safe_stop_brings_the_shaft_to_rest_and_is_idempotent(bench: Bench) -> None:
    bench.command(CommandUpdate(enabled=True, speed_rpm=Setpoint.ramp(800.0, 4000.0)))
    bench.read(0.5)
    bench.command(CommandUpdate(drive_torque_nm=Setpoint.step(20.0)))
    bench.read(0.3)
    bench.safe_stop()
    bench.safe_stop()
    assert bench.commands == AT_REST  # the same state on every bench: zero, off, no decoupling
    blk = bench.read(0.2)
    assert abs(blk["speed_rpm"].mean()) < 5.0
    assert abs(blk["drive_torque_cmd_nm"][-1]) < 1e-9


def test_close_is_idempotent_and_final(bench_factory: BenchFactory) -> None:
    b = bench_factory()
    with b:
        b.command(CommandUpdate(enabled=True))
        b.read(0.1)
    b.close()
    with pytest.raises(BenchClosed):
        b.read(0.1)


def test_the_engine_measures_a_point(bench: Bench) -> None:
    criteria = SteadyCriteria(
        channels=(
            ChannelCriterion("speed_rpm", max_slope_per_s=2.0, band=2.0),
            ChannelCriterion("torque_nm", max_slope_per_s=0.2, band=0.2),
        ),
        window_s=0.5,
    )
    steps = [
        BeginPoint(
            index=0,
            kind="setpoint",
            label="700 rpm 15 N m",
            speed_rpm=700.0,
            torque_nm=15.0,
            quadrant="motoring",
        ),
        SetPoint(
            speed_rpm=700.0, torque_nm=15.0, speed_ramp_rpm_per_s=2000.0, torque_ramp_nm_per_s=100.0
        ),
        WaitSteady(criteria, min_s=0.3, max_s=15.0),
        Measure(window_s=0.5),
    ]
    sink = MemorySink()
    outcome = Runner(bench, steps, sink, block_s=0.1).run()
    assert outcome.state == "completed", outcome.reason
    (point,) = sink.points
    assert point.steady
    assert point.mean("speed_rpm") == pytest.approx(700.0, abs=2.0)
    if unavailable_channels(bench) & {"dc_voltage_v", "dc_current_a"}:
        # no electrical power on this bench: the efficiency is unknown, and says why
        assert math.isnan(point.efficiency) and math.isnan(point.p_elec_w)
        assert "does not measure" in str(point.evidence)
    else:
        assert 0.7 < point.efficiency < 1.0 and math.isfinite(point.p_elec_w)
    assert not bench.commands.enabled  # the run ended through safe_stop


# --- what a command update means: the same on every adapter ----------------------------------

#: how far past ``command_period_s`` + one sample a CAN command may reach the bus: the command is
#: issued by this test's thread, in wall time, after ``read`` returned (2 ms after the span) and
#: whenever the machine schedules it; the simulator takes it at its very next sample
SCHEDULING_SLACK_S = 0.03


def _spinning(bench: Bench, decoupling: str = "p12") -> None:
    bench.command(
        CommandUpdate(enabled=True, decoupling=decoupling, speed_rpm=Setpoint.ramp(500.0, 2500.0))  # type: ignore[arg-type]
    )
    bench.read(0.5)


def _slope_per_s(t: np.ndarray, y: np.ndarray) -> float:
    return float(np.polyfit(t, y, 1)[0])


def test_a_step_after_a_ramp_is_a_step(bench: Bench) -> None:
    """The shipped step_torque shipped a ramp for a step: the 50 N m/s approach ramp carried
    into the step. A step is a jump from wherever the ramp is to the target, within one command
    period and one sample, and it stays there."""
    _spinning(bench)
    bench.command(CommandUpdate(drive_torque_nm=Setpoint.ramp(20.0, 20.0)))  # 1 s to 20 N m
    before = bench.read(0.3)
    held = float(before["drive_torque_cmd_nm"][-1])
    assert 4.0 < held < 8.0, f"the ramp should be in flight at ~6 N m, not {held}"
    t_cmd = bench.time_s
    bench.command(CommandUpdate(drive_torque_nm=Setpoint.step(30.0)))
    after = bench.read(0.2)
    t, cmd = after.t_s, after["drive_torque_cmd_nm"]
    dt = float(np.median(np.diff(t)))
    at_target = np.abs(cmd - 30.0) <= 0.05  # the coarsest shipped torque signal step
    assert at_target.any(), f"the torque command never reached 30 N m: {cmd[-1]}"
    first = int(np.argmax(at_target))
    assert at_target[first:].all(), "the command left the step's target"
    delay_s = float(t[first] - t_cmd)
    slack_s = 0.0 if isinstance(bench, SimulatedBench) else SCHEDULING_SLACK_S
    limit_s = bench.command_period_s + dt + slack_s
    assert delay_s <= limit_s + 1e-9, f"the step reached the command after {delay_s * 1e3:.1f} ms"
    # before the jump the ramp went on at its own rate (20 N m/s) and no further: one jump
    creep = 20.0 * (delay_s + bench.command_period_s) + 0.05
    assert np.all(np.abs(cmd[:first] - held) <= creep), "the command ramped towards the step"


def test_a_ramp_survives_an_unrelated_update(bench: Bench) -> None:
    """A speed command or a decoupling change in the middle of a torque ramp leaves the ramp
    where it is and going where it was going (before, CAN jumped to the target)."""
    _spinning(bench)
    bench.command(CommandUpdate(drive_torque_nm=Setpoint.ramp(24.0, 10.0)))  # 2.4 s to 24 N m
    first = bench.read(0.5)
    bench.command(CommandUpdate(speed_rpm=Setpoint.ramp(600.0, 2500.0)))  # unrelated
    second = bench.read(0.5)
    bench.command(CommandUpdate(decoupling="none"))  # unrelated too
    third = bench.read(0.5)
    for block in (first, second, third):
        t, cmd = block.t_s, block["drive_torque_cmd_nm"]
        assert _slope_per_s(t, cmd) == pytest.approx(10.0, rel=0.05)
        # no jump anywhere: a jump to the target would be 9-19 N m; the ramp moves the command
        # 0.05 N m per 5 ms frame, and a frame a loaded machine delays by 30 ms 0.3 N m
        assert np.max(np.abs(np.diff(cmd))) < 1.0
    assert float(third["drive_torque_cmd_nm"][-1]) == pytest.approx(15.0, abs=0.4)
    assert bench.commands.decoupling == "none" and bench.commands.speed_rpm.value == 600.0
    assert bench.commands.drive_torque_nm == Setpoint.ramp(24.0, 10.0)


def test_a_decoupling_change_leaves_the_torque_command_where_it_was(bench: Bench) -> None:
    """At a steady torque command a decoupling change moves neither the command's value nor its
    channel."""
    _spinning(bench, decoupling="none")
    bench.command(CommandUpdate(drive_torque_nm=Setpoint.ramp(12.0, 100.0)))
    bench.read(0.5)
    bench.command(CommandUpdate(decoupling="p12"))
    block = bench.read(0.3)
    assert np.all(np.abs(block["drive_torque_cmd_nm"] - 12.0) <= 0.05)
    assert bench.commands.drive_torque_nm == Setpoint.ramp(12.0, 100.0)


def test_decoupler_estimates_are_set_while_full_decoupling_runs(bench: Bench) -> None:
    """``features.DecouplerTuning``: the estimates read back as set, an invalid one is refused
    naming it, and a retune in full decoupling is bumpless (the shaft torque does not jump)."""
    assert isinstance(bench, DecouplerTuning)
    with pytest.raises(ValueError, match="b_d"):
        bench.set_decoupler_estimates(0.04, 0.003, 0.05, 0.0)
    full = not decoupling_missing(bench, "full")
    bench.command(
        CommandUpdate(
            speed_rpm=Setpoint.step(500.0),
            drive_torque_nm=Setpoint.step(10.0),
            decoupling="full" if full else "p12",
            enabled=True,
        )
    )
    before = SampleBlock.concat([bench.read(0.1) for _ in range(15)])
    bench.set_decoupler_estimates(0.05, 0.002, 0.045, 0.004)
    assert bench.decoupler_estimates == (0.05, 0.002, 0.045, 0.004)
    after = SampleBlock.concat([bench.read(0.1) for _ in range(5)])
    settled = float(np.mean(before["torque_nm"][-200:]))
    assert np.all(np.abs(after["torque_nm"] - settled) < 2.0)  # no kick: within 2 N m
    assert abs(float(np.mean(after["speed_rpm"][-200:])) - 500.0) < 10.0
