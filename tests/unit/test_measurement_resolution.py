"""Resolution and rate aware measurement (issue 10, item 6).

Blocks are built here by hand as a CAN bench delivers them: a 1 ms grid, each channel held from
its frames (one every ``period_s``), with ``fresh`` marking the samples where a frame arrived.
The expectations are computed from the frames themselves, not from the code under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import norm

from sequences import expand, format_preview, library_sequence, preview
from sequences.resolution import resolution_warnings
from sequences.steps import ChannelCriterion, SteadyCriteria
from service.bench.canbus.history import Series
from service.bench.port import ChannelResolution, CommandUpdate, Ratings, SampleBlock, Setpoint
from service.bench.simulated import SimulatedBench
from service.engine.measure import channel_stats, powers
from service.engine.resolution import resolution_evidence
from service.engine.stats import window_stats
from service.engine.steady import SteadyDetector, r_statistic
from sim import SimParams

DT_S = 0.001


def held(
    t_s: np.ndarray, frame_t_s: np.ndarray, frame_v: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Sample and hold of frames onto a grid, and which grid samples are the first after a
    frame (written out with a loop, independently of ``Series.hold``); frames up to one grid
    interval before the first sample were seen by an earlier block."""
    values = np.full(t_s.shape, np.nan)
    fresh = np.zeros(t_s.shape, dtype=bool)
    j = int(np.sum(frame_t_s <= t_s[0] - DT_S + 1e-12)) - 1
    for i, t in enumerate(t_s):
        new = j
        while new + 1 < frame_t_s.size and frame_t_s[new + 1] <= t + 1e-12:
            new += 1
        fresh[i] = new != j
        j = new
        if j >= 0:
            values[i] = frame_v[j]
    return values, fresh


def grid(t0_s: float, duration_s: float) -> np.ndarray:
    n = round(duration_s / DT_S)
    return t0_s + DT_S * np.arange(1, n + 1)


# --- statistics over the frames that arrived ---------------------------------------------------


def test_window_statistics_count_the_frames_that_arrived() -> None:
    """4 s of a current reported every 100 ms: 40 frames, not 4,000 held copies; the mean and
    the spread are those of the 40 frames (the one held from before the window is not in it)."""
    rng = np.random.default_rng(0)
    t = grid(10.0, 4.0)
    frame_t = 10.0 + 0.05 + 0.1 * np.arange(-1, 40)  # one frame before the window, 40 in it
    frame_v = 0.37 + 0.01 * rng.standard_normal(frame_t.size)
    frame_v[0] = 5.0  # the frame held into the window's first samples
    current, fresh = held(t, frame_t, frame_v)
    blk = SampleBlock(t, {"dc_current_a": current}, fresh={"dc_current_a": fresh})
    frames = frame_v[1:]
    for stats in (channel_stats(blk, ["dc_current_a"]), window_stats(blk, ["dc_current_a"])):
        s = stats["dc_current_a"]
        assert s.n == 40
        assert (s.mean, s.std, s.min, s.max) == pytest.approx(
            (frames.mean(), frames.std(ddof=1), frames.min(), frames.max()), rel=1e-12
        )


def test_powers_are_means_over_the_frames() -> None:
    """p_elec = mean of V x I over the drive status frames (both in one message), p_mech over
    the transducer's; held copies and the frame held from before the block do not count."""
    rng = np.random.default_rng(1)
    t = grid(0.0, 1.0)
    stat_t = 0.0155 + 0.02 * np.arange(-1, 50)
    volts = 400.0 + rng.standard_normal(stat_t.size)
    amps = 10.0 + rng.standard_normal(stat_t.size)
    volts[0], amps[0] = 0.0, 0.0
    xdcr_t = 0.0025 + 0.005 * np.arange(-1, 200)
    torque = 20.0 + rng.standard_normal(xdcr_t.size)
    speed = 1000.0 + rng.standard_normal(xdcr_t.size)
    torque[0] = speed[0] = 0.0
    ch: dict[str, np.ndarray] = {}
    fr: dict[str, np.ndarray] = {}
    for name, ft, fv in (
        ("dc_voltage_v", stat_t, volts),
        ("dc_current_a", stat_t, amps),
        ("torque_nm", xdcr_t, torque),
        ("speed_rpm", xdcr_t, speed),
    ):
        ch[name], fr[name] = held(t, ft, fv)
    p_mech, p_elec, eta = powers(SampleBlock(t, ch, fresh=fr))
    assert p_elec == pytest.approx(float(np.mean(volts[1:] * amps[1:])), rel=1e-12)
    assert p_mech == pytest.approx(
        float(np.mean(torque[1:] * speed[1:])) * 2 * math.pi / 60, rel=1e-12
    )
    assert eta == pytest.approx(p_mech / p_elec)


