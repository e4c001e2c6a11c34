"""Window means without samples (``sim.fastpath``) against the full simulation, and the engine's
thermal hold through them (``features.WindowMeans``) against the hold on every sample."""

from __future__ import annotations

import copy
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sequences import compile_sequence, load_sequence
from service.bench.simulated import SimulatedBench
from service.engine.records import MemorySink
from service.engine.runner import Runner
from sim import SimParams, Simulator
from sim.fastpath import hold_means, not_modelled
from sim.noise import channel_noise

ROOT = Path(__file__).resolve().parents[2]
SPAN_S = 1200.0
M = 1000  # samples per 1 s mean at 1 kHz


@pytest.fixture(scope="module")
def pair() -> tuple[Simulator, Simulator, dict[str, np.ndarray]]:
    """One simulator at its fixed point (1500 rpm, 25 N m) and an exact copy of it, with the
    truth of the block that shows the fixed point."""
    sim = Simulator(seed=3)
    sim.set_inputs(speed_cmd_rpm=1500, drive_torque_cmd_nm=25)
    sim.advance(20.0)
    reference = sim.advance(10.0).truth
    return sim, copy.deepcopy(sim), reference


@pytest.fixture(scope="module")
def both(
    pair: tuple[Simulator, Simulator, dict[str, np.ndarray]],
) -> tuple[object, object, Simulator, Simulator]:
    fast_sim, full_sim, reference = pair
    full = full_sim.advance(SPAN_S)
    means = hold_means(fast_sim, reference, SPAN_S, 1.0, np.random.default_rng(11))
    assert means is not None
    return means, full, fast_sim, full_sim


def test_the_simulator_moves_on_as_the_full_simulation(both: tuple) -> None:
    _, _, fast_sim, full_sim = both
    assert fast_sim.time_s == full_sim.time_s
    # the full simulation joins 65,536-sample pieces: its thermal steps shift at their seams
    assert fast_sim.winding_temp_c == pytest.approx(full_sim.winding_temp_c, abs=1e-5)
    assert fast_sim.housing_temp_c == pytest.approx(full_sim.housing_temp_c, abs=1e-5)
    assert fast_sim.state == full_sim.state  # the mechanics stay where they were


@pytest.mark.parametrize(
    "channel", ["winding_temp_c", "housing_temp_c", "dc_current_a", "speed_rpm", "torque_nm"]
)
def test_means_have_the_statistics_of_the_samples_means(both: tuple, channel: str) -> None:
    means, full, _, _ = both
    sample_means = full.channels[channel].reshape(-1, M).mean(axis=1)
    true_means = full.truth[channel].reshape(-1, M).mean(axis=1)
    assert np.allclose(means.t_s, full.t_s.reshape(-1, M).mean(axis=1), rtol=0, atol=1e-9)
    scale = max(1.0, float(np.max(np.abs(true_means))))
    assert np.max(np.abs(means.truth[channel] - true_means)) <= 1e-5 * scale
    sigma_mean = channel_noise(SimParams())[channel][0] / math.sqrt(M)
    n = true_means.size
    # the std of 1 s means: both within 4 standard errors (sqrt(1 / (2 n))) of sigma / sqrt(m)
    tolerance = 4.0 / math.sqrt(2 * n)
    for noisy, truth in ((means.means[channel], means.truth[channel]), (sample_means, true_means)):
        residual = noisy - truth
        assert np.std(residual, ddof=1) == pytest.approx(sigma_mean, rel=tolerance)
        assert abs(np.mean(residual)) <= 4.0 * sigma_mean / math.sqrt(n)


def test_peak_bounds_every_sample_of_the_full_simulation(both: tuple) -> None:
    means, full, _, _ = both
    for channel in ("winding_temp_c", "housing_temp_c", "dc_current_a", "speed_rpm", "torque_nm"):
        assert float(np.max(np.abs(full.channels[channel]))) <= means.peak[channel]
    error = np.abs(full.channels["speed_rpm"] - full.channels["speed_cmd_rpm"])
    assert float(error.max()) <= means.peak["speed_error_rpm"]


