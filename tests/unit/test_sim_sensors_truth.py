"""The simulator's ``SimBlock.truth``: the true, pre-sensor values per sample (for the
uncertainty work: measured minus truth is the whole measurement error)."""

from __future__ import annotations

import numpy as np
import pytest

from sim import SimParams, Simulator
from sim.steady import steady_state

TRUTH_KEYS = ("speed_rpm", "torque_nm", "dc_voltage_v", "dc_current_a", "p_mech_w", "p_elec_w")


def _run(params: SimParams, noise: bool) -> tuple[np.ndarray, dict[str, np.ndarray], dict]:
    sim = Simulator(params, seed=3, noise=noise)
    sim.settle(1200.0, 25.0, decoupling="p12")
    blk = sim.advance(0.5)
    return blk.t_s, blk.channels, blk.truth


def test_truth_has_the_true_values_per_sample() -> None:
    p = SimParams()
    t_s, _, truth = _run(p, noise=True)
    for key in TRUTH_KEYS:
        assert truth[key].shape == t_s.shape, key
    ss = steady_state(p, 1200.0, 25.0, "p12")
    # at the steady state: the closed form of the operating point, sample by sample
    np.testing.assert_allclose(truth["speed_rpm"], 1200.0, atol=1e-6)
    np.testing.assert_allclose(truth["torque_nm"], ss.t_sh_nm, atol=1e-6)
    np.testing.assert_allclose(truth["dc_voltage_v"], p.v_dc_v)
    np.testing.assert_allclose(truth["p_mech_w"], truth["torque_nm"] * ss.omega_rad_s, rtol=1e-9)
    np.testing.assert_allclose(truth["dc_current_a"] * p.v_dc_v, truth["p_elec_w"], rtol=1e-12)


def test_truth_does_not_depend_on_the_sensors() -> None:
    """Noise on or off, the truth is the same; the channels differ from it by the noise only."""
    p = SimParams()
    _, noisy, truth_noisy = _run(p, noise=True)
    _, clean, truth_clean = _run(p, noise=False)
    for key in TRUTH_KEYS:
        np.testing.assert_array_equal(truth_noisy[key], truth_clean[key])
    err = noisy["torque_nm"] - truth_noisy["torque_nm"]
    assert float(err.std()) == pytest.approx(p.noise_torque_nm, rel=0.1)
    np.testing.assert_array_equal(clean["torque_nm"], truth_clean["torque_nm"])
