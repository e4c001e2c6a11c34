"""Compliant shaft (issue 11): a two-mass system J_M | spring k, damper d | J_DN = J_D + J_N.

Checked against closed forms: the resonance f = sqrt(k (J1 + J2)/(J1 J2)) / (2 pi), the decay
rate d / (2 J1 J2 / (J1 + J2)) of a damped shaft, the steady twist T_sh / k, and the rigid limit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim import ParamError, SimParams, Simulator, steady_state
from sim.reference import ReferenceSimulator


def _free_response(p: SimParams, dt_s: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """Shaft torque after both drives are switched off from a loaded steady state."""
    sim = Simulator(p, noise=False, dt_s=dt_s)
    sim.settle(speed_rpm=1000.0, drive_torque_nm=30.0, decoupling="p12")
    sim.set_inputs(enabled=False)
    sim.advance(0.05)  # the torque lags (1 ms, 4 ms) have decayed: only the shaft rings
    blk = sim.advance(1.0)
    return blk.t_s, blk.truth["torque_nm"]


def _upward_crossings(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    i = np.flatnonzero((y[:-1] < 0) & (y[1:] >= 0))
    return t[i] + (-y[i]) / (y[i + 1] - y[i]) * (t[i + 1] - t[i])


@pytest.mark.parametrize("k", [2500.0, 5000.0, 20000.0])
def test_free_shaft_rings_at_the_two_mass_resonance(k: float) -> None:
    p = SimParams(shaft_stiffness_nm_per_rad=k)
    t, tsh = _free_response(p)
    crossings = _upward_crossings(t, tsh - np.mean(tsh))
    f_meas = (len(crossings) - 1) / (crossings[-1] - crossings[0])
    j1, j2 = p.j_m, p.j_d + p.j_n  # J_N with the dynamometer (eq. 2)
    f_closed = math.sqrt(k * (j1 + j2) / (j1 * j2)) / (2 * math.pi)
    assert len(crossings) > 40
    assert f_meas == pytest.approx(f_closed, rel=1e-4)


def test_torque_step_spectrum_peaks_at_the_resonance() -> None:
    k = 4000.0
    p = SimParams(shaft_stiffness_nm_per_rad=k, shaft_damping_nm_s_per_rad=0.3)
    sim = Simulator(p, noise=False, dt_s=2.5e-4)
    sim.settle(speed_rpm=1000.0, drive_torque_nm=0.0, decoupling="p12")
    sim.set_inputs(drive_torque_cmd_nm=26.0)
    tsh = sim.advance(4.0).truth["torque_nm"]
    spec = np.abs(np.fft.rfft((tsh - tsh.mean()) * np.hanning(tsh.size)))
    freq = np.fft.rfftfreq(tsh.size, 2.5e-4)
    band = freq > 5.0  # above the speed loop
    f_peak = freq[band][np.argmax(spec[band])]
    j1, j2 = p.j_m, p.j_dn
    f_closed = math.sqrt(k * (j1 + j2) / (j1 * j2)) / (2 * math.pi)
    assert f_peak == pytest.approx(f_closed, abs=1.0)  # 0.25 Hz bins; loop shifts it slightly


def test_shaft_damping_decays_the_ring_at_the_closed_form_rate() -> None:
    k, d = 5000.0, 2.0
    p = SimParams(shaft_stiffness_nm_per_rad=k, shaft_damping_nm_s_per_rad=d)
    t, tsh = _free_response(p)
    y = tsh - tsh[-2000:].mean()
    peaks = np.flatnonzero((y[1:-1] > y[:-2]) & (y[1:-1] >= y[2:]) & (y[1:-1] > 0)) + 1
    peaks = peaks[:8]
    rate = -np.polyfit(t[peaks], np.log(y[peaks]), 1)[0]
    j_eq = p.j_m * p.j_dn / (p.j_m + p.j_dn)
    assert rate == pytest.approx(d / (2 * j_eq), rel=0.02)  # B_M, B_D add ~0.1 %


def test_steady_state_twist_carries_the_rigid_shaft_torque() -> None:
    k = 3000.0
    p = SimParams(shaft_stiffness_nm_per_rad=k, shaft_damping_nm_s_per_rad=0.5)
    sim = Simulator(p, noise=False)
    sim.settle(speed_rpm=1200.0, drive_torque_nm=20.0, decoupling="p12")
    t = sim.advance(2.0).truth
    ss = steady_state(SimParams(), 1200.0, 20.0, "p12", winding_temp_c=sim.winding_temp_c)
    np.testing.assert_allclose(t["torque_nm"], ss.t_sh_nm, rtol=0, atol=1e-9)
    np.testing.assert_allclose(t["drive_speed_rpm"], 1200.0, rtol=0, atol=1e-9)
    assert sim.state["theta_s"] == pytest.approx(ss.t_sh_nm / k, rel=1e-12)


@pytest.mark.parametrize("decoupling", ["none", "p12", "full"])
def test_a_very_stiff_shaft_reproduces_the_rigid_traces(decoupling: str) -> None:
    def run(p: SimParams) -> dict[str, np.ndarray]:
        sim = Simulator(p, noise=False)
        sim.settle(speed_rpm=1000.0, drive_torque_nm=0.0, decoupling=decoupling)
        sim.set_inputs(drive_torque_cmd_nm=26.0)
        a = sim.advance(0.6).truth
        sim.set_inputs(speed_cmd_rpm=1100.0)
        b = sim.advance(0.6).truth
        return {k: np.concatenate([a[k], b[k]]) for k in ("speed_rpm", "torque_nm", "p_elec_w")}

    rigid = run(SimParams())
    stiff = run(SimParams(shaft_stiffness_nm_per_rad=1e8, shaft_damping_nm_s_per_rad=3000.0))
    soft = run(SimParams(shaft_stiffness_nm_per_rad=1e6, shaft_damping_nm_s_per_rad=300.0))
    for name, tol in (("speed_rpm", 1e-3), ("torque_nm", 3e-3), ("p_elec_w", 0.05)):
        err_stiff = np.max(np.abs(stiff[name] - rigid[name]))
        err_soft = np.max(np.abs(soft[name] - rigid[name]))
        assert err_stiff < tol
        assert err_stiff < 0.2 * err_soft  # and it converges: 100x stiffer, much closer


def test_compliance_raises_the_p12_residual_of_a_torque_step() -> None:
    def p2p(p: SimParams) -> float:
        sim = Simulator(p, noise=False)
        sim.settle(speed_rpm=1000.0, drive_torque_nm=26.0, decoupling="p12")
        sim.set_inputs(drive_torque_cmd_nm=-26.0)
        return float(np.ptp(sim.advance(1.0).truth["speed_rpm"]))

    rigid = p2p(SimParams())
    soft = p2p(SimParams(shaft_stiffness_nm_per_rad=2500.0))
    assert 17.0 < rigid < 19.0  # the documented 18 rpm
    assert soft > 1.3 * rigid


def test_damping_needs_a_compliant_shaft_and_the_reference_refuses_one() -> None:
    with pytest.raises(ParamError, match="shaft_damping_nm_s_per_rad"):
        SimParams(shaft_damping_nm_s_per_rad=1.0)
    with pytest.raises(ParamError, match="shaft_stiffness_nm_per_rad"):
        SimParams(shaft_stiffness_nm_per_rad=0.0)
    with pytest.raises(ParamError, match="shaft_stiffness_nm_per_rad"):
        ReferenceSimulator(SimParams(shaft_stiffness_nm_per_rad=3000.0))


@pytest.mark.parametrize(
    "extra",
    [
        {},
        {"delay_m_s": 0.0013, "delay_d_s": 0.002},
        {"loop_sample_s": 5e-4, "speed_meas_tau_s": 0.002},
    ],
)
def test_block_propagation_of_a_compliant_plant_through_its_limits_equals_a_plain_recursion(
    extra: dict[str, float],
) -> None:
    """The modal spans and their cuts at limit changes against z+ = F z + G w, one sample at a
    time with the limits decided at every sample (plant.limit_mode), on the same matrices."""
    from sim import plant

    p = SimParams(shaft_stiffness_nm_per_rad=4000.0, shaft_damping_nm_s_per_rad=1.0, **extra)
    sim = Simulator(p, noise=False)
    sim.settle(speed_rpm=500.0, drive_torque_nm=10.0, decoupling="full")
    z = sim._z.copy()
    sim.set_inputs(speed_cmd_rpm=1800.0, drive_torque_cmd_nm=45.0)  # PI and dyno saturate
    blk = sim.advance(1.0)
    h, lay = sim._h_s, sim._lay
    w = np.zeros(plant.N_W)
    w[plant.MU_C1], w[plant.OMEGA_REF], w[plant.ONE] = 45.0, 1800.0 * 2 * np.pi / 60, 1.0
    speeds, limited = [], 0
    for k in range(round(1.0 / h)):
        mode = ("full", True, *plant.limit_mode(p, lay, "full", z, w))
        limited += mode[2:] != (0, 0, 0)
        d = plant.discrete(p, mode, h)
        z = d.f @ z + d.g @ w
        if (k + 1) % sim._sub == 0:
            speeds.append(z[plant.OMEGA] * 60 / (2 * np.pi))
    assert limited > 50  # the limits were active for a while
    np.testing.assert_allclose(blk.truth["speed_rpm"], speeds, rtol=0, atol=1e-7)
