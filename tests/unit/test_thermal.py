"""Thermal equilibrium (IEC 60034-1, 2 K/h over two 15 min intervals) and the extrapolation of
the final temperature, on synthetic 1 kHz temperatures with 0.1 K of noise."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import pytest

from sequences.steps import ThermalCriteria
from service.bench.port import SampleBlock
from service.engine.stats import line_gradient_per_s
from service.engine.thermal import ThermalEquilibrium, ThermalStatus

RATE_HZ = 1000.0
NOISE_K = 0.1
TAU_S = 2400.0
T0_C, RISE_K = 40.0, 50.0

Curve = Callable[[np.ndarray], np.ndarray]


def first_order(t: np.ndarray) -> np.ndarray:
    return np.asarray(T0_C + RISE_K * (1.0 - np.exp(-t / TAU_S)))


def two_tau(t: np.ndarray) -> np.ndarray:
    return np.asarray(90.0 - 25.0 * np.exp(-t / 200.0) - 25.0 * np.exp(-t / 2400.0))


def blocks(
    curve: Curve, t_end_s: float, seed: int, block_s: float = 1.0, t0_s: float = 0.0
) -> Iterator[SampleBlock]:
    rng = np.random.default_rng(seed)
    n = round(block_s * RATE_HZ)
    i, i_end = round(t0_s * RATE_HZ), round(t_end_s * RATE_HZ)
    while i < i_end:
        m = min(n, i_end - i)
        t = np.arange(i, i + m) / RATE_HZ
        yield SampleBlock(t, {"winding_temp_c": curve(t) + NOISE_K * rng.standard_normal(m)})
        i += m


@dataclass
class Run:
    th: ThermalEquilibrium
    history: list[ThermalStatus]


def run(
    curve: Curve,
    t_end_s: float,
    criteria: ThermalCriteria | None = None,
    *,
    seed: int = 0,
    block_s: float = 1.0,
    stop: bool = False,
    **kw: float,
) -> Run:
    th = ThermalEquilibrium(criteria or ThermalCriteria(), **kw)  # type: ignore[arg-type]
    history = []
    for blk in blocks(curve, t_end_s, seed, block_s):
        st = th.update(blk)
        history.append(st)
        if stop and st.stop:
            break
    return Run(th, history)


@pytest.fixture(scope="module")
def three_hours() -> Run:
    """A 3-hour hold of a first-order rise with a 2400 s time constant, in 1 s blocks."""
    return run(first_order, 3 * 3600.0)


def true_gradients_k_per_h(
    curve: Curve, t_end_s: float, interval_s: float = 900.0
) -> tuple[float, float]:
    """Straight-line gradients of the noise-free curve over the two last intervals (1 s means)."""
    t = np.arange(t_end_s - 2 * interval_s, t_end_s, 1.0) + 0.5
    y = curve(t)
    half = t.size // 2
    return (
        line_gradient_per_s(t[:half], y[:half]) * 3600.0,
        line_gradient_per_s(t[half:], y[half:]) * 3600.0,
    )


def test_equilibrium_only_once_both_true_gradients_are_at_most_2_k_per_h(three_hours: Run) -> None:
    th, history = three_hours.th, three_hours.history
    t_d = th.t_decision_s
    assert t_d is not None
    first = next(s for s in history if s.equilibrium)
    assert first.t_s == t_d and first.reason == "iec60034"
    assert not any(s.equilibrium for s in history if s.t_s < t_d)
    g1, g2 = true_gradients_k_per_h(first_order, t_d + 1e-3)
    assert max(abs(g1), abs(g2)) <= 2.0
    # and not late: a minute earlier the true earlier-interval gradient was still above 2 K/h (the
    # criterion waits for |gradient| + 2 standard errors <= 2 K/h: a few seconds of margin)
    g1_before, _ = true_gradients_k_per_h(first_order, t_d - 60.0)
    assert g1_before > 2.0
    # both measured gradients at the decision agree with the noise-free ones
    assert first.gradients_k_per_h == pytest.approx((g1, g2), abs=0.02)
    # analytically: the earlier interval's gradient 75 K/h exp(-t/tau) at its middle reaches 2 K/h
    assert t_d == pytest.approx(TAU_S * math.log(75.0 / 2.0) + 1350.0, abs=60.0)


def test_extrapolation_within_1_k_by_two_and_a_half_time_constants(three_hours: Run) -> None:
    at = next(s for s in three_hours.history if s.t_s >= 2.5 * TAU_S)
    p = at.prediction
    assert p.valid and p.model == "one_tau"
    assert abs(p.final_c - (T0_C + RISE_K)) <= 1.0
    assert p.uncertainty_k < 1.0
    assert p.tau_s == pytest.approx(TAU_S, rel=0.05)
    # the prediction is advisory by default: the hold did not stop on it
    assert not any(
        s.stop for s in three_hours.history if s.t_s < (three_hours.th.t_decision_s or 0)
    )


def test_two_time_constant_data_picks_the_two_tau_model() -> None:
    r = run(two_tau, 6000.0, block_s=2.0)
    # Early on only the fast mode shows, and a one-time-constant fit of it is tight and about
    # 18 K low; the drift between fits keeps it from being called valid.
    for s in r.history:
        if s.prediction.valid:
            assert s.prediction.final_c == pytest.approx(90.0, abs=1.0), s.prediction
    assert any(s.prediction.model == "one_tau" and not s.prediction.valid for s in r.history)
    p = r.th.prediction()
    assert p["valid"] and p["model"] == "two_tau"
    assert p["aic"]["two_tau"] < p["aic"]["one_tau"]
    assert p["final_c"] == pytest.approx(90.0, abs=1.0)
    assert p["tau1_s"] == pytest.approx(200.0, rel=0.2)
    assert p["tau2_s"] == pytest.approx(2400.0, rel=0.1)


def test_history_is_decimated_and_bounded(three_hours: Run) -> None:
    th = three_hours.th
    tr = th.trace()
    assert set(tr) == {"t_s", "temp_c"}
    assert len(tr["t_s"]) == len(tr["temp_c"]) == 3 * 3600  # 1 s means of 10.8 million samples
    assert tr["t_s"][0] == pytest.approx(0.4995)
    np.testing.assert_allclose(tr["temp_c"][:5], first_order(np.arange(5) + 0.4995), atol=0.02)
    small = run(first_order, 1500.0, max_points=1000, block_s=5.0).th
    assert 500 <= len(small.trace()["t_s"]) <= 1000


def test_decimation_does_not_depend_on_block_sizes() -> None:
    a = ThermalEquilibrium(ThermalCriteria())
    b = ThermalEquilibrium(ThermalCriteria())
    data = list(blocks(first_order, 120.0, seed=3, block_s=0.1))
    for blk in data:
        a.update(blk)
    whole = SampleBlock.concat(data)
    rng = np.random.default_rng(1)
    i = 0
    while i < len(whole):
        n = int(rng.integers(20, 3000))
        b.update(
            SampleBlock(whole.t_s[i : i + n], {k: v[i : i + n] for k, v in whole.channels.items()})
        )
        i += n
    np.testing.assert_allclose(a.trace()["temp_c"], b.trace()["temp_c"], rtol=0, atol=1e-9)
    assert len(a.trace()["t_s"]) == 120


def test_flat_temperature_is_at_equilibrium_once_two_intervals_are_covered() -> None:
    r = run(lambda t: np.full(t.shape, 70.0), 2000.0, block_s=2.0)
    assert r.th.t_decision_s == pytest.approx(1800.0, abs=2.1)


def test_stop_on_prediction_is_opt_in() -> None:
    crit = ThermalCriteria(stop_on_prediction=True, prediction_tolerance_k=0.5)
    r = run(first_order, 3000.0, crit, stop=True, block_s=2.0)
    last = r.history[-1]
    assert last.stop and last.reason == "prediction" and not last.equilibrium
    assert last.t_s < 3000.0
    assert last.prediction.uncertainty_k < 0.5
    assert abs(last.prediction.final_c - (T0_C + RISE_K)) <= 1.0
    # the same data with the default criteria keeps going
    assert not any(s.stop for s in run(first_order, 3000.0, block_s=2.0).history)


def test_fits_are_throttled_for_a_one_hour_hold_in_small_blocks() -> None:
    th = run(first_order, 3600.0, block_s=0.1).th
    assert th.fits_done <= 3600 / th.fit_every_s + 1
    assert th.prediction()["valid"]


def test_status_and_evidence_are_json(three_hours: Run) -> None:
    ev = three_hours.th.evidence()
    back = json.loads(json.dumps(ev, allow_nan=False))
    assert back["criterion"] == "iec60034-1"
    assert back["channel"] == "winding_temp_c"
    assert back["t_decision_s"] == three_hours.th.t_decision_s
    assert back["prediction"]["model"] == "one_tau"
    assert back["gradient_1_k_per_h"] is not None
    fresh = ThermalEquilibrium(ThermalCriteria())
    json.dumps(fresh.evidence(), allow_nan=False)
    assert fresh.prediction()["valid"] is False


def test_bad_criteria_and_missing_channel_are_named() -> None:
    with pytest.raises(ValueError, match="interval_s"):
        ThermalEquilibrium(ThermalCriteria(interval_s=5.0))
    with pytest.raises(ValueError, match="max_gradient_k_per_h"):
        ThermalEquilibrium(ThermalCriteria(max_gradient_k_per_h=0.0))
    th = ThermalEquilibrium(ThermalCriteria(channel="housing_temp_c"))
    with pytest.raises(ValueError, match="housing_temp_c"):
        th.update(SampleBlock(np.arange(10) / RATE_HZ, {"winding_temp_c": np.zeros(10)}))
