"""An ``efficiency_map`` step: which operating points it visits, and what each of them runs.

The grid (``sequences.grid``) is put in measuring order and clipped to the envelope; the map's
reference point, if any, is visited first (``at_start``), after every ``every_n_points`` map
points, and last (``at_end``, unless the last map point was just followed by one). Each visit is
one measured point: ``Cooldown`` (if the map has a rule), ``SetPoint``, ``WaitSteady``,
``Measure``. The planner turns each visit into a point with the map's ramps.

Checked here: the map is not empty after clipping, the reference point lies inside the envelope
(it is rejected, not clipped), the cooldown starts below the alarm, the merged steady settings.
"""

from __future__ import annotations

from dataclasses import dataclass

from sequences import defaults
from sequences.checks import (
    commanded_fields,
    cooldown_errors,
    map_empty_error,
    point_errors,
    steady_errors,
)
from sequences.envelope import Envelope
from sequences.errors import ErrorDetail
from sequences.grid import ClippedPoint, clip, ordered_points
from sequences.models import EfficiencyMapStep, MeasureSettings, SteadySettings
from sequences.steps import Cooldown, PointKind, Step


def point_label(speed_rpm: float, torque_nm: float) -> str:
    return f"{speed_rpm:g} rpm {torque_nm:g} N m"


@dataclass(frozen=True)
class Visit:
    """One point of the map, in measuring order (signed speed and torque)."""

    kind: PointKind  # "map" or "reference"
    speed_rpm: float
    torque_nm: float
    label: str


@dataclass(frozen=True)
class MapExpansion:
    visits: tuple[Visit, ...]
    before: tuple[Step, ...]  # each point's steps before its SetPoint (the cooldown)
    after: tuple[Step, ...]  # and after it (WaitSteady, Measure)
    clipped: tuple[ClippedPoint, ...]
    errors: tuple[ErrorDetail, ...]


def expand_map(
    i: int,
    s: EfficiencyMapStep,
    env: Envelope,
    steady: SteadySettings | None,
    measure: MeasureSettings | None,
) -> MapExpansion:
    """The points of map step ``i``; ``steady`` and ``measure`` are the sequence's defaults."""
    kept, clipped = clip(ordered_points(s), env, i)
    errors: list[ErrorDetail] = []
    if not kept:
        errors.append(map_empty_error(env, i, s.type, len(clipped)))
    ref = s.reference
    if ref is not None:
        errors += point_errors(
            env,
            i,
            s.type,
            ref.speed_rpm,
            ref.torque_nm,
            commanded_fields("speed_rpm", "torque_nm"),
            loc_prefix=("reference",),
        )
    before: tuple[Step, ...] = ()
    if s.cooldown is not None:
        cool = s.cooldown
        errors += cooldown_errors(env, i, s.type, cool)
        before = (
            Cooldown(
                channel=cool.channel,
                above_c=float(cool.above_c),
                below_c=float(cool.below_c),
                max_s=float(cool.max_s),
            ),
        )
    merged = defaults.merge_steady(steady, s.steady)
    errors += steady_errors(i, s.type, merged, "steady")
    after = (
        defaults.wait_steady(merged),
        defaults.measure(defaults.merge_measure(measure, s.measure)),
    )

    prefix = f"{s.label}: " if s.label else ""
    visits: list[Visit] = []
    n_ref = 0

    def reference() -> None:
        nonlocal n_ref
        assert ref is not None
        n_ref += 1
        at = point_label(ref.speed_rpm, ref.torque_nm)
        visits.append(
            Visit("reference", ref.speed_rpm, ref.torque_nm, f"{prefix}reference {n_ref}: {at}")
        )

    if ref is not None and ref.at_start:
        reference()
    last_was_ref = False
    for k, (speed, torque, _) in enumerate(kept, start=1):
        visits.append(Visit("map", speed, torque, prefix + point_label(speed, torque)))
        last_was_ref = False
        if ref is not None and k % ref.every_n_points == 0:
            reference()
            last_was_ref = True
    if ref is not None and ref.at_end and kept and not last_was_ref:
        reference()
    return MapExpansion(tuple(visits), before, after, tuple(clipped), tuple(errors))