def test_series_marks_the_grid_samples_where_a_frame_arrived() -> None:
    """The CAN bench's history: a sample is fresh when a frame came in the grid interval that
    ends there (the first interval starts where the previous read ended)."""
    s = Series()
    frame_t = np.array([0.0004, 0.0021, 0.0022, 0.0050, 0.0100])
    for ft, fv in zip(frame_t, [1.0, 2.0, 3.0, 4.0, 5.0], strict=True):
        s.append(float(ft), fv)
    g = 0.002 + DT_S * np.arange(1, 9)  # 0.003 .. 0.010, the previous read ended at 0.002
    values, fresh = s.hold(g, 0.002)
    expected_v, expected_fresh = held(g, frame_t, np.array([1.0, 2.0, 3.0, 4.0, 5.0]))
    assert expected_fresh[0]  # 0.0021 and 0.0022 arrived after the previous read's end
    np.testing.assert_array_equal(values, expected_v)
    np.testing.assert_array_equal(fresh, expected_fresh)
    assert fresh.sum() == 3  # 0.0021/0.0022 (one sample), 0.0050, 0.0100


# --- a constant channel is steady --------------------------------------------------------------


def test_r_statistic_of_a_channel_that_does_not_move_is_one() -> None:
    r, _ = r_statistic(np.full((1, 30), 0.4))
    assert math.isnan(r[0, 0])  # the first value starts the filters
    np.testing.assert_array_equal(r[0, 1:], 1.0)


CRITERIA = SteadyCriteria(
    channels=(
        ChannelCriterion("speed_rpm", max_slope_per_s=2.0, band=1.5),
        ChannelCriterion("dc_current_a", max_slope_per_s=0.02, band=0.03),
    )
)


def _blocks(rng: np.random.Generator, current: np.ndarray, fresh: np.ndarray | None) -> list:
    t = grid(0.0, current.size * DT_S)
    speed = 200.0 + 0.5 * rng.standard_normal(t.size)
    out = []
    for a in range(0, t.size, 100):
        sl = slice(a, a + 100)
        f = {} if fresh is None else {"dc_current_a": fresh[sl]}
        out.append(
            SampleBlock(t[sl], {"speed_rpm": speed[sl], "dc_current_a": current[sl]}, fresh=f)
        )
    return out


@pytest.mark.parametrize("method", ["combined", "r_test", "slope"])
def test_a_constant_channel_is_steady(method: str) -> None:
    """A 0.37 A current read in 0.1 A steps with 10 mA of noise reads 0.4 A every time: the
    steadiest signal there is, steady as soon as the window is full (1 s) and R has warmed up."""
    rng = np.random.default_rng(2)
    current = np.full(5000, 0.4)
    crit = SteadyCriteria(channels=CRITERIA.channels, method=method)  # type: ignore[arg-type]
    det = SteadyDetector(crit)
    first = None
    for blk in _blocks(rng, current, None):
        if det.update(blk).steady and first is None:
            first = blk.t_end_s
    assert first is not None and first <= 1.3
    ev = det.evidence()["channels"]["dc_current_a"]
    assert ev["passed"] and ev["residual_std"] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_a_channel_reported_every_100_ms_is_judged_on_its_frames(seed: int) -> None:
    """White noise reported every 100 ms and held onto the 1 ms grid is steady: R is judged on
    the frames (one per mean), not on 50 ms means of held copies (which repeat, shrink the
    successive differences and inflate R); the window holds the 10 frames of the last second."""
    rng = np.random.default_rng(100 + seed)
    t = grid(0.0, 6.0)
    frame_t = 0.0005 + 0.1 * np.arange(60)
    current, fresh = held(t, frame_t, 10.0 + 0.01 * rng.standard_normal(60))
    det = SteadyDetector(CRITERIA)
    first = None
    for blk in _blocks(rng, current, fresh):
        if det.update(blk).steady and first is None:
            first = blk.t_end_s
    assert first is not None and first <= 2.5
    ev = det.evidence()["channels"]["dc_current_a"]
    assert ev["n"] == 10
    assert ev["r_means"] == 11  # the warm-up count: 10 frames per window are fewer


