"""Two-node thermal network (winding, housing), exact ZOH over each thermal step.

C_w dT_w/dt = P_cu + Q_w - (T_w - T_h)/R_wh
C_h dT_h/dt = (T_w - T_h)/R_wh + Q_h - (T_h - T_amb)/R_ha

with the heat paths of the other losses (``heat_inputs``; f_fr = friction_heat_to_motor_frac,
f_w = friction_heat_to_winding_frac, f_inv = inverter_loss_to_motor_frac):

Q_w = f_w f_fr B_M omega^2
Q_h = P_fe + f_inv P_0 + (1 - f_w) f_fr B_M omega^2

The defaults (f_fr = 0, f_inv = 1) are the network of issue 2: Q_w = 0, Q_h = P_fe + P_0. The
friction loss B_M omega^2 (bearings, windage, seals) is then in the efficiency (P_elec - P_mech)
but heats nothing; with f_fr > 0 it heats the motor, by default the housing the bearings sit in.
The part 1 - f_inv of P_0 (the inverter's own loss, auxiliaries) leaves without heating the motor
(an inverter in its own enclosure, cooled on its own).

The network is linear in the temperatures for given loss inputs; P_cu's temperature dependence
(k_cu*(1 + alpha_cu*(T_w - 20))) is evaluated at the winding temperature at the start of each step
(the thermal time constants are 100 s and more, the default step is 1 s).
"""

from __future__ import annotations

from functools import lru_cache
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from sim.params import SimParams

ArrayOrFloat = TypeVar("ArrayOrFloat", float, NDArray[np.float64])


def heat_inputs(
    p: SimParams, p_fe_w: ArrayOrFloat, omega_sq: ArrayOrFloat | None = None
) -> tuple[ArrayOrFloat | float, ArrayOrFloat]:
    """(Q_w, Q_h) of the module doc from the iron loss and omega^2 (rad^2/s^2; mean values over
    a thermal step, or one operating point). ``omega_sq`` None: no friction heat (the caller
    skips computing omega^2 when ``friction_heat_to_motor_frac`` is 0)."""
    q_h = p_fe_w + p.inverter_loss_to_motor_frac * p.p_0_w
    if omega_sq is None or p.friction_heat_to_motor_frac == 0:
        return 0.0, q_h
    friction = (p.friction_heat_to_motor_frac * p.b_m) * omega_sq
    q_w = p.friction_heat_to_winding_frac * friction
    return q_w, q_h + (friction - q_w)


@lru_cache(maxsize=256)
def thermal_zoh(p: SimParams, h_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact ZOH of the network over h_s: x+ = Phi x + Gamma [P_cu + Q_w, Q_h, T_amb]."""
    a = np.array(
        [
            [-1.0 / (p.c_w * p.r_wh), 1.0 / (p.c_w * p.r_wh)],
            [1.0 / (p.c_h * p.r_wh), -1.0 / (p.c_h * p.r_wh) - 1.0 / (p.c_h * p.r_ha)],
        ]
    )
    b = np.array([[1.0 / p.c_w, 0.0, 0.0], [0.0, 1.0 / p.c_h, 1.0 / (p.c_h * p.r_ha)]])
    m = np.zeros((5, 5))
    m[:2, :2] = a
    m[:2, 2:] = b
    e = expm(m * h_s)
    return e[:2, :2].copy(), e[:2, 2:].copy()


def run_thermal(
    p: SimParams,
    winding_c: float,
    housing_c: float,
    t_m_sq_mean: NDArray[np.float64],
    p_fe0_mean_w: NDArray[np.float64],
    steps_s: NDArray[np.float64],
    cache: dict[float, tuple[float, ...]] | None = None,
    q_w_mean_w: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Advance over consecutive thermal steps with per-step mean T_M^2, housing heat Q_h
    (``p_fe0_mean_w``: P_fe + P_0 by default, see ``heat_inputs``) and winding heat besides
    copper Q_w (``q_w_mean_w``, None = 0).

    Returns winding and housing temperatures at the step boundaries (len(steps)+1 values each).
    ``cache`` (step length -> ZOH coefficients) may be kept by the caller between calls.
    """
    n = len(steps_s)
    tw = np.empty(n + 1)
    th = np.empty(n + 1)
    tw[0], th[0] = winding_c, housing_c
    kcu, alpha, tamb = p.k_cu, p.alpha_cu, p.t_amb_c
    if cache is None:
        cache = {}
    w, h = winding_c, housing_c
    for i in range(n):
        hs = float(steps_s[i])
        coeffs = cache.get(hs)
        if coeffs is None:
            phi, gam = thermal_zoh(p, hs)
            coeffs = (*phi.ravel(), *gam.ravel())
            cache[hs] = coeffs
        f00, f01, f10, f11, g00, g01, g02, g10, g11, g12 = coeffs
        pcu = kcu * (1.0 + alpha * (w - 20.0)) * float(t_m_sq_mean[i])
        if q_w_mean_w is not None:
            pcu += float(q_w_mean_w[i])
        pfe = float(p_fe0_mean_w[i])
        w, h = (
            f00 * w + f01 * h + g00 * pcu + g01 * pfe + g02 * tamb,
            f10 * w + f11 * h + g10 * pcu + g11 * pfe + g12 * tamb,
        )
        tw[i + 1], th[i + 1] = w, h
    return tw, th


def thermal_steady_state(
    p: SimParams, t_m_nm: float, p_fe_w: float, omega_rad_s: float = 0.0
) -> tuple[float, float]:
    """Analytic equilibrium (T_w, T_h) for constant T_M, iron loss and speed (P_cu depends on
    T_w; the speed only matters with friction heat, ``heat_inputs``).

    T_h = T_amb + R_ha (P_cu + Q_w + Q_h),  T_w = T_h + R_wh (P_cu + Q_w),  P_cu = a + b T_w
    """
    a = p.k_cu * (1.0 - 20.0 * p.alpha_cu) * t_m_nm**2  # P_cu = a + b*T_w
    b = p.k_cu * p.alpha_cu * t_m_nm**2
    r = p.r_ha + p.r_wh
    if r * b >= 1.0:
        raise ValueError(
            f"thermal runaway: copper loss grows faster with temperature than it is removed at "
            f"T_M = {t_m_nm} N m ((R_ha + R_wh)*dP_cu/dT_w = {r * b:.3g} >= 1)"
        )
    q_w, q_h = heat_inputs(p, p_fe_w, omega_rad_s * omega_rad_s)
    tw = (p.t_amb_c + p.r_ha * q_h + r * (a + q_w)) / (1.0 - r * b)
    pcu = a + b * tw
    th = p.t_amb_c + p.r_ha * (pcu + q_w + q_h)
    return tw, th


def housing_steady_c(p: SimParams, p_cu_w: float, p_fe_w: float, omega_rad_s: float = 0.0) -> float:
    """Housing equilibrium for a given copper loss (the winding held at a given temperature)."""
    q_w, q_h = heat_inputs(p, p_fe_w, omega_rad_s * omega_rad_s)
    return p.t_amb_c + p.r_ha * (p_cu_w + q_w + q_h)
