"""Shared test helpers for the engine: a control scripted on bench time, hand-built points."""

from __future__ import annotations

from collections.abc import Callable

from sequences.steps import (
    BeginPoint,
    ChannelCriterion,
    Measure,
    SetDecoupling,
    SetPoint,
    SteadyCriteria,
    Step,
    WaitSteady,
)
from service.bench.port import Bench
from service.engine.control import RunControl

CRITERIA = SteadyCriteria(
    channels=(
        ChannelCriterion("speed_rpm", max_slope_per_s=2.0, band=2.0),
        ChannelCriterion("torque_nm", max_slope_per_s=0.2, band=0.2),
    ),
    window_s=0.5,
)


def point_steps(index: int, speed_rpm: float, torque_nm: float) -> list[Step]:
    return [
        BeginPoint(
            index=index,
            kind="setpoint",
            label=f"P{index} {speed_rpm:g} rpm {torque_nm:g} N m",
            speed_rpm=speed_rpm,
            torque_nm=torque_nm,
            quadrant="motoring" if torque_nm >= 0 else "generating",
        ),
        SetPoint(
            speed_rpm=speed_rpm,
            torque_nm=torque_nm,
            speed_ramp_rpm_per_s=2000.0,
            torque_ramp_nm_per_s=200.0,
        ),
        WaitSteady(CRITERIA, min_s=0.3, max_s=15.0),
        Measure(window_s=0.5),
    ]


def small_map(n: int = 4) -> list[Step]:
    steps: list[Step] = [SetDecoupling("p12")]
    for i in range(n):
        steps += point_steps(i, 500.0 + 250.0 * i, 10.0 + 5.0 * i)
    return steps


class ScriptedControl(RunControl):
    """An operator scripted on bench time: ``actions`` are (bench time, callable) pairs fired by
    ``poll()`` once the bench has reached that time. Waiting while paused does not block (the
    script is the operator)."""

    def __init__(self, bench: Bench, actions: list[tuple[float, Callable[[RunControl], None]]]):
        super().__init__()
        self._bench = bench
        self._actions = sorted(actions, key=lambda a: a[0])
        self.fired: list[float] = []
        #: what the runner reported: ("paused" | "resumed", bench time)
        self.reported: list[tuple[str, float]] = []

    def poll(self) -> None:
        while self._actions and self._bench.time_s >= self._actions[0][0]:
            _t, action = self._actions.pop(0)
            self.fired.append(self._bench.time_s)
            action(self)

    def paused(self, t_s: float) -> None:
        self.reported.append(("paused", t_s))

    def resumed(self, t_s: float) -> None:
        self.reported.append(("resumed", t_s))

    def wait_for_change(self, timeout_s: float) -> None:
        return
