"""Systematic sensor errors and torque ripple: what the channels see before the random noise.

Between the plant's true values (``SimBlock.truth``) and the noise and quantisation of
``sim.noise`` sit the errors that do not average away (issue 11, part 1):

* Torque transducer and DC power channels, a linear error model per channel::

      measured = (1 + gain_error) * true + offset + drift * t          (t in h since start)

  ``torque_nm`` (offset, gain, drift), ``dc_voltage_v`` (offset, gain), ``dc_current_a``
  (offset, gain, drift); the channels' P = V I then carries the errors the way a power analyser's
  product does.
* Torque ripple in the shaft torque the transducer sees::

      T_ripple = A_el sin(n_el p theta + phi) + A_mech sin(n_mech theta + phi)

  with theta = integral omega dt (0 at the simulator's start), phi = ``ripple_phase_rad``,
  ``p`` pole pairs and the orders ``n_el`` (per electrical revolution) and ``n_mech`` (per
  mechanical revolution). The amplitudes are those *at the shaft* (as a transducer would show
  them with a fast enough front end). The channel samples it at the simulator's rate (1 kHz) with
  no anti-alias filter, so a ripple at f = n p |n_rpm| / 60 appears at the alias frequency
  ``|f - k f_s|`` (k = round(f / f_s)); near an integer multiple of f_s it becomes a slow wave that
  a window mean does not remove, at exactly k f_s a constant bias A sin(phase). The ripple is not
  fed back into the mechanics: at these orders (hundreds of Hz) the speed ripple it causes is
  A / (J 2 pi f), 4e-3 rad/s for 1 N m at 400 Hz, and its continuous-time mean is zero, so
  ``truth['torque_nm']`` (the mean-carrying shaft torque) stays without it.
* The inverter's torque estimate (``drive_torque_nm``) with a k_t error. The inverter computes its
  estimate from the current with its own k_t; the motor's real k_t differs by
  ``kt_error = k_t,real / k_t,inverter - 1``, so for the same current::

      T_real = (1 + kt_error) * T_estimate      ->     T_estimate = T_M / (1 + kt_error)

  The plant's state T_M is the real torque (what accelerates the shaft, what the transducer and
  the losses see), so the channel reports T_M / (1 + kt_error): positive kt_error = the motor is
  stronger than the inverter believes, its estimate reads low against the transducer.
  The torque loop G_M of the simulator makes the *real* torque follow the command; a real inverter
  regulates its estimate, i.e. its real torque would be (1 + kt_error) times the command. The
  operating point then moves by that factor, the ratio estimate / real torque (what an
  identification from the drive torque estimate or a plausibility check sees) is the same.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from sim.params import SimParams

Array = NDArray[np.float64]
_TWO_PI = 2.0 * math.pi
_RPM_TO_RAD_S = _TWO_PI / 60.0


def alias_frequency_hz(f_hz: float, fs_hz: float) -> float:
    """Frequency at which a sine at f_hz shows up when sampled at fs_hz: ``|f - k f_s|``,
    k = round(f / f_s) (between 0 and the Nyquist frequency f_s / 2)."""
    return abs(f_hz - round(f_hz / fs_hz) * fs_hz)


def ripple_frequencies_hz(p: SimParams, speed_rpm: float) -> tuple[float, float]:
    """(electrical-order, mechanical-order) ripple frequencies at ``speed_rpm``, Hz."""
    rev_hz = abs(speed_rpm) / 60.0
    return p.ripple_order_elec * p.pole_pairs * rev_hz, p.ripple_order_mech * rev_hz


class SensorErrors:
    """Applies the systematic errors of the module doc to a block of true values.

    Keeps the ripple's phase angles between blocks (a simulator has one); ``apply`` returns the
    input mapping itself when every effect is off (no copy, no cost)."""

    def __init__(self, p: SimParams, dt_s: float) -> None:
        self._p = p
        self._dt_s = float(dt_s)
        self._phase_el = p.ripple_phase_rad  # rad, phase + n_el * p * theta modulo 2 pi
        self._phase_mech = p.ripple_phase_rad  # rad, phase + n_mech * theta modulo 2 pi
        self._ripple = p.ripple_amp_nm > 0 or p.ripple_mech_amp_nm > 0
        self._torque = self._ripple or any(
            (p.torque_offset_nm, p.torque_gain_error, p.torque_drift_nm_per_h)
        )
        self._voltage = bool(p.dc_voltage_offset_v or p.dc_voltage_gain_error)
        self._current = any(
            (p.dc_current_offset_a, p.dc_current_gain_error, p.dc_current_drift_a_per_h)
        )
        self.active = self._torque or self._voltage or self._current or p.kt_error != 0

    def ripple_nm(self, speed_rpm: Array) -> Array:
        """Ripple torque at each sample of ``speed_rpm`` (advances the phase angles)."""
        p = self._p
        # theta at the end of each interval: rectangle rule on the sample's speed (exact at
        # constant speed, where theta_k = theta_0 + k omega dt)
        dtheta = np.cumsum(speed_rpm * (_RPM_TO_RAD_S * self._dt_s))
        out = np.zeros(speed_rpm.shape[0])
        if p.ripple_amp_nm > 0:
            phase = self._phase_el + (p.ripple_order_elec * p.pole_pairs) * dtheta
            out += p.ripple_amp_nm * np.sin(phase)
        if p.ripple_mech_amp_nm > 0:
            phase_m = self._phase_mech + p.ripple_order_mech * dtheta
            out += p.ripple_mech_amp_nm * np.sin(phase_m)
        if dtheta.shape[0]:
            self._phase_el = math.fmod(
                self._phase_el + p.ripple_order_elec * p.pole_pairs * float(dtheta[-1]), _TWO_PI
            )
            self._phase_mech = math.fmod(
                self._phase_mech + p.ripple_order_mech * float(dtheta[-1]), _TWO_PI
            )
        return out

    def apply(self, truth: dict[str, Array], t_s: Array) -> dict[str, Array]:
        """The channels as the sensors deliver them before noise: a new mapping where an effect
        is on (the truth arrays are never modified), ``truth`` itself when all are off."""
        if not self.active:
            return truth
        p = self._p
        out = dict(truth)
        t_h = t_s / 3600.0
        if self._torque and "torque_nm" in truth:
            shaft = truth["torque_nm"]
            if self._ripple:
                shaft = shaft + self.ripple_nm(truth["speed_rpm"])
            out["torque_nm"] = _linear(
                shaft, p.torque_gain_error, p.torque_offset_nm, p.torque_drift_nm_per_h, t_h
            )
        if self._voltage and "dc_voltage_v" in truth:
            out["dc_voltage_v"] = _linear(
                truth["dc_voltage_v"], p.dc_voltage_gain_error, p.dc_voltage_offset_v, 0.0, t_h
            )
        if self._current and "dc_current_a" in truth:
            out["dc_current_a"] = _linear(
                truth["dc_current_a"],
                p.dc_current_gain_error,
                p.dc_current_offset_a,
                p.dc_current_drift_a_per_h,
                t_h,
            )
        if p.kt_error != 0 and "drive_torque_nm" in truth:
            out["drive_torque_nm"] = truth["drive_torque_nm"] / (1.0 + p.kt_error)
        return out


def _linear(true: Array, gain: float, offset: float, drift_per_h: float, t_h: Array) -> Array:
    """(1 + gain) * true + offset + drift * t, a new array."""
    out: Array = (1.0 + gain) * true
    out += offset
    if drift_per_h:
        out += drift_per_h * t_h
    return out
