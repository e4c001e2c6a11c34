"""The CAN bench's command values as sent, on a simulated clock: no bus, no threads; and the
update rule they follow (``Commands.apply``).

``Ramps`` is what the transmit thread advances on every pass; here the passes are every 5 ms of
a clock the test owns (the drivebench-default profile: 5 ms command periods, safe stop at
200 N m/s then 2000 rpm/s, shaft still within 2 rpm for 0.1 s, at most 2 s). Times compare
within a pass or two: the passes land where the float sums of 5 ms do.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from service.bench.canbus.codec import ProfileCodec
from service.bench.canbus.profile import load_profile
from service.bench.canbus.transmit import Mode, Ramps
from service.bench.commands import AT_REST, KEEP, Commands, CommandUpdate, Setpoint

PASS_S = 0.005


class Clock:
    """Advances ``ramps`` pass by pass with a shaft speed the test sets."""

    def __init__(self, ramps: Ramps) -> None:
        self.ramps = ramps
        self.t = 0.0
        self.speed_rpm: float | None = 0.0  # None: the speed message is overdue
        self.asked = 0

    def measured(self, now: float) -> float | None:
        self.asked += 1
        return self.speed_rpm

    def until(self, commands: Commands, done: Callable[[], bool], max_s: float = 5.0) -> float:
        """Passes until ``done()``; the time they took."""
        t0 = self.t
        while not done():
            assert self.t - t0 < max_s, "not done within max_s"
            self.run(commands, PASS_S)
        return self.t - t0

    def run(self, commands: Commands, seconds: float) -> list[tuple[float, float]]:
        """(torque, speed) as sent after each pass."""
        out = []
        for _ in range(round(seconds / PASS_S)):
            self.t += PASS_S
            self.ramps.advance(self.t, commands, self.measured)
            out.append((self.ramps.torque_nm, self.ramps.speed_rpm))
        return out


@pytest.fixture
def clock() -> Clock:
    profile = load_profile("drivebench-default")
    ramps = Ramps("test", profile.model.safe_stop, ProfileCodec(profile).clamp_setpoint)
    c = Clock(ramps)
    ramps.advance(c.t, AT_REST, c.measured)  # the first pass
    return c


def test_an_update_keeps_what_it_does_not_give_a_ramp_in_flight_included() -> None:
    c = Commands().apply(CommandUpdate(speed_rpm=Setpoint.ramp(500.0, 100.0), enabled=True))
    assert (c.speed_rpm, c.enabled) == (Setpoint(500.0, 100.0), True)
    d = c.apply(CommandUpdate(drive_torque_nm=Setpoint.step(5.0), decoupling="p12"))
    assert (d.drive_torque_nm, d.decoupling, d.enabled) == (Setpoint(5.0), "p12", True)
    assert d.drive_torque_nm.is_step and d.drive_torque_nm.ramp_per_s is None
    # a field the update keeps is not touched: the speed ramp goes on at its rate
    assert d.speed_rpm == Setpoint(500.0, 100.0)
    assert c.apply(CommandUpdate()) is c and CommandUpdate().speed_rpm is KEEP
    with pytest.raises(ValueError, match="set point value must be a finite number, not nan"):
        Setpoint.step(math.nan)
    with pytest.raises(ValueError, match=r"ramp_per_s must be a finite number > 0 .*not 0"):
        Setpoint.ramp(5.0, 0.0)
    with pytest.raises(ValueError, match=r"ramp_per_s must be a finite number > 0 .*not inf"):
        Setpoint.ramp(5.0, math.inf)  # a step says so: Setpoint.step, or of(value, None)


def test_a_kept_ramp_goes_on_through_a_decoupling_and_a_speed_change(clock: Clock) -> None:
    clock.ramps.follow()
    c = AT_REST.apply(
        CommandUpdate(
            drive_torque_nm=Setpoint.ramp(20.0, 20.0),
            speed_rpm=Setpoint.ramp(300.0, 6000.0),
            enabled=True,
        )
    )
    assert clock.run(c, 0.25)[-1] == pytest.approx((5.0, 300.0))
    c = c.apply(CommandUpdate(decoupling="p12"))
    assert clock.run(c, 0.25)[-1] == pytest.approx((10.0, 300.0))
    c = c.apply(CommandUpdate(speed_rpm=Setpoint.step(400.0)))
    (first, *_, last) = clock.run(c, 0.25)
    assert first == pytest.approx((10.1, 400.0))  # the step at once, the ramp goes on
    assert last == pytest.approx((15.0, 400.0))


def test_a_new_ramp_starts_where_the_old_one_is_and_a_step_arrives_at_once(clock: Clock) -> None:
    clock.ramps.follow()
    c = AT_REST.apply(CommandUpdate(drive_torque_nm=Setpoint.ramp(20.0, 100.0), enabled=True))
    assert clock.run(c, 0.1)[-1][0] == pytest.approx(10.0)
    c = c.apply(CommandUpdate(drive_torque_nm=Setpoint.ramp(0.0, 50.0)))
    torques = [tq for tq, _ in clock.run(c, 0.1)]
    assert torques[0] == pytest.approx(9.75) and torques[-1] == pytest.approx(5.0)
    c = c.apply(CommandUpdate(drive_torque_nm=Setpoint.step(80.0)))  # rating: 52 N m
    assert clock.run(c, PASS_S) == [(52.0, 0.0)]


def test_the_safe_stop_ramps_torque_then_speed_then_waits_for_a_still_shaft(
    clock: Clock,
) -> None:
    ramps = clock.ramps
    ramps.follow()
    c = AT_REST.apply(
        CommandUpdate(
            drive_torque_nm=Setpoint.step(10.0), speed_rpm=Setpoint.step(300.0), enabled=True
        )
    )
    clock.run(c, PASS_S)
    ramps.begin_stop(enabled=True)
    assert ramps.mode is Mode.STOPPING and not ramps.stopped.is_set()
    assert ramps.stop_bound_s() == pytest.approx(10.0 / 200 + 300.0 / 2000 + 2.0 + 1.0)
    # 10 N m at 200 N m/s while the speed waits, then 300 rpm at 2000 rpm/s
    t_torque = clock.until(c, lambda: ramps.torque_nm == 0.0)
    assert t_torque == pytest.approx(0.05, abs=PASS_S) and ramps.speed_rpm == 300.0
    assert clock.until(c, lambda: ramps.speed_rpm == 0.0) == pytest.approx(0.15, abs=PASS_S)
    assert clock.asked == 0  # the shaft is judged only once both are zero
    clock.speed_rpm = 50.0  # the dynamometer still turns the shaft
    clock.run(c, 0.5)
    assert ramps.mode is Mode.STOPPING and not ramps.stopped.is_set()
    clock.speed_rpm = 1.0  # within stopped_rpm: disabled after settle_s
    t_still = clock.until(c, lambda: ramps.mode is Mode.STOPPED)
    assert 0.1 <= t_still <= 0.1 + 2 * PASS_S and ramps.stopped.is_set()


@pytest.mark.parametrize(("speed_rpm", "ends_after_s"), [(50.0, 2.0), (None, 0.1)])
def test_the_safe_stop_ends_after_max_settle_s_or_settle_s_without_a_speed(
    clock: Clock, speed_rpm: float | None, ends_after_s: float
) -> None:
    ramps = clock.ramps
    clock.speed_rpm = speed_rpm  # turning for ever / overdue
    ramps.follow()
    ramps.begin_stop(enabled=True)
    t_end = clock.until(AT_REST, lambda: ramps.mode is Mode.STOPPED)
    # counted from the first pass with both values zero, judged at the passes after
    assert ends_after_s < t_end <= ends_after_s + 2 * PASS_S + 1e-9
    assert ramps.stopped.is_set()


def test_drives_that_are_not_enabled_stop_at_once(clock: Clock) -> None:
    clock.ramps.follow()
    clock.ramps.begin_stop(enabled=False)
    assert clock.ramps.mode is Mode.STOPPED and clock.ramps.stopped.is_set()
