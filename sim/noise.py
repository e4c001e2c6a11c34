"""Seeded sensor noise (Gaussian per sample) and optional quantisation, per channel."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sim.params import SimParams


def channel_noise(p: SimParams) -> dict[str, tuple[float, float]]:
    """Channel name -> (noise standard deviation, quantisation step); commands are exact."""
    return {
        "speed_rpm": (p.noise_speed_rpm, p.q_speed_rpm),
        "torque_nm": (p.noise_torque_nm, p.q_torque_nm),
        "drive_torque_nm": (p.noise_torque_nm, p.q_torque_nm),
        "dyno_torque_nm": (p.noise_torque_nm, p.q_torque_nm),
        "dc_voltage_v": (p.noise_voltage_v, p.q_voltage_v),
        "dc_current_a": (p.noise_current_a, p.q_current_a),
        "winding_temp_c": (p.noise_temp_c, p.q_temp_c),
        "housing_temp_c": (p.noise_temp_c, p.q_temp_c),
    }


class SensorNoise:
    """Adds seeded noise to a block of true channel values (one generator, reproducible)."""

    def __init__(self, p: SimParams, seed: int | None) -> None:
        self._spec = channel_noise(p)
        self._rng = np.random.Generator(np.random.SFC64(seed))

    def apply(self, truth: dict[str, NDArray[np.float64]]) -> dict[str, NDArray[np.float64]]:
        out: dict[str, NDArray[np.float64]] = {}
        for name, values in truth.items():
            spec = self._spec.get(name)
            if spec is None:
                out[name] = values.copy()
                continue
            sigma, q = spec
            v = values
            if sigma > 0:
                noise = self._rng.standard_normal(values.shape[0], dtype=np.float32)
                v = values + sigma * noise
            if q > 0:
                v = np.round(v / q) * q
            out[name] = v if v is not values else values.copy()
        return out
