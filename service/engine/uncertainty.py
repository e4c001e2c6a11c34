"""The expanded uncertainty of a point's powers, losses and efficiency (GUM, JCGM 100:2008).

Model (DESIGN.md): ``p_mech = T omega``, ``p_elec = V I``, ``loss = p_elec - p_mech`` (the losses
of motor and inverter in both quadrants), ``eta = p_mech / p_elec`` motoring, ``p_elec / p_mech``
generating. Each input is the mean of its channel over the measuring window, with

* **sensor terms** (Type B, ``service.bench.sensors``): each declared bound ``a`` a rectangular
  distribution, ``u = a / sqrt(3)`` (GUM 4.3.7): offset ``a``, gain ``g |x|``, drift
  ``d t_h`` (``t_h``: hours of bench time since the bench's time origin), accuracy class
  ``c / 100 FS``;
* **resolution** (Type B): the larger of the signal's step and the sensor's own ``q``, a bound
  of ``q / 2`` on the bias of a mean (``service/engine/resolution.py`` eq. (1)): ``q / sqrt(12)``;
* **window** (Type A): the standard error of the mean of the quantity's own sample series over
  the window (``T omega`` per sample for ``p_mech``, the linearised ratio for ``eta``), so that
  the noise of both factors and their correlation (torque ripple against current ripple) are
  evaluated as they were measured. The samples of a window are autocorrelated (the plant's
  dynamics, a CAN value held over several grid samples), so the standard error is not
  ``s / sqrt(n)`` but ``s / sqrt(n_eff)`` with ``n_eff = n / tau`` and the integrated
  autocorrelation time ``tau = 1 + 2 sum_{k=1}^{M} rho_k`` summed to Sokal's automatic window
  (the least ``M >= 5 tau(M)``); ``tau`` is not taken below 1 (no credit for anticorrelation).

Sensitivities (GUM eq. (10), first order, independent sensors)::

    u_i(p_mech) = |omega| u_i(T)   and   |T| u_i(omega)                               (1)
    u_i(p_elec) = |I| u_i(V)       and   |V| u_i(I)                                   (2)
    u_i(loss)   = u_i(p_elec), u_i(p_mech)                                            (3)
    u_i(eta)    = |eta| u_i(p_mech) / |p_mech|, |eta| u_i(p_elec) / |p_elec|          (4)
    u_c = sqrt(sum_i u_i^2),   U = k u_c,   k = 2                                     (5)

The window term of ``eta`` is the standard error of the mean of ``z_t = (pm_t - eta pe_t) / pe``
(motoring; generating ``(pe_t - eta pm_t) / pm``): the first-order change of the ratio of means.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.bench.port import RPM_TO_RAD_S, ChannelResolution, SampleBlock
from service.bench.sensors import SENSOR_CHANNELS, SensorSpec
from service.jsonsafe import finite_or_none

__all__ = [
    "COVERAGE_K",
    "QUANTITIES",
    "WindowError",
    "combine",
    "mean_standard_error",
    "point_uncertainty",
    "sensor_terms",
]

#: the coverage factor of every expanded uncertainty here (about 95 %)
COVERAGE_K = 2.0
#: the point quantities that carry an expanded uncertainty
QUANTITIES: tuple[str, ...] = ("efficiency", "p_mech_w", "p_elec_w", "loss_w")
#: Sokal's window constant: sum the autocorrelations up to M >= C tau(M)
SOKAL_C = 5.0

_SQRT3 = math.sqrt(3.0)
_SQRT12 = math.sqrt(12.0)


@dataclass(frozen=True)
class WindowError:
    """The standard error of the mean of one series over the window, with what it rests on."""

    se: float
    n: int
    n_eff: float
    tau: float  # integrated autocorrelation time, in samples

    def to_dict(self) -> dict[str, Any]:
        return {
            "se": finite_or_none(self.se),
            "n": self.n,
            "n_eff": finite_or_none(self.n_eff),
            "tau_samples": finite_or_none(self.tau),
        }


def mean_standard_error(x: NDArray[np.float64], *, c: float = SOKAL_C) -> WindowError:
    """``s / sqrt(n / tau)`` of the finite values of ``x`` (module doc): NaN with fewer than
    two values, 0 for a constant series (its resolution term is what remains)."""
    v = np.asarray(x, dtype=np.float64)
    v = v[np.isfinite(v)]
    n = int(v.size)
    if n < 2:
        return WindowError(math.nan, n, math.nan, math.nan)
    d = v - v.mean()
    c0 = float(d @ d) / n  # biased autocovariance at lag 0
    if not c0 > 0:
        return WindowError(0.0, n, float(n), 1.0)
    size = 1 << int(2 * n - 1).bit_length()  # zero-padded: linear, not circular, correlation
    f = np.fft.rfft(d, size)
    acov = np.fft.irfft(f * np.conj(f), size)[:n] / n
    rho = acov[1:] / c0
    tau_m = 1.0 + 2.0 * np.cumsum(rho)  # tau(M) for M = 1 .. n - 1
    m = np.arange(1, n, dtype=np.float64)
    ok = np.flatnonzero(m >= c * tau_m)
    tau = float(tau_m[ok[0]]) if ok.size else float(tau_m[-1])
    tau = min(max(tau, 1.0), float(n))
    n_eff = n / tau
    s2 = c0 * n / (n - 1)
    return WindowError(math.sqrt(s2 / n_eff), n, n_eff, tau)


def sensor_terms(
    spec: SensorSpec | None, signal_step: float, mean: float, t_h: float
) -> dict[str, float]:
    """Standard uncertainties of a channel's mean from its declared sensor and its step
    (module doc), in the channel's unit; only the terms that are not zero."""
    terms: dict[str, float] = {}
    if spec is not None:
        terms["offset"] = spec.offset / _SQRT3
        terms["gain"] = spec.gain_error * abs(mean) / _SQRT3
        terms["drift"] = spec.drift_per_h * max(t_h, 0.0) / _SQRT3
        terms["class"] = spec.class_bound() / _SQRT3
    q = max(signal_step, spec.resolution if spec is not None else 0.0)
    terms["resolution"] = q / _SQRT12
    return {k: v for k, v in terms.items() if v > 0 and math.isfinite(v)}