def test_refusals_leave_the_simulator_where_it_was() -> None:
    sim = Simulator(seed=0)
    sim.set_inputs(speed_cmd_rpm=1000, drive_torque_cmd_nm=10)
    moving = sim.advance(0.2).truth  # still accelerating: no fixed point
    t0 = sim.time_s
    rng = np.random.default_rng(0)
    assert hold_means(sim, moving, 10.0, 1.0, rng) is None
    sim.advance(30.0)
    steady = sim.advance(10.0).truth
    t1 = sim.time_s
    assert hold_means(sim, steady, 10.0, 0.5, rng) is None  # means over less than a step
    assert hold_means(sim, steady, 10.5, 1.0, rng) is None  # not whole thermal steps
    assert hold_means(sim, steady, 10.0, 1.0, rng, accept=lambda peak: False) is None
    assert sim.time_s == t1 > t0
    coarse = Simulator(SimParams(q_temp_c=0.1), seed=0)
    coarse.set_inputs(speed_cmd_rpm=1000, drive_torque_cmd_nm=10)
    coarse.advance(30.0)
    assert hold_means(coarse, coarse.advance(10.0).truth, 10.0, 1.0, rng) is None  # quantised


@pytest.mark.parametrize(
    "name, value",
    [
        ("torque_offset_nm", 0.2),
        ("dc_current_gain_error", 0.002),
        ("kt_error", 0.02),
        ("ripple_amp_nm", 0.3),
        ("friction_heat_to_motor_frac", 1.0),
        ("inverter_loss_to_motor_frac", 0.0),
        ("shaft_stiffness_nm_per_rad", 5000.0),
    ],
)
def test_effects_the_means_do_not_model_are_refused(name: str, value: float) -> None:
    """A sensor error, a heat path or a compliant shaft changes what the samples' means are:
    the fast path leaves such a hold to the full simulation (the engine then reads samples)."""
    extra = {"shaft_damping_nm_s_per_rad": 2.0} if name == "shaft_stiffness_nm_per_rad" else {}
    sim = Simulator(SimParams(**{name: value, **extra}), seed=0)
    sim.set_inputs(speed_cmd_rpm=1000, drive_torque_cmd_nm=10)
    sim.advance(30.0)
    steady = sim.advance(10.0).truth
    t1 = sim.time_s
    assert not_modelled(sim.params) == name
    assert hold_means(sim, steady, 10.0, 1.0, np.random.default_rng(0)) is None
    assert sim.time_s == t1


class CountingBench(SimulatedBench):
    def __init__(self, **kw: object) -> None:
        super().__init__(**kw)  # type: ignore[arg-type]
        self.spans = 0

    def read_means(self, duration_s, span_s, accept=None):  # type: ignore[no-untyped-def]
        means = super().read_means(duration_s, span_s, accept)
        self.spans += means is not None
        return means


def _temperature_rise(seed: int, observe: bool) -> tuple[CountingBench, MemorySink, object]:
    bench = CountingBench(seed=seed)
    steps = compile_sequence(
        load_sequence(ROOT / "sequences/library/temperature_rise.yaml"), bench.ratings
    ).steps
    sink = MemorySink()
    on_block = (lambda block: None) if observe else None
    outcome = Runner(bench, list(steps), sink, on_block=on_block).run()
    bench.close()
    return bench, sink, outcome


def test_the_thermal_hold_through_means_decides_as_the_hold_on_samples() -> None:
    """The engine's 2.5 h hold with the bench's means and with every sample (a block observer
    asks for samples): the same equilibrium second within 10 s, the same hot point."""
    fast_bench, fast, fast_outcome = _temperature_rise(0, observe=False)
    full_bench, full, full_outcome = _temperature_rise(0, observe=True)
    assert fast_outcome.state == full_outcome.state == "completed"
    assert fast_bench.spans > 800 and full_bench.spans == 0  # 10 s spans of a 9,160 s hold
    t_fast = fast.points[0].evidence["thermal"]["t_decision_s"]
    t_full = full.points[0].evidence["thermal"]["t_decision_s"]
    assert abs(t_fast - t_full) <= 10.0
    # the hot point is measured on samples in both (2 s after the hold): noise 0.1 K / sqrt(2000)
    assert fast.points[0].mean("winding_temp_c") == pytest.approx(
        full.points[0].mean("winding_temp_c"), abs=0.02
    )
    assert fast.traces[0].columns.keys() == full.traces[0].columns.keys()


def test_the_engine_imports_no_scipy_optimize() -> None:
    code = "import sys, service.engine.runner; print('scipy.optimize' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
