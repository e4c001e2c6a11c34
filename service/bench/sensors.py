"""What a bench declares of its sensors: per measured channel, the bounds of its errors.

A sensor spec is what a data sheet or a calibration certificate states, never the sensor's
actual error (nobody knows that; a certificate states that it lies within the bounds):

* ``offset``: bound on the zero error, in the channel's unit (``|e0| <= offset``);
* ``gain_error``: bound on the relative gain error (``0.001``: 0.1 % of reading);
* ``drift_per_h``: bound on the zero drift per hour of bench time (since the bench was zeroed,
  its time origin), in the channel's unit per hour;
* ``accuracy_class_pct`` with ``full_scale``: the maximum permissible error as a percentage of
  the full scale (a torque transducer of class 0.05 over 100 N m: 0.05 N m);
* ``resolution``: the sensor's own step (its converter), in the channel's unit; the signal's
  step (a CAN factor) is the bench's (``ChannelResolution``) and the larger of the two counts;
* ``noise_std``: the per-sample noise the sensor is specified with, for information only (the
  scatter is evaluated from the window itself, Type A; ``service.engine.uncertainty``).

Each bound is taken as a rectangular distribution (GUM 4.3.7): standard uncertainty
``a / sqrt(3)``; a step ``q`` is a bound of ``q / 2``, so ``q / sqrt(12)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

__all__ = [
    "CALIBRATION_POLICIES",
    "SENSOR_CHANNELS",
    "CalibrationPolicy",
    "SensorSpec",
    "parse_sensor_specs",
]

#: the channels whose sensors enter a point's powers and efficiency
SENSOR_CHANNELS: tuple[str, ...] = ("torque_nm", "speed_rpm", "dc_voltage_v", "dc_current_a")

#: what happens to a run on a bench whose sensor is past its calibration due date
CalibrationPolicy = Literal["refuse", "deviation"]
CALIBRATION_POLICIES: tuple[str, ...] = ("refuse", "deviation")


class SensorSpec(BaseModel):
    """The declared error bounds of one channel's sensor (the module doc says what each is)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    offset: float = Field(
        default=0.0, ge=0, allow_inf_nan=False, description="zero error bound, unit"
    )
    gain_error: float = Field(
        default=0.0,
        ge=0,
        lt=1,
        allow_inf_nan=False,
        description="relative gain error bound (0.001)",
    )
    drift_per_h: float = Field(
        default=0.0, ge=0, allow_inf_nan=False, description="zero drift bound, unit per hour"
    )
    accuracy_class_pct: float = Field(
        default=0.0,
        ge=0,
        allow_inf_nan=False,
        description="maximum permissible error, % of full_scale",
    )
    full_scale: float = Field(
        default=0.0,
        ge=0,
        allow_inf_nan=False,
        description="the full scale the class refers to, unit",
    )
    resolution: float = Field(
        default=0.0, ge=0, allow_inf_nan=False, description="the sensor's own step, unit"
    )
    noise_std: float = Field(
        default=0.0,
        ge=0,
        allow_inf_nan=False,
        description="specified per-sample noise (information)",
    )

    def class_bound(self) -> float:
        """The accuracy class as a bound in the channel's unit."""
        return self.accuracy_class_pct / 100.0 * self.full_scale


def parse_sensor_specs(data: Mapping[str, Any] | None, *, where: str) -> dict[str, SensorSpec]:
    """Channel -> spec from a mapping (a profile's ``sensors:``, a request); ``ValueError``
    naming ``where``, the channel and the field for anything that is not a spec."""
    out: dict[str, SensorSpec] = {}
    for channel, raw in (data or {}).items():
        if channel not in SENSOR_CHANNELS:
            raise ValueError(
                f"{where}.{channel}: not a channel with a declared sensor "
                f"(one of {', '.join(SENSOR_CHANNELS)})"
            )
        if isinstance(raw, SensorSpec):
            out[channel] = raw
            continue
        if not isinstance(raw, Mapping):
            raise ValueError(f"{where}.{channel}: must be a mapping of error bounds, got {raw!r}")
        try:
            out[channel] = SensorSpec.model_validate(dict(raw))
        except ValidationError as exc:
            problems = "; ".join(
                f"{where}.{channel}.{'.'.join(str(k) for k in e['loc'])} = {e.get('input')!r}: "
                f"{e['msg']}"
                for e in exc.errors()
            )
            raise ValueError(problems) from exc
    return out
