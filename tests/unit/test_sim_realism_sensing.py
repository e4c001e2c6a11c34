"""In-loop sensing (issue 11): the PI sees a sampled, filtered, quantised, noisy speed.

The block simulator is checked against an independent per-sample loop written out here (a
digital PI at the loop sample, the plant's exact ZOH over each held command), against the
continuous loop in the limit of a fast sample, and against what an encoder can report.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from sim import ParamError, SimParams, Simulator

RPM = 2 * math.pi / 60


def independent_loop(
    p: SimParams,
    h: float,
    n: int,
    speed_rpm: float,
    torque_steps: dict[int, float],
    meas_noise: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """A sampled speed loop with P12 on a rigid shaft, sample by sample, no limit reached.

    At each instant: raw speed (true, or from encoder counts), plus noise, through the digital
    filter y = a y_prev + (1 - a) raw; e = ref - y; mu_c2 = kp e + ki xi; xi += h e;
    mu1 = mu_c1, mu2 = mu_c2 - mu_c1 held over the sample into the plant (exact ZOH).
    """
    j = p.j_m + p.j_d + p.j_n
    a = np.array(
        [
            [-(p.b_m + p.b_d) / j, 1 / j, 1 / j, 0.0],
            [0.0, -1 / p.tau_m_s, 0.0, 0.0],
            [0.0, 0.0, -1 / p.tau_d_s, 0.0],
            [1.0, 0.0, 0.0, 0.0],  # the angle, for the encoder
        ]
    )
    bh = np.array([[0.0, 0.0], [1 / p.tau_m_s, 0.0], [0.0, 1 / p.tau_d_s], [0.0, 0.0]])
    m = np.zeros((6, 6))
    m[:4, :4], m[:4, 4:] = a, bh
    e = expm(m * h)
    phi, gam = e[:4, :4], e[:4, 4:]
    omega0 = speed_rpm * RPM
    t_d0 = (p.b_m + p.b_d) * omega0  # steady state at zero drive torque
    x = np.array([omega0, 0.0, t_d0, 0.0])
    xi = t_d0 / p.ki
    y_prev = omega0
    a_f = math.exp(-h / p.speed_meas_tau_s) if p.speed_meas_tau_s > 0 else 0.0
    counts = p.encoder_counts_per_rev
    per_rad = counts / (2 * math.pi)
    count_prev = math.floor(-omega0 * h * per_rad)
    mu_c1 = 0.0
    out = {"speed_rpm": np.empty(n), "torque_cmd": np.empty(n), "loop_speed_rpm": np.empty(n)}
    for k in range(n):
        mu_c1 = torque_steps.get(k, mu_c1)
        if counts > 0:
            count = math.floor(x[3] * per_rad)
            raw = (count - count_prev) / (per_rad * h)
            count_prev = count
        else:
            raw = x[0]
        if meas_noise is not None:
            raw += meas_noise[k]
        y = a_f * y_prev + (1 - a_f) * raw
        y_prev = y
        err = speed_rpm * RPM - y
        mu_c2 = p.kp * err + p.ki * xi
        xi += h * err
        x = phi @ x + gam @ np.array([mu_c1, mu_c2 - mu_c1])
        out["speed_rpm"][k] = x[0] / RPM
        out["torque_cmd"][k] = mu_c1
        out["loop_speed_rpm"][k] = y / RPM
    return out


def _block(p: SimParams, dt: float, speed_rpm: float, steps: list[tuple[float, float]]) -> dict:
    sim = Simulator(p, noise=False, dt_s=dt)
    sim.settle(speed_rpm=speed_rpm, drive_torque_nm=0.0, decoupling="p12")
    parts = []
    t = 0.0
    for t_next, torque in steps:
        parts.append(sim.advance(t_next - t).truth)
        sim.set_inputs(drive_torque_cmd_nm=torque)
        t = t_next
    parts.append(sim.advance(0.4).truth)
    return {k: np.concatenate([b[k] for b in parts]) for k in parts[0]}


@pytest.mark.parametrize(
    ("loop_s", "dt_s", "tau_f"),
    [(1e-3, 1e-3, 0.0), (1e-3, 1e-3, 0.002), (2.5e-4, 1e-3, 0.001), (5e-4, 5e-4, 0.003)],
)
def test_sampled_loop_matches_an_independent_per_sample_loop(
    loop_s: float, dt_s: float, tau_f: float
) -> None:
    p = SimParams(loop_sample_s=loop_s, speed_meas_tau_s=tau_f)
    blk = _block(p, dt_s, 1000.0, [(0.05, 20.0), (0.3, -15.0)])
    sub = round(dt_s / loop_s)
    n = blk["speed_rpm"].size * sub
    steps = {round(0.05 / loop_s): 20.0, round(0.3 / loop_s): -15.0}
    ref = independent_loop(p, loop_s, n, 1000.0, steps)
    speed = ref["speed_rpm"][sub - 1 :: sub]
    assert np.ptp(speed) > 5.0  # the step moved the speed
    np.testing.assert_allclose(blk["speed_rpm"], speed, rtol=0, atol=1e-7)  # 1e-10 relative
    np.testing.assert_allclose(
        blk["loop_speed_rpm"], ref["loop_speed_rpm"][sub - 1 :: sub], rtol=0, atol=1e-7
    )


def test_encoder_loop_matches_the_independent_loop_and_reports_whole_counts() -> None:
    counts, h = 2048.0, 1e-3
    p = SimParams(loop_sample_s=h, encoder_counts_per_rev=counts)
    blk = _block(p, h, 1000.0, [(0.05, 20.0)])
    ref = independent_loop(p, h, blk["speed_rpm"].size, 1000.0, {50: 20.0})
    np.testing.assert_allclose(blk["speed_rpm"], ref["speed_rpm"], rtol=0, atol=1e-7)
    # every speed the loop saw is a whole number of counts per sample
    res_rpm = 60.0 / (counts * h)
    per_count = blk["loop_speed_rpm"] / res_rpm
    np.testing.assert_allclose(per_count, np.round(per_count), rtol=0, atol=1e-6)
    # and on average the true speed (the counts telescope: mean = angle travelled / time)
    assert np.mean(blk["loop_speed_rpm"][100:]) == pytest.approx(
        np.mean(blk["speed_rpm"][99:-1]), abs=res_rpm / 50
    )


def test_loop_noise_propagates_as_in_the_independent_loop() -> None:
    h = 1e-3
    p = SimParams(loop_sample_s=h, speed_meas_noise_rpm=2.0, speed_meas_tau_s=0.002)
    sim = Simulator(p, seed=5, noise=False, dt_s=h)
    sim.settle(speed_rpm=800.0, drive_torque_nm=0.0, decoupling="p12")
    blk = sim.advance(1.0).truth
    # the noise the loop saw: y - a y_prev - (1 - a) omega = (1 - a) * noise
    a = math.exp(-h / 0.002)
    y = blk["loop_speed_rpm"] * RPM
    omega_start = np.concatenate([[800.0 * RPM], blk["speed_rpm"][:-1] * RPM])
    y_prev = np.concatenate([[800.0 * RPM], y[:-1]])
    noise = (y - a * y_prev - (1 - a) * omega_start) / (1 - a)
    assert np.std(noise) == pytest.approx(2.0 * RPM, rel=0.1)
    ref = independent_loop(p, h, 1000, 800.0, {}, meas_noise=noise)
    np.testing.assert_allclose(blk["speed_rpm"], ref["speed_rpm"], rtol=0, atol=1e-9)
    assert np.std(blk["speed_rpm"]) > 0.05  # the loop moved the real speed with the noise


@pytest.mark.parametrize("tau_f", [0.0, 0.003])
def test_a_fast_sampled_loop_tends_to_the_continuous_one(tau_f: float) -> None:
    steps = [(0.05, 26.0)]
    cont = _block(SimParams(speed_meas_tau_s=tau_f), 1e-3, 1000.0, steps)
    fast = _block(SimParams(loop_sample_s=2e-5, speed_meas_tau_s=tau_f), 1e-3, 1000.0, steps)
    slow = _block(SimParams(loop_sample_s=1e-3, speed_meas_tau_s=tau_f), 1e-3, 1000.0, steps)
    response = np.ptp(cont["speed_rpm"])
    err_fast = np.max(np.abs(fast["speed_rpm"] - cont["speed_rpm"]))
    err_slow = np.max(np.abs(slow["speed_rpm"] - cont["speed_rpm"]))
    assert err_fast < 0.01 * response
    assert err_fast < 0.1 * err_slow


def test_a_speed_filter_raises_the_p12_residual() -> None:
    """A filter delays the PI's view of the speed: the PI reacts later to the same pulse."""
    p2p = {}
    for tau in (0.0, 0.005):
        t = _block(SimParams(speed_meas_tau_s=tau), 1e-3, 1000.0, [(0.05, 26.0)])
        p2p[tau] = np.ptp(t["speed_rpm"])
    assert p2p[0.005] > p2p[0.0] * 1.02


