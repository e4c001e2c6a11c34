"""Window means of a hold without the samples: what a long hold at a steady operating point
needs (a temperature-rise test judges 1 s means), computed from the physics directly.

At a mechanical fixed point (constant commands, every mechanical state at its steady value: the
simulator then returns the same truth sample after sample), a span is the thermal network alone.
Over each thermal step of ``thermal_dt_s`` (``sim.thermal.run_thermal``, the exact ZOH the
simulator runs) the simulator interpolates the temperatures linearly from the step's start to
its end, at samples ``i = 1 .. m`` (``m = thermal_dt_s / dt_s``), so the mean over the step is

    mean(T) = T_start + (T_end - T_start) (m + 1) / (2 m)

and every other channel is constant or linear in the winding temperature (``P_cu = k_cu (1 +
alpha_cu (T_w - 20)) T_M^2``, ``I_dc = P_elec / U_dc``), so its mean is the same formula. A
sensor's noise is white with standard deviation ``sigma`` per sample: the mean of ``m`` samples
carries noise of standard deviation ``sigma / sqrt(m)``, drawn here once per mean.

Not materialised: the ``m`` samples per mean and their ``m`` noise draws (9.2 million for a
2.5 h hold on eight channels). Because no sample exists, nothing may need one: ``hold_means``
refuses (returns ``None``) when a channel is quantised; the caller decides the rest (sensor
report periods, injected faults, a limit near enough for one noisy sample to reach it: see
``peak``).

The simulator's own state moves on exactly as ``Simulator.advance`` would move it (sample
counter, winding and housing temperatures; the mechanics stay at their fixed point), so a full
block after the span continues from where the full simulation would be. Its noise generator is
not advanced (the samples after the span are other draws than without the fast path: the same
statistics, not the same numbers).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from sim.model import Simulator
from sim.noise import channel_noise, gaussian_table
from sim.params import SimParams
from sim.steady import RPM_TO_RAD_S
from sim.thermal import run_thermal

FloatArray = NDArray[np.float64]

#: the mechanical truth channels that must be constant over the reference block
CONSTANT_CHANNELS = (
    "speed_rpm",
    "torque_nm",
    "drive_torque_nm",
    "dyno_torque_nm",
    "speed_cmd_rpm",
    "drive_torque_cmd_nm",
)


#: parameters whose effects the means here do not model (issue 11's realism: sensor errors and
#: ripple, ``sim.sensors``; heat paths, ``sim.thermal.heat_inputs``; loop sensing and a
#: compliant shaft, ``sim.plant``): at anything but their defaults ``hold_means`` refuses
NOT_MODELLED = (
    "loop_sample_s",
    "speed_meas_tau_s",
    "encoder_counts_per_rev",
    "speed_meas_noise_rpm",
    "shaft_stiffness_nm_per_rad",
    "torque_offset_nm",
    "torque_gain_error",
    "torque_drift_nm_per_h",
    "dc_voltage_offset_v",
    "dc_voltage_gain_error",
    "dc_current_offset_a",
    "dc_current_gain_error",
    "dc_current_drift_a_per_h",
    "ripple_amp_nm",
    "ripple_mech_amp_nm",
    "kt_error",
    "friction_heat_to_motor_frac",
    "inverter_loss_to_motor_frac",
)


def not_modelled(p: SimParams) -> str | None:
    """The first parameter in ``NOT_MODELLED`` that is not at its default, or ``None``."""
    default = _defaults()
    for name in NOT_MODELLED:
        if getattr(p, name) != getattr(default, name):
            return name
    return None


@lru_cache(maxsize=1)
def _defaults() -> SimParams:
    return SimParams()


@dataclass(frozen=True)
class HoldMeans:
    """Means over consecutive thermal steps of a span.

    ``t_s``: mean sample time of each step; ``means``: each measured channel's mean with the
    noise of a mean of ``n_per_mean`` samples; ``truth``: the noise-free means; ``peak``: an
    upper bound on ``|sample|`` of each measured channel over the span (the truth's largest
    magnitude plus the largest noise the simulator's generator can draw,
    ``sim.noise.gaussian_table``: 4.3 sigma), so a limit below it is never reached by any
    sample of the full simulation (and ``speed_error_rpm``: the same for ``|speed - speed
    command|``)."""

    t_s: FloatArray
    t_end_s: float
    means: dict[str, FloatArray]
    truth: dict[str, FloatArray]
    peak: dict[str, float]
    n_per_mean: int


@lru_cache(maxsize=1)
def noise_bound() -> float:
    """The largest |deviate| of the simulator's noise table, in standard deviations (the
    float32 table it draws from, rounded up)."""
    table32 = gaussian_table().astype(np.float32)
    return float(np.max(np.abs(table32))) * (1.0 + 1e-6)


def is_fixed_point(truth: dict[str, FloatArray]) -> bool:
    """The block's mechanical truth is exactly constant (the simulator holds its fixed point)."""
    for name in CONSTANT_CHANNELS:
        values = truth.get(name)
        if values is None or values.size < 2 or not np.all(values == values[0]):
            return False
    return True


