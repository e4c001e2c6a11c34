"""Transport delays of the torque references (issue 11): exact, whole samples or not.

``delay_d_s`` delays the dynamometer's whole torque reference (PI output and P12's -mu_c1),
``delay_m_s`` the drive's. Checked against the closed-form torque impulse
of a P12 step, against a finer step where the delay is a whole number of samples, and against
the equal-lag, equal-delay case where P12 cancels exactly.
"""

from __future__ import annotations

import numpy as np
import pytest

from sim import SimParams, Simulator
from sim.analysis import step_metrics
from sim.plant import layout

RPM = 2 * np.pi / 60
# a loop that barely regulates and a shaft without friction: the speed integrates the net torque
OPEN = {"kp": 1e-9, "ki": 1e-9, "b_m": 0.0, "b_d": 1e-12}


def _step(p: SimParams, dt_s: float, t_to: float, span_s: float = 0.2, t_from: float = 0.0):
    sim = Simulator(p, noise=False, dt_s=dt_s)
    sim.settle(speed_rpm=1000.0, drive_torque_nm=t_from, decoupling="p12")
    sim.set_inputs(drive_torque_cmd_nm=t_to)
    return sim.advance(span_s)


@pytest.mark.parametrize(
    ("delay_m_s", "delay_d_s"),
    [(0.0, 0.0), (0.0, 0.002), (0.0, 0.0025), (0.0013, 0.0037), (0.0042, 0.0007)],
)
def test_p12_speed_change_is_the_closed_form_torque_impulse(
    delay_m_s: float, delay_d_s: float
) -> None:
    """Drive T (1 - exp(-(t - D_m)/tau_m)), dyno -T (1 - exp(-(t - D_d)/tau_d)): their sum
    integrates to T (tau_d + D_d - tau_m - D_m), and J delta_omega is that impulse."""
    p = SimParams(delay_m_s=delay_m_s, delay_d_s=delay_d_s, **OPEN)
    blk = _step(p, 1e-3, 26.0)
    impulse = 26.0 * (p.tau_d_s + delay_d_s - p.tau_m_s - delay_m_s)
    expected_rpm = 1000.0 + impulse / p.j_total / RPM
    assert blk.truth["speed_rpm"][-1] == pytest.approx(expected_rpm, abs=1e-6)


@pytest.mark.parametrize("delay_d_s", [0.0025, 0.0037])
def test_a_fractional_delay_equals_whole_samples_at_a_finer_step(delay_d_s: float) -> None:
    p = SimParams(delay_m_s=0.0004, delay_d_s=delay_d_s, **OPEN)
    assert layout(p, 1e-3).f_d > 0 and layout(p, 1e-4).f_d == 0.0
    coarse = _step(p, 1e-3, 26.0, 0.05).truth
    fine = _step(p, 1e-4, 26.0, 0.05).truth
    for name in ("speed_rpm", "torque_nm", "drive_torque_nm", "dyno_torque_nm"):
        np.testing.assert_allclose(coarse[name], fine[name][9::10], rtol=0, atol=1e-9)


def test_equal_lags_and_equal_delays_keep_p12_exact() -> None:
    p = SimParams(tau_m_s=0.002, tau_d_s=0.002, delay_m_s=0.0025, delay_d_s=0.0025)
    dev = np.abs(_step(p, 1e-3, 26.0, 0.5).truth["speed_rpm"] - 1000.0)
    assert np.max(dev) < 1e-8
    unequal = SimParams(tau_m_s=0.002, tau_d_s=0.002, delay_m_s=0.0, delay_d_s=0.0025)
    assert np.max(np.abs(_step(unequal, 1e-3, 26.0, 0.5).truth["speed_rpm"] - 1000.0)) > 5.0


def test_dyno_delay_grows_the_p12_residual_by_the_missing_impulse() -> None:
    """+26 -> -26 N m at 1000 rpm, default loop: each ms of dyno delay adds 52 N m x 1 ms of
    uncancelled impulse, 5.1 rpm of free speed change; the slow PI (crossover ~20 rad/s)
    takes back only a little of it during the pulse."""
    dev = {}
    for d in (0.0, 0.001, 0.002, 0.005, 0.010):
        blk = _step(SimParams(delay_d_s=d), 1e-3, -26.0, 1.5, t_from=26.0)
        m = step_metrics(blk.t_s, blk.truth["speed_rpm"], 0.0, reference=1000.0, band=5.0)
        dev[d] = (m.max_deviation, m.peak_to_peak)
    per_ms = 52.0 * 1e-3 / SimParams().j_total / RPM  # 5.12 rpm per ms, open loop
    grow = dev[0.001][0] - dev[0.0][0]
    assert 0.85 * per_ms < grow < per_ms
    assert dev[0.0][1] == pytest.approx(18.0, abs=0.1)  # the documented P12 residual
    # the figures: 2 / 5 / 10 ms -> about 32 / 54 / 97 rpm peak-to-peak
    for d, p2p in ((0.002, 32.0), (0.005, 54.0), (0.010, 97.0)):
        assert dev[d][1] == pytest.approx(p2p, rel=0.02)
