"""Physics of the simulated bench: steady state, decoupling, RGA, energy, heat."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim import SimParams, Simulator, steady_state, true_efficiency
from sim.analysis import lambda_11, p21_response, step_metrics
from sim.thermal import thermal_steady_state

RPM = 2 * math.pi / 60


@pytest.mark.parametrize("decoupling", ["none", "p12", "full"])
def test_steady_state_under_constant_commands_equals_the_analytic_solution(
    decoupling: str,
) -> None:
    sim = Simulator(SimParams(), noise=False)
    sim.set_inputs(
        speed_cmd_rpm=800.0,
        drive_torque_cmd_nm=15.0,
        decoupling=decoupling,
        speed_ramp_rpm_per_s=2000.0,
        torque_ramp_nm_per_s=100.0,
    )
    sim.advance(400.0)  # full decoupling has P21's slow pole B_D/J_DN (11 s)
    blk = sim.advance(1.0)
    ss = steady_state(sim.params, 800.0, 15.0, decoupling, winding_temp_c=sim.winding_temp_c)
    assert blk.truth["speed_rpm"][-1] == pytest.approx(800.0, abs=1e-6)
    assert blk.truth["torque_nm"][-1] == pytest.approx(ss.t_sh_nm, abs=1e-6)
    assert blk.truth["drive_torque_nm"][-1] == pytest.approx(ss.t_m_nm, abs=1e-6)
    assert blk.truth["dyno_torque_nm"][-1] == pytest.approx(ss.t_d_nm, abs=1e-6)
    assert blk.truth["p_elec_w"][-1] == pytest.approx(ss.p_elec_w, rel=1e-6)
    assert sim.commands_settled


def test_full_decoupling_delivers_the_commanded_shaft_torque_at_steady_state() -> None:
    ss = steady_state(SimParams(), 1200.0, 20.0, "full")
    assert ss.t_sh_nm == pytest.approx(20.0, abs=1e-12)  # T_M = mu_c1 + B_M*omega
    assert steady_state(SimParams(), 1200.0, 20.0, "p12").t_sh_nm == pytest.approx(
        20.0 - 0.003 * 1200.0 * RPM
    )


def test_equal_lags_p12_makes_speed_independent_of_a_drive_torque_step() -> None:
    p = SimParams(tau_m_s=0.002, tau_d_s=0.002)
    for decoupling, independent in (("p12", True), ("none", False)):
        sim = Simulator(p, noise=False)
        sim.settle(speed_rpm=1000.0, drive_torque_nm=0.0, decoupling=decoupling)
        sim.set_inputs(drive_torque_cmd_nm=26.0)
        dev = np.max(np.abs(sim.advance(1.0).truth["speed_rpm"] - 1000.0))
        if independent:
            assert dev < 1e-8
        else:
            assert dev > 10.0


def test_equal_lags_full_makes_shaft_torque_independent_of_a_speed_step() -> None:
    p = SimParams(tau_m_s=0.002, tau_d_s=0.002)
    for decoupling, independent in (("full", True), ("p12", False)):
        sim = Simulator(p, noise=False)
        sim.settle(speed_rpm=1000.0, drive_torque_nm=10.0, decoupling=decoupling)
        before = sim.advance(0.01).truth["torque_nm"][-1]
        sim.set_inputs(speed_cmd_rpm=1100.0)
        blk = sim.advance(1.0)
        assert abs(blk.truth["speed_rpm"].max() - 1000.0) > 90.0  # the speed did move
        dev = np.max(np.abs(blk.truth["torque_nm"] - before))
        if independent:
            assert dev < 1e-8
        else:
            assert dev > 1.0


def test_default_lags_p12_cuts_speed_peak_to_peak_after_a_26_nm_step_fivefold() -> None:
    p2p = {}
    for decoupling in ("none", "p12"):
        sim = Simulator(SimParams(), noise=False)
        sim.settle(speed_rpm=1000.0, drive_torque_nm=0.0, decoupling=decoupling)
        sim.set_inputs(drive_torque_cmd_nm=26.0)
        blk = sim.advance(1.5)
        p2p[decoupling] = step_metrics(blk.t_s, blk.truth["speed_rpm"], 0.0).peak_to_peak
    assert p2p["none"] >= 5.0 * p2p["p12"]


def test_relative_gain_limits_follow_eq_8() -> None:
    p = SimParams()
    lo, hi = lambda_11(p, [1e-7, 1e7])
    assert lo.real == pytest.approx(p.b_d / (p.b_m + p.b_d), rel=1e-6)
    assert hi.real == pytest.approx(p.j_dn / (p.j_m + p.j_dn), rel=1e-6)
    assert abs(lo.imag) < 1e-6 and abs(hi.imag) < 1e-6
    p21 = p21_response(p, [1e-7, 1e7])
    assert p21[0].real == pytest.approx(p.b_m / p.b_d, rel=1e-6)
    assert p21[1].real == pytest.approx(p.j_m / p.j_dn, rel=1e-6)


def test_electrical_minus_shaft_power_is_the_sum_of_the_losses_at_steady_state() -> None:
    sim = Simulator(SimParams(), noise=False)
    sim.settle(speed_rpm=1500.0, drive_torque_nm=30.0, decoupling="p12")
    t = sim.advance(1.0).truth
    omega = t["speed_rpm"] * RPM
    friction_w = sim.params.b_m * omega**2  # the drive's own viscous loss ahead of the transducer
    losses = t["p_cu_w"] + t["p_fe_w"] + sim.params.p_0_w + friction_w
    np.testing.assert_allclose(t["p_elec_w"] - t["p_mech_w"], losses, rtol=1e-9)
    np.testing.assert_allclose(t["dc_current_a"] * t["dc_voltage_v"], t["p_elec_w"], rtol=1e-12)


def test_mechanical_energy_balance_over_a_transient() -> None:
    p = SimParams()
    sim = Simulator(p, noise=False, dt_s=1e-4)
    sim.settle(speed_rpm=500.0, drive_torque_nm=0.0, decoupling="none")
    sim.set_inputs(drive_torque_cmd_nm=30.0, speed_cmd_rpm=1500.0)
    t = sim.advance(1.0).truth
    omega = np.concatenate([[500.0 * RPM], t["speed_rpm"] * RPM])
    torque = t["drive_torque_nm"] + t["dyno_torque_nm"] - p.b_total * omega[1:]
    # work of the net torque = change of kinetic energy (trapezoid on torque*omega)
    power = torque * omega[1:]
    work = np.trapezoid(power, dx=1e-4)
    delta_ke = 0.5 * p.j_total * (omega[-1] ** 2 - omega[1] ** 2)
    assert work == pytest.approx(delta_ke, rel=2e-3)


def test_thermal_network_reaches_the_analytic_steady_state() -> None:
    p = SimParams(c_w=300.0, c_h=2000.0)  # faster heat so the test stays quick
    sim = Simulator(p, noise=False)
    sim.settle(speed_rpm=1200.0, drive_torque_nm=40.0, decoupling="p12")
    for _ in range(60):
        sim.advance(60.0)
    omega = 1200.0 * RPM
    tw, th = thermal_steady_state(p, 40.0, p.k_h * omega + p.k_e * omega**2)
    assert sim.winding_temp_c == pytest.approx(tw, abs=1e-3)
    assert sim.housing_temp_c == pytest.approx(th, abs=1e-3)
    assert tw > th > p.t_amb_c + 10.0
    ss = steady_state(p, 1200.0, 40.0, "p12")
    assert ss.winding_temp_c == pytest.approx(tw) and ss.housing_temp_c == pytest.approx(th)


def test_hotter_winding_means_lower_efficiency() -> None:
    p = SimParams()
    cold = true_efficiency(p, 1000.0, 40.0, 25.0)
    hot = true_efficiency(p, 1000.0, 40.0, 120.0)
    assert isinstance(cold, float) and 0.5 < hot < cold < 1.0
    grid = true_efficiency(p, np.array([500.0, 1000.0]), np.array([[10.0], [-10.0]]), 60.0)
    assert isinstance(grid, np.ndarray) and grid.shape == (2, 2)
    assert np.all((grid > 0) & (grid < 1))


def test_drive_torque_limit_and_disable() -> None:
    sim = Simulator(SimParams(), noise=False)
    sim.settle(speed_rpm=1000.0, drive_torque_nm=0.0, decoupling="p12")
    sim.set_inputs(drive_torque_cmd_nm=80.0)
    t = sim.advance(0.5).truth
    assert t["drive_torque_nm"].max() == pytest.approx(52.0, abs=1e-9)
    # P12 feeds -80 N m forward to the dynamometer, which saturates at -52: the speed sags until
    # the PI has integrated enough to bring the dynamometer command back inside its limit
    assert t["dyno_torque_nm"].min() == pytest.approx(-52.0, abs=1e-9)
    assert 900.0 < t["speed_rpm"].min() < 999.0
    t = sim.advance(3.0).truth
    assert t["speed_rpm"][-1] == pytest.approx(1000.0, abs=0.01)
    sim.set_inputs(enabled=False)
    t = sim.advance(2.0).truth
    assert abs(t["drive_torque_nm"][-1]) < 1e-9 and abs(t["dyno_torque_nm"][-1]) < 1e-9
    # once the torque lags have decayed (first 0.1 s), the shaft coasts: omega ~ exp(-B t / J)
    coast = t["speed_rpm"][99] * math.exp(-sim.params.b_total / sim.params.j_total * 1.9)
    assert t["speed_rpm"][-1] == pytest.approx(coast, rel=1e-9)


def test_saturated_speed_step_does_not_overshoot_wildly() -> None:
    sim = Simulator(SimParams(), noise=False)
    sim.settle(speed_rpm=0.0, drive_torque_nm=0.0, decoupling="p12")
    sim.set_inputs(speed_cmd_rpm=1500.0)
    speed = sim.advance(3.0).truth["speed_rpm"]
    assert speed.max() < 1500.0 * 1.10
    assert speed[-1] == pytest.approx(1500.0, abs=0.01)


def test_noise_is_seeded_and_has_the_configured_spread() -> None:
    def run(seed: int) -> dict[str, np.ndarray]:
        sim = Simulator(SimParams(), seed=seed, noise=True)
        sim.settle(speed_rpm=1000.0, drive_torque_nm=10.0)
        return sim.advance(5.0).channels

    a, b, c = run(1), run(1), run(2)
    np.testing.assert_array_equal(a["speed_rpm"], b["speed_rpm"])
    assert not np.array_equal(a["speed_rpm"], c["speed_rpm"])
    assert np.std(a["speed_rpm"]) == pytest.approx(0.5, rel=0.05)
    assert np.std(a["torque_nm"]) == pytest.approx(0.05, rel=0.05)
    assert np.mean(a["speed_rpm"]) == pytest.approx(1000.0, abs=0.05)
    np.testing.assert_array_equal(a["speed_cmd_rpm"], 1000.0)  # commands are exact


def test_step_metrics_measure_peak_to_peak_and_regulation_time() -> None:
    t = np.arange(0.0, 1.0, 0.001)
    y = np.where(t < 0.2, 0.0, np.exp(-(t - 0.2) / 0.05) * np.sin(40.0 * (t - 0.2)))
    m = step_metrics(t, y, 0.2, reference=0.0, band=0.01)
    assert m.peak_to_peak == pytest.approx(np.ptp(y[t >= 0.2]))
    outside = t[(t >= 0.2) & (np.abs(y) > 0.01)]
    assert m.regulation_time_s == pytest.approx(outside[-1] + 0.001 - 0.2)
    assert step_metrics(t, y + 1.0, 0.2, reference=0.0).regulation_time_s == float("inf")


def test_switching_to_full_decoupling_mid_run_is_bumpless() -> None:
    sim = Simulator(SimParams(), noise=False)
    sim.settle(speed_rpm=1000.0, drive_torque_nm=10.0, decoupling="p12")
    before = sim.advance(1.0).truth
    sim.set_inputs(decoupling="full")
    after = sim.advance(100.0).truth  # P21 has a slow pole, J_DN/B_D = 11 s
    # P21 starts at the steady state of the PI output: the drive command moves by
    # P21(0)*mu_c2 = (B_M/B_D)*(B_M + B_D)*omega = 0.5 N m only, the speed by < 1 rpm
    assert np.max(np.abs(after["speed_rpm"] - 1000.0)) < 1.0
    assert abs(after["drive_torque_nm"][0] - before["drive_torque_nm"][-1]) < 0.7
    ss = steady_state(sim.params, 1000.0, 10.0, "full", winding_temp_c=sim.winding_temp_c)
    assert after["torque_nm"][-1] == pytest.approx(ss.t_sh_nm, abs=1e-3)


def test_an_external_dyno_feed_forward_of_minus_mu_c1_is_p12() -> None:
    """The dynamometer's external feed-forward (what a CAN host sends it) goes through G_D as
    P12 does: ``none`` with ``dyno_ff_nm = -mu_c1`` is ``p12``, sample for sample, in a torque
    step; ``full`` with P21 moved outside is built on it (the CAN emulator)."""
    runs = []
    for kw in ({"decoupling": "p12"}, {"decoupling": "none", "dyno_ff_nm": -15.0}):
        sim = Simulator(noise=False)
        sim.settle(speed_rpm=800.0, drive_torque_nm=0.0, decoupling="p12")
        sim.set_inputs(drive_torque_cmd_nm=15.0, **kw)  # type: ignore[arg-type]
        runs.append(sim.advance(0.3).truth)
    for ch in ("speed_rpm", "torque_nm", "dyno_torque_nm"):
        np.testing.assert_allclose(runs[1][ch], runs[0][ch], rtol=1e-9, atol=1e-9)
