"""Steady-state detection for ``wait_steady``, fed one sample block at a time.

Two tests, chosen per sequence by ``SteadyCriteria.method`` and combined per channel:

``r_test``
    The Cao-Rhinehart ratio-of-variances statistic (Cao & Rhinehart 1995, J. Process Control
    5(6) 363-374), exponentially filtered, evaluated on means over ``r_sample_s``::

        X_f,i  = l1 X_i + (1 - l1) X_f,i-1                      (filtered value)
        v2_f,i = l2 (X_i - X_f,i-1)^2 + (1 - l2) v2_f,i-1       (filtered squared deviation)
        d2_f,i = l3 (X_i - X_i-1)^2 + (1 - l3) d2_f,i-1         (filtered squared difference)
        R_i    = (2 - l1) v2_f,i / d2_f,i

    At steady state with white noise ``E[R] = 1``; a trend inflates ``v2`` much more than ``d2``.
    The channel passes when ``R < r_critical``. Raw 1 kHz samples would drown any slow transient
    in white noise (``d2`` is then pure noise and ``R`` stays near 1), hence the means.

``slope``
    A moving window over the last ``window_s`` of raw samples: the least-squares slope must be at
    most ``max_slope_per_s`` in magnitude and the standard deviation of the residuals about that
    line at most ``band``. This is what catches slow (thermal) drift, which the R-test misses.

``combined`` (the default) requires both, and bounds the R-test's memory by the window: the R
    filters are started afresh at the oldest mean of the moving window (at least the warm-up
    count of means) on every update, so both tests judge the same span of data. The textbook
    filters remember a transient of size ``J`` for about ``r_sample_s ln(J^2 / s_m^2) / l2``
    (``s_m`` the noise of the means: 5 s for a 20 rpm dip at 0.07 rpm), long after the window
    test has let it go and the true signal has settled; bounded, R forgets it as soon as it
    leaves the window. A point is steady when every channel is.

Every channel is judged on the samples that arrived (``SampleBlock.fresh``: a CAN channel's
frames, not their copies held onto the 1 ms grid), with its own means, filters and window; a
channel that does not move at all (``d2 = 0``) has ``R = 1``; with the bench's resolution, a
band is judged as ``hypot(band, q/2)`` (``docs/steady-state.md``, "Coarse and slow signals").

Work per block is whole-array numpy/scipy per channel (a loop over the few channels, never over
samples): the three filters are first-order recursions (``_first_order``: LAPACK's banded
triangular solve, the same arithmetic as ``scipy.signal.lfilter``, without importing
``scipy.signal``, which costs a CLI process 0.5-1.4 s), with their state carried across blocks
(``r_test``: the textbook statistic, whose memory of a transient decays as ``(1 - l2)^n``) or
over the window's means afresh (``combined``: 20 means by default); the means (``BinMeans``)
and the window's line fits (``fit_lines``) are in ``stats.py``.
See ``docs/steady-state.md`` for the defaults and the critical value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from dataclasses import field as dc_field
from typing import Any

import numpy as np
from scipy.linalg.lapack import dtbtrs

from sequences.steps import SteadyCriteria
from service.bench.port import SampleBlock
from service.engine.stats import BinMeans, FloatArray, LineFit, Source, fit_lines
from service.jsonsafe import finite_or_none

__all__ = [
    "ChannelVerdict",
    "RState",
    "SteadyDetector",
    "SteadyStatus",
    "r_statistic",
]


# --- the R-statistic ---------------------------------------------------------------------------


def _first_order(gain: float, x: FloatArray, y_prev: FloatArray, pole: float) -> FloatArray:
    """``y[:, i] = gain x[:, i] + pole y[:, i-1]`` along each row of ``x``, ``y[:, -1] = y_prev``.

    The recursion is the forward substitution of the unit lower-bidiagonal system
    ``y[i] - pole y[i-1] = b[i]`` (``b = gain x``, ``b[0] += pole y_prev``), which LAPACK's
    ``dtbtrs`` performs in the order ``lfilter([gain], [1, -pole], x, zi=pole y_prev)`` does:
    the results agree to the last bit or two (``tests/unit/test_steady.py``), every row in one
    call (the rows are its right-hand sides).
    """
    n = x.shape[1]
    band = np.empty((2, n))
    band[0] = 1.0  # the unit diagonal (not read with diag="U")
    band[1] = -pole  # the sub-diagonal
    rhs = gain * x.T
    rhs[0] += pole * y_prev
    y, info = dtbtrs(band, rhs, uplo="L", diag="U")
    if info != 0:  # pragma: no cover - a unit diagonal is never singular
        raise ArithmeticError(f"dtbtrs failed (info {info}) on a first-order filter")
    out: FloatArray = np.ascontiguousarray(y.T)
    return out


@dataclass(frozen=True)
class RState:
    """Filter state of the R-statistic per channel, carried from one call to the next."""

    x_f: FloatArray  # filtered value X_f,i
    v2_f: FloatArray  # filtered squared deviation from the previous filtered value
    d2_f: FloatArray  # filtered squared difference of successive values
    x_last: FloatArray  # the last value X_i (for the next difference)
    n: int  # values seen so far


def r_statistic(
    x: FloatArray,
    lambdas: tuple[float, float, float] = (0.2, 0.1, 0.1),
    state: RState | None = None,
) -> tuple[FloatArray, RState]:
    """Cao-Rhinehart R for each value of ``x`` (shape ``(channels, n)``), continuing ``state``.

    Without a state the first value initialises the filters (``X_f = X_0``, ``v2 = d2 = 0``) and
    its ``R`` is NaN. Splitting ``x`` into pieces and carrying the state gives the same result as
    one call on the whole: the filters start from the state. With ``l2 == l3`` the zero start
    biases ``v2`` and ``d2`` by the same factor, so their ratio is unbiased from the start (only
    noisier).
    """
    l1, l2, l3 = lambdas
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    r_first: FloatArray | None = None
    if state is None:
        if x.shape[1] == 0:
            raise ValueError("r_statistic needs at least one value to start from")
        x0 = x[:, 0].copy()
        zeros = np.zeros_like(x0)
        state = RState(x_f=x0, v2_f=zeros, d2_f=zeros.copy(), x_last=x0, n=1)
        r_first = np.full((x.shape[0], 1), np.nan)
        x = x[:, 1:]
    if x.shape[1] == 0:
        r = r_first if r_first is not None else np.empty((x.shape[0], 0))
        return r, state
    x_f = _first_order(l1, x, state.x_f, 1.0 - l1)  # X_f,i = l1 X_i + (1 - l1) X_f,i-1
    x_f_prev = np.concatenate((state.x_f[:, None], x_f[:, :-1]), axis=1)
    v2_f = _first_order(l2, (x - x_f_prev) ** 2, state.v2_f, 1.0 - l2)
    x_prev = np.concatenate((state.x_last[:, None], x[:, :-1]), axis=1)
    d2_f = _first_order(l3, (x - x_prev) ** 2, state.d2_f, 1.0 - l3)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = (2.0 - l1) * v2_f / d2_f
    # A channel that has not moved at all (a coarse signal at a still point): every successive
    # difference was exactly 0, so d2 = 0 and v2 is at most the filter's rounding (1e-17), and
    # 0/0 (or x/0) would fail every test. No difference and no deviation is no trend: R = 1.
    r = np.where(d2_f == 0.0, 1.0, r)
    new_state = RState(
        x_f=x_f[:, -1].copy(),
        v2_f=v2_f[:, -1].copy(),
        d2_f=d2_f[:, -1].copy(),
        x_last=x[:, -1].copy(),
        n=state.n + x.shape[1],
    )
    if r_first is not None:
        r = np.concatenate((r_first, r), axis=1)
    return r, new_state


# --- the detector --------------------------------------------------------------------------------


@dataclass(frozen=True)
class ChannelVerdict:
    """One channel's statistics at one update, and which tests it passed."""

    channel: str
    mean: float
    slope_per_s: float
    residual_std: float
    r_value: float
    max_slope_per_s: float
    band: float
    passed_slope: bool
    passed_band: bool
    passed_r: bool
    passed: bool  # the tests of the criteria's method, all passed (and enough data)
    resolution_step: float = 0.0  # the channel's quantisation step (``band`` includes q/2)
    n: int = 0  # samples of the channel in the window: those that arrived
    r_means: int = 0  # means the R-test judged (in the window: combined)

    def to_dict(self) -> dict[str, Any]:
        return {
            "mean": finite_or_none(self.mean),
            "slope_per_s": finite_or_none(self.slope_per_s),
            "residual_std": finite_or_none(self.residual_std),
            "r_value": finite_or_none(self.r_value),
            "max_slope_per_s": self.max_slope_per_s,
            "band": self.band,
            "resolution_step": self.resolution_step,
            "passed_slope": self.passed_slope,
            "passed_band": self.passed_band,
            "passed_r": self.passed_r,
            "passed": self.passed,
            "n": self.n,
            "r_means": self.r_means,
        }


