"""``preview_plan(plan)``: the operating points, the clipped points and the bench time.

``preview(sequence, ratings)`` compiles first; a caller that holds a ``Plan`` previews it as is.

The estimate walks the expanded steps in order, keeping the commanded speed and torque, and adds:

* ``SetPoint``: the ramp time, ``max(|d speed| / speed ramp, |d torque| / torque ramp)`` (both
  ramps run at once; a step without a ramp counts 0 s);
* ``WaitSteady``: a typical settling time, ``max(min_s, TYPICAL_TRANSIENT_S + window_s)``, at most
  ``max_s``: the mechanical transient after a ramp (the paper's regulation time is 13-415 ms;
  1 s allows for the thermal and current tails) followed by one full window of the detector;
* ``Measure``: ``window_s``; ``Hold``: ``duration_s``;
* ``ThermalHold``: the step's ``estimate_s`` if given, else the least the IEC criterion can take,
  ``max(min_s, 2 * interval_s)``; the estimate is then a lower bound (``estimate_is_lower_bound``);
* ``Cooldown``: 0 s (a cooldown only runs when the machine is hot, which the preview cannot know);
* ``StepResponse``: ``pre_s + capture_s``;
* ``Identify``: its excitation's ``duration_s`` (``TuneDecoupler``: 0 s).

``worst_case_s`` replaces every wait by its maximum (``WaitSteady.max_s``, ``ThermalHold.max_s``,
``Cooldown.max_s``). Neither includes the final safe stop (the bench's own ramps to rest).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel, ConfigDict

from sequences.compiler import compile_sequence
from sequences.envelope import RatingsLike
from sequences.grid import ClippedPoint
from sequences.models import Sequence
from sequences.plan import Plan
from sequences.resolution import SignalResolution, resolution_warnings
from sequences.steps import (
    BeginPoint,
    Cooldown,
    DecouplingMode,
    Hold,
    Identify,
    Measure,
    PointKind,
    Quadrant,
    SetDecoupling,
    SetPoint,
    StepResponse,
    ThermalHold,
    TuneDecoupler,
    WaitSteady,
)

#: Settling allowance after a set point before the detector's window can start to pass.
TYPICAL_TRANSIENT_S = 1.0


class _Out(BaseModel):
    model_config = ConfigDict(frozen=True)


class PreviewPoint(_Out):
    index: int
    kind: PointKind
    label: str
    speed_rpm: float | None
    torque_nm: float | None
    quadrant: Quadrant | None
    decoupling: DecouplingMode
    source_step: int  # the document step that produced the point
    measured: bool  # the point ends with a Measure (one record)
    start_s: float  # estimated bench time at which the point begins
    estimated_s: float
    worst_case_s: float


class TimeBreakdown(_Out):
    ramp_s: float = 0.0
    settle_s: float = 0.0
    measure_s: float = 0.0
    hold_s: float = 0.0
    thermal_s: float = 0.0
    cooldown_s: float = 0.0
    step_s: float = 0.0


class Preview(_Out):
    name: str
    version: int
    description: str
    n_points: int
    n_measured: int
    points: list[PreviewPoint]
    clipped: list[ClippedPoint]
    estimated_s: float
    worst_case_s: float
    estimate_is_lower_bound: bool
    breakdown: TimeBreakdown
    #: where the bench's signal resolution is coarse for the sequence (``sequences.resolution``)
    resolution_warnings: list[str] = []


@dataclass
class _Clock:
    speed_rpm: float = 0.0
    torque_nm: float = 0.0
    lower_bound: bool = False


def _set_point(c: _Clock, s: SetPoint) -> tuple[str, float, float]:
    t = 0.0
    if s.speed_rpm is not None:
        if s.speed_ramp_rpm_per_s:
            t = max(t, abs(s.speed_rpm - c.speed_rpm) / s.speed_ramp_rpm_per_s)
        c.speed_rpm = s.speed_rpm
    if s.torque_nm is not None:
        if s.torque_ramp_nm_per_s:
            t = max(t, abs(s.torque_nm - c.torque_nm) / s.torque_ramp_nm_per_s)
        c.torque_nm = s.torque_nm
    return "ramp_s", t, t


def _wait_steady(c: _Clock, s: WaitSteady) -> tuple[str, float, float]:
    typical = min(s.max_s, max(s.min_s, TYPICAL_TRANSIENT_S + s.criteria.window_s))
    return "settle_s", typical, s.max_s


def _measure(c: _Clock, s: Measure) -> tuple[str, float, float]:
    return "measure_s", s.window_s, s.window_s


def _hold(c: _Clock, s: Hold) -> tuple[str, float, float]:
    return "hold_s", s.duration_s, s.duration_s


def _cooldown(c: _Clock, s: Cooldown) -> tuple[str, float, float]:
    return "cooldown_s", 0.0, s.max_s


def _step_response(c: _Clock, s: StepResponse) -> tuple[str, float, float]:
    if s.kind == "torque":
        c.torque_nm = s.to_value
    else:
        c.speed_rpm = s.to_value
    t = s.pre_s + s.capture_s
    return "step_s", t, t


def _identify(c: _Clock, s: Identify) -> tuple[str, float, float]:
    speeds = [g.speed_rpm for g in s.segments if g.speed_rpm is not None]
    if speeds:
        c.speed_rpm = speeds[-1]
    c.torque_nm = 0.0
    return "step_s", s.duration_s, s.duration_s


def _nothing(c: _Clock, s: Any) -> tuple[str, float, float]:
    return "ramp_s", 0.0, 0.0


_ESTIMATORS: dict[type, Callable[[_Clock, Any], tuple[str, float, float]]] = {
    SetPoint: _set_point,
    WaitSteady: _wait_steady,
    Measure: _measure,
    Hold: _hold,
    Cooldown: _cooldown,
    StepResponse: _step_response,
    Identify: _identify,
    TuneDecoupler: _nothing,
    SetDecoupling: _nothing,
    BeginPoint: _nothing,
}


def preview(
    sequence: Sequence,
    ratings: RatingsLike,
    *,
    resolution: Mapping[str, SignalResolution] | None = None,
    dc_voltage_v: float | None = None,
) -> Preview:
    """The expanded points, the clipped ones (with reasons) and the estimated bench time; with
    a bench's ``resolution`` (channel -> step and signal), the warnings where it is coarse for
    the sequence (``sequences.resolution``; ``dc_voltage_v`` adds the efficiency check).

    Raises ``SequenceLimitError`` like ``expand`` when the sequence cannot run.
    """
    return preview_plan(
        compile_sequence(sequence, ratings), resolution=resolution, dc_voltage_v=dc_voltage_v
    )


def preview_plan(
    plan: Plan,
    *,
    resolution: Mapping[str, SignalResolution] | None = None,
    dc_voltage_v: float | None = None,
) -> Preview:
    """The preview of a compiled plan (the same as ``preview`` of its sequence and ratings)."""
    clock = _Clock()
    totals: dict[str, float] = dict.fromkeys(TimeBreakdown.model_fields, 0.0)
    elapsed = worst = 0.0
    starts: list[tuple[float, float]] = []  # (estimated, worst) at each BeginPoint
    measured: list[bool] = []
    thermal_estimates = iter(plan.thermal_estimates_s)
    for step in plan.steps:
        if isinstance(step, BeginPoint):
            starts.append((elapsed, worst))
            measured.append(False)
            continue
        if isinstance(step, ThermalHold):
            category = "thermal_s"
            given = next(thermal_estimates)
            if given is None:
                clock.lower_bound = True
                typical = max(step.min_s, 2.0 * step.criteria.interval_s)
            else:
                typical = min(step.max_s, max(step.min_s, given))
            most = step.max_s
        else:
            category, typical, most = _ESTIMATORS[type(step)](clock, step)
        if isinstance(step, Measure) and measured:
            measured[-1] = True
        totals[category] += typical
        elapsed += typical
        worst += most
    ends = [*starts[1:], (elapsed, worst)] if starts else []  # (set-up only: no point)
    points = [
        PreviewPoint(
            index=p.begin.index,
            kind=p.begin.kind,
            label=p.begin.label,
            speed_rpm=p.begin.speed_rpm,
            torque_nm=p.begin.torque_nm,
            quadrant=p.begin.quadrant,
            decoupling=p.decoupling,
            source_step=p.source_step,
            measured=m,
            start_s=start[0],
            estimated_s=end[0] - start[0],
            worst_case_s=end[1] - start[1],
        )
        for p, m, start, end in zip(plan.points, measured, starts, ends, strict=True)
    ]
    return Preview(
        name=plan.name,
        version=plan.version,
        description=plan.description,
        n_points=len(points),
        n_measured=sum(measured),
        points=points,
        clipped=list(plan.clipped),
        estimated_s=elapsed,
        worst_case_s=worst,
        estimate_is_lower_bound=clock.lower_bound,
        breakdown=TimeBreakdown(**totals),
        resolution_warnings=[
            w.message
            for w in resolution_warnings(plan.steps, resolution or {}, dc_voltage_v=dc_voltage_v)
        ],
    )


def format_duration(seconds: float) -> str:
    """``1:02:03`` style (hours:minutes:seconds), with tenths below a minute."""
    if seconds < 60.0:
        return f"{seconds:.1f} s"
    total = round(seconds)
    h, rest = divmod(total, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}"


def format_preview(p: Preview) -> str:
    """The preview as text: one line per point, the clipped points, the time estimate."""
    lines = [f"{p.name} v{p.version}: {_n(p.n_points, 'point')} ({p.n_measured} measured)"]
    if p.description:
        lines.append(p.description.strip())
    lines.append("")
    header = (
        f"{'#':>4}  {'kind':<9} {'speed_rpm':>9} {'torque_nm':>9} {'quadrant':<10} "
        f"{'decoupling':<10} {'start':>9}  label"
    )
    lines.append(header)
    for pt in p.points:
        speed = "" if pt.speed_rpm is None else f"{pt.speed_rpm:g}"
        torque = "" if pt.torque_nm is None else f"{pt.torque_nm:g}"
        lines.append(
            f"{pt.index:>4}  {pt.kind:<9} {speed:>9} {torque:>9} {pt.quadrant or '-':<10} "
            f"{pt.decoupling:<10} {format_duration(pt.start_s):>9}  {pt.label}"
        )
    if p.clipped:
        lines += ["", f"clipped to the envelope: {_n(len(p.clipped), 'point')}"]
        for c in p.clipped:
            why = "; ".join(r.msg for r in c.reasons)
            lines.append(f"  steps[{c.step}] {c.speed_rpm:g} rpm {c.torque_nm:g} N m: {why}")
    b = p.breakdown
    at_least = "at least " if p.estimate_is_lower_bound else ""
    lines += [
        "",
        f"estimated bench time: {at_least}{format_duration(p.estimated_s)}",
        f"  worst case {format_duration(p.worst_case_s)}: if every wait for steady state, "
        "thermal equilibrium or a cool-down runs to its max_s (a bound, not an estimate)",
        f"  ramps {format_duration(b.ramp_s)}, settling {format_duration(b.settle_s)}, "
        f"measuring {format_duration(b.measure_s)}, holds {format_duration(b.hold_s)}, "
        f"thermal holds {format_duration(b.thermal_s)}, step captures "
        f"{format_duration(b.step_s)}",
    ]
    if p.resolution_warnings:
        lines += ["", "signal resolution:"]
        lines += [f"  warning: {w}" for w in p.resolution_warnings]
    return "\n".join(lines)


def _n(count: int, noun: str) -> str:
    return f"{count} {noun}{'' if count == 1 else 's'}"
