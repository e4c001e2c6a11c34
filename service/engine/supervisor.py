"""The limit supervisor: judged on every sample block, independent of the step logic.

The runner passes every block it reads through ``Supervisor.check`` before a step handler sees it,
so no step can starve the supervision. A warning becomes an event; an alarm raises ``LimitAlarm``,
which the runner turns into an aborted run through ``safe_stop()``. Work is whole-array numpy per
block, never per sample in Python.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sequences.envelope import RatingsLike
from service.bench.port import RPM_TO_RAD_S, SampleBlock


def _peak(values: NDArray[np.float64]) -> float:
    """max |values| from two reductions (no array of magnitudes); NaN if any value is NaN,
    -inf for no values."""
    if not values.size:
        return -math.inf
    return max(float(values.max()), -float(values.min()))


class LimitAlarm(Exception):
    """A limit was exceeded: the run must stop safely. Carries what, how much and when."""

    def __init__(
        self,
        limit: str,
        value: float,
        threshold: float,
        t_s: float,
        unit: str,
        message: str | None = None,
    ) -> None:
        super().__init__(
            message
            or f"{limit}: {value:.6g} {unit} exceeds the alarm limit {threshold:.6g} {unit} "
            f"at bench time {t_s:.3f} s"
        )
        self.limit = limit
        self.value = value
        self.threshold = threshold
        self.t_s = t_s
        self.unit = unit

    def data(self) -> dict[str, Any]:
        return {
            "limit": self.limit,
            "value": self.value,
            "threshold": self.threshold,
            "t_s": self.t_s,
            "unit": self.unit,
        }


#: channels whose silence is a stale-data alarm (each one guards a limit)
WATCHED_CHANNELS: tuple[str, ...] = ("speed_rpm", "torque_nm", "winding_temp_c", "housing_temp_c")


@dataclass(frozen=True)
class LimitWarning:
    limit: str
    value: float
    threshold: float
    t_s: float
    unit: str

    def message(self) -> str:
        return (
            f"{self.limit}: {self.value:.6g} {self.unit} above the warning level "
            f"{self.threshold:.6g} {self.unit} at bench time {self.t_s:.3f} s"
        )

    def data(self) -> dict[str, Any]:
        return {
            "limit": self.limit,
            "value": self.value,
            "threshold": self.threshold,
            "t_s": self.t_s,
            "unit": self.unit,
        }


@dataclass(frozen=True)
class Limit:
    """Warning and alarm thresholds on a non-negative quantity (magnitudes are compared)."""

    warn: float
    alarm: float
    unit: str


#: warning level / rating: above the noise of a point commanded at the rating (the shipped map at
#: 2000 rpm peaks at 2014.7 rpm on the simulated bench: 1.007 x), below the alarm (1.05, 1.10)
WARNING_MARGIN: dict[str, float] = {
    "max_speed_rpm": 1.02,
    "max_torque_nm": 1.05,
    "max_power_w": 1.05,
}


@dataclass(frozen=True)
class Limits:
    """Every limit the supervisor judges. Build it with ``from_ratings``."""

    over_speed: Limit
    over_torque: Limit
    over_power: Limit
    over_temp_winding: Limit
    over_temp_housing: Limit
    tracking_error: Limit  # |speed - speed command|, rpm
    tracking_hold_s: float = 0.5  # the tracking error must persist this long to count
    stale_after_s: float = 0.5  # no finite sample for this long -> stale data alarm

    @staticmethod
    def from_ratings(
        ratings: RatingsLike, sequence_limits: dict[str, float] | None = None
    ) -> Limits:
        """Alarms slightly above the rating (measurement noise and transients at a rated point
        must not trip) and warnings between the two (``WARNING_MARGIN``: a rated point's noise
        stays below them, a drift towards the alarm does not); a sequence's own tighter limits
        become alarms, with the warning at the same fraction of them."""
        seq = {k: v for k, v in (sequence_limits or {}).items() if v is not None}

        def lim(key: str, rating: float, unit: str, margin: float) -> Limit:
            alarm = rating * margin
            if key in seq:
                alarm = min(alarm, float(seq[key]))
            warn = WARNING_MARGIN[key]
            return Limit(warn=min(rating * warn, alarm * warn / margin), alarm=alarm, unit=unit)

        tracking = float(seq.get("max_speed_error_rpm", 0.1 * ratings.max_speed_rpm))
        return Limits(
            over_speed=lim("max_speed_rpm", ratings.max_speed_rpm, "rpm", 1.05),
            over_torque=lim("max_torque_nm", ratings.max_torque_nm, "N m", 1.10),
            over_power=lim("max_power_w", ratings.max_power_w, "W", 1.10),
            over_temp_winding=Limit(
                warn=min(ratings.max_winding_temp_c, seq.get("max_winding_temp_c", math.inf))
                - 10.0,
                alarm=min(ratings.max_winding_temp_c, seq.get("max_winding_temp_c", math.inf)),
                unit="C",
            ),
            over_temp_housing=Limit(
                warn=min(ratings.max_housing_temp_c, seq.get("max_housing_temp_c", math.inf))
                - 10.0,
                alarm=min(ratings.max_housing_temp_c, seq.get("max_housing_temp_c", math.inf)),
                unit="C",
            ),
            tracking_error=Limit(warn=0.5 * tracking, alarm=tracking, unit="rpm"),
        )


@dataclass
class Supervisor:
    """Judges each block against ``limits``. Keeps the little state that spans blocks: how long
    the tracking error has persisted, when the last finite sample arrived, which warnings are
    active (a warning is reported when it starts, not on every block)."""

    limits: Limits
    #: channels the bench does not measure (NaN): neither stale nor judged
    unavailable: frozenset[str] = frozenset()
    _tracking_run_s: float = 0.0
    _last_good_t_s: dict[str, float] = field(default_factory=dict)
    _active_warnings: set[str] = field(default_factory=set)

    def check(self, block: SampleBlock) -> list[LimitWarning]:
        """Raise ``LimitAlarm`` on an alarm; return the warnings that started in this block."""
        if len(block) == 0:
            return []
        t = block.t_s
        self._check_stale(block)
        started: list[LimitWarning] = []
        for name, values, limit in self._quantities(block):
            peak = _peak(values)
            if peak <= limit.warn:
                # the common block: every sample finite and below the warning level, known from
                # two reductions (a NaN or a sample above it fails the comparison: judged below)
                self._active_warnings.discard(name)
                continue
            mags = np.abs(values)
            finite = np.isfinite(mags)
            if not finite.any():
                continue
            over_alarm = finite & (mags > limit.alarm)
            if over_alarm.any():
                i = int(np.argmax(over_alarm))
                raise LimitAlarm(name, float(mags[i]), limit.alarm, float(t[i]), limit.unit)
            over_warn = finite & (mags > limit.warn)
            if over_warn.any():
                if name not in self._active_warnings:
                    i = int(np.argmax(over_warn))
                    started.append(
                        LimitWarning(name, float(mags[i]), limit.warn, float(t[i]), limit.unit)
                    )
                    self._active_warnings.add(name)
            else:
                self._active_warnings.discard(name)
        self._check_tracking(block)
        return started

    def clear_of(self, peak: Mapping[str, float]) -> bool:
        """True if bounds on every sample of a span (``peak``: the largest ``|value|`` of each
        channel, and ``speed_error_rpm``) keep every quantity below its warning level and the
        tracking error below its alarm: then ``check`` on the span's samples would raise
        nothing and report nothing, whatever they are (``sim.fastpath``). A missing bound is
        not clear."""
        lim = self.limits
        try:
            bounds = (
                (peak["speed_rpm"], lim.over_speed.warn),
                (peak["torque_nm"], lim.over_torque.warn),
                (peak["torque_nm"] * peak["speed_rpm"] * RPM_TO_RAD_S, lim.over_power.warn),
                (peak["winding_temp_c"], lim.over_temp_winding.warn),
                (peak["housing_temp_c"], lim.over_temp_housing.warn),
                (peak["speed_error_rpm"], lim.tracking_error.alarm),
            )
        except KeyError:
            return False
        return all(value <= level for value, level in bounds)

    def passed(self, t_end_s: float) -> None:
        """A span judged ``clear_of`` ended at ``t_end_s``: what ``check`` on its samples would
        have left behind (no warning active, no tracking error running, every watched channel
        fresh at its end)."""
        self._active_warnings.clear()
        self._tracking_run_s = 0.0
        for name in WATCHED_CHANNELS:
            if name not in self.unavailable:
                self._last_good_t_s[name] = t_end_s

    def _quantities(self, block: SampleBlock) -> Iterator[tuple[str, NDArray[np.float64], Limit]]:
        ch = block.channels
        lim = self.limits
        if "speed_rpm" in ch:
            yield "over_speed", ch["speed_rpm"], lim.over_speed
        if "torque_nm" in ch:
            yield "over_torque", ch["torque_nm"], lim.over_torque
        if "speed_rpm" in ch and "torque_nm" in ch:
            torque, speed = ch["torque_nm"], ch["speed_rpm"]
            # |T n| <= max|T| max|n|: a bound below the warning level needs no product array
            bound = _peak(torque) * _peak(speed) * RPM_TO_RAD_S
            if bound <= lim.over_power.warn:
                yield "over_power", torque[:0], lim.over_power
            else:
                yield "over_power", torque * speed * RPM_TO_RAD_S, lim.over_power
        if "winding_temp_c" in ch:
            yield "over_temperature_winding", ch["winding_temp_c"], lim.over_temp_winding
        if "housing_temp_c" in ch:
            yield "over_temperature_housing", ch["housing_temp_c"], lim.over_temp_housing

    def _check_stale(self, block: SampleBlock) -> None:
        """Every watched channel must be present, and must deliver a finite sample at least
        every ``stale_after_s``: a dead sensor would otherwise blind its limit for good."""
        t_end = float(block.t_s[-1])
        for name in WATCHED_CHANNELS:
            if name in self.unavailable:
                continue
            values = block.channels.get(name)
            if values is None:
                raise LimitAlarm(
                    "stale_data",
                    0.0,
                    0.0,
                    t_end,
                    "",
                    message=f"stale_data: the bench delivered no {name!r} channel at bench time "
                    f"{t_end:.3f} s (watched: {', '.join(WATCHED_CHANNELS)})",
                )
            if values.size and math.isfinite(values[-1]):  # the common case, without a mask
                self._last_good_t_s[name] = float(block.t_s[-1])
                continue
            good = np.flatnonzero(np.isfinite(values))
            if good.size:
                self._last_good_t_s[name] = float(block.t_s[good[-1]])
                continue
            since = self._last_good_t_s.setdefault(name, float(block.t_s[0]))
            silent_s = t_end - since
            if silent_s >= self.limits.stale_after_s:
                raise LimitAlarm(
                    "stale_data",
                    silent_s,
                    self.limits.stale_after_s,
                    t_end,
                    "s",
                    message=f"stale_data: no finite {name} sample for {silent_s:.3f} s (limit "
                    f"{self.limits.stale_after_s:g} s) at bench time {t_end:.3f} s",
                )

    def _check_tracking(self, block: SampleBlock) -> None:
        ch = block.channels
        if "speed_rpm" not in ch or "speed_cmd_rpm" not in ch:
            return
        speed, cmd = ch["speed_rpm"], ch["speed_cmd_rpm"]
        # |speed - cmd| <= max(speed) - min(cmd) and max(cmd) - min(speed): no sample over the
        # limit when both bounds are (a NaN fails the comparison and is judged below)
        reach = max(float(speed.max()) - float(cmd.min()), float(cmd.max()) - float(speed.min()))
        if reach <= self.limits.tracking_error.alarm:
            self._tracking_run_s = 0.0
            return
        err = np.abs(speed - cmd)
        over = np.isfinite(err) & (err > self.limits.tracking_error.alarm)
        t = block.t_s
        dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
        if not over.any():
            self._tracking_run_s = 0.0
            return
        # longest run of consecutive violations, carrying the run that ended the last block
        idx = np.flatnonzero(~over)
        edges = np.concatenate(([-1], idx, [len(over)]))
        runs = np.diff(edges) - 1
        first_run = runs[0] * dt + self._tracking_run_s
        longest = max(first_run, float(runs.max()) * dt)
        if longest >= self.limits.tracking_hold_s:
            raise LimitAlarm(
                "tracking_error",
                float(err[over].max()),
                self.limits.tracking_error.alarm,
                float(t[-1]),
                "rpm",
            )
        # carry the violation still running at the end of this block into the next one
        self._tracking_run_s = first_run if idx.size == 0 else float(runs[-1]) * dt
