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
from service.bench.port import CHANNELS, RPM_TO_RAD_S, Bench, BenchClosed, Ratings
from service.engine.records import MemorySink
from service.engine.runner import Runner
from service.engine.states import RunState

from .conftest import BenchFactory


def test_is_a_bench_with_ratings_and_snapshot(bench: Bench) -> None:
    assert isinstance(bench, Bench)
    assert isinstance(bench.ratings, Ratings)
    snap = bench.snapshot()
    assert snap["kind"] and snap["ratings"]["max_torque_nm"] == bench.ratings.max_torque_nm


def test_blocks_cover_the_span_without_gap_or_overlap(bench: Bench) -> None:
    bench.set_commands(enabled=True)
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


def test_follows_speed_and_torque_commands(bench: Bench) -> None:
    bench.set_commands(enabled=True, speed_rpm=600.0, speed_ramp_rpm_per_s=3000.0)
    bench.read(1.0)
    bench.set_commands(drive_torque_nm=10.0, torque_ramp_nm_per_s=100.0)
    bench.read(0.8)
    blk = bench.read(0.5)
    assert blk["speed_rpm"].mean() == pytest.approx(600.0, abs=3.0)
    assert blk["speed_cmd_rpm"][-1] == pytest.approx(600.0)
    assert blk["drive_torque_cmd_nm"][-1] == pytest.approx(10.0, abs=0.05)  # as encoded
    # shaft torque at steady speed: T_M - B_M * omega (eq. 1 with domega/dt = 0)
    assert blk["torque_nm"].mean() == pytest.approx(10.0, abs=0.3)
    p_mech = float(np.mean(blk["torque_nm"] * blk["speed_rpm"] * RPM_TO_RAD_S))
    p_elec = float(np.mean(blk["dc_voltage_v"] * blk["dc_current_a"]))
    assert 0.5 < p_mech / p_elec < 1.0  # a motor, with losses


def test_safe_stop_brings_the_shaft_to_rest_and_is_idempotent(bench: Bench) -> None:
    bench.set_commands(enabled=True, speed_rpm=800.0, speed_ramp_rpm_per_s=4000.0)
    bench.read(0.5)
    bench.set_commands(drive_torque_nm=20.0)
    bench.read(0.3)
    bench.safe_stop()
    bench.safe_stop()
    assert not bench.commands.enabled
    assert bench.commands.drive_torque_nm == 0.0 and bench.commands.speed_rpm == 0.0
    blk = bench.read(0.2)
    assert abs(blk["speed_rpm"].mean()) < 5.0
    assert abs(blk["drive_torque_cmd_nm"][-1]) < 1e-9


def test_close_is_idempotent_and_final(bench_factory: BenchFactory) -> None:
    b = bench_factory()
    with b:
        b.set_commands(enabled=True)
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
    assert outcome.state is RunState.COMPLETED, outcome.reason
    (point,) = sink.points
    assert point.steady
    assert point.mean("speed_rpm") == pytest.approx(700.0, abs=2.0)
    assert 0.7 < point.efficiency < 1.0 and math.isfinite(point.p_elec_w)
    assert not bench.commands.enabled  # the run ended through safe_stop