@dataclass(frozen=True)
class SteadyStatus:
    """The detector's verdict after one block.

    ``ready``: enough data for the method (the window is full; the R filters have warmed up).
    ``steady``: ready and every channel passed.
    ``window_steady``: the window is full and every channel passed slope and band, whatever the
    method. On the oracle (``source="truth"``) this is the physical question "were the true
    signals steady?", free of the R-statistic's noise: use it to count false-steady decisions.
    """

    steady: bool
    ready: bool
    t_s: float
    channels: Mapping[str, ChannelVerdict]
    window_steady: bool = False


def _check_criteria(c: SteadyCriteria) -> None:
    def fail(field: str, value: object, limit: str) -> None:
        raise ValueError(f"SteadyCriteria.{field} = {value!r}: must be {limit}")

    if not c.channels:
        fail("channels", c.channels, "at least one channel criterion")
    if c.method not in ("r_test", "slope", "combined"):
        fail("method", c.method, "one of r_test, slope, combined")
    for field in ("window_s", "r_sample_s"):
        v = getattr(c, field)
        if not (math.isfinite(v) and v > 0):
            fail(field, v, "a positive number of seconds")
    for field in ("r_lambda1", "r_lambda2", "r_lambda3"):
        v = getattr(c, field)
        if not (0.0 < v <= 1.0):
            fail(field, v, "in (0, 1]")
    if not (math.isfinite(c.r_critical) and c.r_critical > 1.0):
        fail("r_critical", c.r_critical, "a finite number above 1 (R is about 1 at steady state)")
    seen: set[str] = set()
    for i, ch in enumerate(c.channels):
        if ch.channel in seen:
            fail(f"channels[{i}].channel", ch.channel, "unique")
        seen.add(ch.channel)
        for field in ("max_slope_per_s", "band"):
            v = getattr(ch, field)
            if not (math.isfinite(v) and v > 0):
                fail(f"channels[{i}].{field}", v, "a positive finite number")


