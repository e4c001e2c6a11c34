"""Coupling analysis: relative gain (eq. 8), P21's frequency response (eq. 12), step metrics."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.params import SimParams


def lambda_11(params: SimParams, freq_hz: ArrayLike) -> NDArray[np.complex128]:
    """Relative gain lambda_11(j w) of the plant, eq. (8).

    lambda_11 = 1 / (1 + (J_M s + B_M)/(J_DN s + B_D)), s = j 2 pi f (J_DN = J_D + J_N, eq. 2).
    Tends to B_D/(B_M + B_D) at s -> 0 and to J_DN/(J_M + J_DN) at high frequency.
    """
    s = 2j * np.pi * np.asarray(freq_hz, dtype=float)
    g = (params.j_m * s + params.b_m) / (params.j_dn * s + params.b_d)  # G_DE * G_ME^-1
    return np.asarray(1.0 / (1.0 + g), dtype=np.complex128)


def p21_response(params: SimParams, freq_hz: ArrayLike) -> NDArray[np.complex128]:
    """Frequency response of the decoupler's P21 = (J_M s + B_M)/(J_DN s + B_D), eq. (12).

    Uses the decoupler's own estimates of the parameters (``dec_*``; default the plant's).
    """
    jm, bm, jdn, bd = params.decoupler_estimates()
    s = 2j * np.pi * np.asarray(freq_hz, dtype=float)
    return np.asarray((jm * s + bm) / (jdn * s + bd), dtype=np.complex128)


@dataclass(frozen=True)
class StepMetrics:
    """How a regulated signal reacts to a step of another input (paper Fig. 7)."""

    peak_to_peak: float  # max - min of the signal after the step
    max_deviation: float  # largest |signal - reference| after the step
    regulation_time_s: float  # time after the step until it stays within +-band of reference
    reference: float
    band: float


def step_metrics(
    t_s: ArrayLike,
    y: ArrayLike,
    t_step_s: float,
    reference: float | None = None,
    band: float | None = None,
    band_fraction: float = 0.05,
) -> StepMetrics:
    """Peak-to-peak deviation and regulation time of ``y`` after a step at ``t_step_s``.

    ``reference`` defaults to the mean of the last 10 % of the samples after the step (the value
    it settles at); ``band`` defaults to ``band_fraction`` of the largest deviation. The
    regulation time is measured from the step to the last sample outside the band; it is ``inf``
    if the signal is still outside the band at the end of the record.
    """
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(y, dtype=float)
    after = t >= t_step_s
    if not np.any(after):
        raise ValueError(f"t_step_s = {t_step_s} is after the last sample ({t[-1]} s)")
    ta, va = t[after], v[after]
    ref = float(np.mean(va[-max(1, len(va) // 10) :])) if reference is None else float(reference)
    dev = np.abs(va - ref)
    max_dev = float(dev.max())
    b = band_fraction * max_dev if band is None else float(band)
    outside = np.flatnonzero(dev > b)
    if outside.size == 0:
        reg = 0.0
    elif outside[-1] == len(va) - 1:
        reg = float("inf")
    else:
        reg = float(ta[outside[-1] + 1] - t_step_s)
    return StepMetrics(
        peak_to_peak=float(va.max() - va.min()),
        max_deviation=max_dev,
        regulation_time_s=reg,
        reference=ref,
        band=b,
    )


def band_held_after(
    t_s: ArrayLike, y: ArrayLike, t_step_s: float, reference: float, after_s: float
) -> float:
    """The tightest band +-b around ``reference`` that ``y`` stays in from ``after_s`` after
    the step on: the band for which :func:`step_metrics` reports a regulation time <= after_s."""
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(y, dtype=float)
    late = t >= t_step_s + after_s
    if not np.any(late):
        raise ValueError(f"after_s = {after_s} reaches past the last sample ({t[-1]} s)")
    return float(np.max(np.abs(v[late] - reference)))


def first_return_s(
    t_s: ArrayLike, y: ArrayLike, t_step_s: float, reference: float, band: float
) -> float:
    """Time from the step until ``y`` first comes back inside +-band after having left it (0 if
    it never leaves, inf if it never comes back): a regulation time that ignores later swings."""
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(y, dtype=float)
    after = t >= t_step_s
    ta, out = t[after], np.abs(v[after] - reference) > band
    if not np.any(out):
        return 0.0
    left = int(np.argmax(out))
    back = np.flatnonzero(~out[left:])
    return float(ta[left + back[0]] - t_step_s) if back.size else float("inf")
