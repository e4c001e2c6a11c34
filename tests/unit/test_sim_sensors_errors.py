"""Torque transducer and DC power channels with offset, gain error and drift, and the inverter's
torque estimate with a k_t error (sim.sensors), against the closed form of the error model:
measured = (1 + gain) * true + offset + drift * t."""

from __future__ import annotations

import numpy as np
import pytest

from sim import ParamError, SimParams, Simulator
from sim.sensors import SensorErrors
from sim.steady import steady_state

SPEED_RPM, TORQUE_NM = 1500.0, 30.0


def _held(values: dict[str, float], noise: bool, seed: int = 1) -> Simulator:
    sim = Simulator(SimParams.from_mapping(values), seed=seed, noise=noise)
    sim.settle(SPEED_RPM, TORQUE_NM, decoupling="p12")
    return sim


def test_all_effects_off_by_default_leave_the_channels_alone() -> None:
    p = SimParams()
    errors = SensorErrors(p, 1e-3)
    truth = {"torque_nm": np.ones(3), "speed_rpm": np.full(3, 1000.0)}
    assert not errors.active
    assert errors.apply(truth, np.arange(3.0)) is truth


def test_offset_and_gain_move_the_window_mean_by_the_closed_form() -> None:
    errors = {
        "torque_offset_nm": 0.2,
        "torque_gain_error": 0.003,
        "dc_voltage_offset_v": -0.5,
        "dc_voltage_gain_error": 0.001,
        "dc_current_offset_a": 0.05,
        "dc_current_gain_error": -0.002,
    }
    p = SimParams.from_mapping(errors)
    ss = steady_state(p, SPEED_RPM, TORQUE_NM, "p12")
    blk = _held(errors, noise=True).advance(1.0)
    n = blk.t_s.shape[0]
    # the noise's share of a 1000-sample mean: sigma / sqrt(n); 5 sigma
    tol_t = 5 * p.noise_torque_nm / np.sqrt(n)
    assert blk.channels["torque_nm"].mean() == pytest.approx(1.003 * ss.t_sh_nm + 0.2, abs=tol_t)
    # without the errors the same mean is off by more than the tolerance (the test can fail)
    assert abs(blk.truth["torque_nm"].mean() - (1.003 * ss.t_sh_nm + 0.2)) > 20 * tol_t
    assert blk.channels["dc_voltage_v"].mean() == pytest.approx(
        1.001 * p.v_dc_v - 0.5, abs=5 * p.noise_voltage_v / np.sqrt(n)
    )
    # the true DC current moves with the winding temperature: its window mean from the truth
    i_true = float(blk.truth["dc_current_a"].mean())
    cold = steady_state(p, SPEED_RPM, TORQUE_NM, "p12", winding_temp_c=p.t_amb_c)
    assert i_true == pytest.approx(cold.p_elec_w / p.v_dc_v, rel=1e-4)
    assert blk.channels["dc_current_a"].mean() == pytest.approx(
        0.998 * i_true + 0.05, abs=5 * p.noise_current_a / np.sqrt(n)
    )
    # truth stays true
    np.testing.assert_allclose(blk.truth["torque_nm"], ss.t_sh_nm, atol=1e-6)
    np.testing.assert_allclose(blk.truth["dc_voltage_v"], p.v_dc_v)


def test_without_noise_the_error_model_holds_sample_by_sample() -> None:
    errors = {"torque_offset_nm": -0.1, "torque_gain_error": 0.01, "torque_drift_nm_per_h": 0.5}
    sim = _held(errors, noise=False)
    sim.advance(30.0)
    blk = sim.advance(0.2)
    expected = 1.01 * blk.truth["torque_nm"] - 0.1 + 0.5 * blk.t_s / 3600.0
    np.testing.assert_allclose(blk.channels["torque_nm"], expected, rtol=0, atol=1e-12)


