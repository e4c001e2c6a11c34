"""Loss model of drive motor + inverter as one unit (issue 2), vectorised over numpy arrays.

P_elec = T_M*omega + k_cu*(1 + alpha_cu*(T_w - 20))*T_M^2 + k_h*|omega| + k_e*omega^2 + P_0
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from sim.params import SimParams

ArrayOrFloat = TypeVar("ArrayOrFloat", float, NDArray[np.float64])


def copper_loss_w(p: SimParams, t_m_nm: ArrayOrFloat, winding_temp_c: ArrayOrFloat) -> ArrayOrFloat:
    """P_cu = k_cu * (1 + alpha_cu*(T_w - 20)) * T_M^2 (resistance rises with temperature)."""
    return p.k_cu * (1.0 + p.alpha_cu * (winding_temp_c - 20.0)) * t_m_nm * t_m_nm


def iron_loss_w(p: SimParams, omega_rad_s: ArrayOrFloat) -> ArrayOrFloat:
    """P_fe = k_h*|omega| + k_e*omega^2 (hysteresis + eddy currents)."""
    return p.k_h * np.abs(omega_rad_s) + p.k_e * omega_rad_s * omega_rad_s


def electrical_power_w(
    p: SimParams, omega_rad_s: ArrayOrFloat, t_m_nm: ArrayOrFloat, winding_temp_c: ArrayOrFloat
) -> ArrayOrFloat:
    """P_elec drawn from the DC bus (negative when generating)."""
    return (
        t_m_nm * omega_rad_s
        + copper_loss_w(p, t_m_nm, winding_temp_c)
        + iron_loss_w(p, omega_rad_s)
        + p.p_0_w
    )
