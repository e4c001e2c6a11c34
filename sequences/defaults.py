"""Built-in defaults of steady-state detection and measurement, and how settings are inherited.

Built-in steady criteria (method ``combined``: the Cao-Rhinehart R-test and the moving-window
slope/scatter test must both pass), chosen for 1 kHz data with the noise of the simulated bench
(standard deviation: speed 0.5 rpm, shaft torque 0.05 N m, DC current 0.01 A):

================  ===================  =========  =====================================
channel           max slope            band       why
================  ===================  =========  =====================================
speed_rpm         1.0 rpm/s            1.5 rpm    band = 3 x noise std
torque_nm         0.05 N m/s           0.15 N m   band = 3 x noise std
dc_current_a      0.01 A/s             0.03 A     band = 3 x noise std
================  ===================  =========  =====================================

Over a 1 s window of 1000 samples the least-squares slope of white noise has a standard
deviation of ``std * sqrt(12 / (n * T^2))``: 0.055 rpm/s, 0.0055 N m/s and 0.0011 A/s, about a
twentieth of the limits, so noise alone does not hold a point back. The slope limits are what
catches slow drift that the R-test (a ratio of variances, blind to a steady ramp buried in noise)
lets through: a point whose DC current still drifts by more than 0.01 A/s (winding heating up, a
thermal transient of the inverter) is not steady; at 0.01 A/s the current moves by 0.01 A over a
1 s measuring window, well under 0.1 % of a typical operating current.
"""

from __future__ import annotations

from sequences.models import MeasureSettings, SteadyChannel, SteadySettings
from sequences.steps import ChannelCriterion, Measure, SteadyCriteria, WaitSteady

#: Criteria used when a channel is named without its own numbers.
CHANNEL_CRITERIA: dict[str, ChannelCriterion] = {
    c.channel: c
    for c in (
        ChannelCriterion("speed_rpm", max_slope_per_s=1.0, band=1.5),
        ChannelCriterion("torque_nm", max_slope_per_s=0.05, band=0.15),
        ChannelCriterion("dc_current_a", max_slope_per_s=0.01, band=0.03),
        ChannelCriterion("dc_voltage_v", max_slope_per_s=0.1, band=0.5),
        ChannelCriterion("speed_cmd_rpm", max_slope_per_s=1.0, band=1.5),
        ChannelCriterion("drive_torque_cmd_nm", max_slope_per_s=0.05, band=0.15),
        # temperatures: 0.01 K/s = 36 K/h; the thermal_hold step is the tool for equilibrium
        ChannelCriterion("winding_temp_c", max_slope_per_s=0.01, band=0.3),
        ChannelCriterion("housing_temp_c", max_slope_per_s=0.01, band=0.3),
    )
}

#: The channels a map point (and any wait_steady without ``channels``) waits on.
DEFAULT_STEADY_CHANNELS: tuple[str, ...] = ("speed_rpm", "torque_nm", "dc_current_a")

DEFAULT_STEADY = SteadySettings(
    method="combined",
    channels=list(DEFAULT_STEADY_CHANNELS),  # type: ignore[arg-type]
    window_s=1.0,
    min_s=0.5,
    max_s=30.0,
    on_timeout="record",
    r_lambda1=0.2,
    r_lambda2=0.1,
    r_lambda3=0.1,
    r_critical=2.0,
    r_sample_s=0.05,
)

DEFAULT_MEASURE = MeasureSettings(window_s=1.0, channels=list(Measure().channels))  # type: ignore[arg-type]

_STEADY_FIELDS = tuple(SteadySettings.model_fields)
_MEASURE_FIELDS = tuple(MeasureSettings.model_fields)


def merge_steady(*layers: SteadySettings | None) -> SteadySettings:
    """Built-in defaults, overridden by each layer in turn (later wins) where a field is set."""
    values = {f: getattr(DEFAULT_STEADY, f) for f in _STEADY_FIELDS}
    for layer in layers:
        if layer is None:
            continue
        for f in _STEADY_FIELDS:
            v = getattr(layer, f)
            if v is not None:
                values[f] = v
    return SteadySettings.model_construct(**values)


def merge_measure(*layers: MeasureSettings | None) -> MeasureSettings:
    values = {f: getattr(DEFAULT_MEASURE, f) for f in _MEASURE_FIELDS}
    for layer in layers:
        if layer is None:
            continue
        for f in _MEASURE_FIELDS:
            v = getattr(layer, f)
            if v is not None:
                values[f] = v
    return MeasureSettings.model_construct(**values)


def criterion(entry: str | SteadyChannel) -> ChannelCriterion:
    if isinstance(entry, SteadyChannel):
        return ChannelCriterion(entry.channel, float(entry.max_slope_per_s), float(entry.band))
    return CHANNEL_CRITERIA[entry]


def wait_steady(settings: SteadySettings) -> WaitSteady:
    """The expanded ``WaitSteady`` of fully merged settings (see ``merge_steady``)."""
    s = settings
    assert s.channels is not None and s.method is not None and s.on_timeout is not None
    criteria = SteadyCriteria(
        channels=tuple(criterion(c) for c in s.channels),
        method=s.method,
        window_s=float(_req(s.window_s)),
        r_lambda1=float(_req(s.r_lambda1)),
        r_lambda2=float(_req(s.r_lambda2)),
        r_lambda3=float(_req(s.r_lambda3)),
        r_critical=float(_req(s.r_critical)),
        r_sample_s=float(_req(s.r_sample_s)),
    )
    return WaitSteady(
        criteria=criteria,
        min_s=float(_req(s.min_s)),
        max_s=float(_req(s.max_s)),
        on_timeout=s.on_timeout,
    )


def measure(settings: MeasureSettings) -> Measure:
    assert settings.channels is not None
    return Measure(window_s=float(_req(settings.window_s)), channels=tuple(settings.channels))


def _req(v: float | None) -> float:
    assert v is not None  # merged settings always carry every field
    return v