@pytest.mark.parametrize("seed", range(4))
def test_a_steady_signal_on_the_edge_between_two_steps_is_steady_at_its_resolution(
    seed: int,
) -> None:
    """0.35 A with 10 mA of noise in 0.1 A steps, every 100 ms: the frames alternate between
    0.3 and 0.4 A at random (scatter 0.05 A, above the 0.03 A band), though nothing moves. Told
    the channel's step, the detector judges the band as hypot(0.03, 0.1 / 2) and the point is
    steady; without it, the point waits as before."""
    rng = np.random.default_rng(200 + seed)
    t = grid(0.0, 10.0)
    frame_t = 0.0005 + 0.1 * np.arange(100)
    frames = 0.1 * np.round((0.35 + 0.01 * rng.standard_normal(100)) / 0.1)
    assert 0.2 < float(np.mean(frames > 0.35)) < 0.8
    current, fresh = held(t, frame_t, frames)
    blocks = _blocks(rng, current, fresh)
    told = SteadyDetector(CRITERIA, resolution={"dc_current_a": 0.1})
    untold = SteadyDetector(CRITERIA)
    first = None
    for blk in blocks:
        if told.update(blk).steady and first is None:
            first = blk.t_end_s
        untold.update(blk)
    assert first is not None and first <= 6.0
    ev = told.evidence()["channels"]["dc_current_a"]
    assert ev["band"] == pytest.approx(math.hypot(0.03, 0.05))
    assert ev["resolution_step"] == 0.1
    assert untold.t_first_steady_s is None


def test_r_values_of_held_white_noise_follow_the_white_noise_distribution() -> None:
    """Over many updates the R of a 100 ms channel exceeds 2.0 about as rarely as white noise's
    R over 11 values does (the combined method's warm-up count), not half the time."""
    rng = np.random.default_rng(7)
    t = grid(0.0, 60.0)
    frame_t = 0.0005 + 0.1 * np.arange(600)
    current, fresh = held(t, frame_t, 10.0 + 0.01 * rng.standard_normal(600))
    det = SteadyDetector(CRITERIA)
    rs = []
    for blk in _blocks(rng, current, fresh):
        r = det.update(blk).channels["dc_current_a"].r_value
        if blk.t_end_s > 2.0:
            rs.append(r)
    share = float(np.mean(np.asarray(rs) > 2.0))
    x = np.random.default_rng(0).standard_normal((20_000, 11))
    expected = float(np.mean(r_statistic(x)[0][:, -1] > 2.0))
    assert share < 3 * expected + 0.02


# --- the simulated bench's sensors at a report period ------------------------------------------


def test_simulated_sensor_report_period_holds_and_marks_arrivals() -> None:
    """A simulated current reported every 100 ms: 10 fresh samples per second, at the first
    sample of each report interval, equal to the unheld sensor's value there (same seed), and
    held across block boundaries; the other channels are fresh every sample."""
    kw = {"seed": 3}
    with (
        SimulatedBench("coarse", sensor_period_s={"dc_current_a": 0.1}, **kw) as coarse,
        SimulatedBench("ideal", **kw) as ideal,
    ):
        blocks_c = [coarse.read(0.037) for _ in range(27)]
        blocks_i = [ideal.read(0.037) for _ in range(27)]
    c, i = SampleBlock.concat(blocks_c), SampleBlock.concat(blocks_i)
    fresh = c.fresh_mask("dc_current_a")
    expected_t = np.concatenate(([0.001], 0.1 * np.arange(1, 10)))
    np.testing.assert_allclose(c.t_s[fresh], expected_t, atol=1e-9)
    np.testing.assert_array_equal(c.fresh_values("dc_current_a"), i["dc_current_a"][fresh])
    last = np.maximum.accumulate(np.where(fresh, np.arange(len(c)), 0))
    np.testing.assert_array_equal(c["dc_current_a"], i["dc_current_a"][last])
    assert c.fresh_mask("speed_rpm").all()
    assert coarse.resolution["dc_current_a"] == ChannelResolution(0.0, 0.1, "sensor")
    assert coarse.snapshot()["sensor_period_s"] == {"dc_current_a": 0.1}