def test_drift_slope_of_the_window_means_is_the_drift_rate() -> None:
    """Two hours held, noise on: the slope of the 60 s window means of (measured - true) is the
    drift rate; torque and DC current."""
    errors = {
        "torque_drift_nm_per_h": 0.04,
        "torque_offset_nm": 0.1,
        "dc_current_drift_a_per_h": -0.02,
    }
    sim = _held(errors, noise=True, seed=7)
    t_mid, err_t, err_i = [], [], []
    for _ in range(120):
        blk = sim.advance(60.0)
        t_mid.append(blk.t_s.mean() / 3600.0)
        err_t.append((blk.channels["torque_nm"] - blk.truth["torque_nm"]).mean())
        err_i.append((blk.channels["dc_current_a"] - blk.truth["dc_current_a"]).mean())
    slope_t, icept_t = np.polyfit(t_mid, err_t, 1)
    slope_i, icept_i = np.polyfit(t_mid, err_i, 1)
    # the window means carry noise sigma/sqrt(60000): 2e-4 N m, 4e-5 A; the slope over 2 h
    # a few 1e-5 per h
    assert slope_t == pytest.approx(0.04, abs=5e-4)
    assert icept_t == pytest.approx(0.1, abs=5e-4)
    assert slope_i == pytest.approx(-0.02, abs=1e-4)
    assert icept_i == pytest.approx(0.0, abs=1e-4)


@pytest.mark.parametrize("kt_error", [0.03, -0.05])
def test_kt_error_makes_the_inverter_estimate_differ_from_the_real_torque(
    kt_error: float,
) -> None:
    """Real T_M = (1 + kt_error) * estimate: the drive torque channel reads T_M / (1 + e); the
    transducer (shaft torque = T_M - B_M omega at steady state) is unaffected."""
    p = SimParams.from_mapping({"kt_error": kt_error})
    ss = steady_state(p, SPEED_RPM, TORQUE_NM, "p12")
    blk = _held({"kt_error": kt_error}, noise=False).advance(0.2)
    np.testing.assert_allclose(
        blk.channels["drive_torque_nm"], ss.t_m_nm / (1 + kt_error), atol=1e-6
    )
    np.testing.assert_allclose(blk.truth["drive_torque_nm"], ss.t_m_nm, atol=1e-6)
    np.testing.assert_allclose(blk.channels["torque_nm"], ss.t_sh_nm, atol=1e-6)
    omega = SPEED_RPM * 2 * np.pi / 60
    est_from_shaft = (blk.channels["torque_nm"] + p.b_m * omega) / (1 + kt_error)
    np.testing.assert_allclose(blk.channels["drive_torque_nm"], est_from_shaft, atol=1e-6)


def test_gain_errors_must_stay_above_minus_one() -> None:
    with pytest.raises(ParamError, match="torque_gain_error"):
        SimParams.from_mapping({"torque_gain_error": -1.0})
    with pytest.raises(ParamError, match="kt_error"):
        SimParams.from_mapping({"kt_error": -1.5})


@pytest.mark.parametrize(
    ("values", "name"),
    [
        ({"friction_heat_to_motor_frac": 1.2}, "friction_heat_to_motor_frac"),
        ({"friction_heat_to_winding_frac": -0.1}, "friction_heat_to_winding_frac"),
        ({"inverter_loss_to_motor_frac": 2.0}, "inverter_loss_to_motor_frac"),
        ({"pole_pairs": 3.5}, "pole_pairs"),
        ({"pole_pairs": 0.0}, "pole_pairs"),
        ({"ripple_amp_nm": -0.1}, "ripple_amp_nm"),
        ({"torque_drift_nm_per_h": float("inf")}, "torque_drift_nm_per_h"),
    ],
)
def test_realism_parameters_are_validated(values: dict[str, float], name: str) -> None:
    with pytest.raises(ParamError) as err:
        SimParams.from_mapping(values)
    assert err.value.name == name and "must be" in str(err.value)
