"""The limit supervisor judges whole blocks: alarms raise with what/value/limit/time, warnings
are reported once when they start, tracking error must persist, stale data is detected."""

from __future__ import annotations

import numpy as np
import pytest

from service.bench.port import Ratings, SampleBlock
from service.engine.supervisor import LimitAlarm, Limits, Supervisor


def block(t0: float, n: int = 100, **channels: float | np.ndarray) -> SampleBlock:
    t = t0 + 0.001 * np.arange(1, n + 1)
    base = {
        "speed_rpm": 1000.0,
        "torque_nm": 10.0,
        "speed_cmd_rpm": 1000.0,
        "winding_temp_c": 40.0,
        "housing_temp_c": 30.0,
    }
    base.update(channels)
    return SampleBlock(
        t, {k: np.broadcast_to(np.asarray(v, float), (n,)).copy() for k, v in base.items()}
    )


@pytest.fixture
def sup() -> Supervisor:
    return Supervisor(Limits.from_ratings(Ratings()))


def test_quiet_block_passes(sup: Supervisor) -> None:
    assert sup.check(block(0.0)) == []


def test_over_temperature_alarm_names_limit_value_and_time(sup: Supervisor) -> None:
    temps = np.full(100, 40.0)
    temps[37] = 160.0
    with pytest.raises(LimitAlarm) as exc:
        sup.check(block(5.0, winding_temp_c=temps))
    alarm = exc.value
    assert alarm.limit == "over_temperature_winding"
    assert alarm.value == 160.0 and alarm.threshold == 155.0
    assert alarm.t_s == pytest.approx(5.038)
    assert "160" in str(alarm) and "155" in str(alarm)


def test_sequence_limits_tighten_the_alarm(sup: Supervisor) -> None:
    tight = Supervisor(Limits.from_ratings(Ratings(), {"max_torque_nm": 20.0}))
    with pytest.raises(LimitAlarm, match="over_torque"):
        tight.check(block(0.0, torque_nm=25.0))
    sup.check(block(0.0, torque_nm=25.0))  # fine against the ratings alone


def test_over_power_is_torque_times_omega(sup: Supervisor) -> None:
    # 52 N m at 2000 rpm = 10.9 kW: within 11 kW; 57 N m at 2090 rpm = 12.5 kW > 1.1 x 11 kW
    sup.check(block(0.0, torque_nm=52.0, speed_rpm=2000.0, speed_cmd_rpm=2000.0))
    with pytest.raises(LimitAlarm, match="over_power"):
        sup.check(block(0.1, torque_nm=57.0, speed_rpm=2090.0, speed_cmd_rpm=2090.0))


def test_warning_is_reported_once_when_it_starts(sup: Supervisor) -> None:
    first = sup.check(block(0.0, winding_temp_c=150.0))
    assert [w.limit for w in first] == ["over_temperature_winding"]
    assert sup.check(block(0.1, winding_temp_c=150.0)) == []
    sup.check(block(0.2))
    assert [w.limit for w in sup.check(block(0.3, winding_temp_c=150.0))] == [
        "over_temperature_winding"
    ]


def test_tracking_error_must_persist_across_blocks(sup: Supervisor) -> None:
    # 300 rpm error (alarm at 200 rpm) for 0.4 s spread over four blocks: not yet
    for i in range(4):
        sup.check(block(0.1 * i, speed_rpm=700.0))
    with pytest.raises(LimitAlarm, match="tracking_error"):
        sup.check(block(0.4, speed_rpm=700.0))


def test_short_tracking_transient_does_not_trip(sup: Supervisor) -> None:
    for i in range(20):
        err = np.where(np.arange(100) < 30, 700.0, 1000.0)  # 30 ms out of every 100 ms
        sup.check(block(0.1 * i, speed_rpm=err))


def test_stale_data_alarm_after_silence(sup: Supervisor) -> None:
    sup.check(block(0.0))
    nan = np.full(100, np.nan)
    for i in range(1, 5):
        sup.check(block(0.1 * i, speed_rpm=nan, torque_nm=nan))
    with pytest.raises(LimitAlarm, match="stale_data"):
        sup.check(block(0.5, speed_rpm=nan, torque_nm=nan))


def test_a_dead_thermocouple_is_stale_data(sup: Supervisor) -> None:
    nan = np.full(100, np.nan)
    sup.check(block(0.0))
    for i in range(1, 5):
        sup.check(block(0.1 * i, winding_temp_c=nan))
    with pytest.raises(LimitAlarm, match=r"no finite winding_temp_c sample for 0\.5"):
        sup.check(block(0.5, winding_temp_c=nan))


def test_a_missing_channel_is_named(sup: Supervisor) -> None:
    b = block(0.0)
    channels = dict(b.channels)
    del channels["housing_temp_c"]
    with pytest.raises(LimitAlarm, match="no 'housing_temp_c' channel"):
        sup.check(SampleBlock(b.t_s, channels))


def test_warnings_sit_between_the_rating_and_the_alarm() -> None:
    """Table 1's bench: 2000 rpm, 52 N m, 11 kW. A point at the rating with its noise (the
    shipped map peaks at 2014.7 rpm) warns nothing; 2 % above the speed rating it does, 5 %
    above the alarm it stops."""
    limits = Limits.from_ratings(Ratings())
    assert (limits.over_speed.warn, limits.over_speed.alarm) == pytest.approx((2040.0, 2100.0))
    assert (limits.over_torque.warn, limits.over_torque.alarm) == pytest.approx((54.6, 57.2))
    assert (limits.over_power.warn, limits.over_power.alarm) == pytest.approx((11550.0, 12100.0))
    sup = Supervisor(limits)
    noisy = 2000.0 + 14.7 * np.sin(np.arange(100))
    assert sup.check(block(0.0, speed_rpm=noisy, speed_cmd_rpm=2000.0, torque_nm=1.0)) == []
    warned = sup.check(block(0.1, speed_rpm=2041.0, speed_cmd_rpm=2000.0, torque_nm=1.0))
    assert [(w.limit, w.threshold) for w in warned] == [("over_speed", pytest.approx(2040.0))]
    # a sequence's tighter alarm keeps the warning at the same fraction below it
    tight = Limits.from_ratings(Ratings(), {"max_speed_rpm": 1500.0})
    assert tight.over_speed.alarm == 1500.0
    assert tight.over_speed.warn == pytest.approx(1500.0 * 1.02 / 1.05)


def test_the_shipped_map_warns_nothing_at_its_own_rated_speed() -> None:
    """It used to trip two over-speed warnings at 2000 rpm (warning = rating, noise above)."""
    from service import sequencing
    from service.bench.simulated import SimulatedBench
    from service.engine.execute import execute
    from service.engine.records import MemorySink

    bench = SimulatedBench()
    plan = sequencing.compile_document(
        sequencing.library_document("efficiency_map"), bench.ratings
    ).plan
    sink = MemorySink()
    with bench:
        outcome = execute(bench, plan, sink)
    assert outcome.state == "completed" and len(sink.points) == 105
    assert [e.message for e in sink.events if e.kind == "limit_warning"] == []
    assert max(abs(p.speed_target_rpm or 0.0) for p in sink.points) == 2000.0