def test_a_noise_free_sensor_is_still_quantised() -> None:
    """Quantisation without noise (to compare a CAN profile's steps with noise out of the
    way): every reading a whole number of steps, the nearest to the truth."""
    params = SimParams(noise_current_a=0.0, q_current_a=0.1)
    with SimulatedBench("q", params) as bench:
        bench.command(CommandUpdate(speed_rpm=Setpoint.step(300.0), enabled=True))
        blk = bench.read(0.5)
    np.testing.assert_allclose(blk["dc_current_a"], 0.1 * np.round(blk.truth["dc_current_a"] / 0.1))


@pytest.mark.parametrize(
    ("periods", "match"),
    [
        ({"power_w": 0.1}, "sensor_period_s: 'power_w' is not a measured channel"),
        ({"dc_current_a": 0.0001}, r"sensor_period_s.dc_current_a = 0.0001: must be .*>= .*0.001"),
    ],
)
def test_bad_sensor_period_names_field_value_and_limit(
    periods: dict[str, float], match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        SimulatedBench("bad", sensor_period_s=periods)


# --- the bias of a quantised mean ----------------------------------------------------------------


def quantised_mean(x: np.ndarray, sigma: float, q: float) -> float:
    """E[q round((x + n) / q)] for Gaussian n, averaged over the true values ``x``:
    sum over levels k of k q P(level k)."""
    k = np.arange(np.floor((x.min() - 6 * sigma) / q) - 1, np.ceil((x.max() + 6 * sigma) / q) + 2)
    upper = norm.cdf(((k[:, None] + 0.5) * q - x[None, :]) / sigma)
    lower = norm.cdf(((k[:, None] - 0.5) * q - x[None, :]) / sigma)
    return float(np.mean(np.sum(k[:, None] * q * (upper - lower), axis=0)))


def test_quantised_current_mean_is_biased_as_the_closed_form_says_and_within_the_stated_bound() -> (
    None
):
    """200 rpm, 5 N m on the simulator with the current in 0.1 A steps (10 mA of noise): the
    true current is about 0.37 A, the mean of the quantised readings about 0.398 A, as the
    closed form gives from the true current; the point's evidence bounds the bias by half a
    step, and the efficiency's bias by eq. (3), which the difference to the ideal bench obeys."""
    q = 0.1
    means = {}
    evidence = {}
    for name, params in (("coarse", SimParams(q_current_a=q)), ("ideal", SimParams())):
        with SimulatedBench(name, params, seed=5) as bench:
            bench.command(
                CommandUpdate(
                    speed_rpm=Setpoint.step(200.0),
                    drive_torque_nm=Setpoint.step(5.0),
                    enabled=True,
                )
            )
            bench.read(3.0)
            blk = SampleBlock.concat([bench.read(0.1) for _ in range(40)])
            p_mech, p_elec, eta = powers(blk)
            means[name] = (blk["dc_current_a"].mean(), eta, blk.truth["dc_current_a"])
            evidence[name] = resolution_evidence(
                bench.resolution, blk, p_mech_w=p_mech, p_elec_w=p_elec, efficiency=eta
            )
    truth = means["coarse"][2]
    assert 0.35 < truth.mean() < 0.39
    expected = quantised_mean(truth, 0.01, q)
    assert expected - truth.mean() > 0.02  # a large bias: the noise hardly dithers
    assert means["coarse"][0] == pytest.approx(expected, abs=0.002)
    ev = evidence["coarse"]
    assert ev["channels"]["dc_current_a"]["step"] == q
    assert ev["channels"]["dc_current_a"]["max_mean_bias"] == q / 2
    assert abs(means["coarse"][0] - truth.mean()) <= q / 2
    assert abs(means["coarse"][1] - means["ideal"][1]) <= ev["efficiency_max_bias"]
    assert evidence["ideal"]["efficiency_max_bias"] == 0.0


# --- warnings where the resolution is coarse for the sequence -----------------------------------

COARSE = {
    "dc_current_a": ChannelResolution(0.1, 0.1, "DB_DRIVE_STAT.DcCurrent"),
    "dc_voltage_v": ChannelResolution(1.0, 0.1, "DB_DRIVE_STAT.DcVoltage"),
    "speed_rpm": ChannelResolution(0.1, 0.005, "DB_XDCR.ShaftSpeed"),
}
FINE = {
    "dc_current_a": ChannelResolution(0.002, 0.02, "DB_DRIVE_STAT.DcCurrent"),
    "dc_voltage_v": ChannelResolution(0.01, 0.02, "DB_DRIVE_STAT.DcVoltage"),
    "speed_rpm": ChannelResolution(0.1, 0.005, "DB_XDCR.ShaftSpeed"),
}


def test_a_coarse_current_is_a_warning_naming_signal_resolution_and_point() -> None:
    steps = list(expand(library_sequence("efficiency_map"), Ratings()))
    warnings = resolution_warnings(steps, COARSE, dc_voltage_v=400.0)
    by_quantity = {(w.channel, w.quantity.split(" ")[1]): w for w in warnings}
    band = by_quantity[("dc_current_a", "band")]
    assert band.signal == "DB_DRIVE_STAT.DcCurrent" and band.step == 0.1 and band.needed == 0.03
    assert len(band.points) == 105  # every point waits on the current with a 0.03 A band
    assert "dc_current_a (DB_DRIVE_STAT.DcCurrent): resolution 0.1 A" in band.message
    assert "steady band (0.03 A" in band.message and "#1 200 rpm 5 N m" in band.message
    # the efficiency: bias <= q/2 at the least current |T omega| / V of a motoring point;
    # 100 * 0.05 / I > 1 pp for I < 5 A, i.e. |T omega| < 2 kW at 400 V
    eff = next(w for w in warnings if w.channel == "dc_current_a" and "efficiency" in w.quantity)
    labels = [label for _, label in eff.points]
    p_mech = {
        p.begin.label: abs(p.begin.speed_rpm * p.begin.torque_nm) * math.pi / 30
        for p in [*_points(steps)]
    }
    assert set(labels) == {lab for lab, p in p_mech.items() if p / 400.0 < 5.0}
    assert eff.needed == pytest.approx(200 * 5 * math.pi / 30 / 400.0)
    # 1 V at 400 V is 0.125 pp at worst: below the 1 pp tolerance; 0.1 rpm is fine
    assert not any(w.channel in ("dc_voltage_v", "speed_rpm") for w in warnings)
    assert resolution_warnings(steps, FINE, dc_voltage_v=400.0) == []


def _points(steps: list) -> list:
    from sequences.steps import BeginPoint

    class P:
        def __init__(self, b: BeginPoint) -> None:
            self.begin = b

    return [P(s) for s in steps if isinstance(s, BeginPoint) and s.kind in ("map", "reference")]


def test_preview_lists_the_resolution_warnings() -> None:
    seq = library_sequence("efficiency_map")
    p = preview(seq, Ratings(), resolution=COARSE)
    assert any("DB_DRIVE_STAT.DcCurrent" in w and "steady band" in w for w in p.resolution_warnings)
    text = format_preview(p)
    assert "signal resolution:" in text and "warning: dc_current_a" in text
    assert preview(seq, Ratings()).resolution_warnings == []


def test_a_bench_that_starts_marking_arrivals_mid_wait_is_named() -> None:
    """The detector lays out its streams at the first block: channels fresh at every sample are
    judged together, those that mark arrivals one by one; a mask appearing later is refused."""
    t = grid(0.0, 0.2)
    values = {"speed_rpm": np.full(t.size, 200.0), "dc_current_a": np.full(t.size, 0.4)}
    det = SteadyDetector(CRITERIA)
    det.update(SampleBlock(t[:100], {k: v[:100] for k, v in values.items()}))
    mask = np.zeros(100, dtype=bool)
    mask[::20] = True
    later = SampleBlock(
        t[100:], {k: v[100:] for k, v in values.items()}, fresh={"dc_current_a": mask}
    )
    with pytest.raises(ValueError, match="channel 'dc_current_a': the block marks arrivals"):
        det.update(later)
