"""The one efficiency rule, shared by the measurement (``service.engine.measure``, through the
Bench port) and the truth it is compared with (``sim.true_efficiency``). numpy only.

    motoring   (p_mech > 0 and p_elec > 0):  eta = p_mech / p_elec
    generating (p_mech < 0 and p_elec < 0):  eta = p_elec / p_mech
    otherwise, or |p_mech| < POWER_FLOOR_W:  eta = NaN (no meaningful ratio)

Below the floor the losses dominate the ratio; when the signs disagree the losses exceed the
converted power (a generating point that still draws from the bus, for example): in both cases
there is no efficiency, and the truth must say so too, or a benchmark compares a measurement
with a number nobody could measure.
"""

from __future__ import annotations

from typing import TypeVar, overload

import numpy as np
from numpy.typing import NDArray

#: below this shaft power (W, magnitude) efficiency is not defined
POWER_FLOOR_W = 1.0

T = TypeVar("T", float, NDArray[np.float64])


@overload
def efficiency(p_mech_w: float, p_elec_w: float, floor_w: float = ...) -> float: ...
@overload
def efficiency(
    p_mech_w: NDArray[np.float64], p_elec_w: NDArray[np.float64] | float, floor_w: float = ...
) -> NDArray[np.float64]: ...


def efficiency(
    p_mech_w: float | NDArray[np.float64],
    p_elec_w: float | NDArray[np.float64],
    floor_w: float = POWER_FLOOR_W,
) -> float | NDArray[np.float64]:
    """Efficiency by the rule above; a float for scalars, an array (broadcast) otherwise."""
    pm = np.asarray(p_mech_w, dtype=np.float64)
    pe = np.asarray(p_elec_w, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        motoring = (pm > 0) & (pe > 0)
        generating = (pm < 0) & (pe < 0)
        defined = (motoring | generating) & (np.abs(pm) >= floor_w)
        eta = np.where(defined, np.where(motoring, pm / pe, pe / pm), np.nan)
    if eta.ndim == 0:
        return float(eta)
    return np.asarray(eta, dtype=np.float64)
