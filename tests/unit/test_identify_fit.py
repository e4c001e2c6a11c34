"""The least-squares fit of ``service.engine.identify`` against signals of known parameters.

The signals are built in closed form (no simulator): a speed whose derivative is known exactly,
the torque balance ``y = J omega' + B omega + C sign(omega) + d`` with AR(1) noise (correlated,
as the residuals of a real bench are), and a damped oscillation of known frequency.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.engine.identify import (
    IdentificationError,
    hac_fit,
    shaft_resonance,
    side_rows,
)

DT = 1e-3
J, B, C, D = 0.05, 0.004, 0.08, -0.3


def _balance(seed: int, rho: float = 0.9, sigma: float = 0.05) -> tuple[np.ndarray, ...]:
    """Speed: two sines about +-80 rad/s (both signs, so C and d separate; two recordings,
    ``segment`` 0 and 1); ``y`` from the balance with AR(1) noise of innovation ``sigma``."""
    rng = np.random.default_rng(seed)
    t = np.arange(0, 12.0, DT)
    sign = np.where(t < 6.0, 1.0, -1.0)
    omega = sign * 80.0 + 20.0 * np.sin(2 * np.pi * 1.3 * t) + 10.0 * np.sin(2 * np.pi * 3.1 * t)
    domega = 20.0 * 2 * np.pi * 1.3 * np.cos(2 * np.pi * 1.3 * t) + 10.0 * 2 * np.pi * 3.1 * np.cos(
        2 * np.pi * 3.1 * t
    )
    e = np.zeros(t.size)
    w = rng.normal(0.0, sigma, t.size)
    for k in range(1, t.size):
        e[k] = rho * e[k - 1] + w[k]
    y = J * domega + B * omega + C * np.sign(omega) + D + e
    return t, omega, y, (t >= 6.0).astype(np.int64)


def test_a_row_never_straddles_two_recordings() -> None:
    """The speed jumps between the two recordings: fitted as one, J is far off."""
    t, omega, y, _ = _balance(seed=1)
    x, target = side_rows(t, omega, y, block=20)
    assert abs(hac_fit(x, target, ("j", "b", "c", "d")).value("j") - J) > 0.1 * J


def test_the_fit_recovers_known_parameters() -> None:
    t, omega, y, segment = _balance(seed=1)
    x, target = side_rows(t, omega, y, block=20, segment=segment)
    fit = hac_fit(x, target, ("j", "b", "c", "d"))
    assert fit.value("j") == pytest.approx(J, rel=0.01)
    for name, true in (("b", B), ("c", C), ("d", D)):
        assert abs(fit.value(name) - true) <= 1.5 * fit.half_width(name), name
    assert fit.value("b") == pytest.approx(B, rel=0.25)
    assert fit.value("c") == pytest.approx(C, rel=0.5)


def test_the_95_intervals_cover_the_truth_with_correlated_noise() -> None:
    """40 noise draws: the interval of J must hold it in about 95 % of them (at least 34 of 40,
    the 1 % lower binomial bound); an OLS interval that ignores the correlation covers far
    fewer (checked too, so the test can tell the two apart)."""
    hits_hac = hits_ols = 0
    for seed in range(40):
        t, omega, y, segment = _balance(seed, rho=0.97, sigma=0.2)
        x, target = side_rows(t, omega, y, block=10, segment=segment)
        fit = hac_fit(x, target, ("j", "b", "c", "d"))
        hits_hac += abs(fit.value("j") - J) <= fit.half_width("j")
        ols = hac_fit(x, target, ("j", "b", "c", "d"), lags=0)
        hits_ols += abs(ols.value("j") - J) <= ols.half_width("j")
    assert hits_hac >= 34
    assert hits_ols < hits_hac


def test_an_excitation_that_cannot_separate_the_parameters_is_refused() -> None:
    t = np.arange(0, 2.0, DT)
    omega = np.full(t.size, 100.0)  # constant speed: no acceleration, sign(omega) == 1 == d's
    with pytest.raises(IdentificationError, match="does not"):
        x, target = side_rows(t, omega, 0.4 + 0 * t, block=20)
        hac_fit(x, target, ("j", "b", "c", "d"))


def test_the_ringing_gives_the_natural_frequency_and_damping() -> None:
    """x(t) = A e^(-zeta wn t) cos(wd t) + drift after each of several steps: wn and zeta of
    the pole pair come back within their intervals and 1 %."""
    wn, zeta = 2 * math.pi * 42.0, 0.06
    wd = wn * math.sqrt(1 - zeta * zeta)
    rng = np.random.default_rng(3)
    t = np.arange(0, 3.0, DT)
    x = np.zeros(t.size)
    steps = [0.3, 0.8, 1.3, 1.8, 2.3]
    for i, t0 in enumerate(steps):
        after = t >= t0
        tau = t[after] - t0
        amp = 5.0 if i % 2 else -5.0
        x[after] += amp * np.exp(-zeta * wn * tau) * np.cos(wd * tau) + 0.5 * tau
    x += rng.normal(0.0, 0.02, t.size)
    res = shaft_resonance(t, x, steps, span_s=0.1, skip_s=0.003)
    assert res is not None
    assert res.omega_n_rad_s == pytest.approx(wn, rel=0.01)
    assert abs(res.omega_n_rad_s - wn) <= res.omega_n_ci95
    assert res.zeta == pytest.approx(zeta, abs=0.01)


def test_no_ringing_no_resonance() -> None:
    """A first-order settling (a rigid shaft) has no complex pole pair."""
    t = np.arange(0, 2.0, DT)
    steps = [0.2, 0.7, 1.2]
    x = np.zeros(t.size)
    for t0 in steps:
        x += np.where(t >= t0, 3.0 * (1 - np.exp(-np.clip(t - t0, 0, None) / 0.004)), 0.0)
    x += np.random.default_rng(0).normal(0.0, 0.02, t.size)
    assert shaft_resonance(t, x, steps, span_s=0.08, skip_s=0.006) is None
