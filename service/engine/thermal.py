"""Thermal equilibrium for ``thermal_hold``, fed one sample block at a time.

The decision is the IEC 60034-1 criterion (temperature-rise test): the gradient of the
temperature, from a straight-line fit over each of the two last successive intervals of
``interval_s``, is at most ``max_gradient_k_per_h`` (2 K/h by default) in magnitude in both.

Alongside, the final temperature is extrapolated from exponential fits of the whole hold,

    one time constant:   T(t) = T_f - A exp(-t / tau)
    two time constants:  T(t) = T_f - A1 exp(-t / tau1) - A2 exp(-t / tau2)

(the step response of a first- and second-order thermal network: winding over housing over
ambient), fitted with ``scipy.optimize.curve_fit`` from a grid-search start, the model picked by
AIC. The prediction is advisory unless ``stop_on_prediction`` is set, then a valid prediction whose
uncertainty is below ``prediction_tolerance_k`` also ends the hold.

The interval gradients and their standard errors come from ``stats.fit_lines`` on the means
(``stats.BinMeans``). Only the decimated history (means over ``sample_s``) is kept: 14 400
points for a 4-hour hold at 1 s, whatever the sample rate. The fits are throttled (every
``fit_every_s`` of bench time, on at most ``fit_points`` bin means), so a one-hour hold costs a
few tens of fits.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from sequences.steps import ThermalCriteria, ThermalHold
from service.bench.port import SampleBlock
from service.engine.stats import BinMeans, FloatArray, fit_lines
from service.jsonsafe import finite_or_none

log = logging.getLogger(__name__)

Model = Literal["one_tau", "two_tau"]

__all__ = ["Prediction", "ThermalEquilibrium", "ThermalStatus"]


# --- exponential models ---------------------------------------------------------------------------


def _one_tau(t: FloatArray, t_f: float, a: float, log_tau: float) -> FloatArray:
    return np.asarray(t_f - a * np.exp(-t / np.exp(log_tau)), dtype=np.float64)


def _one_tau_jac(t: FloatArray, t_f: float, a: float, log_tau: float) -> FloatArray:
    tau = np.exp(log_tau)
    e = np.exp(-t / tau)
    return np.column_stack((np.ones_like(t), -e, -a * e * t / tau))


def _two_tau(
    t: FloatArray, t_f: float, a1: float, a2: float, log_tau1: float, log_tau2: float
) -> FloatArray:
    return np.asarray(
        t_f - a1 * np.exp(-t / np.exp(log_tau1)) - a2 * np.exp(-t / np.exp(log_tau2)),
        dtype=np.float64,
    )


def _two_tau_jac(
    t: FloatArray, t_f: float, a1: float, a2: float, log_tau1: float, log_tau2: float
) -> FloatArray:
    tau1, tau2 = np.exp(log_tau1), np.exp(log_tau2)
    e1, e2 = np.exp(-t / tau1), np.exp(-t / tau2)
    return np.column_stack((np.ones_like(t), -e1, -e2, -a1 * e1 * t / tau1, -a2 * e2 * t / tau2))


def _grid_start(t: FloatArray, y: FloatArray, taus: FloatArray, pairs: bool) -> FloatArray | None:
    """Best start by variable projection: for each tau (pair) on a grid, the amplitudes and final
    value are linear least squares; keep the grid point with the smallest residual."""
    e = np.exp(-t[None, :] / taus[:, None])  # (g, n)
    if not pairs:
        basis = np.stack((np.ones_like(e), -e), axis=1)  # (g, 2, n)
        idx: list[tuple[int, ...]] = [(i,) for i in range(taus.size)]
    else:
        i1, i2 = np.triu_indices(taus.size, k=1)
        basis = np.stack((np.ones((i1.size, t.size)), -e[i1], -e[i2]), axis=1)  # (g, 3, n)
        idx = list(zip(i1.tolist(), i2.tolist(), strict=True))
    gram = np.einsum("gpn,gqn->gpq", basis, basis)
    rhs = np.einsum("gpn,n->gp", basis, y)
    p = basis.shape[1]
    gram = gram + 1e-12 * np.trace(gram, axis1=1, axis2=2)[:, None, None] * np.eye(p)
    try:
        coef = np.linalg.solve(gram, rhs[..., None])[..., 0]  # (g, p)
    except np.linalg.LinAlgError:
        return None
    resid = y[None, :] - np.einsum("gp,gpn->gn", coef, basis)
    best = int(np.argmin(np.einsum("gn,gn->g", resid, resid)))
    log_taus = [math.log(float(taus[i])) for i in idx[best]]
    return np.array([*coef[best].tolist(), *log_taus])


@dataclass(frozen=True)
class Prediction:
    """The extrapolated final temperature from the latest fit.

    ``fit_uncertainty_k`` is two standard errors of ``final_c`` (about 95 %) from the fit's
    covariance, scaled by the residual variance. It says nothing about model error: early in a
    two-time-constant rise a one-time-constant fit of the fast mode is tight and wrong. Hence
    ``drift_k``, how far ``final_c`` moved since the previous fit, and
    ``uncertainty_k = hypot(fit_uncertainty_k, drift_k)``: a prediction is only as certain as it
    is stable.
    ``valid``: the fit converged, every value is finite, the time constants are positive, the
    longest is at most ``max_tau_span_ratio`` times the span of data fitted (extrapolating further
    is guesswork), there was a previous fit to compare with, and ``uncertainty_k`` is at most
    the detector's ``max_valid_uncertainty_k`` (1 K by default).
    """

    model: Model | None = None
    final_c: float = math.nan
    uncertainty_k: float = math.nan
    fit_uncertainty_k: float = math.nan
    drift_k: float = math.nan
    tau_s: float = math.nan  # the longest (dominant) time constant
    tau1_s: float = math.nan
    tau2_s: float = math.nan  # NaN for the one-time-constant model
    rms_residual_k: float = math.nan
    aic: dict[str, float] = field(default_factory=dict)
    t_s: float = math.nan  # bench time of the last sample fitted
    span_s: float = 0.0
    valid: bool = False

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": self.model,
            "final_c": finite_or_none(self.final_c),
            "uncertainty_k": finite_or_none(self.uncertainty_k),
            "fit_uncertainty_k": finite_or_none(self.fit_uncertainty_k),
            "drift_k": finite_or_none(self.drift_k),
            "tau_s": finite_or_none(self.tau_s),
            "tau1_s": finite_or_none(self.tau1_s),
            "tau2_s": finite_or_none(self.tau2_s),
            "rms_residual_k": finite_or_none(self.rms_residual_k),
            "aic": {k: finite_or_none(v) for k, v in self.aic.items()},
            "t_s": finite_or_none(self.t_s),
            "span_s": finite_or_none(self.span_s),
            "valid": self.valid,
        }


@dataclass(frozen=True)
class _Fit:
    model: Model
    params: FloatArray
    sigma_final: float
    rss: float
    n: int

    @property
    def aic(self) -> float:
        k = self.params.size
        return self.n * math.log(max(self.rss, 1e-300) / self.n) + 2.0 * k


def _fit_model(
    t: FloatArray, y: FloatArray, model: Model, span_s: float, dt_s: float
) -> _Fit | None:
    lo = max(dt_s, span_s / 500.0)
    taus = np.geomspace(lo, 20.0 * span_s, 40 if model == "one_tau" else 24)
    p0 = _grid_start(t, y, taus, pairs=model == "two_tau")
    if p0 is None:
        return None
    f, jac = (_one_tau, _one_tau_jac) if model == "one_tau" else (_two_tau, _two_tau_jac)
    # imported on the first fit, not with the engine (0.3-1 s of start-up for every run)
    from scipy.optimize import OptimizeWarning, curve_fit

    try:
        # Trial steps may overflow exp() far from the optimum: harmless, the step is rejected.
        with warnings.catch_warnings(), np.errstate(over="ignore", invalid="ignore"):
            warnings.simplefilter("ignore", OptimizeWarning)
            popt, pcov = curve_fit(f, t, y, p0=p0, jac=jac, method="lm", maxfev=400)
    except (RuntimeError, ValueError, np.linalg.LinAlgError) as exc:
        log.debug("%s fit failed: %s", model, exc)
        return None
    with np.errstate(over="ignore", invalid="ignore"):
        resid = y - f(t, *popt)
    rss = float(resid @ resid)
    if not math.isfinite(rss):
        return None
    var_final = float(pcov[0, 0]) if np.all(np.isfinite(pcov)) else math.inf
    sigma = math.sqrt(var_final) if var_final >= 0 else math.inf
    return _Fit(model, np.asarray(popt, dtype=np.float64), sigma, rss, int(t.size))


# --- status ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class ThermalStatus:
    """The verdict after one block.

    ``equilibrium``: the IEC criterion holds. ``stop``: the hold may end (equilibrium, or a
    prediction good enough when the criteria opt in); ``reason`` says which.
    """

    t_s: float
    elapsed_s: float
    temp_c: float
    gradients_k_per_h: tuple[float, float] | None
    equilibrium: bool
    stop: bool
    reason: Literal["iec60034", "prediction"] | None
    prediction: Prediction
    #: standard errors of the two gradients; the criterion holds when |gradient| + 2 SE <= limit
    gradient_se_k_per_h: tuple[float, float] | None = None

    def to_dict(self) -> dict[str, Any]:
        g = self.gradients_k_per_h
        return {
            "t_s": finite_or_none(self.t_s),
            "elapsed_s": finite_or_none(self.elapsed_s),
            "temp_c": finite_or_none(self.temp_c),
            "gradient_1_k_per_h": finite_or_none(g[0]) if g else None,
            "gradient_2_k_per_h": finite_or_none(g[1]) if g else None,
            "gradient_se_k_per_h": [finite_or_none(x) for x in self.gradient_se_k_per_h]
            if self.gradient_se_k_per_h
            else None,
            "equilibrium": self.equilibrium,
            "stop": self.stop,
            "reason": self.reason,
            "prediction": self.prediction.to_dict(),
        }


def _check(c: ThermalCriteria) -> None:
    for name in ("interval_s", "max_gradient_k_per_h", "prediction_tolerance_k", "sample_s"):
        v = getattr(c, name)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"ThermalCriteria.{name} = {v!r}: must be a positive finite number")
    if c.interval_s < 10 * c.sample_s:
        raise ValueError(
            f"ThermalCriteria.interval_s = {c.interval_s!r}: must be at least 10 samples of "
            f"sample_s = {c.sample_s!r} for a straight-line fit"
        )


class ThermalEquilibrium:
    """Watches ``criteria.channel`` during a thermal hold; fed block by block.

    ``fit_every_s``: bench time between exponential fits (each costs a few milliseconds);
    ``fit_points``: the history is averaged into at most this many bins for fitting;
    ``max_tau_span_ratio``, ``max_valid_uncertainty_k``: see ``Prediction.valid``;
    ``max_points``: cap on the decimated history (when reached, neighbouring points are averaged
    in pairs, halving its resolution).
    """

    def __init__(
        self,
        criteria: ThermalCriteria,
        *,
        fit_every_s: float = 300.0,
        fit_points: int = 300,
        min_fit_span_s: float = 300.0,
        max_tau_span_ratio: float = 3.0,
        max_valid_uncertainty_k: float = 1.0,
        max_points: int = 50_000,
    ) -> None:
        _check(criteria)
        if fit_points < 20:
            raise ValueError(f"fit_points = {fit_points!r}: must be at least 20")
        if max_points < 1000:
            raise ValueError(f"max_points = {max_points!r}: must be at least 1000")
        self.criteria = criteria
        self.fit_every_s = float(fit_every_s)
        self.fit_points = int(fit_points)
        self.min_fit_span_s = float(min_fit_span_s)
        self.max_tau_span_ratio = float(max_tau_span_ratio)
        self.max_valid_uncertainty_k = float(max_valid_uncertainty_k)
        self.max_points = int(max_points)
        self._bins = BinMeans(criteria.sample_s, 1)
        self._t = np.empty(1024)
        self._y = np.empty(1024)
        self._n = 0
        self._t_first_s = math.nan
        self._t_last_fit_s = -math.inf
        self._t_decision_s: float | None = None
        self._prev_final_c: float | None = None
        self.fits_done = 0
        self._prediction = Prediction()
        self._status = ThermalStatus(
            math.nan, 0.0, math.nan, None, False, False, None, self._prediction
        )

    # -- feeding --

    def update(self, block: SampleBlock) -> ThermalStatus:
        """Add one block; return the verdict at its end."""
        if len(block) == 0:
            return self._status
        name = self.criteria.channel
        if name not in block.channels:
            raise ValueError(
                f"thermal criteria name channel {name!r}, not in the block "
                f"(available: {', '.join(sorted(block.channels)) or 'none'})"
            )
        t = np.asarray(block.t_s, dtype=np.float64)
        if math.isnan(self._t_first_s):
            self._t_first_s = float(t[0])
        tm, ym = self._bins.push(t, np.asarray(block.channels[name], dtype=np.float64)[None, :])
        if tm.size:
            self._append(tm, ym[0])
            self._evaluate(float(t[-1]))
        return self._status

    @property
    def takes_means(self) -> bool:
        """``update_means`` may be called now: a block was seen (the sample interval is known)
        and no incomplete mean is pending (the next mean starts a bin)."""
        return not math.isnan(self._t_first_s) and not self._bins.pending

    def update_means(self, t_s: FloatArray, y: FloatArray, t_end_s: float) -> ThermalStatus:
        """Add means over ``criteria.sample_s`` computed without the samples (mean sample times
        ``t_s``, values ``y``; ``features.WindowMeans``), up to bench time ``t_end_s``, as
        ``update`` would add the means of their samples (the bins are laid on the bench clock:
        samples after ``t_end_s`` fall into the bins after these). Only when ``takes_means``."""
        if not self.takes_means:
            raise ValueError("update_means: no block seen yet, or a mean is incomplete")
        if t_s.size:
            self._append(np.asarray(t_s, dtype=np.float64), np.asarray(y, dtype=np.float64))
            self._evaluate(float(t_end_s))
        return self._status

    def _append(self, t: FloatArray, y: FloatArray) -> None:
        need = self._n + t.size
        if need > self._t.size:
            cap = max(need, 2 * self._t.size)
            self._t = np.resize(self._t, cap)
            self._y = np.resize(self._y, cap)
        self._t[self._n : need] = t
        self._y[self._n : need] = y
        self._n = need
        if self._n > self.max_points:  # keep memory bounded: average neighbours in pairs
            m = self._n // 2 * 2
            tt = self._t[:m].reshape(-1, 2).mean(axis=1)
            yy = self._y[:m].reshape(-1, 2).mean(axis=1)
            rest_t, rest_y = self._t[m : self._n].copy(), self._y[m : self._n].copy()
            k = tt.size
            self._t[:k], self._y[:k] = tt, yy
            self._t[k : k + rest_t.size], self._y[k : k + rest_y.size] = rest_t, rest_y
            self._n = k + rest_t.size

    # -- the IEC criterion and the prediction --

    def _gradients(self, t_end: float) -> tuple[tuple[float, float], tuple[float, float]] | None:
        """The two interval gradients (K/h) and their standard errors, or None before two
        intervals of data."""
        c = self.criteria
        t, y = self._t[: self._n], self._y[: self._n]
        dt = c.sample_s
        if t_end - self._t_first_s + self._bins_dt() < 2.0 * c.interval_s - 0.5 * dt:
            return None
        # The two intervals, on the means' times: (t_end - 2I, t_end - I] and (t_end - I, t_end].
        i0 = int(np.searchsorted(t, t_end - 2.0 * c.interval_s, side="right"))
        i1 = int(np.searchsorted(t, t_end - c.interval_s, side="right"))
        first, second = fit_lines(t[i0:i1], y[None, i0:i1]), fit_lines(t[i1:], y[None, i1:])
        g1, g2 = float(first.slope_per_s[0]), float(second.slope_per_s[0])
        se1, se2 = float(first.slope_se[0]), float(second.slope_se[0])
        return (g1 * 3600.0, g2 * 3600.0), (se1 * 3600.0, se2 * 3600.0)

    def _bins_dt(self) -> float:
        dt = self._bins.dt_s
        return dt if math.isfinite(dt) else 0.0

    def _evaluate(self, t_end: float) -> None:
        c = self.criteria
        fitted = self._gradients(t_end)
        grads, ses = fitted if fitted is not None else (None, None)
        # IEC 60034-1: at most the limit in both intervals. The gradients are estimates from noisy
        # temperatures: the criterion holds only when the gradient plus two standard errors is
        # within the limit, so the noise cannot declare equilibrium before the true curve has it.
        equilibrium = (
            grads is not None
            and ses is not None
            and all(math.isfinite(g) for g in grads)
            and all(
                abs(g) + 2.0 * (se if math.isfinite(se) else 0.0) <= c.max_gradient_k_per_h
                for g, se in zip(grads, ses, strict=True)
            )
        )
        elapsed = t_end - self._t_first_s + self._bins_dt()
        due = t_end - self._t_last_fit_s >= self.fit_every_s
        if elapsed >= self.min_fit_span_s and (due or (equilibrium and self._t_decision_s is None)):
            self._prediction = self._fit()
            self._t_last_fit_s = t_end
        p = self._prediction
        by_prediction = (
            c.stop_on_prediction and p.valid and p.uncertainty_k < c.prediction_tolerance_k
        )
        stop = equilibrium or by_prediction
        reason: Literal["iec60034", "prediction"] | None = (
            "iec60034" if equilibrium else "prediction" if by_prediction else None
        )
        if stop and self._t_decision_s is None:
            self._t_decision_s = t_end
        self._status = ThermalStatus(
            t_s=t_end,
            elapsed_s=elapsed,
            temp_c=float(self._y[self._n - 1]),
            gradients_k_per_h=grads,
            gradient_se_k_per_h=ses,
            equilibrium=equilibrium,
            stop=stop,
            reason=reason,
            prediction=p,
        )

    def _fit_data(self) -> tuple[FloatArray, FloatArray]:
        t, y = self._t[: self._n], self._y[: self._n]
        if t.size <= self.fit_points:
            return t - self._t_first_s, y.copy()
        edges = np.linspace(0, t.size, self.fit_points + 1).astype(np.int64)
        starts = edges[:-1]
        counts = np.diff(edges).astype(np.float64)
        return (
            np.add.reduceat(t, starts) / counts - self._t_first_s,
            np.add.reduceat(y, starts) / counts,
        )

    def _fit(self) -> Prediction:
        self.fits_done += 1
        t, y = self._fit_data()
        span = float(t[-1] - t[0]) if t.size else 0.0
        t_s = float(self._t[self._n - 1])
        if t.size < 8 or span <= 0:
            return Prediction(t_s=t_s, span_s=span)
        dt = self.criteria.sample_s
        fits = [f for m in ("one_tau", "two_tau") if (f := _fit_model(t, y, m, span, dt))]
        usable = [f for f in fits if self._sensible(f, span)]
        aic: dict[str, float] = {f.model: f.aic for f in fits}
        pool = usable or fits
        if not pool:
            return Prediction(t_s=t_s, span_s=span, aic=aic)
        best = min(pool, key=lambda f: f.aic)
        p = self._prediction_from(best, span, t_s, aic)
        prev, self._prev_final_c = self._prev_final_c, p.final_c
        if prev is None or not math.isfinite(prev):
            return replace(p, uncertainty_k=p.fit_uncertainty_k, valid=False)
        drift = abs(p.final_c - prev)
        uncertainty = math.hypot(p.fit_uncertainty_k, drift)
        return replace(
            p,
            drift_k=drift,
            uncertainty_k=uncertainty,
            valid=bool(usable) and uncertainty <= self.max_valid_uncertainty_k,
        )

    def _sensible(self, f: _Fit, span: float) -> bool:
        taus = np.exp(f.params[-2:] if f.model == "two_tau" else f.params[-1:])
        return bool(
            np.all(np.isfinite(f.params))
            and math.isfinite(f.sigma_final)
            and np.all(taus > 0)
            and float(taus.max()) <= self.max_tau_span_ratio * span
        )

    @staticmethod
    def _prediction_from(f: _Fit, span: float, t_s: float, aic: dict[str, float]) -> Prediction:
        if f.model == "one_tau":
            tau1 = float(np.exp(f.params[2]))
            tau2 = math.nan
            tau = tau1
        else:
            a, b = float(np.exp(f.params[3])), float(np.exp(f.params[4]))
            tau1, tau2 = min(a, b), max(a, b)
            tau = tau2
        return Prediction(
            model=f.model,
            final_c=float(f.params[0]),
            fit_uncertainty_k=2.0 * f.sigma_final,
            tau_s=tau,
            tau1_s=tau1,
            tau2_s=tau2,
            rms_residual_k=math.sqrt(f.rss / f.n),
            aic=aic,
            t_s=t_s,
            span_s=span,
        )

    # -- results --

    @property
    def status(self) -> ThermalStatus:
        return self._status

    @property
    def t_decision_s(self) -> float | None:
        """Bench time of the first update at which the hold could stop (``None`` until then)."""
        return self._t_decision_s

    def prediction(self) -> dict[str, Any]:
        """The latest extrapolation, JSON-serialisable (see ``Prediction``)."""
        return self._prediction.to_dict()

    def refit(self) -> dict[str, Any]:
        """Fit now, whatever the throttle (for example once more at the end of the hold)."""
        if self._n:
            self._prediction = self._fit()
            self._t_last_fit_s = float(self._t[self._n - 1])
        return self.prediction()

    def evidence(self) -> dict[str, Any]:
        """What the decision rests on, JSON-serialisable (NaN and infinities become ``None``)."""
        c = self.criteria
        return {
            "criterion": "iec60034-1",
            "channel": c.channel,
            "interval_s": c.interval_s,
            "max_gradient_k_per_h": c.max_gradient_k_per_h,
            "sample_s": c.sample_s,
            "stop_on_prediction": c.stop_on_prediction,
            "prediction_tolerance_k": c.prediction_tolerance_k,
            "t_start_s": finite_or_none(self._t_first_s),
            "t_decision_s": self._t_decision_s,
            "n_samples": self._n,
            "fits_done": self.fits_done,
            **self._status.to_dict(),
        }

    def trace(self) -> dict[str, list[float]]:
        """The decimated curve for storage: ``{"t_s": [...], "temp_c": [...]}`` (bench time)."""
        return {
            "t_s": self._t[: self._n].tolist(),
            "temp_c": self._y[: self._n].tolist(),
        }


#: bench time between two progress reports of a thermal hold (the first block reports at once)
PROGRESS_EVERY_S = 60.0


@dataclass
class ThermalProgress:
    """What a thermal hold in progress tells an operator, every ``every_s`` of bench time: the
    temperature, the current gradient (IEC: the straight-line fit over the last interval), the
    predicted final temperature and an ETA to equilibrium.

    The ETA follows the fitted exponential: its slope is ``(final - T) / tau``, decaying with
    ``tau``, so it falls to the limit ``g_max`` after ``tau * ln(g / g_max)`` (negative once it
    is below), and the criterion needs two whole intervals below it after that::

        eta = tau * ln(g / g_max) + 2 * interval_s      (clamped to [min_s, max_s] of the hold)

    None until a fit exists (the first one after ``min_fit_span_s`` of data).
    """

    step: ThermalHold
    t0_s: float
    every_s: float = PROGRESS_EVERY_S
    _next_s: float = field(default=-math.inf, init=False)

    def due(self, t_s: float) -> bool:
        if t_s < self._next_s:
            return False
        self._next_s = t_s + self.every_s
        return True

    def of(self, status: ThermalStatus) -> dict[str, Any]:
        c = self.step.criteria
        p = status.prediction
        elapsed = status.t_s - self.t0_s if math.isfinite(status.t_s) else 0.0
        model_gradient = math.nan
        eta = math.nan
        if p.model is not None and math.isfinite(p.final_c) and p.tau_s > 0:
            model_gradient = (p.final_c - status.temp_c) / p.tau_s * 3600.0  # K/h
            if model_gradient > 0:
                eta = p.tau_s * math.log(model_gradient / c.max_gradient_k_per_h)
                eta = max(eta + 2.0 * c.interval_s, 0.0)
            else:  # at or past the final value: the intervals still to fill
                eta = max(2.0 * c.interval_s - elapsed, 0.0)
            eta = min(max(eta, self.step.min_s - elapsed), self.step.max_s - elapsed)
        if status.stop:
            eta = 0.0
        g = status.gradients_k_per_h
        return {
            "channel": c.channel,
            "elapsed_s": finite_or_none(elapsed),
            "temp_c": finite_or_none(status.temp_c),
            "gradient_k_per_h": finite_or_none(g[1]) if g else None,
            "model_gradient_k_per_h": finite_or_none(model_gradient),
            "max_gradient_k_per_h": c.max_gradient_k_per_h,
            "predicted_final_c": finite_or_none(p.final_c),
            "prediction_uncertainty_k": finite_or_none(p.uncertainty_k),
            "prediction_valid": p.valid,
            "tau_s": finite_or_none(p.tau_s),
            "eta_equilibrium_s": finite_or_none(eta),
            "equilibrium": status.equilibrium,
        }