@dataclass
class _Stream:
    """What the detector keeps of a group of channels: bin means, R filters, moving window.

    The channels that are fresh at every sample (the simulator's) share one stream, all rows at
    once; a channel that marks its arrivals (``SampleBlock.fresh``: a CAN channel) has a stream
    of its own, fed only the samples that arrived: a channel a CAN bench reports every 100 ms
    and holds onto the 1 ms grid gives one value per 100 ms, not 100 copies of it (whose means
    would share values, shrink the successive differences and inflate R; whose window would
    count 1,000 samples where 10 arrived).
    """

    rows: tuple[int, ...]  # the channels' indices in the criteria
    masked: bool  # fed its channel's arrivals only (one row)
    bins: BinMeans
    r_state: RState | None = None
    r_buf: FloatArray = dc_field(default_factory=lambda: np.empty((0, 0)))
    r_last: FloatArray = dc_field(default_factory=lambda: np.empty(0))
    r_n: int = 0  # means the R filters have seen (in the window: combined)
    noise_ss: FloatArray = dc_field(default_factory=lambda: np.empty(0))  # oracle
    noise_n: int = 0
    win_t: FloatArray = dc_field(default_factory=lambda: np.empty(0))
    win_y: FloatArray = dc_field(default_factory=lambda: np.empty((0, 0)))

    def __post_init__(self) -> None:
        k = len(self.rows)
        self.r_buf = np.empty((k, 0))
        self.r_last = np.full(k, np.nan)
        self.noise_ss = np.zeros(k)
        self.win_y = np.empty((k, 0))