def test_equal_lags_p12_still_decouples_a_sampled_filtered_loop() -> None:
    p = SimParams(tau_m_s=0.002, tau_d_s=0.002, loop_sample_s=5e-4, speed_meas_tau_s=0.002)
    t = _block(p, 1e-3, 1000.0, [(0.05, 26.0)])
    assert np.max(np.abs(t["speed_rpm"] - 1000.0)) < 1e-8


def test_sensing_parameters_are_validated() -> None:
    with pytest.raises(ParamError, match="encoder_counts_per_rev"):
        SimParams(encoder_counts_per_rev=1024.0)  # counts need a loop sample
    with pytest.raises(ParamError, match="encoder_counts_per_rev"):
        SimParams(loop_sample_s=1e-3, encoder_counts_per_rev=1024.5)
    with pytest.raises(ValueError, match="loop_sample_s"):
        Simulator(SimParams(loop_sample_s=3e-4), dt_s=1e-3)
    with pytest.raises(ValueError, match="loop_sample_s"):
        Simulator(SimParams(loop_sample_s=2e-3), dt_s=1e-3)


@pytest.mark.parametrize("decoupling", ["p12", "full"])
def test_sampled_loop_through_its_limits_is_independent_of_how_the_span_is_cut(
    decoupling: str,
) -> None:
    p = SimParams(loop_sample_s=5e-4, speed_meas_tau_s=0.001, delay_d_s=0.0015)

    def run(pieces: int) -> np.ndarray:
        sim = Simulator(p, noise=False)
        sim.settle(speed_rpm=500.0, drive_torque_nm=10.0, decoupling=decoupling)
        sim.set_inputs(speed_cmd_rpm=1800.0, drive_torque_cmd_nm=45.0)  # PI and dyno saturate
        return np.concatenate([sim.advance(2.0 / pieces).truth["speed_rpm"] for _ in range(pieces)])

    whole = run(1)
    assert whole[-1] == pytest.approx(1800.0, abs=0.5)
    np.testing.assert_allclose(run(40), whole, rtol=0, atol=1e-7)


def test_with_every_effect_off_the_plant_has_the_paper_loop_states_only() -> None:
    from sim.plant import layout

    lay = layout(SimParams(), 1e-3)
    assert (lay.n_z, lay.sampled, lay.omega_f, lay.theta_s, lay.theta_d) == (5, False, -1, -1, -1)
    truth = Simulator(SimParams(), noise=False).advance(0.01).truth
    assert "loop_speed_rpm" not in truth and "drive_speed_rpm" not in truth
    on = Simulator(SimParams(speed_meas_tau_s=0.002), noise=False).advance(0.01).truth
    assert "loop_speed_rpm" in on
