"""The excitation of an ``identify`` step: a schedule of commands, designed within the ratings.

At each operating speed (``speeds_rpm``, in each of ``directions``) the dynamometer's speed
command is brought to the speed and held for ``settle_s``; then it runs ``cycles`` triangles of
``+-speed_swing_rpm`` at ``speed_ramp_rpm_per_s`` (constant accelerations of both signs excite the
inertias), while the drive's torque command steps between ``+torque_step_nm`` and
``-torque_step_nm`` every half ``torque_period_s`` (a square wave whose period is not a multiple
of the triangles', so drive torque and acceleration are not collinear; its edges ring the shaft).
Several speeds of both signs separate viscous damping, Coulomb friction and offsets.

The planner checks every corner of the schedule (speed +-swing, torque +-step) against the
envelope. ``design(step)`` is deterministic and needs no bench.
"""

from __future__ import annotations

from sequences.models import IdentifyStep
from sequences.steps import ExcitationSegment


def operating_speeds(step: IdentifyStep) -> list[float]:
    """The signed speeds visited, in order (forward speeds first, then reverse)."""
    signs = {"forward": 1.0, "reverse": -1.0}
    return [signs[d] * float(n) for d in step.directions for n in step.speeds_rpm]


def design(step: IdentifyStep, start_speed_rpm: float = 0.0) -> tuple[ExcitationSegment, ...]:
    """The commands of the excitation, with their start times from the step's start."""
    out: list[ExcitationSegment] = []
    t = 0.0
    speed = start_speed_rpm
    swing, rate = float(step.speed_swing_rpm), float(step.speed_ramp_rpm_per_s)
    half_period = 0.5 * float(step.torque_period_s)
    torque = float(step.torque_step_nm)
    for n0 in operating_speeds(step):
        out.append(ExcitationSegment(t, n0, float(step.approach_ramp_rpm_per_s), 0.0, False))
        t += abs(n0 - speed) / float(step.approach_ramp_rpm_per_s) + float(step.settle_s)
        sign = 1.0 if n0 > 0 else -1.0
        # the speed triangles: up to n0 + swing, down to n0 - swing, ..., back to n0
        targets = [n0 + sign * swing]
        for _ in range(step.cycles - 1):
            targets += [n0 - sign * swing, n0 + sign * swing]
        targets += [n0 - sign * swing, n0]
        legs: list[tuple[float, float]] = []
        tt, prev = t, n0
        for target in targets:
            legs.append((tt, target))
            tt += abs(target - prev) / rate
            prev = target
        end = tt
        # the torque square wave over the same span, starting motoring
        edges: list[tuple[float, float]] = []
        te, level = t, sign * torque
        while te < end - 1e-9 and torque > 0:
            edges.append((te, level))
            te += half_period
            level = -level
        edges.append((end, 0.0))
        times = sorted({round(x, 9) for x, _ in legs} | {round(x, 9) for x, _ in edges})
        leg_at = {round(x, 9): v for x, v in legs}
        edge_at = {round(x, 9): v for x, v in edges}
        for x in times:
            out.append(
                ExcitationSegment(
                    x,
                    leg_at.get(x),
                    rate if x in leg_at else None,
                    edge_at.get(x),
                    x in edge_at and x != round(end, 9),
                )
            )
        t = end + float(step.settle_s)
        speed = n0
    return tuple(out)


def duration_s(segments: tuple[ExcitationSegment, ...], settle_s: float) -> float:
    """Bench time of the excitation: to the last command, then one settling span."""
    return (segments[-1].at_s if segments else 0.0) + settle_s


def corners(step: IdentifyStep) -> list[tuple[float, float, str, str]]:
    """(speed, torque, speed field, torque field) of every extreme the excitation commands."""
    out: list[tuple[float, float, str, str]] = []
    swing, torque = float(step.speed_swing_rpm), float(step.torque_step_nm)
    for i, n in enumerate(step.speeds_rpm):
        for d in step.directions:
            sign = 1.0 if d == "forward" else -1.0
            for tq in (torque, -torque):
                out.append(
                    (sign * (float(n) + swing), sign * tq, f"speeds_rpm[{i}]", "torque_step_nm")
                )
    return out