class SteadyDetector:
    """Decides when the channels of a ``wait_steady`` are steady; fed block by block.

    Make one per ``wait_steady`` (or call ``reset()``) and feed it every block read from the bench
    from the start of the wait. ``update`` returns the verdict at the end of the block. Stop
    feeding at the decision (the first steady block past the step's ``min_s``) and take
    ``evidence()``: it describes the last update.

    Every test runs on the samples that arrived (``SampleBlock.fresh``): the R-test on means of
    a channel's arrivals over ``r_sample_s`` (one arrival per mean where they come slower), the
    window on its arrivals in the last ``window_s``. A channel that does not move at all (a
    coarse signal at a still operating point) is steady: its R is 0/0, taken as 1.

    ``source="truth"`` is the benchmark oracle: the same criteria applied to the noise-free
    ``block.truth`` arrays. Slope and band are judged on the true signals alone; the R-statistic,
    a ratio of noise variances, is undefined without noise, so the oracle uses its expected value
    for the true signal plus the measured noise (``block.channels - block.truth``, as variance of
    the ``r_sample_s`` means): ``R = (2 - l1)(v2_true + w2 2 s2 / (2 - l1)) / (d2_true + w3 2 s2)``
    with ``w2, w3`` the filters' start-up weights.

    ``method="combined"`` runs the R filters over the moving window's means only (see the module
    doc); ``method="r_test"`` keeps the textbook filters, carried from block to block.
    """

    def __init__(
        self,
        criteria: SteadyCriteria,
        *,
        source: Source = "channels",
        resolution: Mapping[str, float] | None = None,
    ) -> None:
        _check_criteria(criteria)
        if source not in ("channels", "truth"):
            raise ValueError(f"source = {source!r}: must be 'channels' or 'truth'")
        self.criteria = criteria
        self.source: Source = source
        self._names = tuple(c.channel for c in criteria.channels)
        self._max_slope = np.array([c.max_slope_per_s for c in criteria.channels])
        # A steady signal quantised in steps q that sits on the edge between two steps
        # alternates between them: its scatter is up to q/2 whatever the process does, so the
        # band is judged as hypot(band, q/2) (the truth has no steps: the declared band).
        steps = (resolution or {}) if source == "channels" else {}
        self._steps = np.array([float(steps.get(n, 0.0)) for n in self._names])
        self._band = np.hypot([c.band for c in criteria.channels], self._steps / 2.0)
        self._lambdas = (criteria.r_lambda1, criteria.r_lambda2, criteria.r_lambda3)
        # R is judged once the slower of the variance filters has seen about one time constant.
        self._r_warmup = math.ceil(1.0 / min(criteria.r_lambda2, criteria.r_lambda3)) + 1
        self.reset()

    def reset(self) -> None:
        """Forget everything seen (a new wait)."""
        self._streams: list[_Stream] = []  # laid out at the first block (``_layout``)
        self._t_first_s = math.nan
        self._t_last_s = math.nan
        self._samples = 0  # grid samples seen (for the grid interval)
        self._t_first_steady_s: float | None = None
        self._status = SteadyStatus(False, False, math.nan, {})

    @property
    def status(self) -> SteadyStatus:
        return self._status

    @property
    def t_first_steady_s(self) -> float | None:
        """Bench time of the first update that was steady (``None`` until then)."""
        return self._t_first_steady_s

    def _r_span(self, stream: _Stream) -> int | None:
        """combined: how many means of the channel the window holds, ``window_s`` over the span
        of one mean (``r_sample_s``, or the channel's arrival interval where it is longer), and
        at least the warm-up count; r_test: ``None`` (the textbook filters, unbounded memory)."""
        c = self.criteria
        if c.method != "combined":
            return None
        dt = stream.bins.dt_s
        span = max(c.r_sample_s, dt) if math.isfinite(dt) else c.r_sample_s
        return max(self._r_warmup, round(c.window_s / span))

    def _check_channels(self, block: SampleBlock) -> None:
        src = block.channels if self.source == "channels" else block.truth
        missing = [n for n in self._names if n not in src]
        if missing:
            hint = (
                " (source='truth' needs a bench that knows the noise-free values: the simulator)"
                if self.source == "truth"
                else ""
            )
            raise ValueError(
                f"steady criteria name channel(s) {missing} that the block's {self.source} lack "
                f"(available: {', '.join(sorted(src)) or 'none'}){hint}"
            )

    def _layout(self, block: SampleBlock) -> list[_Stream]:
        """At the first block: one stream for the channels fresh at every sample, one per
        channel that marks its arrivals (the oracle's truth has none: one stream)."""
        rows = 2 if self.source == "truth" else 1
        span = self.criteria.r_sample_s
        if self.source == "truth":
            marked: list[int] = []
        else:
            marked = [i for i, n in enumerate(self._names) if n in block.fresh]
        grid = tuple(i for i in range(len(self._names)) if i not in marked)
        streams = [_Stream(grid, False, BinMeans(span, rows * len(grid)))] if grid else []
        streams += [_Stream((i,), True, BinMeans(span, rows)) for i in marked]
        return streams

    def _grid_dt_s(self) -> float:
        if self._samples < 2:
            return 0.0
        return (self._t_last_s - self._t_first_s) / (self._samples - 1)

    def update(self, block: SampleBlock) -> SteadyStatus:
        """Add one block; return the verdict at its last sample."""
        if len(block) == 0:
            return self._status
        self._check_channels(block)
        t = np.asarray(block.t_s, dtype=np.float64)
        if math.isnan(self._t_first_s):
            self._t_first_s = float(t[0])
        self._t_last_s = float(t[-1])
        self._samples += int(t.size)
        dt = self._grid_dt_s()
        t_end = self._t_last_s
        w = self.criteria.window_s
        full = dt > 0 and (t_end - self._t_first_s + dt) >= w - 0.5 * dt
        if not self._streams:
            self._streams = self._layout(block)
        k = len(self._names)
        mean, slope, resid_std = np.full(k, np.nan), np.full(k, np.nan), np.full(k, np.nan)
        r_last, r_n, n_win = np.full(k, np.nan), np.zeros(k, dtype=np.int64), [0] * k
        for stream in self._streams:
            names = [self._names[i] for i in stream.rows]
            if self.source == "channels":
                y = np.vstack([np.asarray(block.channels[n], dtype=np.float64) for n in names])
                tt = t
                if stream.masked:
                    mask = block.fresh.get(names[0])
                    if mask is not None:
                        tt, y = t[mask], y[:, mask]
                else:
                    self._check_unmarked(block, names)
                self._update_r(stream, tt, y, None)
            else:
                tt = t
                y = np.vstack([np.asarray(block.truth[n], dtype=np.float64) for n in names])
                measured = (
                    np.vstack([np.asarray(block.channels[n], dtype=np.float64) for n in names])
                    if all(n in block.channels for n in names)
                    else None
                )
                self._update_r(stream, tt, y, measured)
            fit = self._update_window(stream, tt, y, t_end, dt)
            idx = list(stream.rows)
            mean[idx], resid_std[idx] = fit.mean, fit.residual_std
            # slope and scatter are judged together: below three samples (no scatter) neither is
            slope[idx] = fit.slope_per_s if fit.n >= 3 else np.nan
            r_last[idx], r_n[idx] = stream.r_last, stream.r_n
            for i in idx:
                n_win[i] = fit.n

        c = self.criteria
        r_ready_ch = r_n >= self._r_warmup
        r_ready = bool(r_ready_ch.all())
        passed_r = r_ready_ch & (r_last < c.r_critical)  # NaN (no value yet) fails
        with np.errstate(invalid="ignore"):
            passed_slope = full & (np.abs(slope) <= self._max_slope)
            passed_band = full & (resid_std <= self._band)
        if c.method == "r_test":
            ready, passed = r_ready, passed_r
        elif c.method == "slope":
            ready, passed = full, passed_slope & passed_band
        else:
            ready, passed = r_ready and full, passed_r & passed_slope & passed_band
        verdicts = {
            name: ChannelVerdict(
                channel=name,
                mean=float(mean[i]),
                slope_per_s=float(slope[i]),
                residual_std=float(resid_std[i]),
                r_value=float(r_last[i]),
                max_slope_per_s=float(self._max_slope[i]),
                band=float(self._band[i]),
                resolution_step=float(self._steps[i]),
                passed_slope=bool(passed_slope[i]),
                passed_band=bool(passed_band[i]),
                passed_r=bool(passed_r[i]),
                passed=bool(passed[i]),
                n=n_win[i],
                r_means=int(r_n[i]),
            )
            for i, name in enumerate(self._names)
        }
        steady = bool(ready and passed.all())
        if steady and self._t_first_steady_s is None:
            self._t_first_steady_s = t_end
        self._status = SteadyStatus(
            steady=steady,
            ready=bool(ready),
            t_s=t_end,
            channels=verdicts,
            window_steady=bool(full and (passed_slope & passed_band).all()),
        )
        return self._status

    def _check_unmarked(self, block: SampleBlock, names: list[str]) -> None:
        """A channel fresh at every sample when the wait started must stay so (a bench marks
        arrivals from its first block or never)."""
        for n in names:
            mask = block.fresh.get(n)
            if mask is not None and not mask.all():
                raise ValueError(
                    f"channel {n!r}: the block marks arrivals (SampleBlock.fresh) but the first "
                    "block of this wait did not; a bench marks them in every block or in none"
                )

    def _update_r(
        self, s: _Stream, t: FloatArray, y: FloatArray, measured: FloatArray | None
    ) -> None:
        truth = self.source == "truth"
        rows = np.vstack((y, y if measured is None else measured)) if truth else y
        _, means = s.bins.push(t, rows)
        if means.shape[1] == 0:
            return
        if truth:
            k = len(s.rows)
            true_means, meas_means = means[:k], means[k:]
            s.noise_ss = s.noise_ss + np.sum((meas_means - true_means) ** 2, axis=1)
            s.noise_n += means.shape[1]
            means = true_means
        span = self._r_span(s)
        if span is None:
            # r_test: the textbook filters, carried from block to block, unbounded memory
            r, s.r_state = r_statistic(means, self._lambdas, s.r_state)
        else:
            # combined: the filters start afresh at the oldest mean of the window
            s.r_buf = np.concatenate((s.r_buf, means), axis=1)[:, -span:]
            r, s.r_state = r_statistic(s.r_buf, self._lambdas)
        s.r_n = s.r_state.n
        s.r_last = self._oracle_r(s) if truth else r[:, -1]

    def _oracle_r(self, s: _Stream) -> FloatArray:
        l1, l2, l3 = self._lambdas
        st = s.r_state
        assert st is not None
        s2 = s.noise_ss / max(s.noise_n, 1)
        updates = st.n - 1
        w2, w3 = 1.0 - (1.0 - l2) ** updates, 1.0 - (1.0 - l3) ** updates
        num = (2.0 - l1) * st.v2_f + w2 * 2.0 * s2
        den = st.d2_f + w3 * 2.0 * s2
        # Without any noise a perfectly flat true signal has R = 0/0: call it 1 (steady).
        tiny = 1e-300
        flat = (num <= tiny) & (den <= tiny)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(flat, 1.0, num / den)
        return np.asarray(r, dtype=np.float64)

    def _update_window(
        self, s: _Stream, t: FloatArray, y: FloatArray, t_end: float, dt: float
    ) -> LineFit:
        """The line through the channel's samples of the last ``window_s`` (grid interval
        ``dt``: the window holds the samples after ``t_end - window_s + dt / 2``)."""
        if s.win_t.size:
            s.win_t = np.concatenate((s.win_t, t))
            s.win_y = np.concatenate((s.win_y, y), axis=1)
        else:
            s.win_t, s.win_y = t, y
        i0 = int(np.searchsorted(s.win_t, t_end - self.criteria.window_s + 0.5 * dt, side="left"))
        if i0:
            s.win_t = s.win_t[i0:]
            s.win_y = s.win_y[:, i0:]
        return fit_lines(s.win_t, s.win_y)

    def evidence(self) -> dict[str, Any]:
        """What the decision rests on, JSON-serialisable (NaN and infinities become ``None``).

        The statistics are those of the last update: at the decision if the caller stops feeding
        blocks once ``steady`` is true (as the engine does). ``t_decision_s`` is that update's
        time if it was steady, else ``None``; ``t_first_steady_s`` the first steady update's
        (earlier if the caller kept going, for example to honour a ``min_s``).
        """
        c = self.criteria
        st = self._status
        t_dec = st.t_s if st.steady else None
        return {
            "method": c.method,
            "source": self.source,
            "steady": st.steady,
            "ready": st.ready,
            "window_s": c.window_s,
            "r_sample_s": c.r_sample_s,
            "r_lambdas": list(self._lambdas),
            "r_critical": c.r_critical,
            "r_memory": "unbounded" if c.method != "combined" else "window",
            "r_means": min((v.r_means for v in st.channels.values()), default=0),
            "t_start_s": finite_or_none(self._t_first_s),
            "t_s": finite_or_none(st.t_s),
            "t_decision_s": t_dec,
            "t_first_steady_s": self._t_first_steady_s,
            "time_to_steady_s": (
                finite_or_none(t_dec - self._t_first_s) if t_dec is not None else None
            ),
            "channels": {name: v.to_dict() for name, v in st.channels.items()},
        }
