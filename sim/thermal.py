"""Two-node thermal network (winding, housing), exact ZOH over each thermal step.

C_w dT_w/dt = P_cu - (T_w - T_h)/R_wh
C_h dT_h/dt = (T_w - T_h)/R_wh + P_fe + P_0 - (T_h - T_amb)/R_ha

The network is linear in the temperatures for given loss inputs; P_cu's temperature dependence
(k_cu*(1 + alpha_cu*(T_w - 20))) is evaluated at the winding temperature at the start of each step
(the thermal time constants are 100 s and more, the default step is 1 s).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from sim.params import SimParams


@lru_cache(maxsize=256)
def thermal_zoh(p: SimParams, h_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact ZOH of the network over h_s: x+ = Phi x + Gamma [P_cu, P_fe + P_0, T_amb]."""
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
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Advance over consecutive thermal steps with per-step mean T_M^2 and P_fe + P_0.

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
        pfe = float(p_fe0_mean_w[i])
        w, h = (
            f00 * w + f01 * h + g00 * pcu + g01 * pfe + g02 * tamb,
            f10 * w + f11 * h + g10 * pcu + g11 * pfe + g12 * tamb,
        )
        tw[i + 1], th[i + 1] = w, h
    return tw, th


def thermal_steady_state(p: SimParams, t_m_nm: float, p_fe_w: float) -> tuple[float, float]:
    """Analytic equilibrium (T_w, T_h) for constant T_M and iron loss (P_cu depends on T_w)."""
    a = p.k_cu * (1.0 - 20.0 * p.alpha_cu) * t_m_nm**2  # P_cu = a + b*T_w
    b = p.k_cu * p.alpha_cu * t_m_nm**2
    r = p.r_ha + p.r_wh
    if r * b >= 1.0:
        raise ValueError(
            f"thermal runaway: copper loss grows faster with temperature than it is removed at "
            f"T_M = {t_m_nm} N m ((R_ha + R_wh)*dP_cu/dT_w = {r * b:.3g} >= 1)"
        )
    tw = (p.t_amb_c + p.r_ha * (p_fe_w + p.p_0_w) + r * a) / (1.0 - r * b)
    pcu = a + b * tw
    th = p.t_amb_c + p.r_ha * (pcu + p_fe_w + p.p_0_w)
    return tw, th
