"""Torque ripple in the transducer's shaft torque, sampled at 1 kHz without an anti-alias filter:
it appears at the alias frequency |f - k f_s| (k = round(f / f_s)), and a ripple near a multiple
of f_s becomes a slow wave that a window mean keeps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim import SimParams, Simulator
from sim.sensors import alias_frequency_hz, ripple_frequencies_hz

FS_HZ = 1000.0


def _ripple(values: dict[str, float], speed_rpm: float, duration_s: float) -> np.ndarray:
    """(transducer channel - true shaft torque) at a held speed, noise off."""
    sim = Simulator(SimParams.from_mapping(values), noise=False)
    sim.settle(speed_rpm, 10.0, decoupling="p12")
    blk = sim.advance(duration_s)
    # the ripple is not in the truth: the true shaft torque stays at its steady value
    assert float(np.ptp(blk.truth["torque_nm"])) < 1e-6
    return np.asarray(blk.channels["torque_nm"] - blk.truth["torque_nm"])


def _peak_hz(x: np.ndarray) -> float:
    spec = np.abs(np.fft.rfft(x * np.hanning(x.shape[0])))
    return float(np.fft.rfftfreq(x.shape[0], 1.0 / FS_HZ)[int(np.argmax(spec))])


def test_alias_frequency_closed_form() -> None:
    assert alias_frequency_hz(600.0, 1000.0) == pytest.approx(400.0)
    assert alias_frequency_hz(1004.0, 1000.0) == pytest.approx(4.0)
    assert alias_frequency_hz(1250.0, 1000.0) == pytest.approx(250.0)
    assert alias_frequency_hz(120.0, 1000.0) == pytest.approx(120.0)
    assert ripple_frequencies_hz(SimParams(), 1500.0) == pytest.approx((600.0, 25.0))


@pytest.mark.parametrize(
    ("speed_rpm", "order_elec", "f_true_hz"),
    [
        (1500.0, 6.0, 600.0),  # 6 x 4 pole pairs x 25 Hz
        (1800.0, 6.0, 720.0),
        (2400.0, 6.0, 960.0),
        (1500.0, 12.0, 1200.0),
        (900.0, 2.0, 120.0),  # below Nyquist: no alias
    ],
)
def test_electrical_order_ripple_appears_at_its_alias(
    speed_rpm: float, order_elec: float, f_true_hz: float
) -> None:
    x = _ripple({"ripple_amp_nm": 0.8, "ripple_order_elec": order_elec}, speed_rpm, 2.0)
    k = round(f_true_hz / FS_HZ)
    expected = abs(f_true_hz - k * FS_HZ)  # the closed form, written out here
    assert _peak_hz(x) == pytest.approx(expected, abs=0.5)  # 2 s: 0.5 Hz resolution
    # the amplitude is the shaft's (a sampled sine of any frequency away from 0 / Nyquist)
    assert math.sqrt(2.0) * float(x.std()) == pytest.approx(0.8, rel=0.01)


def test_mechanical_order_ripple_appears_at_its_alias() -> None:
    x = _ripple({"ripple_mech_amp_nm": 0.5, "ripple_order_mech": 50.0}, 1500.0, 2.0)
    assert _peak_hz(x) == pytest.approx(250.0, abs=0.5)  # 50 x 25 Hz = 1250 Hz -> 250 Hz


def test_ripple_near_the_sampling_rate_survives_the_window_mean() -> None:
    """24 ripple periods per revolution at 2510 rpm: f = 1004 Hz, sampled at 1 kHz it is exactly
    the 4 Hz sine A sin(2 pi 4 k / f_s); its 0.1 s window mean is the closed form of that sum,
    although the continuous-time mean of the 1004 Hz ripple over 0.1 s is below A / 300."""
    amp = 0.5
    x = _ripple({"ripple_amp_nm": amp}, 2510.0, 0.1)
    k = np.arange(1, x.shape[0] + 1)
    np.testing.assert_allclose(x, amp * np.sin(2 * np.pi * 4.0 * k / FS_HZ), atol=1e-6)
    n, ang = x.shape[0], 2 * np.pi * 4.0 / FS_HZ
    # sum_{k=1..n} sin(k a) = sin(n a / 2) sin((n + 1) a / 2) / sin(a / 2)
    mean_closed = amp * math.sin(n * ang / 2) * math.sin((n + 1) * ang / 2) / math.sin(ang / 2) / n
    assert float(x.mean()) == pytest.approx(mean_closed, rel=1e-6)
    assert mean_closed > 0.2 * amp  # a bias of the window mean, not noise
    continuous = amp * (1 - math.cos(2 * np.pi * 1004.0 * 0.1)) / (2 * np.pi * 1004.0 * 0.1)
    assert abs(continuous) < amp / 300  # <= 2 A / (2 pi f T)


def test_ripple_phase_continues_across_blocks() -> None:
    """Ten 0.1 s blocks give the same samples as one 1 s block."""
    values = {"ripple_amp_nm": 0.3, "ripple_mech_amp_nm": 0.2, "ripple_order_mech": 3.0}
    one = _ripple(values, 1700.0, 1.0)
    sim = Simulator(SimParams.from_mapping(values), noise=False)
    sim.settle(1700.0, 10.0, decoupling="p12")
    parts = []
    for _ in range(10):
        b = sim.advance(0.1)
        parts.append(b.channels["torque_nm"] - b.truth["torque_nm"])
    np.testing.assert_allclose(np.concatenate(parts), one, atol=1e-9)


def test_ripple_and_gain_error_combine_in_the_transducer() -> None:
    """The transducer's gain applies to the ripple too: (1 + g) (T_sh + ripple) + offset."""
    values = {"ripple_amp_nm": 0.5, "torque_gain_error": 0.02, "torque_offset_nm": 0.1}
    x = _ripple(values, 1500.0, 0.5)
    true_sh = Simulator(SimParams(), noise=False)
    true_sh.settle(1500.0, 10.0, decoupling="p12")
    t_sh = float(true_sh.advance(0.001).truth["torque_nm"][0])
    k = np.arange(1, x.shape[0] + 1)
    expected = 1.02 * (t_sh + 0.5 * np.sin(2 * np.pi * 600.0 * k / FS_HZ)) + 0.1 - t_sh
    np.testing.assert_allclose(x, expected, atol=1e-6)


@pytest.mark.parametrize("phase_rad", [0.0, math.pi / 2, -0.7])
def test_ripple_synchronous_with_the_sampling_is_a_constant_bias(phase_rad: float) -> None:
    """At 2500 rpm the 24th order is 1000 Hz = f_s: every sample sees the same phase, the
    transducer reads a constant bias A sin(phase) that no averaging removes."""
    x = _ripple({"ripple_amp_nm": 0.5, "ripple_phase_rad": phase_rad}, 2500.0, 0.5)
    np.testing.assert_allclose(x, 0.5 * math.sin(phase_rad), atol=1e-6)
