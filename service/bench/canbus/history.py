"""What a CAN bench received (and sent) on bench time, kept until ``read`` resamples it.

Every channel is a :class:`Series` of values time-stamped in bench time: the measurements,
appended by the receive thread as frames arrive, and the command channels
(``drive_torque_cmd_nm``, ``speed_cmd_rpm``: the values actually sent, ramped, clamped and
zero once stopped), appended by the transmit thread per frame. ``read`` holds them onto its
regular grid (sample and hold: the last value at or before each grid time, NaN before the
first), marks per channel which grid samples are fresh arrivals (a value came in the grid
interval ending there; the others are held copies), and trims what it no longer needs.
Whoever reads (or does not), at most ``HISTORY_S`` is kept; a ``read`` that resumes before what
is kept is a ``read_overrun``.

Not thread-safe by itself: the bench's lock guards it.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping

import numpy as np
from numpy.typing import NDArray

#: how long received frames are kept for ``read`` (the engine reads every 50-200 ms)
HISTORY_S = 60.0
#: the history is bounded every this many frames, once it spans 1.5 x ``HISTORY_S``
BOUND_EVERY_FRAMES = 1024
#: the channels of what the bench sent
SENT_CHANNELS = ("drive_torque_cmd_nm", "speed_cmd_rpm")


class Series:
    """Time-stamped values of one channel."""

    __slots__ = ("t", "v")

    def __init__(self) -> None:
        self.t: list[float] = []
        self.v: list[float] = []

    def append(self, t_s: float, value: float) -> None:
        self.t.append(t_s)
        self.v.append(value)

    def hold(
        self, grid: NDArray[np.float64], t_prev_s: float
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Sample and hold onto ``grid``: the last value at or before each grid time, and which
        grid samples are fresh (a value arrived after the previous grid time, ``t_prev_s``
        before the first: the one that ends the previous read)."""
        if not self.t:
            return np.full(grid.shape, np.nan), np.zeros(grid.shape, dtype=np.bool_)
        t = np.asarray(self.t)
        v = np.asarray(self.v)
        idx = np.searchsorted(t, grid, side="right") - 1
        safe = np.maximum(idx, 0)
        out = v[safe]
        out[idx < 0] = np.nan
        prev = np.concatenate(([t_prev_s], grid[:-1]))
        fresh = (idx >= 0) & (t[safe] > prev)
        return out, fresh

    def trim_before(self, t_s: float) -> None:
        """Drop values no longer needed to hold at ``t_s`` and later."""
        k = int(np.searchsorted(np.asarray(self.t), t_s, side="right")) - 1
        if k > 0:
            del self.t[:k]
            del self.v[:k]


class History:
    """The measured channels of a profile and the sent command channels."""

    def __init__(self, measurements: Iterable[str]) -> None:
        self.measured: dict[str, Series] = {ch: Series() for ch in measurements}
        self.sent: dict[str, Series] = {ch: Series() for ch in SENT_CHANNELS}
        #: bench time before which values may have been dropped
        self.start_s = 0.0
        self._frames = 0

    def _all(self) -> Iterator[Series]:
        yield from self.measured.values()
        yield from self.sent.values()

    def add_frame(self, t_s: float, channels: Mapping[str, float]) -> None:
        """The channels one received frame carries; every ``BOUND_EVERY_FRAMES`` frames, what
        is older than ``HISTORY_S`` goes (if nobody reads, memory stays bounded)."""
        for ch, v in channels.items():
            self.measured[ch].append(t_s, v)
        self._frames += 1
        if self._frames % BOUND_EVERY_FRAMES == 0:
            first = next(iter(self.measured.values())).t
            if first and first[-1] - first[0] > 1.5 * HISTORY_S:
                self.drop_before(t_s - HISTORY_S)

    def add_sent(self, t_s: float, drive_torque_nm: float, speed_rpm: float) -> None:
        self.sent["drive_torque_cmd_nm"].append(t_s, drive_torque_nm)
        self.sent["speed_cmd_rpm"].append(t_s, speed_rpm)

    def hold(
        self, grid: NDArray[np.float64], t_prev_s: float
    ) -> tuple[dict[str, NDArray[np.float64]], dict[str, NDArray[np.bool_]]]:
        """Every channel held onto ``grid`` (the measured ones, then the sent ones), and per
        channel which grid samples are fresh arrivals (``Series.hold``)."""
        values: dict[str, NDArray[np.float64]] = {}
        fresh: dict[str, NDArray[np.bool_]] = {}
        for ch, s in (*self.measured.items(), *self.sent.items()):
            values[ch], fresh[ch] = s.hold(grid, t_prev_s)
        return values, fresh

    def trim_before(self, t_s: float) -> None:
        """Drop what a read from ``t_s`` on no longer needs."""
        for s in self._all():
            s.trim_before(t_s)

    def drop_before(self, t_s: float) -> None:
        """Drop what is older than ``t_s``, whether it was read or not."""
        self.trim_before(t_s)
        self.start_s = max(self.start_s, t_s)

    def clear(self) -> None:
        """Drop every value received and sent (an operator reset: nothing before it is data)."""
        for s in self._all():
            s.t.clear()
            s.v.clear()

    def shift(self, dt_s: float) -> None:
        """Bench time moved ``dt_s`` later (its origin was set): restamp what is kept."""
        for s in self._all():
            s.t = [t - dt_s for t in s.t]