def combine(budget: Mapping[str, float]) -> float:
    """Eq. (5): the combined standard uncertainty of independent contributions."""
    return math.sqrt(sum(u * u for u in budget.values())) if budget else math.nan


def _entry(value: float, budget: dict[str, float]) -> dict[str, Any]:
    defined = math.isfinite(value) and all(math.isfinite(u) for u in budget.values()) and budget
    u_c = combine(budget) if defined else math.nan
    return {
        "value": finite_or_none(value),
        "u95": finite_or_none(COVERAGE_K * u_c),
        "k": COVERAGE_K,
        "u_c": finite_or_none(u_c),
        "budget": {k: finite_or_none(u) for k, u in budget.items()} if defined else {},
    }


def _held(block: SampleBlock, names: tuple[str, ...]) -> dict[str, NDArray[np.float64]] | None:
    """The channels' values over the samples where any of them arrived (the others held)."""
    if any(n not in block.channels for n in names):
        return None
    mask = np.zeros(len(block), dtype=np.bool_)
    for n in names:
        mask |= block.fresh_mask(n)
    return {n: np.asarray(block.channels[n], dtype=np.float64)[mask] for n in names}


def point_uncertainty(
    block: SampleBlock,
    *,
    sensors: Mapping[str, SensorSpec] | None,
    resolution: Mapping[str, ChannelResolution] | None,
    p_mech_w: float,
    p_elec_w: float,
    efficiency: float,
    t_h: float,
) -> dict[str, Any]:
    """``evidence["uncertainty"]`` of a point measured from ``block``: per quantity
    ``{value, u95, k, u_c, budget}`` (eq. (1)-(5)), the window statistics behind the Type A
    terms, the declared sensors, and warnings where the budget lacks a sensor."""
    specs = dict(sensors or {})
    steps = {ch: r.step for ch, r in (resolution or {}).items()}
    means: dict[str, float] = {}
    for ch in SENSOR_CHANNELS:
        v = block.fresh_values(ch) if ch in block.channels else np.empty(0)
        v = v[np.isfinite(v)]
        means[ch] = float(v.mean()) if v.size else math.nan
    terms = {
        ch: sensor_terms(specs.get(ch), steps.get(ch, 0.0), means[ch], t_h)
        for ch in SENSOR_CHANNELS
    }
    torque, omega = means["torque_nm"], means["speed_rpm"] * RPM_TO_RAD_S
    volt, amp = means["dc_voltage_v"], means["dc_current_a"]
    # eq. (1), (2): sensitivities times the channel terms
    mech = {f"torque_nm.{k}": abs(omega) * u for k, u in terms["torque_nm"].items()}
    mech |= {
        f"speed_rpm.{k}": abs(torque) * RPM_TO_RAD_S * u for k, u in terms["speed_rpm"].items()
    }
    elec = {f"dc_voltage_v.{k}": abs(amp) * u for k, u in terms["dc_voltage_v"].items()}
    elec |= {f"dc_current_a.{k}": abs(volt) * u for k, u in terms["dc_current_a"].items()}

    windows: dict[str, WindowError] = {}
    m = _held(block, ("torque_nm", "speed_rpm"))
    if m is not None:
        windows["p_mech_w"] = mean_standard_error(m["torque_nm"] * m["speed_rpm"] * RPM_TO_RAD_S)
    e = _held(block, ("dc_voltage_v", "dc_current_a"))
    if e is not None:
        windows["p_elec_w"] = mean_standard_error(e["dc_voltage_v"] * e["dc_current_a"])
    a = _held(block, SENSOR_CHANNELS)
    if a is not None:
        pm_t = a["torque_nm"] * a["speed_rpm"] * RPM_TO_RAD_S
        pe_t = a["dc_voltage_v"] * a["dc_current_a"]
        windows["loss_w"] = mean_standard_error(pe_t - pm_t)
        if math.isfinite(efficiency):
            motoring = p_mech_w > 0
            z = (
                (pm_t - efficiency * pe_t) / p_elec_w
                if motoring
                else (pe_t - efficiency * pm_t) / p_mech_w
            )
            windows["efficiency"] = mean_standard_error(z)

    def with_window(budget: dict[str, float], name: str) -> dict[str, float]:
        w = windows.get(name)
        return {**budget, "window": w.se} if w is not None else {**budget, "window": math.nan}

    loss_w = p_elec_w - p_mech_w
    eta_budget: dict[str, float] = {}
    if math.isfinite(efficiency):  # eq. (4)
        eta_budget = {k: abs(efficiency) * u / abs(p_mech_w) for k, u in mech.items()}
        eta_budget |= {k: abs(efficiency) * u / abs(p_elec_w) for k, u in elec.items()}
        eta_budget = with_window(eta_budget, "efficiency")
    out: dict[str, Any] = {
        "efficiency": _entry(efficiency, eta_budget),
        "p_mech_w": _entry(p_mech_w, with_window(mech, "p_mech_w")),
        "p_elec_w": _entry(p_elec_w, with_window(elec, "p_elec_w")),
        "loss_w": _entry(loss_w, with_window({**mech, **elec}, "loss_w")),  # eq. (3)
        "window": {name: w.to_dict() for name, w in windows.items()},
        "sensors": {ch: spec.model_dump() for ch, spec in specs.items()},
        "t_h": t_h,
        "method": (
            "GUM, k = 2: rectangular sensor bounds a / sqrt(3), resolution q / sqrt(12), window "
            "standard error s / sqrt(n / tau) (integrated autocorrelation time); "
            "service/engine/uncertainty.py eq. (1)-(5)"
        ),
    }
    # a channel the bench does not measure (NaN throughout) needs no sensor
    missing = [ch for ch in SENSOR_CHANNELS if ch not in specs and math.isfinite(means[ch])]
    if missing:
        out["warnings"] = [
            (
                "no sensors declared for this bench: the u95 covers the signal resolution and the "
                "window scatter only, not the sensors' offset, gain, drift or class"
            )
            if not specs
            else (
                f"no sensor declared for {', '.join(missing)}: the u95 lacks its offset, gain, "
                "drift and class terms"
            )
        ]
    return out
