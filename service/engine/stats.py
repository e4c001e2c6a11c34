"""The statistics the engine's detectors share, written once: block means carried across
blocks, the least-squares line fit, and window statistics.

``SteadyDetector`` (``steady.py``) fits lines to the moving window of every channel at once;
``ThermalEquilibrium`` (``thermal.py``) fits one line per IEC interval to the temperature means.
Both decimate with ``BinMeans``. Whole-array numpy, no Python loop over samples.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from service.bench.port import SampleBlock
from service.engine.records import ChannelStats

FloatArray = NDArray[np.float64]
Source = Literal["channels", "truth"]

__all__ = [
    "BinMeans",
    "FloatArray",
    "LineFit",
    "Source",
    "fit_lines",
    "line_gradient_per_s",
    "slope_resolution_per_s",
    "window_stats",
]


# --- block means across block boundaries ------------------------------------------------------


class BinMeans:
    """Means over consecutive spans of ``span_s`` bench time, carried across blocks.

    Bins are laid on the bench clock from the first sample (bin ``b`` covers
    ``[t0 + b span_s, t0 + (b + 1) span_s)``). A bin is emitted once it is complete: when a later
    sample has been seen, or when its last sample reaches the end of the bin. Only the samples of
    the one incomplete bin are kept between calls.
    """

    def __init__(self, span_s: float, rows: int) -> None:
        if not (span_s > 0 and math.isfinite(span_s)):
            raise ValueError(f"span_s must be a positive number of seconds, got {span_s!r}")
        self.span_s = float(span_s)
        self._rows = rows
        self._t0: float | None = None
        self._dt_s = math.nan
        self._pend: list[tuple[FloatArray, FloatArray]] = []  # chunks of the incomplete bin
        self._pend_n = 0
        self._pend_first_s = math.nan

    @property
    def pending(self) -> bool:
        """Samples of an incomplete bin are held."""
        return self._pend_n > 0

    @property
    def dt_s(self) -> float:
        """Sample interval estimated from the data (NaN before two samples were seen)."""
        return self._dt_s

    def _bin(self, t: float) -> int:
        assert self._t0 is not None
        # The 1e-6 guards against t = t0 + k dt landing a hair below a bin edge in floating point.
        return math.floor((t - self._t0) / self.span_s + 1e-6)

    def _empty(self) -> tuple[FloatArray, FloatArray]:
        return np.empty(0), np.empty((self._rows, 0))

    def push(self, t_s: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Add samples (``y`` has shape ``(rows, n)``); return the completed bins.

        Returns ``(t_mean_s, y_mean)``: the mean time of each completed bin and the means of each
        row, shape ``(rows, bins)``.
        """
        n = int(t_s.size)
        if n == 0:
            return self._empty()
        if self._t0 is None:
            self._t0 = float(t_s[0])
        first_s = self._pend_first_s if self._pend_n else float(t_s[0])
        total = self._pend_n + n
        last_s = float(t_s[-1])
        if total >= 2:  # mean interval: cheap, and exact for the regular sampling of a bench
            self._dt_s = (last_s - first_s) / (total - 1)
        dt = self._dt_s if math.isfinite(self._dt_s) else 0.0
        b_last = self._bin(last_s)
        last_complete = dt > 0 and last_s + 1.5 * dt >= self._t0 + (b_last + 1) * self.span_s
        if not last_complete and self._bin(first_s) == b_last:
            # Fast path: everything still falls in one incomplete bin.
            self._pend.append((t_s, y))
            self._pend_first_s = first_s
            self._pend_n = total
            return self._empty()
        if self._pend:
            t_all = np.concatenate([c[0] for c in self._pend] + [t_s])
            y_all = np.concatenate([c[1] for c in self._pend] + [y], axis=1)
        else:
            t_all, y_all = t_s, y
        bins = np.floor((t_all - self._t0) / self.span_s + 1e-6).astype(np.int64)
        starts = np.concatenate(([0], np.flatnonzero(np.diff(bins)) + 1))
        n_done = starts.size if last_complete else starts.size - 1
        end = t_all.size if last_complete else int(starts[-1])
        self._pend = [] if last_complete else [(t_all[end:], y_all[:, end:])]
        self._pend_n = t_all.size - end
        self._pend_first_s = float(t_all[end]) if self._pend_n else math.nan
        if n_done == 0:
            return self._empty()
        starts_done = starts[:n_done]
        counts = np.diff(np.append(starts_done, end)).astype(np.float64)
        t_mean = np.add.reduceat(t_all[:end], starts_done) / counts
        y_mean = np.add.reduceat(y_all[:, :end], starts_done, axis=1) / counts
        return t_mean, y_mean


