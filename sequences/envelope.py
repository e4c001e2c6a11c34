"""The operating envelope: the bench ratings, tightened by a sequence's own limits.

A commanded point is inside when |torque| <= max torque, |speed| <= max speed and
|torque * omega| <= max power, with omega = speed_rpm * 2 pi / 60 (rad/s). Each bound remembers
where it comes from (``ratings.max_power_w`` or ``limits.max_power_w``) so that an error names it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

from sequences.models import Limits

RPM_TO_RAD_S = 2.0 * math.pi / 60.0
_REL_TOL = 1e-9  # a point exactly on a bound is inside, whatever the rounding


#: The ratings a sequence is checked against, by name (the attributes of ``RatingsLike``).
RATING_NAMES: tuple[str, ...] = (
    "max_torque_nm",
    "max_speed_rpm",
    "max_power_w",
    "max_winding_temp_c",
    "max_housing_temp_c",
)


class RatingsLike(Protocol):
    """What ``sequences`` needs of the bench ratings (``service.bench.port.Ratings`` fits)."""

    @property
    def max_torque_nm(self) -> float: ...
    @property
    def max_speed_rpm(self) -> float: ...
    @property
    def max_power_w(self) -> float: ...
    @property
    def max_winding_temp_c(self) -> float: ...
    @property
    def max_housing_temp_c(self) -> float: ...


def ratings_of(ratings: RatingsLike) -> dict[str, float]:
    """The five ratings as floats by name (what a ``Plan`` records it was compiled against)."""
    return {name: float(getattr(ratings, name)) for name in RATING_NAMES}


@dataclass(frozen=True)
class Bound:
    value: float
    name: str  # "ratings.max_torque_nm" | "limits.max_torque_nm"
    unit: str


Quantity = Literal["torque", "speed", "power"]


@dataclass(frozen=True)
class Violation:
    quantity: Quantity
    value: float  # |torque| N m, |speed| rpm or |torque * omega| W
    bound: Bound

    def text(self, field: str, speed_rpm: float, torque_nm: float) -> str:
        """``field = value`` and what it breaks, for a message."""
        b = self.bound
        if self.quantity == "power":
            omega = abs(speed_rpm) * RPM_TO_RAD_S
            allowed = b.value / omega if omega > 0 else math.inf
            own = f"{torque_nm:g} N m" if "torque" in field else f"{speed_rpm:g} rpm"
            other = f"at {speed_rpm:g} rpm" if "torque" in field else f"with {torque_nm:g} N m"
            return (
                f"{field} = {own} {other} is |T*omega| = {self.value:.0f} W, over {b.name} = "
                f"{b.value:g} W (at this speed at most {allowed:.4g} N m)"
            )
        signed = torque_nm if self.quantity == "torque" else speed_rpm
        mag = f" (magnitude {self.value:g})" if signed < 0 else ""
        return f"{field} = {signed:g} {b.unit}{mag} exceeds {b.name} = {b.value:g} {b.unit}"


@dataclass(frozen=True)
class Envelope:
    torque: Bound
    speed: Bound
    power: Bound
    winding_temp: Bound
    housing_temp: Bound

    @staticmethod
    def of(ratings: RatingsLike, limits: Limits | None = None) -> Envelope:
        """The tighter of each rating and the matching sequence limit."""

        def pick(key: str, unit: str) -> Bound:
            rating = float(getattr(ratings, key))
            own = getattr(limits, key) if limits is not None else None
            if own is not None and float(own) < rating:
                return Bound(float(own), f"limits.{key}", unit)
            return Bound(rating, f"ratings.{key}", unit)

        return Envelope(
            torque=pick("max_torque_nm", "N m"),
            speed=pick("max_speed_rpm", "rpm"),
            power=pick("max_power_w", "W"),
            winding_temp=pick("max_winding_temp_c", "C"),
            housing_temp=pick("max_housing_temp_c", "C"),
        )

    def temperature(self, channel: str) -> Bound:
        return self.winding_temp if channel == "winding_temp_c" else self.housing_temp

    def violations(self, speed_rpm: float, torque_nm: float) -> list[Violation]:
        """Every bound the point (speed, torque) breaks, in the order torque, speed, power."""
        out: list[Violation] = []
        t = abs(torque_nm)
        n = abs(speed_rpm)
        p = t * n * RPM_TO_RAD_S
        for quantity, value, bound in (
            ("torque", t, self.torque),
            ("speed", n, self.speed),
            ("power", p, self.power),
        ):
            if value > bound.value * (1.0 + _REL_TOL):
                out.append(Violation(quantity, value, bound))  # type: ignore[arg-type]
        return out
