"""Band definitions for the paper's regulation time (issue 11): held band, first return."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from sim.analysis import band_held_after, first_return_s, step_metrics


def _ring(tau_s: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, 1.0, 0.001)
    y = np.where(t < 0.2, 0.0, 20.0 * np.exp(-(t - 0.2) / tau_s) * np.sin(40.0 * (t - 0.2)))
    return t, y


def test_the_band_held_after_a_time_is_the_band_whose_regulation_time_that_is() -> None:
    t, y = _ring()
    for after_s in (0.013, 0.05, 0.12):
        b = band_held_after(t, y, 0.2, 0.0, after_s)
        assert b == pytest.approx(np.max(np.abs(y[t >= 0.2 + after_s])))
        assert step_metrics(t, y, 0.2, reference=0.0, band=b).regulation_time_s <= after_s + 1e-12
        tighter = step_metrics(t, y, 0.2, reference=0.0, band=0.99 * b)
        assert tighter.regulation_time_s > after_s
    with pytest.raises(ValueError, match="after_s"):
        band_held_after(t, y, 0.2, 0.0, 2.0)


def test_first_return_ignores_later_swings() -> None:
    t, y = _ring(0.1)  # the second half-wave still leaves +-5
    # leaves +-5 on the first half-wave, back inside where 20 exp(-s/0.05) sin(40 s) falls to 5
    # after its peak at s = atan(4)/40
    root = brentq(
        lambda s: 20.0 * np.exp(-s / 0.1) * np.sin(40.0 * s) - 5.0, np.arctan(4) / 40, np.pi / 40
    )
    ret = first_return_s(t, y, 0.2, 0.0, 5.0)
    assert root <= ret <= root + 0.001 + 1e-12
    assert ret < step_metrics(t, y, 0.2, reference=0.0, band=5.0).regulation_time_s
    assert first_return_s(t, y, 0.2, 0.0, 50.0) == 0.0
    assert first_return_s(t, y + 100.0, 0.2, 0.0, 5.0) == float("inf")
