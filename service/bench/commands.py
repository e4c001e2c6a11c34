"""What a bench is told to do: set points with their own ramps, and updates that keep or change
each field. Written once; the runner, both adapters and the CAN transmit loop use it.

A :class:`Setpoint` is a target and the way to it: ``Setpoint.step(30.0)`` jumps at the bench's
next command sample, ``Setpoint.ramp(30.0, 50.0)`` moves the command from wherever it is now
(possibly the middle of an earlier ramp) towards 30 at 50 units per second.

A :class:`CommandUpdate` says, per field, :data:`KEEP` (the default: leave it exactly as it is,
a ramp in flight included) or a new value. ``Commands.apply(update)`` is the one merge: a field
that is kept is never touched, so a decoupling change or a speed command leaves a torque ramp in
flight where it is and going where it was going.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace
from typing import Final, Literal

DecouplingMode = Literal["none", "p12", "full"]
DECOUPLING_MODES: tuple[DecouplingMode, ...] = ("none", "p12", "full")


class _Keep(enum.Enum):
    KEEP = "keep"

    def __repr__(self) -> str:
        return "KEEP"


#: "leave this field as it is" in a :class:`CommandUpdate`
KEEP: Final = _Keep.KEEP
Keep = Literal[_Keep.KEEP]


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A commanded value (channel units) and its ramp in units per second; ``None``: a step.

    The ramp starts from the command's present value on the bench, not from the previous
    target: a new set point in the middle of a ramp continues from where that ramp is.
    """

    value: float
    ramp_per_s: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.value, int | float) or not math.isfinite(self.value):
            raise ValueError(f"set point value must be a finite number, not {self.value!r}")
        rate = self.ramp_per_s
        if rate is not None and not (isinstance(rate, int | float) and 0 < rate < math.inf):
            raise ValueError(
                f"set point ramp_per_s must be a finite number > 0 (or None for a step), "
                f"not {rate!r}"
            )

    @classmethod
    def step(cls, value: float) -> Setpoint:
        return cls(float(value), None)

    @classmethod
    def ramp(cls, value: float, per_s: float) -> Setpoint:
        return cls(float(value), float(per_s))

    @classmethod
    def of(cls, value: float, ramp_per_s: float | None) -> Setpoint:
        """A ramp at ``ramp_per_s``, or a step where it is ``None`` (a sequence's convention)."""
        return cls(float(value), None if ramp_per_s is None else float(ramp_per_s))

    @property
    def is_step(self) -> bool:
        return self.ramp_per_s is None


@dataclass(frozen=True, slots=True)
class CommandUpdate:
    """The fields to change; every field defaults to :data:`KEEP`."""

    drive_torque_nm: Setpoint | Keep = KEEP
    speed_rpm: Setpoint | Keep = KEEP
    decoupling: DecouplingMode | Keep = KEEP
    enabled: bool | Keep = KEEP

    def __post_init__(self) -> None:
        for name in ("drive_torque_nm", "speed_rpm"):
            value = getattr(self, name)
            if value is not KEEP and not isinstance(value, Setpoint):
                raise TypeError(f"{name} must be a Setpoint or KEEP, not {value!r}")
        if self.decoupling is not KEEP and self.decoupling not in DECOUPLING_MODES:
            raise ValueError(
                f"decoupling must be one of {', '.join(DECOUPLING_MODES)} (or KEEP), "
                f"not {self.decoupling!r}"
            )
        if self.enabled is not KEEP and not isinstance(self.enabled, bool):
            raise TypeError(f"enabled must be True, False or KEEP, not {self.enabled!r}")

    def changes(self, field: str) -> bool:
        """True if this update gives ``field`` a new value."""
        return getattr(self, field) is not KEEP


#: the update that changes nothing
NO_CHANGE = CommandUpdate()


@dataclass(frozen=True, slots=True)
class Commands:
    """What the bench follows now: every field has a value (the state after all updates)."""

    drive_torque_nm: Setpoint = Setpoint(0.0)
    speed_rpm: Setpoint = Setpoint(0.0)
    decoupling: DecouplingMode = "none"
    enabled: bool = False

    def apply(self, update: CommandUpdate) -> Commands:
        """These commands with ``update`` applied: kept fields are left exactly as they are."""
        changed = {
            name: getattr(update, name)
            for name in ("drive_torque_nm", "speed_rpm", "decoupling", "enabled")
            if getattr(update, name) is not KEEP
        }
        return replace(self, **changed) if changed else self


#: what every bench follows after a safe stop (and when it is opened)
AT_REST = Commands()


def toward(current: float, sp: Setpoint, dt_s: float) -> float:
    """The command ``dt_s`` after ``current`` on the way to ``sp`` (a step arrives at once)."""
    if sp.ramp_per_s is None:
        return sp.value
    step = sp.ramp_per_s * dt_s
    if abs(sp.value - current) <= step:
        return sp.value
    return current + math.copysign(step, sp.value - current)