def hold_means(
    sim: Simulator,
    reference: dict[str, FloatArray],
    duration_s: float,
    span_s: float,
    rng: np.random.Generator,
    accept: Callable[[Mapping[str, float]], bool] | None = None,
) -> HoldMeans | None:
    """Advance ``sim`` by ``duration_s`` at its fixed point; the means over each ``span_s``
    (one thermal step: ``span_s`` must be ``thermal_dt_s``).

    ``reference``: the truth of the block just read (``SimBlock.truth``), which must show the
    fixed point (``is_fixed_point``) with commands unchanged since. ``None`` (nothing done) if
    the span is not a whole number of thermal steps, a measured channel is quantised, a
    parameter in ``NOT_MODELLED`` is not at its default, or the
    reference is not at a fixed point, or ``accept(peak)`` (the bounds on every sample, before
    anything moves: a supervisor's verdict) says no."""
    p = sim.params
    if not_modelled(p) is not None:
        return None
    dt = sim.dt_s
    m = round(p.thermal_dt_s / dt)
    n = round(duration_s / dt)
    if m < 1 or n < m or n % m or abs(span_s - m * dt) > 1e-9 * span_s:
        return None
    if not sim.commands_settled or not is_fixed_point(reference):
        return None
    spec = channel_noise(p)
    if sim.noise and any(q > 0 for _, q in spec.values()):
        return None
    steps = n // m
    omega = float(reference["speed_rpm"][-1]) * RPM_TO_RAD_S
    t_m = float(reference["drive_torque_nm"][-1])
    p_fe = abs(omega) * (p.k_e * abs(omega) + p.k_h)  # as Simulator._advance: P_fe
    tw_b, th_b = run_thermal(
        p,
        sim.winding_temp_c,
        sim.housing_temp_c,
        np.full(steps, t_m * t_m),
        np.full(steps, p_fe + p.p_0_w),
        np.full(steps, m * dt),
    )
    w = (m + 1) / (2.0 * m)  # mean of the interpolation fractions i / m, i = 1 .. m
    tw = tw_b[:-1] + (tw_b[1:] - tw_b[:-1]) * w
    th = th_b[:-1] + (th_b[1:] - th_b[:-1]) * w

    def current(t_w: FloatArray) -> FloatArray:
        # P_cu = k_cu (1 + alpha_cu (T_w - 20)) T_M^2; P_elec = T_M omega + P_cu + P_fe + P_0
        p_cu = p.k_cu * (1.0 + p.alpha_cu * (t_w - 20.0)) * t_m * t_m
        out: FloatArray = (t_m * omega + p_cu + p_fe + p.p_0_w) / p.v_dc_v
        return out

    truth: dict[str, FloatArray] = {
        name: np.full(steps, float(reference[name][-1])) for name in CONSTANT_CHANNELS
    }
    truth["dc_voltage_v"] = np.full(steps, p.v_dc_v)
    truth["dc_current_a"] = current(tw)
    truth["winding_temp_c"] = tw
    truth["housing_temp_c"] = th
    bound = noise_bound()
    sigmas = {name: spec.get(name, (0.0, 0.0))[0] if sim.noise else 0.0 for name in truth}
    extremes = {**truth, "winding_temp_c": tw_b, "housing_temp_c": th_b}
    extremes["dc_current_a"] = current(tw_b)
    peak = {name: float(np.max(np.abs(extremes[name]))) + bound * sigmas[name] for name in truth}
    error = abs(float(reference["speed_rpm"][-1]) - float(reference["speed_cmd_rpm"][-1]))
    # |speed - speed command| of every sample
    peak["speed_error_rpm"] = error + bound * sigmas["speed_rpm"]
    if accept is not None and not accept(peak):
        return None
    noisy = [name for name in truth if sigmas[name] > 0]
    draws = rng.standard_normal((len(noisy), steps))  # one draw for every mean of the span
    means = dict(truth)
    for row, name in zip(draws, noisy, strict=True):
        means[name] = truth[name] + row * (sigmas[name] / math.sqrt(m))
    k0 = round(sim.time_s / dt)
    t_s: FloatArray = (k0 + np.arange(steps, dtype=np.float64) * m + (m + 1) / 2.0) * dt
    # the simulator moves on as advance() would: sample counter and temperatures (the
    # mechanics stay at their fixed point)
    sim._k += n
    sim.set_temperatures(winding_c=float(tw_b[-1]), housing_c=float(th_b[-1]))
    return HoldMeans(t_s, (k0 + n) * dt, means, truth, peak, m)
