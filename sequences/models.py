"""The sequence document: pydantic v2 models, strict, ``extra="forbid"``, no NaN or infinity.

A sequence is a named, versioned document (YAML or JSON) with optional ``limits`` tighter than
the bench ratings, optional defaults for steady-state detection and measurement, and ``steps``: a
list discriminated on ``type``. ``docs/sequences.md`` is the reference for lab users; the field
descriptions here are what the OpenAPI schema shows.

These models describe what the user wrote. ``sequences.expand`` turns them into the frozen values
of ``sequences.steps`` that the engine executes; ``sequences.validate`` checks them against the
bench ratings.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from sequences.steps import DecouplingMode, OnTimeout, Quadrant, SteadyMethod

#: Measured channels every bench delivers (the Bench port's ``CHANNELS``; a unit test keeps the
#: two in step: ``sequences`` must not import ``service``).
CHANNELS: tuple[str, ...] = (
    "speed_rpm",
    "torque_nm",
    "drive_torque_cmd_nm",
    "speed_cmd_rpm",
    "dc_voltage_v",
    "dc_current_a",
    "winding_temp_c",
    "housing_temp_c",
)
TEMPERATURE_CHANNELS: tuple[str, ...] = ("winding_temp_c", "housing_temp_c")

#: Largest number of operating points one efficiency map may produce (before clipping).
MAX_MAP_POINTS = 20_000

Channel = Literal[
    "speed_rpm",
    "torque_nm",
    "drive_torque_cmd_nm",
    "speed_cmd_rpm",
    "dc_voltage_v",
    "dc_current_a",
    "winding_temp_c",
    "housing_temp_c",
]
TemperatureChannel = Literal["winding_temp_c", "housing_temp_c"]

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]

#: The longest one step may keep the bench busy, in bench seconds (24 h): a hold, a thermal hold,
#: a wait for steady state, a cooldown. A longer soak is several steps; a larger number is a typo
#: that would occupy a real bench for days.
MAX_HOLD_S = 86_400.0
#: The longest span whose samples a step keeps in memory (10 min; at 1 kHz ~5 MB per channel): a
#: measuring window, the steady-state window, a step response's capture.
MAX_WINDOW_S = 600.0

HoldSpan = Annotated[float, Field(gt=0, le=MAX_HOLD_S)]
"""A positive span of bench time, at most ``MAX_HOLD_S``."""
Window = Annotated[float, Field(gt=0, le=MAX_WINDOW_S)]
"""A positive span whose samples are kept, at most ``MAX_WINDOW_S``."""


class _Model(BaseModel):
    model_config = ConfigDict(
        extra="forbid", strict=True, frozen=True, allow_inf_nan=False, validate_default=True
    )


# --- settings shared by several steps ----------------------------------------------------------


class SteadyChannel(_Model):
    """When one channel counts as steady (moving-window test; see ``sequences.steps``)."""

    channel: Channel
    max_slope_per_s: Positive = Field(
        description="largest least-squares slope over the window, channel units per second"
    )
    band: Positive = Field(
        description="largest standard deviation of the residuals about the fitted line"
    )


class SteadySettings(_Model):
    """Steady-state detection. Every field is optional: what is not given is inherited from the
    sequence's ``steady`` defaults, then from the built-in defaults (``sequences.defaults``).

    ``channels``: a list of channel names (built-in criteria for that channel) or of
    ``{channel, max_slope_per_s, band}``; given, it replaces the inherited list.
    """

    method: SteadyMethod | None = None
    channels: list[Channel | SteadyChannel] | None = Field(None, min_length=1)
    window_s: Window | None = Field(
        None, description=f"moving window of the slope test (at most {MAX_WINDOW_S:g} s)"
    )
    min_s: Annotated[float, Field(ge=0, le=MAX_HOLD_S)] | None = Field(
        None, description=f"never steady before this (at most {MAX_HOLD_S:g} s)"
    )
    max_s: HoldSpan | None = Field(
        None, description=f"give up after this (see on_timeout; at most {MAX_HOLD_S:g} s)"
    )
    on_timeout: OnTimeout | None = Field(
        None, description="fail: end the run; record: measure and mark the point not steady"
    )
    r_lambda1: Annotated[float, Field(gt=0, le=1)] | None = None
    r_lambda2: Annotated[float, Field(gt=0, le=1)] | None = None
    r_lambda3: Annotated[float, Field(gt=0, le=1)] | None = None
    r_critical: Annotated[float, Field(gt=1)] | None = Field(
        None, description="R-statistic below this counts as steady"
    )
    r_sample_s: Window | None = None

    @field_validator("channels")
    @classmethod
    def _distinct_channels(
        cls, v: list[str | SteadyChannel] | None
    ) -> list[str | SteadyChannel] | None:
        if v is not None:
            names = [c if isinstance(c, str) else c.channel for c in v]
            dup = sorted({n for n in names if names.count(n) > 1})
            if dup:
                raise ValueError(f"channel listed twice: {', '.join(dup)}")
        return v


class MeasureSettings(_Model):
    """The measuring window of a point. Unset fields are inherited (sequence, then built-in)."""

    window_s: Window | None = Field(
        None, description=f"averaging window, bench seconds (at most {MAX_WINDOW_S:g} s)"
    )
    channels: list[Channel] | None = Field(None, min_length=1)


class Limits(_Model):
    """Limits tighter than the bench ratings. The engine's supervisor alarms on them; validation
    rejects commanded points beyond them; efficiency maps are clipped to them."""

    max_torque_nm: Positive | None = None
    max_speed_rpm: Positive | None = None
    max_power_w: Positive | None = None
    max_winding_temp_c: Positive | None = None
    max_housing_temp_c: Positive | None = None
    max_speed_error_rpm: Positive | None = Field(
        None, description="speed tracking error |speed - speed command| the supervisor allows"
    )

    def as_dict(self) -> dict[str, float]:
        """The limits that are set, by name (what the engine's ``Limits.from_ratings`` takes)."""
        return {k: float(v) for k, v in self.model_dump().items() if v is not None}


class Grid(_Model):
    """``start``, ``start + step``, ... up to and including ``stop``."""

    start: Positive
    stop: Positive
    step: Positive

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.stop < self.start:
            raise ValueError(f"stop = {self.stop:g} is below start = {self.start:g}")
        if (self.stop - self.start) / self.step + 1 > MAX_MAP_POINTS:
            raise ValueError(f"more than {MAX_MAP_POINTS} grid values")
        return self

    def values(self) -> list[float]:
        n = math.floor((self.stop - self.start) / self.step + 1e-9) + 1
        return [round(self.start + i * self.step, 9) for i in range(n)]


GridSpec = list[Positive] | Grid


def grid_values(spec: GridSpec) -> list[float]:
    return spec.values() if isinstance(spec, Grid) else [float(v) for v in spec]


class CooldownRule(_Model):
    """Before each point: if ``channel`` is above ``above_c``, go to zero torque (speed kept) and
    wait until it is below ``below_c`` (at most ``max_s``)."""

    channel: TemperatureChannel = "winding_temp_c"
    above_c: Positive
    below_c: Positive
    max_s: HoldSpan = Field(3600.0, description=f"at most {MAX_HOLD_S:g} s")

    @model_validator(mode="after")
    def _hysteresis(self) -> Self:
        if self.below_c >= self.above_c:
            raise ValueError(
                f"below_c = {self.below_c:g} C must be below above_c = {self.above_c:g} C"
            )
        return self


class ReferencePoint(_Model):
    """A fixed point re-measured during a map to expose drift (signed speed and torque)."""

    speed_rpm: float
    torque_nm: float
    every_n_points: Annotated[int, Field(ge=1)] = Field(
        description="re-measure after every N map points"
    )
    at_start: bool = True
    at_end: bool = True


# --- steps -------------------------------------------------------------------------------------


class _Step(_Model):
    label: str | None = Field(None, max_length=200, description="shown in records and plots")


class SetPointStep(_Step):
    """Command a dynamometer speed and/or a drive torque; opens a new operating point."""

    type: Literal["set_point"]
    speed_rpm: float | None = None
    torque_nm: float | None = None
    speed_ramp_rpm_per_s: Positive | None = Field(None, description="none: step")
    torque_ramp_nm_per_s: Positive | None = Field(None, description="none: step")

    @model_validator(mode="after")
    def _something(self) -> Self:
        if self.speed_rpm is None and self.torque_nm is None:
            raise ValueError("give speed_rpm, torque_nm or both")
        _ramps_need_values(self)
        return self


def _ramps_need_values(step: SetPointStep | ThermalHoldStep) -> None:
    if step.speed_ramp_rpm_per_s is not None and step.speed_rpm is None:
        raise ValueError("speed_ramp_rpm_per_s is given but speed_rpm is not")
    if step.torque_ramp_nm_per_s is not None and step.torque_nm is None:
        raise ValueError("torque_ramp_nm_per_s is given but torque_nm is not")


class SetDecouplingStep(_Step):
    """Switch the paper's decoupler: ``none``, ``p12`` (eq. 11, P12 = -1) or ``full`` (eq. 12)."""

    type: Literal["set_decoupling"]
    mode: DecouplingMode


class WaitSteadyStep(_Step, SteadySettings):
    """Wait until the current point is steady (settings as in ``SteadySettings``)."""

    type: Literal["wait_steady"]


class MeasureStep(_Step, MeasureSettings):
    """Average over a window and record the point."""

    type: Literal["measure"]


class HoldStep(_Step):
    """Keep the current commands for a fixed span of bench time (a soak)."""

    type: Literal["hold"]
    duration_s: HoldSpan = Field(description=f"bench seconds, at most {MAX_HOLD_S:g} (24 h)")


class ThermalHoldStep(_Step):
    """Hold an operating point until thermal equilibrium (IEC 60034-1 by default: the gradient
    from straight-line fits over two successive ``interval_s`` is at most 2 K/h in both).

    With ``speed_rpm``/``torque_nm`` it opens its own point; without, it holds the current one.
    """

    type: Literal["thermal_hold"]
    speed_rpm: float | None = None
    torque_nm: float | None = None
    speed_ramp_rpm_per_s: Positive | None = None
    torque_ramp_nm_per_s: Positive | None = None
    channel: TemperatureChannel = "winding_temp_c"
    interval_s: Positive = 900.0
    max_gradient_k_per_h: Positive = 2.0
    stop_on_prediction: bool = False
    prediction_tolerance_k: Positive = 0.5
    sample_s: Positive = 1.0
    min_s: NonNegative = 0.0
    max_s: HoldSpan = Field(4.0 * 3600.0, description=f"at most {MAX_HOLD_S:g} s (24 h)")
    on_timeout: OnTimeout = "fail"
    estimate_s: HoldSpan | None = Field(
        None, description="your expectation of the hold, for the preview only"
    )

    @model_validator(mode="after")
    def _spans(self) -> Self:
        _ramps_need_values(self)
        if self.min_s > self.max_s:
            raise ValueError(f"min_s = {self.min_s:g} s exceeds max_s = {self.max_s:g} s")
        if 2.0 * self.interval_s > self.max_s:
            raise ValueError(
                f"max_s = {self.max_s:g} s is shorter than the two intervals the criterion "
                f"needs (2 x interval_s = {2.0 * self.interval_s:g} s)"
            )
        if self.sample_s > self.interval_s:
            raise ValueError(
                f"sample_s = {self.sample_s:g} s exceeds interval_s = {self.interval_s:g} s"
            )
        return self


MapOrder = Literal["low_torque_first", "high_torque_first", "serpentine", "low_speed_first"]
Direction = Literal["forward", "reverse"]


def _motoring() -> list[Quadrant]:
    return ["motoring"]


def _forward() -> list[Direction]:
    return ["forward"]


class EfficiencyMapStep(_Step):
    """A speed x torque grid, measured point by point; clipped to the envelope.

    ``torques_nm`` are magnitudes: motoring points get the sign of the speed, generating points
    the opposite sign (the dynamometer drives). ``speeds_rpm`` are magnitudes too; ``directions``
    chooses forward (positive) and/or reverse (negative) speed.
    """

    type: Literal["efficiency_map"]
    speeds_rpm: GridSpec
    torques_nm: GridSpec
    quadrants: list[Quadrant] = Field(default_factory=_motoring, min_length=1)
    directions: list[Direction] = Field(default_factory=_forward, min_length=1)
    order: MapOrder = "low_torque_first"
    speed_ramp_rpm_per_s: Positive | None = 500.0
    torque_ramp_nm_per_s: Positive | None = 50.0
    cooldown: CooldownRule | None = None
    reference: ReferencePoint | None = None
    steady: SteadySettings | None = None
    measure: MeasureSettings | None = None

    @field_validator("speeds_rpm", "torques_nm")
    @classmethod
    def _distinct(cls, v: GridSpec) -> GridSpec:
        if isinstance(v, list):
            if not v:
                raise ValueError("empty list")
            dup = sorted({x for x in v if v.count(x) > 1})
            if dup:
                raise ValueError(f"value listed twice: {', '.join(f'{x:g}' for x in dup)}")
        return v

    @field_validator("quadrants", "directions")
    @classmethod
    def _no_repeats(cls, v: list[str]) -> list[str]:
        if len(set(v)) != len(v):
            raise ValueError(f"listed twice in {v}")
        return v

    @model_validator(mode="after")
    def _size(self) -> Self:
        n = (
            len(grid_values(self.speeds_rpm))
            * len(grid_values(self.torques_nm))
            * len(self.quadrants)
            * len(self.directions)
        )
        if n > MAX_MAP_POINTS:
            raise ValueError(f"the grid has {n} points, more than {MAX_MAP_POINTS}")
        return self


class StepResponseStep(_Step):
    """A torque step at constant speed (the paper's Fig. 5) or a speed step at constant torque
    (Fig. 6). The bench is brought to the starting point (and, with ``settle``, waits until
    steady), then the step is applied and captured from ``pre_s`` before it to ``capture_s``
    after it. Metrics: peak-to-peak deviation of the other channel and regulation time back into
    the band (``band_rpm`` for a torque step, ``band_nm`` for a speed step)."""

    type: Literal["step_response"]
    kind: Literal["torque", "speed"]
    speed_rpm: float | None = Field(None, description="torque step: the constant speed")
    torque_from_nm: float | None = None
    torque_to_nm: float | None = None
    torque_nm: float | None = Field(None, description="speed step: the constant torque")
    speed_from_rpm: float | None = None
    speed_to_rpm: float | None = None
    pre_s: Annotated[float, Field(ge=0, le=MAX_WINDOW_S)] = 0.2
    capture_s: Window = 1.0
    band_rpm: Positive = 2.0
    band_nm: Positive = 0.5
    settle: bool = True
    speed_ramp_rpm_per_s: Positive | None = 500.0
    torque_ramp_nm_per_s: Positive | None = 50.0
    steady: SteadySettings | None = None

    @model_validator(mode="after")
    def _fields_of_kind(self) -> Self:
        if self.kind == "torque":
            need = ("speed_rpm", "torque_from_nm", "torque_to_nm")
            forbid = ("torque_nm", "speed_from_rpm", "speed_to_rpm")
        else:
            need = ("torque_nm", "speed_from_rpm", "speed_to_rpm")
            forbid = ("speed_rpm", "torque_from_nm", "torque_to_nm")
        missing = [f for f in need if getattr(self, f) is None]
        if missing:
            raise ValueError(f"a {self.kind} step needs {', '.join(missing)}")
        extra = [f for f in forbid if getattr(self, f) is not None]
        if extra:
            raise ValueError(f"{', '.join(extra)} do not apply to a {self.kind} step")
        return self

    def start_point(self) -> tuple[float, float]:
        """(speed_rpm, torque_nm) before the step."""
        if self.kind == "torque":
            return _f(self.speed_rpm), _f(self.torque_from_nm)
        return _f(self.speed_from_rpm), _f(self.torque_nm)

    def end_point(self) -> tuple[float, float]:
        """(speed_rpm, torque_nm) after the step."""
        if self.kind == "torque":
            return _f(self.speed_rpm), _f(self.torque_to_nm)
        return _f(self.speed_to_rpm), _f(self.torque_nm)


def _identify_speeds() -> list[float]:
    return [500.0, 1000.0, 1500.0]


def _both_directions() -> list[Direction]:
    return ["forward", "reverse"]


class IdentifyStep(_Step):
    """Identify the bench's mechanics (``docs/identification.md``): an excitation designed within
    the ratings (speed triangles at each of ``speeds_rpm`` in each direction, drive torque steps
    of +-``torque_step_nm``), then a least-squares fit of J_M, J_DN, B_M, B_D and the Coulomb
    friction with 95 % intervals, and of the shaft's stiffness and damping where it rings.
    Runs without decoupling; a point of kind ``identify``, its result under ``identified``."""

    type: Literal["identify"]
    speeds_rpm: list[Positive] = Field(
        default_factory=_identify_speeds, min_length=1, max_length=20,
        description="operating speed magnitudes, rpm",
    )  # fmt: skip
    directions: list[Direction] = Field(default_factory=_both_directions, min_length=1)
    speed_swing_rpm: Positive = Field(200.0, description="amplitude of the speed triangles")
    speed_ramp_rpm_per_s: Positive = Field(
        2000.0, description="acceleration of the speed triangles, rpm/s"
    )
    approach_ramp_rpm_per_s: Positive = Field(1000.0, description="ramp between speeds, rpm/s")
    cycles: Annotated[int, Field(ge=1, le=50)] = Field(3, description="triangles per speed")
    torque_step_nm: NonNegative = Field(10.0, description="drive torque square wave amplitude")
    torque_period_s: Annotated[float, Field(gt=0.01, le=10.0)] = Field(
        0.6, description="period of the drive torque square wave, s"
    )
    settle_s: Annotated[float, Field(ge=0, le=60.0)] = 0.5
    block_s: Annotated[float, Field(ge=0.002, le=1.0)] = Field(
        0.02, description="the fit's averaging block, s"
    )
    ringing_span_s: Annotated[float, Field(ge=0.01, le=1.0)] = Field(
        0.08, description="span after each torque step whose shaft ringing is fitted, s"
    )
    guard_s: Annotated[float, Field(ge=0, le=1.0)] = Field(
        0.1, description="span after each torque step left out of the inertia fit, s"
    )

    @field_validator("speeds_rpm", "directions")
    @classmethod
    def _no_repeats(cls, v: list[Any]) -> list[Any]:
        if len(set(v)) != len(v):
            raise ValueError(f"listed twice in {v}")
        return v

    @model_validator(mode="after")
    def _swing_below_speeds(self) -> Self:
        if 2.0 * self.guard_s >= self.torque_period_s:
            raise ValueError(
                f"guard_s = {self.guard_s:g} s leaves nothing of the torque half-period "
                f"{self.torque_period_s / 2:g} s to fit (must be below half of it)"
            )
        low = min(self.speeds_rpm)
        if self.speed_swing_rpm >= low:
            raise ValueError(
                f"speed_swing_rpm = {self.speed_swing_rpm:g} rpm must be below the lowest "
                f"speed {low:g} rpm (the speed must not cross zero within a triangle)"
            )
        return self


class TuneDecouplerStep(_Step):
    """Set the decoupler's estimates (P21, eq. 12) from the last ``identify`` of the run."""

    type: Literal["tune_decoupler"]


def _f(v: float | None) -> float:
    assert v is not None  # guaranteed by _fields_of_kind
    return float(v)


StepModel = Annotated[
    SetPointStep
    | SetDecouplingStep
    | WaitSteadyStep
    | MeasureStep
    | HoldStep
    | ThermalHoldStep
    | EfficiencyMapStep
    | StepResponseStep
    | IdentifyStep
    | TuneDecouplerStep,
    Field(discriminator="type"),
]


class Sequence(_Model):
    """A named, versioned test sequence."""

    name: str = Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\- ]*$")
    version: Annotated[int, Field(ge=1)] = Field(description="revision of this document")
    description: str = ""
    limits: Limits | None = None
    steady: SteadySettings | None = Field(None, description="defaults for every steady wait")
    measure: MeasureSettings | None = Field(None, description="defaults for every measurement")
    steps: list[StepModel] = Field(min_length=1)
