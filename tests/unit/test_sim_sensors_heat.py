"""Heat paths: friction loss B_M omega^2 into the thermal network (winding / housing share) and
the constant loss P_0 partly out of the motor, against the closed form of the network's
equilibrium, solved here as the linear system of the two node balances:

    (T_w - T_h) / R_wh = P_cu(T_w) + Q_w,   (T_h - T_amb) / R_ha = (T_w - T_h) / R_wh + Q_h
    P_cu(T_w) = k_cu (1 + alpha (T_w - 20)) T_M^2
"""

from __future__ import annotations

import numpy as np
import pytest

from sim import SimParams, Simulator
from sim.steady import steady_state
from sim.thermal import heat_inputs, run_thermal, thermal_steady_state

RPM = 2 * np.pi / 60
SPEED_RPM, TORQUE_NM = 2000.0, 30.0
PATHS = {
    "friction_heat_to_motor_frac": 1.0,
    "friction_heat_to_winding_frac": 0.25,
    "inverter_loss_to_motor_frac": 0.4,
}


def _equilibrium(p: SimParams, t_m_nm: float, omega: float, q_w: float, q_h: float) -> np.ndarray:
    """[T_w, T_h] of the node balances above (linear in the temperatures)."""
    t2 = t_m_nm * t_m_nm
    b = p.k_cu * p.alpha_cu * t2  # dP_cu/dT_w
    a = p.k_cu * (1 - 20 * p.alpha_cu) * t2
    g_wh, g_ha = 1 / p.r_wh, 1 / p.r_ha
    m = np.array([[g_wh - b, -g_wh], [-g_wh, g_wh + g_ha]])
    rhs = np.array([a + q_w, q_h + g_ha * p.t_amb_c])
    return np.linalg.solve(m, rhs)


def _heat(p: SimParams, omega: float) -> tuple[float, float]:
    """(Q_w, Q_h) written out from the parameters."""
    p_fe = p.k_h * omega + p.k_e * omega**2
    friction = p.friction_heat_to_motor_frac * p.b_m * omega**2
    q_w = p.friction_heat_to_winding_frac * friction
    return q_w, p_fe + p.inverter_loss_to_motor_frac * p.p_0_w + friction - q_w


def test_defaults_are_the_network_of_issue_2() -> None:
    p = SimParams()
    omega = SPEED_RPM * RPM
    p_fe = p.k_h * omega + p.k_e * omega**2
    assert heat_inputs(p, p_fe, omega**2) == (0.0, p_fe + p.p_0_w)
    tw, th = _equilibrium(p, TORQUE_NM, omega, 0.0, p_fe + p.p_0_w)
    assert thermal_steady_state(p, TORQUE_NM, p_fe, omega) == pytest.approx((tw, th), abs=1e-9)


def test_friction_heat_is_131_w_at_2000_rpm() -> None:
    p = SimParams.from_mapping(PATHS)
    omega = SPEED_RPM * RPM
    q_w, q_h = heat_inputs(p, 0.0, omega**2)
    assert q_w + q_h - 0.4 * p.p_0_w == pytest.approx(0.003 * omega**2)  # B_M omega^2
    assert p.b_m * omega**2 == pytest.approx(131.6, abs=0.1)  # the issue's 131 W


def test_run_thermal_reaches_the_closed_form_with_friction_heat() -> None:
    p = SimParams.from_mapping(PATHS)
    omega = SPEED_RPM * RPM
    q_w, q_h = _heat(p, omega)
    expected = _equilibrium(p, TORQUE_NM, omega, q_w, q_h)
    n = 1000  # 100 s steps, 100,000 s: ~40 housing time constants (C_h R_ha = 2400 s)
    steps = np.full(n, 100.0)
    sq_w, sq_h = heat_inputs(p, np.full(n, p.k_h * omega + p.k_e * omega**2), np.full(n, omega**2))
    tw, th = run_thermal(
        p, p.t_amb_c, p.t_amb_c, np.full(n, TORQUE_NM**2), sq_h, steps, None, np.asarray(sq_w)
    )
    assert (tw[-1], th[-1]) == pytest.approx(tuple(expected), abs=1e-6)
    assert thermal_steady_state(p, TORQUE_NM, p.k_h * omega + p.k_e * omega**2, omega) == (
        pytest.approx(tuple(expected), abs=1e-9)
    )
    # friction heat off, all of P_0 in: the housing ends colder by R_ha times the heat it no
    # longer passes (B_M omega^2 - 0.6 P_0, and the copper loss of the colder winding)
    off = _equilibrium(SimParams(), TORQUE_NM, omega, *_heat(SimParams(), omega))
    d_pcu = p.k_cu * p.alpha_cu * TORQUE_NM**2 * (expected[0] - off[0])
    d_heat = p.b_m * omega**2 - 0.6 * p.p_0_w + d_pcu
    assert expected[1] - off[1] == pytest.approx(p.r_ha * d_heat, rel=1e-9)
    assert expected[1] - off[1] > 8.0


def test_simulator_heats_to_the_closed_form_with_friction_heat() -> None:
    """The block simulator held at 2000 rpm / 30 N m with faster heat (C_w 300, C_h 2000 J/K)
    reaches the equilibrium of the node balances; steady_state() reports the same."""
    values = {**PATHS, "c_w": 300.0, "c_h": 2000.0}
    p = SimParams.from_mapping(values)
    sim = Simulator(p, noise=False)
    sim.settle(SPEED_RPM, TORQUE_NM, decoupling="p12")
    for _ in range(60):
        sim.advance(60.0)
    omega = SPEED_RPM * RPM
    tw, th = _equilibrium(p, sim.state["t_m"], omega, *_heat(p, omega))
    assert sim.winding_temp_c == pytest.approx(tw, abs=1e-3)
    assert sim.housing_temp_c == pytest.approx(th, abs=1e-3)
    ss = steady_state(p, SPEED_RPM, TORQUE_NM, "p12")
    assert (ss.winding_temp_c, ss.housing_temp_c) == pytest.approx((tw, th), abs=1e-9)
    # and the default heat paths give a different equilibrium (the effect is visible)
    p0 = SimParams.from_mapping({"c_w": 300.0, "c_h": 2000.0})
    tw0, th0 = _equilibrium(p0, sim.state["t_m"], omega, *_heat(p0, omega))
    assert th - th0 > 5.0 and tw - tw0 > 5.0


def test_held_at_equilibrium_the_temperatures_stay() -> None:
    """At the closed-form equilibrium the network does not move (1 s thermal steps, 300 s)."""
    p = SimParams.from_mapping(PATHS)
    omega = SPEED_RPM * RPM
    sim = Simulator(p, noise=False)
    sim.settle(SPEED_RPM, TORQUE_NM, decoupling="p12")
    tw, th = _equilibrium(p, sim.state["t_m"], omega, *_heat(p, omega))
    sim.set_temperatures(winding_c=tw, housing_c=th)
    blk = sim.advance(300.0)
    assert float(np.max(np.abs(blk.truth["winding_temp_c"] - tw))) < 1e-6
    assert float(np.max(np.abs(blk.truth["housing_temp_c"] - th))) < 1e-6
