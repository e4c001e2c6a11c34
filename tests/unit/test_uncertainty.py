"""The uncertainty budget of a point against a GUM combination written out by hand, and the
window's standard error against the closed form for autocorrelated samples."""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.bench.port import ChannelResolution, SampleBlock, efficiency
from service.bench.sensors import SensorSpec, parse_sensor_specs
from service.bench.simulated import SimulatedBench, declared_sensors, sensors_outside
from service.engine.uncertainty import mean_standard_error, point_uncertainty
from sim.params import SimParams

N = 1000
SPECS = {
    "torque_nm": SensorSpec(offset=0.02, gain_error=5e-4, drift_per_h=0.01),
    "speed_rpm": SensorSpec(gain_error=1e-4),
    "dc_voltage_v": SensorSpec(accuracy_class_pct=0.1, full_scale=600.0),
    "dc_current_a": SensorSpec(offset=0.05, gain_error=1e-3),
}


def _block(**values: float | np.ndarray) -> SampleBlock:
    t = np.arange(1, N + 1) * 1e-3
    return SampleBlock(
        t, {k: np.broadcast_to(np.asarray(v, float), t.shape) for k, v in values.items()}
    )


def _powers(block: SampleBlock) -> tuple[float, float, float]:
    c = block.channels
    pm = float(np.mean(c["torque_nm"] * c["speed_rpm"])) * math.pi / 30.0
    pe = float(np.mean(c["dc_voltage_v"] * c["dc_current_a"]))
    return pm, pe, float(efficiency(pm, pe))


def test_budget_of_constant_signals_is_the_hand_computed_gum_combination() -> None:
    torque, n, volt, amp = 20.0, 1500.0, 400.0, 9.0
    block = _block(torque_nm=torque, speed_rpm=n, dc_voltage_v=volt, dc_current_a=amp)
    q_current = 0.1
    resolution = {"dc_current_a": ChannelResolution(step=q_current, period_s=0.02)}
    t_h = 0.5
    pm, pe, eta = _powers(block)
    u = point_uncertainty(
        block,
        sensors=SPECS,
        resolution=resolution,
        p_mech_w=pm,
        p_elec_w=pe,
        efficiency=eta,
        t_h=t_h,
    )
    w = n * 2 * math.pi / 60
    r3 = math.sqrt(3)
    # by hand: each bound a rectangular, a / sqrt(3); times its sensitivity
    mech = [
        w * 0.02 / r3,  # torque offset
        w * 5e-4 * torque / r3,  # torque gain
        w * 0.01 * t_h / r3,  # torque drift over half an hour
        torque * (2 * math.pi / 60) * 1e-4 * n / r3,  # speed gain
    ]
    elec = [
        amp * 0.001 * 600.0 / r3,  # voltage class 0.1 % of 600 volt
        volt * 0.05 / r3,  # current offset
        volt * 1e-3 * amp / r3,  # current gain
        volt * q_current / math.sqrt(12),  # the 0.1 A step
    ]
    u_pm = math.sqrt(sum(x * x for x in mech))
    u_pe = math.sqrt(sum(x * x for x in elec))
    assert u["p_mech_w"]["u95"] == pytest.approx(2 * u_pm, rel=1e-12)
    assert u["p_elec_w"]["u95"] == pytest.approx(2 * u_pe, rel=1e-12)
    assert u["loss_w"]["u95"] == pytest.approx(2 * math.hypot(u_pm, u_pe), rel=1e-12)
    # relative uncertainties add in quadrature for a ratio
    assert u["efficiency"]["u95"] == pytest.approx(
        2 * eta * math.hypot(u_pm / pm, u_pe / pe), rel=1e-12
    )
    budget = u["p_elec_w"]["budget"]
    assert budget["dc_current_a.resolution"] == pytest.approx(elec[3], rel=1e-12)
    assert budget["dc_voltage_v.class"] == pytest.approx(elec[0], rel=1e-12)
    assert budget["window"] == 0.0  # constant signals: nothing scatters
    assert u["p_mech_w"]["k"] == 2 and "warnings" not in u


