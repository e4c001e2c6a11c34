"""Seeded sensor noise (Gaussian per sample) and optional quantisation, per channel.

Speed matters here (a one-hour hold at 1 kHz needs ~3e7 draws), so the Gaussian deviates are
drawn by inverse-CDF lookup: a 16-bit uniform integer indexes a table of the 65536 mid-point
quantiles of N(0, 1), rescaled to unit variance. That is a Gaussian quantised to 2^16 levels with
its tails cut at 4.3 sigma (probability 1.7e-5); about 4x faster than numpy's ziggurat here.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtri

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


@lru_cache(maxsize=1)
def gaussian_table() -> NDArray[np.float64]:
    """The 65536 mid-point quantiles of the standard normal, scaled to exactly unit variance."""
    table = ndtri((np.arange(65536, dtype=np.float64) + 0.5) / 65536.0)
    scaled: NDArray[np.float64] = table / table.std()
    return scaled


class SensorNoise:
    """Adds seeded noise to a block of true channel values (one generator, reproducible)."""

    def __init__(self, p: SimParams, seed: int | None) -> None:
        self._spec = channel_noise(p)
        self._rng = np.random.Generator(np.random.SFC64(seed))
        self._noisy = tuple(name for name, (sigma, _) in self._spec.items() if sigma > 0)
        # one shared float32 table (256 KB, stays in cache), scaled per channel after the lookup
        self._table32 = gaussian_table().astype(np.float32)

    def standard_normal(self, n: int) -> NDArray[np.float64]:
        """n standard normal deviates (table method, see the module doc)."""
        return gaussian_table()[self._uniform16(n)]

    def _uniform16(self, n: int) -> NDArray[np.uint16]:
        """n uniform 16-bit integers: four from each raw 64-bit output of the generator."""
        raw = self._rng.bit_generator.random_raw((n + 3) // 4)
        return raw.view(np.uint16)[:n]

    def apply(self, truth: dict[str, NDArray[np.float64]]) -> dict[str, NDArray[np.float64]]:
        """Noisy, quantised copies of ``truth``'s channels (a channel without noise is only
        quantised, one without either copied unchanged)."""
        noisy = [name for name in self._noisy if name in truth]
        out = {name: values.copy() for name, values in truth.items() if name not in noisy}
        for name in out:
            q = self._spec.get(name, (0.0, 0.0))[1]
            if q > 0:
                out[name] = np.round(out[name] / q) * q
        if not noisy:
            return out
        n = truth[noisy[0]].shape[0]
        k = len(noisy)
        # one draw of 16-bit uniforms for the whole block (row i: channel noisy[i]), one lookup
        noise = self._table32[self._uniform16(n * k).reshape(k, n)]
        noise *= np.array([[self._spec[name][0]] for name in noisy], dtype=np.float32)
        values = np.stack([truth[name] for name in noisy])
        values += noise
        for i, name in enumerate(noisy):
            q = self._spec[name][1]
            out[name] = np.round(values[i] / q) * q if q > 0 else values[i]
        return out
