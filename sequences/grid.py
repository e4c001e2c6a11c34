"""Efficiency-map grids: which points, in which order, and which are clipped to the envelope.

Signs: a motoring point has drive torque in the direction of rotation (T * n > 0), a generating
point against it (T * n < 0: the dynamometer drives, the drive motor brakes). ``torques_nm`` and
``speeds_rpm`` are magnitudes; ``directions`` gives the sign of the speed.

Orders (speeds and torques are sorted ascending first):

* ``low_torque_first``: for each speed, low to high torque (each quadrant in turn). The machine
  warms gradually and the hot, high-torque points at one speed are followed by a cool low-torque
  point at the next.
* ``high_torque_first``: for each speed, high to low torque.
* ``serpentine``: like ``low_torque_first`` at even speed indices and reversed at odd ones: the
  smallest torque jumps between speeds (shortest ramps).
* ``low_speed_first``: for each torque, low to high speed (each quadrant in turn).

Directions are outermost: the whole forward map, then the whole reverse map.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

from sequences.envelope import Envelope
from sequences.models import EfficiencyMapStep, grid_values
from sequences.steps import Quadrant


class ClipReason(BaseModel):
    model_config = ConfigDict(frozen=True)

    limit_name: str  # ratings.max_power_w, limits.max_torque_nm...
    value: float  # |torque| N m, |speed| rpm or |torque * omega| W
    limit: float
    msg: str


class ClippedPoint(BaseModel):
    """A grid point left out of the map because it lies outside the envelope."""

    model_config = ConfigDict(frozen=True)

    step: int
    speed_rpm: float
    torque_nm: float
    quadrant: Quadrant
    reasons: list[ClipReason]


GridPoint = tuple[float, float, Quadrant]  # (speed_rpm, torque_nm, quadrant), signed


def ordered_points(m: EfficiencyMapStep) -> list[GridPoint]:
    """Every grid point of ``m`` in measuring order, before clipping."""
    speeds = sorted(grid_values(m.speeds_rpm))
    torques = sorted(grid_values(m.torques_nm))
    out: list[GridPoint] = []
    for direction in m.directions:
        sign = 1.0 if direction == "forward" else -1.0

        def point(n: float, t: float, q: Quadrant, sign: float = sign) -> GridPoint:
            speed = sign * n
            torque = sign * t if q == "motoring" else -sign * t
            return (speed + 0.0, torque + 0.0, q)  # + 0.0: no negative zero

        if m.order == "low_speed_first":
            out.extend(point(n, t, q) for t in torques for q in m.quadrants for n in speeds)
            continue
        for i, n in enumerate(speeds):
            at_speed = [point(n, t, q) for q in m.quadrants for t in torques]
            if m.order == "high_torque_first":
                at_speed = [point(n, t, q) for q in m.quadrants for t in reversed(torques)]
            elif m.order == "serpentine" and i % 2 == 1:
                at_speed.reverse()
            out.extend(at_speed)
    return out


def clip(
    points: list[GridPoint], env: Envelope, step: int
) -> tuple[list[GridPoint], list[ClippedPoint]]:
    """Split ``points`` into those inside the envelope and those clipped (with the reasons)."""
    kept: list[GridPoint] = []
    clipped: list[ClippedPoint] = []
    for speed, torque, q in points:
        violations = env.violations(speed, torque)
        if not violations:
            kept.append((speed, torque, q))
            continue
        reasons = [
            ClipReason(
                limit_name=v.bound.name,
                value=v.value,
                limit=v.bound.value,
                msg=v.text("torque_nm" if v.quantity != "speed" else "speed_rpm", speed, torque),
            )
            for v in violations
        ]
        clipped.append(
            ClippedPoint(step=step, speed_rpm=speed, torque_nm=torque, quadrant=q, reasons=reasons)
        )
    return kept, clipped