def test_a_bench_without_declared_sensors_says_what_its_u95_lacks() -> None:
    block = _block(torque_nm=20.0, speed_rpm=1500.0, dc_voltage_v=400.0, dc_current_a=9.0)
    pm, pe, eta = _powers(block)
    u = point_uncertainty(
        block, sensors=None, resolution=None, p_mech_w=pm, p_elec_w=pe, efficiency=eta, t_h=0.0
    )
    assert "no sensors declared" in u["warnings"][0]
    assert set(u["efficiency"]["budget"]) == {"window"}
    partial = point_uncertainty(
        block,
        sensors={"torque_nm": SPECS["torque_nm"]},
        resolution=None,
        p_mech_w=pm,
        p_elec_w=pe,
        efficiency=eta,
        t_h=0.0,
    )
    assert "speed_rpm, dc_voltage_v, dc_current_a" in partial["warnings"][0]


def test_window_standard_error_of_white_noise_is_s_over_root_n() -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(0.0, 2.0, 20000)
    w = mean_standard_error(x)
    assert w.tau == pytest.approx(1.0, abs=0.1)
    assert w.se == pytest.approx(x.std(ddof=1) / math.sqrt(x.size), rel=0.06)


def test_window_standard_error_of_ar1_samples_follows_the_closed_form() -> None:
    """AR(1) ``x_k = phi x_(k-1) + e_k``: ``Var(mean) ~ sigma_x^2 (1 + phi) / ((1 - phi) n)``."""
    phi, n, sigma_e = 0.9, 40000, 1.0
    rng = np.random.default_rng(7)
    e = rng.normal(0.0, sigma_e, n)
    x = np.empty(n)
    x[0] = e[0] / math.sqrt(1 - phi * phi)
    for k in range(1, n):
        x[k] = phi * x[k - 1] + e[k]
    sigma_x = sigma_e / math.sqrt(1 - phi * phi)
    expected = sigma_x * math.sqrt((1 + phi) / ((1 - phi) * n))
    w = mean_standard_error(x)
    assert w.tau == pytest.approx((1 + phi) / (1 - phi), rel=0.2)  # 19 samples
    assert w.se == pytest.approx(expected, rel=0.15)
    assert w.se > 3 * x.std(ddof=1) / math.sqrt(n)  # s / sqrt(n) would claim 4x too little


def test_two_standard_errors_cover_the_true_mean_of_correlated_windows() -> None:
    """Over many short AR(1) windows (1000 samples, tau ~ 9), mean +- 2 se covers the true mean
    about 95 % of the time; the naive s / sqrt(n) covers far less."""
    rng = np.random.default_rng(11)
    phi, n, reps = 0.8, 1000, 300
    covered = naive = 0
    for _ in range(reps):
        e = rng.normal(size=n)
        x = np.empty(n)
        x[0] = e[0] / math.sqrt(1 - phi * phi)
        for k in range(1, n):
            x[k] = phi * x[k - 1] + e[k]
        se = mean_standard_error(x).se
        covered += abs(x.mean()) <= 2 * se
        naive += abs(x.mean()) <= 2 * x.std(ddof=1) / math.sqrt(n)
    assert covered / reps >= 0.9
    assert naive / reps < 0.7


def test_simulated_bench_declares_bounds_not_its_actual_errors() -> None:
    params = SimParams.from_mapping({"torque_offset_nm": 0.015, "q_current_a": 0.01})
    declared = declared_sensors(params)
    assert declared["torque_nm"].offset == 0.02  # the declared bound, not 0.015
    assert declared["dc_current_a"].resolution == 0.01
    assert declared["dc_current_a"].noise_std == params.noise_current_a
    assert sensors_outside(params, declared) == []
    beyond = SimParams.from_mapping({"dc_current_offset_a": 0.05})
    assert sensors_outside(beyond, declared) == [
        "dc_current_offset_a = 0.05 exceeds the declared dc_current_a.offset = 0.02"
    ]
    with SimulatedBench(params=params) as bench:
        assert bench.sensor_specs == declared
        assert bench.snapshot()["sensors"]["torque_nm"]["offset"] == 0.02
        assert bench.snapshot()["calibration_policy"] == "refuse"


def test_a_sensor_spec_with_a_bad_field_names_it() -> None:
    with pytest.raises(ValueError, match=r"sensors\.winding_temp_c"):
        parse_sensor_specs({"winding_temp_c": {"offset": 0.1}}, where="sensors")
    with pytest.raises(ValueError, match=r"sensors\.torque_nm.*gain_error"):
        parse_sensor_specs({"torque_nm": {"gain_error": -0.1}}, where="sensors")
    with pytest.raises(ValueError, match=r"sensors\.torque_nm.*ofset"):
        parse_sensor_specs({"torque_nm": {"ofset": 0.1}}, where="sensors")
