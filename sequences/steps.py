"""Expanded steps: the frozen values a sequence expands into and the engine executes.

``list(expand(sequence, ratings))`` yields these, with no bench. The engine keeps one
``{step type: handler}`` table over them. Every operating point starts with a ``BeginPoint``
carrying a stable ``index`` (its position in the expansion), so an interrupted run resumes at the
first point that has no committed result: the steps before the first ``BeginPoint`` (set-up) are
always executed again, then whole points are skipped or executed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

DecouplingMode = Literal["none", "p12", "full"]
SteadyMethod = Literal["r_test", "slope", "combined"]
PointKind = Literal["map", "reference", "setpoint", "thermal", "step", "identify"]
Quadrant = Literal["motoring", "generating"]
OnTimeout = Literal["fail", "record"]


@dataclass(frozen=True)
class ChannelCriterion:
    """When one channel counts as steady.

    ``max_slope_per_s``: least-squares slope over the window, in the channel's units per second.
    ``band``: largest standard deviation of the residuals about that line, in the channel's units.
    """

    channel: str
    max_slope_per_s: float
    band: float


@dataclass(frozen=True)
class SteadyCriteria:
    """Steady-state detection settings for one ``wait_steady``.

    ``method``: ``r_test`` (Cao-Rhinehart ratio of variances, exponentially filtered, evaluated on
    block means), ``slope`` (moving-window least-squares slope and scatter), or ``combined``
    (both must pass; the default, because the R-test alone misses slow thermal drift).
    A point is steady when every channel is.
    """

    channels: tuple[ChannelCriterion, ...]
    method: SteadyMethod = "combined"
    window_s: float = 1.0
    r_lambda1: float = 0.2
    r_lambda2: float = 0.1
    r_lambda3: float = 0.1
    r_critical: float = 2.0
    r_sample_s: float = 0.05  # the R-test runs on means over this span, not on raw 1 kHz samples


@dataclass(frozen=True)
class ThermalCriteria:
    """Thermal equilibrium (IEC 60034-1 by default): the gradient of ``channel`` from straight-line
    fits over two successive intervals of ``interval_s`` is at most ``max_gradient_k_per_h`` in
    both.

    ``stop_on_prediction``: also stop when the exponential extrapolation of the final temperature
    has an uncertainty below ``prediction_tolerance_k`` (off by default: advisory only).
    """

    channel: str = "winding_temp_c"
    interval_s: float = 900.0
    max_gradient_k_per_h: float = 2.0
    stop_on_prediction: bool = False
    prediction_tolerance_k: float = 0.5
    sample_s: float = 1.0  # the temperature is decimated to means over this span


# --- steps -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BeginPoint:
    """Marks the start of operating point ``index``; the steps up to the next marker belong to
    it."""

    index: int
    kind: PointKind
    label: str
    speed_rpm: float | None = None
    torque_nm: float | None = None
    quadrant: Quadrant | None = None


@dataclass(frozen=True)
class SetDecoupling:
    mode: DecouplingMode


@dataclass(frozen=True)
class SetPoint:
    """Command a dynamometer speed and/or a drive torque; ``None`` keeps the current value.

    Ramps in units per second (``None``: step). The step completes when the ramps have finished.
    """

    speed_rpm: float | None = None
    torque_nm: float | None = None
    speed_ramp_rpm_per_s: float | None = None
    torque_ramp_nm_per_s: float | None = None


@dataclass(frozen=True)
class WaitSteady:
    criteria: SteadyCriteria
    min_s: float = 0.5
    max_s: float = 30.0
    on_timeout: OnTimeout = "record"


@dataclass(frozen=True)
class Measure:
    """Average ``channels`` over ``window_s`` and produce the point's record."""

    window_s: float = 1.0
    channels: tuple[str, ...] = (
        "speed_rpm",
        "torque_nm",
        "dc_voltage_v",
        "dc_current_a",
        "winding_temp_c",
        "housing_temp_c",
    )


@dataclass(frozen=True)
class Hold:
    """Keep the current commands for a fixed span of bench time (a soak)."""

    duration_s: float


@dataclass(frozen=True)
class ThermalHold:
    """Hold the current operating point until thermal equilibrium of ``criteria.channel``."""

    criteria: ThermalCriteria = field(default_factory=ThermalCriteria)
    min_s: float = 0.0
    max_s: float = 4.0 * 3600.0
    on_timeout: OnTimeout = "fail"


@dataclass(frozen=True)
class Cooldown:
    """If ``channel`` is above ``above_c``: zero torque (speed kept) until it is below
    ``below_c``."""

    channel: str = "winding_temp_c"
    above_c: float = 120.0
    below_c: float = 80.0
    max_s: float = 3600.0


@dataclass(frozen=True)
class StepResponse:
    """A torque or speed step, captured from ``pre_s`` before it until ``capture_s`` after it.

    The trace is stored as ``name``; metrics: peak-to-peak of the other channel's deviation and
    regulation time back into ``band`` (speed band in rpm for a torque step, torque band in N m
    for a speed step).
    """

    name: str
    kind: Literal["torque", "speed"]
    from_value: float
    to_value: float
    pre_s: float = 0.2
    capture_s: float = 1.0
    band: float = 2.0


@dataclass(frozen=True)
class ExcitationSegment:
    """One command of an identification's excitation, ``at_s`` after the step's start: the
    speed (a ramp at ``speed_ramp_rpm_per_s``) and/or the drive torque (a step); ``None`` keeps
    it. ``ringing``: this torque step's shaft ringing is fitted (``sequences.identification``)."""

    at_s: float
    speed_rpm: float | None
    speed_ramp_rpm_per_s: float | None
    torque_nm: float | None
    ringing: bool = False


@dataclass(frozen=True)
class Identify:
    """Run ``segments`` (the excitation) without decoupling, then fit J_M, J_DN, B_M, B_D, the
    Coulomb friction and, where the shaft rings, its stiffness and damping
    (``service.engine.identify``). ``block_s``: the fit's averaging block; ``duration_s``: the
    excitation's bench time. The result is the point's ``identified`` record."""

    name: str
    segments: tuple[ExcitationSegment, ...]
    duration_s: float
    block_s: float = 0.02
    ringing_span_s: float = 0.08
    guard_s: float = 0.1


@dataclass(frozen=True)
class TuneDecoupler:
    """Set the decoupler's estimates (eq. 12) from the run's last ``identify`` result."""


Step = (
    BeginPoint
    | SetDecoupling
    | SetPoint
    | WaitSteady
    | Measure
    | Hold
    | ThermalHold
    | Cooldown
    | StepResponse
    | Identify
    | TuneDecoupler
)