# --- the least-squares line ----------------------------------------------------------------------


@dataclass(frozen=True)
class LineFit:
    """A least-squares line ``y = mean + slope_per_s (t - mean(t))`` per row, with

    ``residual_std = sqrt(RSS / (n - 2))`` (the scatter about the line) and
    ``slope_se = sqrt(RSS / (n - 2) / S_tt)``, ``S_tt = sum (t - mean(t))^2`` (the slope's
    standard error). NaN where undefined: the mean without samples, the slope with fewer than
    two distinct times, the scatter and the standard error with fewer than three samples.
    """

    mean: FloatArray
    slope_per_s: FloatArray
    residual_std: FloatArray
    slope_se: FloatArray
    n: int  # samples per row


def fit_lines(t_s: FloatArray, y: FloatArray) -> LineFit:
    """The least-squares line of each row of ``y`` (shape ``(rows, n)``) against ``t_s``."""
    n = int(t_s.size)
    rows = y.shape[0]
    nan = np.full(rows, np.nan)
    if n == 0:
        return LineFit(nan, nan.copy(), nan.copy(), nan.copy(), 0)
    mean = y.mean(axis=1)
    tc = t_s - t_s.mean()
    s_tt = float(tc @ tc)
    if n < 2 or not s_tt > 0:
        return LineFit(mean, nan, nan.copy(), nan.copy(), n)
    yc = y - mean[:, None]
    slope = (yc @ tc) / s_tt
    if n < 3:
        return LineFit(mean, slope, nan, nan.copy(), n)
    resid = yc - slope[:, None] * tc
    var = np.einsum("ij,ij->i", resid, resid) / (n - 2)
    return LineFit(mean, slope, np.sqrt(var), np.sqrt(var / s_tt), n)


def line_gradient_per_s(t_s: FloatArray, y: FloatArray) -> float:
    """Least-squares slope of one series ``y`` against ``t_s`` (NaN with fewer than two points)."""
    return float(fit_lines(t_s, y[None, :]).slope_per_s[0])


def slope_resolution_per_s(noise_std: float, window_s: float, rate_hz: float) -> float:
    """Standard error of the least-squares slope of white noise over a window (units per second).

    ``noise_std * sqrt(12 / (rate_hz * window_s**3))`` (for ``n = rate_hz * window_s`` samples).
    A channel's ``max_slope_per_s`` should be several times this (steady points pass), and a drift
    the criteria must catch should exceed ``max_slope_per_s`` by several times it too.
    """
    n = rate_hz * window_s
    return float(noise_std * math.sqrt(12.0 / (n * window_s**2)))


# --- window statistics ---------------------------------------------------------------------------


def window_stats(
    block: SampleBlock, channels: Sequence[str], *, source: Source = "channels"
) -> dict[str, ChannelStats]:
    """Mean, standard deviation (n - 1), min, max and n of each channel over the block: over
    the samples that arrived (``SampleBlock.fresh_values``), so ``n`` counts real samples.

    ``source="truth"`` uses the noise-free arrays (the simulator's, every sample), for
    benchmarks.
    """
    arrays = block.channels if source == "channels" else block.truth
    out: dict[str, ChannelStats] = {}
    for name in channels:
        if name not in arrays:
            raise ValueError(
                f"channel {name!r} is not in the block's {source} "
                f"(available: {', '.join(sorted(arrays)) or 'none'})"
            )
        y = np.asarray(
            block.fresh_values(name) if source == "channels" else arrays[name], dtype=np.float64
        )
        n = int(y.size)
        if n == 0:
            out[name] = ChannelStats(math.nan, math.nan, math.nan, math.nan, 0)
            continue
        out[name] = ChannelStats(
            mean=float(y.mean()),
            std=float(y.std(ddof=1)) if n > 1 else 0.0,
            min=float(y.min()),
            max=float(y.max()),
            n=n,
        )
    return out
