"""Anti-windup on the dynamometer's limit after the decoupler (issue 11).

With P12 the dynamometer's command is mu_c2 - mu_c1: a 0 -> 52 N m drive step drives it into
its 52 N m limit while the PI's own output stays inside its limit, so the PI's back-calculation
never engages and the integrator winds up. ``t_aw_after_decoupler_s`` makes the back-calculation
track what the dynamometer really applies.
"""

from __future__ import annotations

import numpy as np
import pytest

from sim import ParamError, SimParams, Simulator
from sim.analysis import step_metrics


def _torque_step(p: SimParams, to_nm: float) -> tuple[float, dict[str, np.ndarray]]:
    sim = Simulator(p, noise=False)
    sim.settle(speed_rpm=1000.0, drive_torque_nm=0.0, decoupling="p12")
    sim.set_inputs(drive_torque_cmd_nm=to_nm)
    blk = sim.advance(1.5)
    m = step_metrics(blk.t_s, blk.truth["speed_rpm"], 0.0, reference=1000.0, band=5.0)
    return m.regulation_time_s, blk.truth


def test_a_52_nm_step_winds_up_without_and_recovers_with_anti_windup_after_the_decoupler() -> None:
    wound, t_off = _torque_step(SimParams(), 52.0)
    assert np.min(t_off["dyno_torque_nm"]) == pytest.approx(-52.0, abs=1e-9)  # it saturates
    tracked, _ = _torque_step(SimParams(t_aw_after_decoupler_s=0.01), 52.0)
    # independent expectation: a dynamometer with headroom (never saturates, cannot wind up)
    free, t_free = _torque_step(SimParams(t_max_d_nm=60.0), 52.0)
    assert -59.0 < np.min(t_free["dyno_torque_nm"]) < -53.0  # past 52, inside its 60 N m
    assert wound == pytest.approx(0.404, abs=0.01)  # the 403 ms
    assert tracked == pytest.approx(free, abs=0.005)  # the 130 ms
    assert tracked < 0.4 * wound


@pytest.mark.parametrize("loop_sample_s", [0.0, 1e-3])
def test_anti_windup_after_the_decoupler_changes_nothing_while_the_dyno_is_inside_its_limit(
    loop_sample_s: float,
) -> None:
    base = SimParams(loop_sample_s=loop_sample_s)
    _, off = _torque_step(base, 26.0)
    _, on = _torque_step(SimParams(loop_sample_s=loop_sample_s, t_aw_after_decoupler_s=0.01), 26.0)
    assert np.max(np.abs(off["dyno_torque_nm"])) < 52.0
    np.testing.assert_array_equal(on["speed_rpm"], off["speed_rpm"])


def test_sampled_back_calculation_must_be_stable() -> None:
    with pytest.raises(ParamError, match="t_aw_after_decoupler_s"):
        SimParams(loop_sample_s=1e-3, t_aw_after_decoupler_s=1e-4)
    with pytest.raises(ParamError, match="t_aw_s"):
        SimParams(loop_sample_s=1e-3, t_aw_s=4e-4)
    _, t = _torque_step(SimParams(loop_sample_s=1e-3, t_aw_after_decoupler_s=1e-3), 52.0)
    assert t["speed_rpm"][-1] == pytest.approx(1000.0, abs=0.1)
