"""Analytic steady state of the closed loop and the true (noise-free) efficiency."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.efficiency import efficiency
from sim.losses import copper_loss_w, electrical_power_w, iron_loss_w
from sim.params import SimParams
from sim.thermal import housing_steady_c, thermal_steady_state

RPM_TO_RAD_S = 2.0 * math.pi / 60.0


@dataclass(frozen=True)
class SteadyState:
    """Everything at equilibrium under constant commands (SI units, names carry them)."""

    omega_rad_s: float
    speed_rpm: float
    drive_torque_cmd_nm: float  # mu_c1
    t_m_nm: float  # drive motor torque T_M
    t_d_nm: float  # dynamometer torque T_D
    t_sh_nm: float  # shaft torque T'' = T_M - B_M*omega
    mu_c2_nm: float  # PI output
    mu1_nm: float  # drive torque command after the decoupler (limited)
    mu2_nm: float  # dynamometer torque command after the decoupler (limited)
    xi_pi: float  # PI integrator state = mu_c2/ki
    x_p21: float  # lead-lag state of P21 = mu_c2/B_D(estimate)
    p_elec_w: float
    p_mech_w: float
    p_cu_w: float
    p_fe_w: float
    winding_temp_c: float
    housing_temp_c: float
    efficiency: float


def steady_state(
    params: SimParams,
    speed_rpm: float,
    drive_torque_nm: float,
    decoupling: str = "p12",
    t_f_nm: float = 0.0,
    winding_temp_c: float | None = None,
) -> SteadyState:
    """Equilibrium for speed command ``speed_rpm`` and drive torque command ``drive_torque_nm``.

    ``winding_temp_c=None`` uses the thermal equilibrium (housing too); a given winding temperature
    is used for the copper loss and the housing temperature is then its equilibrium for that loss.
    Raises ValueError if the dynamometer cannot hold the speed (its command would be limited).
    """
    p = params
    if decoupling not in ("none", "p12", "full"):
        raise ValueError(f"decoupling = {decoupling!r} is invalid: must be none, p12 or full")
    omega = speed_rpm * RPM_TO_RAD_S
    mu_c1 = float(drive_torque_nm)
    s = p.b_total * omega - t_f_nm  # T_M + T_D at equilibrium, eqs. (1)+(2) with domega/dt = 0
    _jm, bm, _jdn, bd = p.decoupler_estimates()
    r21 = bm / bd if decoupling == "full" else 0.0  # P21(0) = B_M/B_D, eq. (12)
    p12 = -1.0 if decoupling in ("p12", "full") else 0.0  # eq. (11)
    # unlimited: T_M = mu_c1 + r21*mu_c2, T_D = mu_c2 + p12*mu_c1, T_M + T_D = s
    mu_c2 = (s - mu_c1 * (1.0 + p12)) / (1.0 + r21)
    t_m = mu_c1 + r21 * mu_c2
    if abs(t_m) > p.t_max_nm:  # drive torque limit active: T_D supplies the rest
        t_m = math.copysign(p.t_max_nm, t_m)
        mu_c2 = s - t_m - p12 * mu_c1
    t_d = s - t_m
    if abs(t_d) > p.t_max_d_nm or abs(mu_c2) > p.pi_limit_nm:
        raise ValueError(
            f"speed_rpm = {speed_rpm} cannot be held with drive_torque_nm = {drive_torque_nm}: "
            f"dynamometer torque {t_d:.3g} N m / PI output {mu_c2:.3g} N m exceed "
            f"t_max_d_nm = {p.t_max_d_nm} / pi_limit_nm = {p.pi_limit_nm}"
        )
    t_sh = t_m - p.b_m * omega
    p_fe = float(iron_loss_w(p, omega))
    if winding_temp_c is None:
        tw, th = thermal_steady_state(p, t_m, p_fe, omega)
    else:
        tw = float(winding_temp_c)
        th = housing_steady_c(p, float(copper_loss_w(p, t_m, tw)), p_fe, omega)
    p_cu = float(copper_loss_w(p, t_m, tw))
    p_elec = float(electrical_power_w(p, omega, t_m, tw))
    p_mech = t_sh * omega
    return SteadyState(
        omega_rad_s=omega,
        speed_rpm=float(speed_rpm),
        drive_torque_cmd_nm=mu_c1,
        t_m_nm=t_m,
        t_d_nm=t_d,
        t_sh_nm=t_sh,
        mu_c2_nm=mu_c2,
        mu1_nm=t_m,
        mu2_nm=t_d,
        xi_pi=mu_c2 / p.ki,
        x_p21=mu_c2 / bd,
        p_elec_w=p_elec,
        p_mech_w=p_mech,
        p_cu_w=p_cu,
        p_fe_w=p_fe,
        winding_temp_c=tw,
        housing_temp_c=th,
        efficiency=float(efficiency(p_mech, p_elec)),
    )


def true_efficiency(
    params: SimParams,
    speed_rpm: ArrayLike,
    drive_torque_nm: ArrayLike,
    winding_temp_c: ArrayLike,
) -> float | NDArray[np.float64]:
    """Noise-free steady-state efficiency at speed, drive torque T_M and winding temperature.

    T_sh = T_M - B_M*omega, P_mech = T_sh*omega, and the one efficiency rule of
    ``sim.efficiency`` (the measurement's): NaN below its power floor or where motoring and
    generating signs disagree. Broadcasts over arrays; returns a float for scalar inputs.
    """
    omega = np.asarray(speed_rpm, dtype=float) * RPM_TO_RAD_S
    t_m = np.asarray(drive_torque_nm, dtype=float)
    tw = np.asarray(winding_temp_c, dtype=float)
    t_sh = t_m - params.b_m * omega
    p_elec = electrical_power_w(params, omega, t_m, tw)
    return efficiency(np.asarray(t_sh * omega, dtype=np.float64), p_elec)
