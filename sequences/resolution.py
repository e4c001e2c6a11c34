"""Is a bench's signal resolution fine enough for what a sequence must resolve?

``resolution_warnings(steps, resolution, dc_voltage_v=None)`` walks the expanded steps and
compares each channel's quantisation step ``q`` (in the channel's unit: for a CAN signal
``|DBC factor x profile scale|``) with the smallest quantity the sequence must resolve there:

* **the steady band** of a ``wait_steady`` criterion: a truly steady signal that sits on the
  edge between two steps scatters by ``q / 2`` (its values alternate), so ``q / 2 > band``
  keeps such a point waiting until ``max_s``;
* **the steady slope**: a drift that changes the signal by less than one step over the window
  leaves a quantised signal still, so the slope test cannot tell ``max_slope_per_s`` from zero
  when ``q / window_s > max_slope_per_s``;
* **the efficiency** of a measured map point (``dc_voltage_v`` known): the mean of a coarse
  current is biased by up to ``q / 2`` (``service/engine/resolution.py``, eq. (1)); at a
  motoring point the current is at least ``|T omega| / V`` (efficiency <= 1), so the bias of
  the efficiency is at most ``100 q V / (2 |T omega|)`` percentage points, and the same for the
  voltage with the current ``|T omega| / V``. Above ``efficiency_tolerance_pp`` it is a warning.

Each warning names the channel, the signal carrying it, its resolution, the quantity it is
coarse against and the points where it is. Warnings, not errors: the sequence still runs.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Protocol

from sequences.steps import BeginPoint, Measure, Step, WaitSteady

__all__ = ["EFFICIENCY_TOLERANCE_PP", "ResolutionWarning", "resolution_warnings"]

#: the worst-case efficiency bias (a coarse signal without noise to dither it) that warns, pp
EFFICIENCY_TOLERANCE_PP = 1.0

_UNITS = {"_rpm": "rpm", "_nm": "N m", "_a": "A", "_v": "V", "_c": "C"}


class SignalResolution(Protocol):
    """A channel's resolution as a bench reports it (``service.bench.port.ChannelResolution``)."""

    @property
    def step(self) -> float: ...

    @property
    def signal(self) -> str: ...


def unit_of(channel: str) -> str:
    """The unit in a channel's name (``dc_current_a`` -> ``A``)."""
    for suffix, unit in _UNITS.items():
        if channel.endswith(suffix):
            return unit
    return ""


@dataclass(frozen=True)
class ResolutionWarning:
    """One channel coarse against one kind of quantity, at the points listed."""

    channel: str
    signal: str
    step: float  # the channel's resolution, in its unit
    quantity: str  # what it is coarse against
    needed: float  # the smallest value of that quantity over the points (in ``unit``)
    unit: str
    points: tuple[tuple[int, str], ...]  # (index, label) of each point concerned

    @property
    def message(self) -> str:
        shown = ", ".join(f"#{i} {label}" for i, label in self.points[:3])
        more = f" and {len(self.points) - 3} more" if len(self.points) > 3 else ""
        n = len(self.points)
        return (
            f"{self.channel} ({self.signal or 'signal'}): resolution {self.step:g} "
            f"{self.unit} is coarse against the {self.quantity} ({self.needed:g} {self.unit} "
            f"at the finest) at {n} point{'' if n == 1 else 's'}: {shown}{more}"
        )

    def to_dict(self) -> dict[str, object]:
        return {
            "channel": self.channel,
            "signal": self.signal,
            "step": self.step,
            "unit": self.unit,
            "quantity": self.quantity,
            "needed": self.needed,
            "points": [{"index": i, "label": label} for i, label in self.points],
            "message": self.message,
        }


def resolution_warnings(
    steps: Iterable[Step],
    resolution: Mapping[str, SignalResolution],
    *,
    dc_voltage_v: float | None = None,
    efficiency_tolerance_pp: float = EFFICIENCY_TOLERANCE_PP,
) -> list[ResolutionWarning]:
    """The warnings of the module doc, one per (channel, quantity), in channel order."""
    found: dict[tuple[str, str], tuple[float, list[tuple[int, str]]]] = {}

    def note(channel: str, quantity: str, needed: float, begin: BeginPoint) -> None:
        worst, points = found.setdefault((channel, quantity), (needed, []))
        if not points or points[-1][0] != begin.index:
            points.append((begin.index, begin.label))
        found[(channel, quantity)] = (min(worst, needed), points)

    begin: BeginPoint | None = None
    for step in steps:
        if isinstance(step, BeginPoint):
            begin = step
            continue
        if begin is None:
            continue
        if isinstance(step, WaitSteady):
            window_s = step.criteria.window_s
            for c in step.criteria.channels:
                r = resolution.get(c.channel)
                if r is None or not r.step > 0:
                    continue
                if r.step / 2.0 > c.band:
                    note(c.channel, "steady band", c.band, begin)
                if r.step / window_s > c.max_slope_per_s:
                    # the smallest change over the window the slope test must see
                    note(
                        c.channel,
                        f"steady slope over the {window_s:g} s window",
                        c.max_slope_per_s * window_s,
                        begin,
                    )
        elif isinstance(step, Measure) and dc_voltage_v and begin.kind in ("map", "reference"):
            if begin.quadrant != "motoring" or begin.speed_rpm is None or begin.torque_nm is None:
                continue
            p_mech_w = abs(begin.torque_nm * begin.speed_rpm) * math.pi / 30.0
            if not p_mech_w > 0:
                continue
            current_a = p_mech_w / dc_voltage_v  # the least the DC current can be (eta <= 1)
            for channel, magnitude in (("dc_current_a", current_a), ("dc_voltage_v", dc_voltage_v)):
                r = resolution.get(channel)
                if r is None or not r.step > 0:
                    continue
                # bias of the mean <= q / 2 (eq. (1)), relative to the channel's least value
                bias_pp = 100.0 * (r.step / 2.0) / magnitude
                if bias_pp > efficiency_tolerance_pp:
                    note(
                        channel,
                        f"{efficiency_tolerance_pp:g} pp efficiency tolerance at its least value",
                        magnitude,
                        begin,
                    )
    out: list[ResolutionWarning] = []
    for (channel, quantity), (needed, points) in found.items():
        r = resolution[channel]
        out.append(
            ResolutionWarning(
                channel=channel,
                signal=r.signal,
                step=r.step,
                quantity=quantity,
                needed=needed,
                unit=unit_of(channel),
                points=tuple(points),
            )
        )
    return out
