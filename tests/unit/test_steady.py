"""Steady-state detection on synthetic 1 kHz data with the simulator's noise levels.

Noise (standard deviation per sample): speed 0.5 rpm, torque 0.05 N m, current 0.01 A,
temperature 0.1 K. Blocks of 50-200 ms, as the engine reads them.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from sequences import defaults
from sequences.steps import ChannelCriterion, DecouplingMode, SteadyCriteria, SteadyMethod
from service.bench.port import CommandUpdate, SampleBlock, Setpoint
from service.bench.simulated import SimulatedBench
from service.engine.stats import BinMeans, slope_resolution_per_s, window_stats
from service.engine.steady import SteadyDetector, _first_order, r_statistic

NOISE = {"speed_rpm": 0.5, "torque_nm": 0.05, "dc_current_a": 0.01, "winding_temp_c": 0.1}
RATE_HZ = 1000.0
METHODS: tuple[SteadyMethod, ...] = ("r_test", "slope", "combined")

#: Per-channel criteria for a 1 s window: limits several times the slope's standard error
#: (speed 0.055 rpm/s, torque 0.0055 N m/s, current 0.0011 A/s, temperature 0.011 K/s).
CHANNELS = (
    ChannelCriterion("speed_rpm", max_slope_per_s=2.0, band=1.0),
    ChannelCriterion("torque_nm", max_slope_per_s=0.2, band=0.1),
    ChannelCriterion("dc_current_a", max_slope_per_s=0.02, band=0.02),
    ChannelCriterion("winding_temp_c", max_slope_per_s=0.1, band=0.2),
)

Signal = Callable[[np.ndarray], dict[str, np.ndarray]]


def flat(**levels: float) -> Signal:
    base = {"speed_rpm": 1500.0, "torque_nm": 25.0, "dc_current_a": 25.0, "winding_temp_c": 80.0}
    base.update(levels)
    return lambda t: {k: np.full(t.shape, v) for k, v in base.items()}


def with_channel(signal: Signal, name: str, f: Callable[[np.ndarray], np.ndarray]) -> Signal:
    def g(t: np.ndarray) -> dict[str, np.ndarray]:
        out = signal(t)
        out[name] = f(t)
        return out

    return g


def blocks(
    signal: Signal,
    t0_s: float,
    t_end_s: float,
    rng: np.random.Generator,
    *,
    sizes: tuple[int, int] = (50, 201),
    noise: dict[str, float] = NOISE,
) -> Iterator[SampleBlock]:
    """Blocks of random length (50-200 samples) covering [t0_s, t_end_s) at 1 kHz, with truth."""
    i = round(t0_s * RATE_HZ)
    i_end = round(t_end_s * RATE_HZ)
    while i < i_end:
        n = min(int(rng.integers(*sizes)), i_end - i)
        t = np.arange(i, i + n) / RATE_HZ
        truth = signal(t)
        measured = {k: v + noise[k] * rng.standard_normal(n) for k, v in truth.items()}
        yield SampleBlock(t, measured, truth)
        i += n


def criteria(method: SteadyMethod = "combined", **kw: object) -> SteadyCriteria:
    return SteadyCriteria(channels=kw.pop("channels", CHANNELS), method=method, **kw)  # type: ignore[arg-type]


# --- steady signals -----------------------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", range(4))
def test_steady_signals_are_declared_steady_soon_after_the_window_fills(
    method: SteadyMethod, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    det = SteadyDetector(criteria(method))
    for blk in blocks(flat(), 0.0, 5.0, rng):
        if det.update(blk).steady:
            break
    assert det.t_first_steady_s is not None, det.evidence()
    # The R filters need about 0.55 s of 50 ms means, the window 1 s: nothing should need longer
    # than a few blocks beyond that for a truly steady signal.
    assert det.t_first_steady_s <= 1.6
    if method != "r_test":
        assert det.t_first_steady_s >= 1.0 - 1e-3  # never before the window is full


# --- ramps and steps ----------------------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize(
    ("channel", "rate_per_s"),
    [
        ("speed_rpm", 5.0),
        ("speed_rpm", 50.0),
        ("speed_rpm", -500.0),
        ("torque_nm", 1.0),
        ("torque_nm", -20.0),
    ],
)
def test_never_steady_during_a_ramp(method: SteadyMethod, channel: str, rate_per_s: float) -> None:
    rng = np.random.default_rng(11)
    start = flat()(np.zeros(1))[channel][0]
    signal = with_channel(flat(), channel, lambda t: start + rate_per_s * t)
    det = SteadyDetector(criteria(method))
    verdicts = [det.update(blk) for blk in blocks(signal, 0.0, 10.0, rng)]
    assert not any(v.steady for v in verdicts)
    assert det.t_first_steady_s is None
    assert verdicts[-1].ready  # not steady because of the ramp, not for want of data
    assert not verdicts[-1].channels[channel].passed


def first_order_step(
    amp: float, tau_s: float, t_step_s: float = 0.0
) -> Callable[[np.ndarray], np.ndarray]:
    def f(t: np.ndarray) -> np.ndarray:
        dt = np.clip(t - t_step_s, 0.0, None)
        rise = amp * (1.0 - np.exp(-dt / tau_s)) if tau_s > 0 else np.full(t.shape, amp)
        return np.asarray(1500.0 + np.where(t >= t_step_s, rise, 0.0))

    return f


def underdamped_step(amp: float, f_hz: float, zeta: float) -> Callable[[np.ndarray], np.ndarray]:
    wn = 2 * math.pi * f_hz
    wd = wn * math.sqrt(1 - zeta**2)
    phi = math.acos(zeta)

    def f(t: np.ndarray) -> np.ndarray:
        env = np.exp(-zeta * wn * t) / math.sqrt(1 - zeta**2)
        return np.asarray(1500.0 + amp * (1.0 - env * np.sin(wd * t + phi)))

    return f


def true_window_ok(
    det: SteadyDetector, truth_t: np.ndarray, truth_y: np.ndarray, crit: ChannelCriterion
) -> bool:
    """The noise-free signal over the detector's window meets the channel's criteria: its slope
    within the limit (give or take four standard errors of the measured slope) and its
    scatter about the line within the band."""
    w = det.criteria.window_s
    sel = truth_t > truth_t[-1] - w
    tt, yy = truth_t[sel], truth_y[sel]
    tc = tt - tt.mean()
    slope = float(tc @ (yy - yy.mean()) / (tc @ tc))
    resid = yy - yy.mean() - slope * tc
    se = slope_resolution_per_s(NOISE[crit.channel], w, RATE_HZ)
    return abs(slope) <= crit.max_slope_per_s + 4 * se and float(resid.std()) <= crit.band


STEPS = {
    "instant": first_order_step(20.0, 0.0),
    "tau_0.05s": first_order_step(20.0, 0.05),
    "tau_0.2s": first_order_step(20.0, 0.2),
    "tau_1s": first_order_step(20.0, 1.0),
    "tau_3s": first_order_step(20.0, 3.0),
    "ringing_2hz": underdamped_step(20.0, 2.0, 0.15),
}


@pytest.mark.parametrize("method", ["slope", "combined"])
@pytest.mark.parametrize("shape", sorted(STEPS))
def test_never_steady_during_a_step_response(method: SteadyMethod, shape: str) -> None:
    """As the engine uses it: a fresh detector from the moment the set point is commanded."""
    speed = STEPS[shape]
    signal = with_channel(flat(), "speed_rpm", speed)
    crit = CHANNELS[0]
    for seed in range(3):
        rng = np.random.default_rng(seed)
        det = SteadyDetector(criteria(method))
        seen_t: list[np.ndarray] = []
        decided = False
        for blk in blocks(signal, 0.0, 12.0, rng):
            seen_t.append(blk.t_s)
            st = det.update(blk)
            if st.steady:
                t_all = np.concatenate(seen_t)
                assert true_window_ok(det, t_all, speed(t_all), crit), (
                    f"{shape}: steady at {st.t_s:.3f} s while the true speed was still moving"
                )
                decided = True
        assert decided  # and it does get there


def test_an_instant_step_after_steady_is_caught_within_one_block() -> None:
    """A disturbance while the detector runs: the first block after it is no longer steady."""
    rng = np.random.default_rng(5)
    signal = with_channel(flat(), "speed_rpm", first_order_step(20.0, 0.0, t_step_s=3.0))
    det = SteadyDetector(criteria("combined"))
    for blk in blocks(signal, 0.0, 3.0, rng):
        det.update(blk)
    assert det.status.steady
    after = [det.update(blk) for blk in blocks(signal, 3.0, 8.0, rng)]
    # not steady again until the 1 s window has slid past the step and the R filters recovered
    t_back = next((v.t_s for v in after if v.steady), math.inf)
    assert t_back > 4.0
    assert not after[0].steady


# --- slow drift ---------------------------------------------------------------------------------


def test_slow_thermal_drift_is_caught_by_combined_but_passes_the_r_test_alone() -> None:
    """A temperature-driven 0.5 %/min drift of a 25 A current: 2.1 mA/s.

    With a 4 s window the slope's standard error for 10 mA noise is 0.14 mA/s, so a 1 mA/s limit
    passes a steady current (7 standard errors of margin) and rejects the drift (8 of margin).
    """
    drift_a_per_s = 25.0 * 0.005 / 60.0
    window_s = 4.0
    se = slope_resolution_per_s(NOISE["dc_current_a"], window_s, RATE_HZ)
    limit = 1e-3
    assert limit > 6 * se and drift_a_per_s - limit > 6 * se
    chans = (
        ChannelCriterion("speed_rpm", 2.0, 1.0),
        ChannelCriterion("torque_nm", 0.2, 0.1),
        ChannelCriterion("dc_current_a", limit, 0.02),
    )
    drifting = with_channel(flat(), "dc_current_a", lambda t: 25.0 + drift_a_per_s * t)

    def run(method: SteadyMethod, signal: Signal, seed: int) -> SteadyDetector:
        det = SteadyDetector(criteria(method, channels=chans, window_s=window_s))
        for blk in blocks(signal, 0.0, 60.0, np.random.default_rng(seed)):
            det.update(blk)
        return det

    for seed in range(2):
        r_only = run("r_test", drifting, seed)
        assert r_only.t_first_steady_s is not None  # the R-test alone calls the drift steady
        assert r_only.t_first_steady_s < 2.0
        combined = run("combined", drifting, seed)
        assert combined.t_first_steady_s is None  # the default criteria do not
        ev = combined.evidence()["channels"]["dc_current_a"]
        assert ev["passed_r"] and not ev["passed_slope"]
        assert ev["slope_per_s"] == pytest.approx(drift_a_per_s, abs=5 * se)
        # and the same criteria on a current that does not drift are met
        assert run("combined", flat(), seed).t_first_steady_s is not None


# --- the R-statistic ----------------------------------------------------------------------------


def r_reference(x: np.ndarray, l1: float, l2: float, l3: float) -> np.ndarray:
    """The textbook recursion, one sample at a time (Cao & Rhinehart 1995)."""
    xf, v2, d2, x_old = x[0], 0.0, 0.0, x[0]
    out = [math.nan]
    for xi in x[1:]:
        v2 = l2 * (xi - xf) ** 2 + (1 - l2) * v2
        xf = l1 * xi + (1 - l1) * xf
        d2 = l3 * (xi - x_old) ** 2 + (1 - l3) * d2
        x_old = xi
        out.append((2 - l1) * v2 / d2)
    return np.array(out)


def test_r_filter_state_across_blocks_equals_one_shot_and_the_recursion() -> None:
    rng = np.random.default_rng(3)
    x = np.cumsum(rng.standard_normal((3, 600)), axis=1) * 0.1 + rng.standard_normal((3, 600))
    lambdas = (0.2, 0.1, 0.05)
    whole, state_whole = r_statistic(x, lambdas)
    pieces = []
    state = None
    cuts = np.sort(rng.choice(np.arange(1, 600), size=25, replace=False))
    for part in np.split(x, cuts, axis=1):
        r, state = r_statistic(part, lambdas, state)
        pieces.append(r)
    chunked = np.concatenate(pieces, axis=1)
    np.testing.assert_allclose(chunked, whole, rtol=1e-12, equal_nan=True)
    assert state is not None and state.n == state_whole.n == 600
    for row in range(3):
        np.testing.assert_allclose(whole[row], r_reference(x[row], *lambdas), rtol=1e-10)


@pytest.mark.parametrize("seed", range(6))
def test_first_order_filter_equals_scipy_lfilter_with_its_initial_conditions(seed: int) -> None:
    """The R filters' recursion (LAPACK's banded solve) against scipy.signal.lfilter with zi."""
    from scipy.signal import lfilter

    rng = np.random.default_rng(seed)
    rows, n = int(rng.integers(1, 9)), int(rng.integers(1, 3000))
    x = rng.standard_normal((rows, n)) * 10.0 ** rng.uniform(-3, 3, size=(rows, 1))
    y_prev = rng.standard_normal(rows) * 10.0
    for gain in (0.05, 0.2, float(rng.uniform(0.01, 0.99))):
        pole = 1.0 - gain
        want, _ = lfilter([gain], [1.0, -pole], x, axis=1, zi=(pole * y_prev)[:, None])
        got = _first_order(gain, x, y_prev, pole)
        assert got.shape == want.shape and got.flags.c_contiguous
        scale = np.max(np.abs(want), axis=1, keepdims=True)
        assert np.all(np.abs(got - want) <= 1e-12 * scale)


def test_detector_gives_the_same_r_whatever_the_block_sizes() -> None:
    rng = np.random.default_rng(8)
    signal = with_channel(flat(), "speed_rpm", first_order_step(5.0, 0.5))
    data = list(blocks(signal, 0.0, 3.0, rng))
    whole = SampleBlock.concat(data)
    one = SteadyDetector(criteria("r_test"))
    one.update(whole)
    many = SteadyDetector(criteria("r_test"))
    for blk in data:
        many.update(blk)
    for name in ("speed_rpm", "torque_nm"):
        assert many.status.channels[name].r_value == pytest.approx(
            one.status.channels[name].r_value, rel=1e-10
        )
        assert many.status.channels[name].slope_per_s == pytest.approx(
            one.status.channels[name].slope_per_s, rel=1e-9
        )


def test_default_critical_value_rejects_white_noise_rarely() -> None:
    """The documented false-'transient' rate of r_critical = 2.0 with filters 0.2/0.1/0.1:
    about 0.25 % of R values of pure white noise exceed it (1.44 at 5 %, 1.73 at 1 %)."""
    x = np.random.default_rng(0).standard_normal((40, 5000))
    r, _ = r_statistic(x, (0.2, 0.1, 0.1))
    r = r[:, 50:]
    assert 0.001 < float(np.mean(r > 2.0)) < 0.005
    assert float(np.percentile(r, 95)) == pytest.approx(1.44, abs=0.04)
    assert float(np.median(r)) == pytest.approx(1.0, abs=0.03)


def test_critical_value_on_the_window_of_the_combined_method() -> None:
    """In ``combined`` mode R is computed afresh over the window's 20 means (1 s of 50 ms
    means): a noisier estimate than the long-running filters, so a steady channel exceeds 2.0 in
    about 1.3 % of the updates (documented in docs/steady-state.md), which only delays it."""
    x = np.random.default_rng(0).standard_normal((100_000, 20))
    r, _ = r_statistic(x, (0.2, 0.1, 0.1))
    last = r[:, -1]
    assert 0.010 < float(np.mean(last > 2.0)) < 0.016
    assert float(np.percentile(last, 95)) == pytest.approx(1.65, abs=0.04)
    assert float(np.median(last)) == pytest.approx(1.05, abs=0.03)


def test_bin_means_carry_incomplete_bins_across_blocks() -> None:
    t = np.arange(1000) / RATE_HZ
    y = np.vstack((t * 2.0, -t))
    whole = BinMeans(0.05, 2).push(t, y)
    bm = BinMeans(0.05, 2)
    parts = [
        bm.push(t[a:b], y[:, a:b]) for a, b in [(0, 7), (7, 60), (60, 61), (61, 555), (555, 1000)]
    ]
    t_means = np.concatenate([p[0] for p in parts])
    y_means = np.concatenate([p[1] for p in parts], axis=1)
    assert t_means.size == whole[0].size == 20
    np.testing.assert_allclose(t_means, whole[0])
    np.testing.assert_allclose(y_means, whole[1])
    np.testing.assert_allclose(whole[1][0], 2.0 * (np.arange(20) * 0.05 + 0.0245))


# --- the oracle ---------------------------------------------------------------------------------


def test_oracle_judges_the_noise_free_signals() -> None:
    """Measured speed with 5 rpm of noise never fits a 1 rpm band; its true value does."""
    rng = np.random.default_rng(2)
    noisy = dict(NOISE, speed_rpm=5.0)
    det = SteadyDetector(criteria("combined"))
    oracle = SteadyDetector(criteria("combined"), source="truth")
    for blk in blocks(flat(), 0.0, 5.0, rng, noise=noisy):
        det.update(blk)
        oracle.update(blk)
    assert det.t_first_steady_s is None
    assert oracle.t_first_steady_s is not None and oracle.t_first_steady_s <= 1.3
    ev = oracle.evidence()
    assert ev["source"] == "truth"
    assert ev["channels"]["speed_rpm"]["residual_std"] == pytest.approx(0.0, abs=1e-9)
    # R of the truth carries the measured noise: about 1 at steady state
    assert ev["channels"]["speed_rpm"]["r_value"] == pytest.approx(1.0, abs=0.05)


def test_oracle_is_not_steady_while_the_true_signal_settles() -> None:
    rng = np.random.default_rng(4)
    speed = first_order_step(20.0, 1.0)
    signal = with_channel(flat(), "speed_rpm", speed)
    oracle = SteadyDetector(criteria("combined"), source="truth")
    det = SteadyDetector(criteria("combined"))
    for blk in blocks(signal, 0.0, 12.0, rng):
        oracle.update(blk)
        det.update(blk)
    assert oracle.t_first_steady_s is not None and det.t_first_steady_s is not None
    # 20 rpm e^(-t/1 s) reaches the 2 rpm/s slope limit at about 2.3 s (window-averaged later)
    assert oracle.t_first_steady_s > 2.5
    assert det.t_first_steady_s >= oracle.t_first_steady_s - 0.5


def test_oracle_needs_truth() -> None:
    oracle = SteadyDetector(criteria(), source="truth")
    blk = SampleBlock(np.arange(100) / RATE_HZ, {k: np.zeros(100) for k in NOISE})
    with pytest.raises(ValueError, match="truth"):
        oracle.update(blk)


# --- evidence, statistics and errors -----------------------------------------------------------


def test_evidence_is_json_and_records_the_decision() -> None:
    rng = np.random.default_rng(1)
    det = SteadyDetector(criteria())
    assert json.loads(json.dumps(det.evidence(), allow_nan=False))["t_decision_s"] is None
    first_steady = None
    for blk in blocks(flat(), 10.0, 13.0, rng):  # as the engine does: stop at the decision
        if det.update(blk).steady:
            first_steady = blk.t_end_s
            break
    ev = json.loads(json.dumps(det.evidence(), allow_nan=False))
    assert first_steady is not None
    assert ev["method"] == "combined" and ev["window_s"] == 1.0
    assert ev["steady"] and ev["t_decision_s"] == ev["t_first_steady_s"] == first_steady
    assert ev["t_start_s"] == 10.0
    assert ev["time_to_steady_s"] == pytest.approx(first_steady - 10.0)
    assert set(ev["channels"]) == {c.channel for c in CHANNELS}
    speed = ev["channels"]["speed_rpm"]
    for key in (
        "slope_per_s",
        "residual_std",
        "r_value",
        "mean",
        "passed_slope",
        "passed_band",
        "passed_r",
    ):
        assert key in speed
    assert speed["mean"] == pytest.approx(1500.0, abs=0.1)
    assert speed["residual_std"] == pytest.approx(0.5, rel=0.1)


def test_window_stats() -> None:
    rng = np.random.default_rng(0)
    blk = next(blocks(flat(), 0.0, 0.2, rng, sizes=(200, 201)))
    stats = window_stats(blk, ["speed_rpm", "dc_current_a"])
    y = blk["speed_rpm"]
    s = stats["speed_rpm"]
    assert (s.mean, s.std, s.min, s.max, s.n) == pytest.approx(
        (y.mean(), y.std(ddof=1), y.min(), y.max(), 200)
    )
    assert window_stats(blk, ["speed_rpm"], source="truth")["speed_rpm"].std == 0.0
    with pytest.raises(ValueError, match="power_w"):
        window_stats(blk, ["power_w"])


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"r_critical": 1.0}, "r_critical"),
        ({"r_lambda2": 0.0}, "r_lambda2"),
        ({"window_s": -1.0}, "window_s"),
        ({"channels": ()}, "channels"),
        ({"channels": (ChannelCriterion("speed_rpm", 0.0, 1.0),)}, r"channels\[0\].max_slope"),
    ],
)
def test_bad_criteria_name_the_field(change: dict[str, object], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        SteadyDetector(SteadyCriteria(**{"channels": CHANNELS, **change}))  # type: ignore[arg-type]


def test_missing_channel_is_named() -> None:
    det = SteadyDetector(criteria())
    blk = SampleBlock(np.arange(10) / RATE_HZ, {"speed_rpm": np.zeros(10)})
    with pytest.raises(ValueError, match="torque_nm"):
        det.update(blk)


# --- on the simulator ---------------------------------------------------------------------------


@pytest.mark.parametrize("ramp_nm_per_s", [None, 50.0])
def test_detector_on_a_simulator_torque_step(ramp_nm_per_s: float | None) -> None:
    """A 10 -> 30 N m drive-torque step at 1000 rpm on the simulated bench (its own noise), with
    the detector started when the command ramp has finished, as ``wait_steady`` after
    ``set_point``. (A detector that sees the ramp itself remembers it for several seconds: the
    R-statistic's variance filters have to forget a transient far larger than the noise.)"""
    from sim import SimParams, Simulator

    sim = Simulator(SimParams(), seed=4)
    sim.settle(speed_rpm=1000.0, drive_torque_nm=10.0, decoupling="p12")
    sim.set_inputs(drive_torque_cmd_nm=30.0, torque_ramp_nm_per_s=ramp_nm_per_s)
    while not sim.commands_settled:
        sim.advance(0.05)
    crit = criteria(
        channels=(
            ChannelCriterion("speed_rpm", 2.0, 1.0),
            ChannelCriterion("torque_nm", 0.2, 0.1),
            ChannelCriterion("dc_current_a", 0.05, 0.05),
        )
    )
    det = SteadyDetector(crit)
    oracle = SteadyDetector(crit, source="truth")
    t0 = sim.time_s
    decided = None
    for _ in range(100):
        b = sim.advance(0.1)
        blk = SampleBlock(b.t_s, b.channels, b.truth)
        st, truth = det.update(blk), oracle.update(blk)
        if st.steady:
            # the true signals meet the slope and band criteria whenever the detector says so
            assert truth.window_steady, oracle.evidence()
            decided = decided or st.t_s
    assert decided is not None and decided - t0 < 5.0
    t_true = oracle.t_first_steady_s
    assert t_true is not None
    assert decided >= t_true - 0.5
    ev = det.evidence()["channels"]["torque_nm"]
    assert ev["mean"] == pytest.approx(float(b.truth["torque_nm"].mean()), abs=0.02)


# --- on the simulator, with the shipped map criteria --------------------------------------------

MAP_CRITERIA = defaults.wait_steady(defaults.DEFAULT_STEADY).criteria


def textbook_combined(crit: SteadyCriteria) -> tuple[SteadyDetector, SteadyDetector]:
    """What ``combined`` did before its R-test's memory was bounded: the textbook R filters
    (``r_test``, unbounded memory) and the window test, both required."""
    return (
        SteadyDetector(dataclasses.replace(crit, method="r_test")),
        SteadyDetector(dataclasses.replace(crit, method="slope")),
    )


def set_point_bench(
    seed: int, start: tuple[float, float], decoupling: DecouplingMode = "p12"
) -> SimulatedBench:
    bench = SimulatedBench("sim-steady", seed=seed)
    bench.sim.settle(speed_rpm=start[0], drive_torque_nm=start[1], decoupling=decoupling)
    bench.command(
        CommandUpdate(
            enabled=True,
            speed_rpm=Setpoint.step(start[0]),
            drive_torque_nm=Setpoint.step(start[1]),
            decoupling=decoupling,
        )
    )
    return bench


@pytest.mark.parametrize(
    ("start", "end"),
    [
        ((300.0, 20.0), (1000.0, 20.0)),  # a 700 rpm speed set point at constant torque
        ((1000.0, 20.0), (300.0, 20.0)),
        ((1000.0, 30.0), (1200.0, 30.0)),
        ((1000.0, 10.0), (1000.0, 40.0)),  # a torque set point at constant speed
    ],
)
@pytest.mark.parametrize("seed", range(2))
def test_after_a_set_point_the_detector_is_steady_soon_after_the_oracle(
    start: tuple[float, float], end: tuple[float, float], seed: int
) -> None:
    """As ``wait_steady`` after ``set_point`` (500 rpm/s, 50 N m/s ramps): detector and oracle
    start when the command ramps have finished. The combined detector decides within 0.5 s of
    the oracle, and the true signals are steady whenever it says so. The textbook R filters
    would have held a speed set point for another ~3 s: they remember the transient long after
    the true speed settled (the R-test's memory, docs/steady-state.md)."""
    bench = set_point_bench(seed, start)
    bench.command(
        CommandUpdate(
            speed_rpm=Setpoint.ramp(end[0], 500.0), drive_torque_nm=Setpoint.ramp(end[1], 50.0)
        )
    )
    while not bench.sim.commands_settled:
        bench.read(0.1)
    det = SteadyDetector(MAP_CRITERIA)
    oracle = SteadyDetector(MAP_CRITERIA, source="truth")
    old_r, old_window = textbook_combined(MAP_CRITERIA)
    t0 = bench.time_s
    t_old = None
    for _ in range(60):  # 6 s in 0.1 s blocks
        blk = bench.read(0.1)
        st, truth = det.update(blk), oracle.update(blk)
        old = old_r.update(blk).steady, old_window.update(blk).steady
        if all(old) and t_old is None:
            t_old = blk.t_end_s
        if st.steady:
            assert truth.window_steady, (st.t_s - t0, oracle.evidence())
    assert det.t_first_steady_s is not None and oracle.t_first_steady_s is not None
    t_det, t_oracle = det.t_first_steady_s - t0, oracle.t_first_steady_s - t0
    assert t_det <= t_oracle + 0.5, (t_det, t_oracle)
    assert t_det <= 2.0
    if start[0] != end[0]:
        assert t_old is None or t_old - t0 >= t_det + 2.0, (t_old, t_det)


@pytest.mark.parametrize(
    ("start", "command"),
    [
        ((300.0, 20.0), CommandUpdate(speed_rpm=Setpoint.ramp(1500.0, 200.0))),
        ((1000.0, 10.0), CommandUpdate(drive_torque_nm=Setpoint.ramp(40.0, 10.0))),
        ((1000.0, 10.0), CommandUpdate(drive_torque_nm=Setpoint.step(40.0))),  # a torque step
        ((1000.0, 20.0), CommandUpdate(speed_rpm=Setpoint.step(1100.0))),  # a speed step
    ],
)
def test_never_steady_during_a_ramp_or_a_step_on_the_simulator(
    start: tuple[float, float], command: CommandUpdate
) -> None:
    """Fed from the moment the command changes: never steady while a command ramp runs, and
    only when the true signals are steady (the oracle's window test on the noise-free data)."""
    for seed in range(2):
        bench = set_point_bench(seed, start)
        bench.command(command)
        det = SteadyDetector(MAP_CRITERIA)
        oracle = SteadyDetector(MAP_CRITERIA, source="truth")
        for _ in range(100):  # 10 s
            blk = bench.read(0.1)
            st, truth = det.update(blk), oracle.update(blk)
            ramping = not bench.sim.commands_settled
            assert not (st.steady and ramping), f"steady at {blk.t_end_s:.1f} s during the ramp"
            if st.steady:
                assert truth.window_steady, (blk.t_end_s, oracle.evidence())
        assert det.status.steady  # and it does get there once the signals have settled
