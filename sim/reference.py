"""The reference: a straightforward per-sample loop of the same model, kept to check the fast one.

It writes the closed-loop equations out once more, independently of ``sim.plant``'s matrix
assembly (``derivatives`` below), obtains each limit mode's exact ZOH matrices by evaluating those
equations on unit vectors, and then steps sample by sample in Python: limits, state update, losses,
thermal network (exact ZOH per sample), sensor noise. Slow on purpose; the tests and
``benchmarks/sim_speed.py`` compare the block simulator against it.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from sim.model import SimBlock, Simulator
from sim.params import SimParams
from sim.steady import RPM_TO_RAD_S

Array = NDArray[np.float64]
_OMEGA, _TM, _TD, _XI, _XP = range(5)


def _sat(value: float, limit: float) -> tuple[float, int]:
    if value > limit:
        return limit, 1
    if value < -limit:
        return -limit, -1
    return value, 0


def commands(
    p: SimParams, decoupling: str, x: Array, mu_c1: float, omega_ref: float, mu_ff: float = 0.0
) -> tuple[float, float, float, float, tuple[int, int, int]]:
    """(u_pi, mu_c2, mu1, mu2) after the limits, and the active limits, at one sample."""
    u_pi = p.kp * (omega_ref - x[_OMEGA]) + p.ki * x[_XI]  # G_DR, PI
    mu_c2, s_pi = _sat(u_pi, p.pi_limit_nm)
    jm, bm, jdn, bd = p.decoupler_estimates()
    p21_out = 0.0
    if decoupling == "full":  # eq. (12): (J_M s + B_M)/(J_DN s + B_D) applied to mu_c2
        p21_out = (jm / jdn) * mu_c2 + (bm - bd * jm / jdn) * x[_XP]
    p12 = -1.0 if decoupling in ("p12", "full") else 0.0  # eq. (11)
    mu1, s_m = _sat(mu_c1 + p21_out, p.t_max_nm)  # eq. (9)
    mu2, s_d = _sat(p12 * mu_c1 + mu_c2 + mu_ff, p.t_max_d_nm)
    return u_pi, mu_c2, mu1, mu2, (s_pi, s_m, s_d)


def derivatives(
    p: SimParams,
    mode: tuple[str, bool, int, int, int],
    x: Array,
    w: Array,
    lag_m: float | None = None,
    lag_d: float | None = None,
) -> Array:
    """dx/dt in one limit mode. w = [mu_c1, omega_ref, t_f, 1, mu_ff]; lag_m/lag_d: delayed
    mu1/mu2."""
    decoupling, enabled, s_pi, s_m, s_d = mode
    mu_c1, omega_ref, t_f, one, mu_ff = w
    u_pi = p.kp * (omega_ref - x[_OMEGA]) + p.ki * x[_XI]
    mu_c2 = (u_pi if s_pi == 0 else s_pi * p.pi_limit_nm * one) if enabled else 0.0
    jm, bm, jdn, bd = p.decoupler_estimates()
    p21_out = (jm / jdn) * mu_c2 + (bm - bd * jm / jdn) * x[_XP] if decoupling == "full" else 0.0
    p12 = -1.0 if decoupling in ("p12", "full") else 0.0
    mu1 = (mu_c1 + p21_out if s_m == 0 else s_m * p.t_max_nm * one) if enabled else 0.0
    mu2_lin = p12 * mu_c1 + mu_c2 + mu_ff
    mu2 = (mu2_lin if s_d == 0 else s_d * p.t_max_d_nm * one) if enabled else 0.0
    if lag_m is not None:  # transport delay: the lag sees an earlier sample of mu1
        mu1 = lag_m
    if lag_d is not None:
        mu2 = lag_d
    dx = np.zeros(5)
    # J domega/dt = T_M + T_D + T_F - (B_M + B_D) omega, J = J_M + J_D + J_N
    dx[_OMEGA] = (x[_TM] + x[_TD] + t_f - (p.b_m + p.b_d) * x[_OMEGA]) / (p.j_m + p.j_d + p.j_n)
    dx[_TM] = (mu1 - x[_TM]) / p.tau_m_s  # G_M
    dx[_TD] = (mu2 - x[_TD]) / p.tau_d_s  # G_D
    if enabled:
        e = omega_ref - x[_OMEGA]
        dx[_XI] = e if s_pi == 0 else e + (mu_c2 - u_pi) / (p.ki * p.t_aw_s)  # back-calculation
    if decoupling == "full":  # the lead-lag runs only while it is used
        dx[_XP] = (mu_c2 - bd * x[_XP]) / jdn  # J_DN dx/dt = mu_c2 - B_D x
    return dx


class ReferenceSimulator(Simulator):
    """Same interface as :class:`Simulator`; ``advance`` steps sample by sample in Python."""

    def __init__(
        self,
        params: SimParams | None = None,
        seed: int | None = 0,
        noise: bool = True,
        dt_s: float = 1e-3,
    ) -> None:
        super().__init__(params, seed, noise, dt_s)
        _refuse_unmodelled(self.params, self.dt_s)
        self._zoh: dict[tuple[str, bool, int, int, int], tuple[Array, Array]] = {}
        self._rng = np.random.default_rng(seed)
        self._n_m = round(self.params.delay_m_s / self.dt_s)
        self._n_d = round(self.params.delay_d_s / self.dt_s)
        self._reg_m = [0.0] * self._n_m  # newest first
        self._reg_d = [0.0] * self._n_d

    def settle(
        self, speed_rpm: float, drive_torque_nm: float, decoupling: str | None = None
    ) -> None:
        super().settle(speed_rpm, drive_torque_nm, decoupling)
        self._reg_m = [float(self._z[_TM])] * self._n_m
        self._reg_d = [float(self._z[_TD])] * self._n_d

    def _matrices(self, mode: tuple[str, bool, int, int, int]) -> tuple[Array, Array]:
        """Exact ZOH of the affine mode, from the equations evaluated on unit vectors."""
        if mode not in self._zoh:
            dm, dd = self._n_m > 0, self._n_d > 0
            nu = 5 + dm + dd

            def f(x: Array, u: Array) -> Array:
                lag_m = u[5] if dm else None
                lag_d = u[5 + dm] if dd else None
                return derivatives(self.params, mode, x, u[:5], lag_m, lag_d)

            f0 = f(np.zeros(5), np.zeros(nu))
            m = np.zeros((5 + nu, 5 + nu))
            for j in range(5):
                m[:5, j] = f(np.eye(5)[j], np.zeros(nu)) - f0
            for j in range(nu):
                m[:5, 5 + j] = f(np.zeros(5), np.eye(nu)[j]) - f0
            e = expm(m * self.dt_s)
            self._zoh[mode] = (e[:5, :5].copy(), e[:5, 5:].copy())
        return self._zoh[mode]

    def advance(self, duration_s: float) -> SimBlock:
        p, dt = self.params, self.dt_s
        n = round(duration_s / dt)
        names = (
            "speed_rpm",
            "torque_nm",
            "drive_torque_cmd_nm",
            "speed_cmd_rpm",
            "dc_voltage_v",
            "dc_current_a",
            "winding_temp_c",
            "housing_temp_c",
            "drive_torque_nm",
            "dyno_torque_nm",
            "p_elec_w",
            "p_mech_w",
            "p_cu_w",
            "p_fe_w",
        )
        truth = {k: np.empty(n) for k in names}
        x = self._z[:5].copy()
        a_th = np.array(
            [
                [-1 / (p.c_w * p.r_wh), 1 / (p.c_w * p.r_wh)],
                [1 / (p.c_h * p.r_wh), -1 / (p.c_h * p.r_wh) - 1 / (p.c_h * p.r_ha)],
            ]
        )
        b_th = np.diag([1 / p.c_w, 1 / p.c_h])
        e_th = expm(np.block([[a_th * dt, b_th * dt], [np.zeros((2, 4))]]))
        phi_th, gam_th = e_th[:2, :2], e_th[:2, 2:]
        temps = np.array([self._tw, self._th])
        for k in range(n):
            # ramped commands over this interval
            self._torque_now = _step_towards(
                self._torque_now, self._torque_target, self._torque_ramp * dt
            )
            self._speed_now = _step_towards(
                self._speed_now, self._speed_target, self._speed_ramp * dt
            )
            w = np.array([self._torque_now, self._speed_now, self._t_f, 1.0, self._dyno_ff])
            if self._enabled:
                _, _, mu1, mu2, lim = commands(p, self._decoupling, x, w[0], w[1], w[4])
                mode = (self._decoupling, True, *lim)
            else:
                mu1 = mu2 = 0.0
                mode = (self._decoupling, False, 0, 0, 0)
            phi, gam = self._matrices(mode)
            u = list(w)
            if self._n_m:  # shift registers: the lag gets the oldest, the newest is this sample
                u.append(self._reg_m[-1])
                self._reg_m = [mu1, *self._reg_m[:-1]]
            if self._n_d:
                u.append(self._reg_d[-1])
                self._reg_d = [mu2, *self._reg_d[:-1]]
            x = phi @ x + gam @ np.array(u)
            omega, t_m = x[_OMEGA], x[_TM]
            domega = (x[_TM] + x[_TD] + w[2] - (p.b_m + p.b_d) * omega) / (p.j_m + p.j_d + p.j_n)
            t_sh = t_m - p.j_m * domega - p.b_m * omega  # eq. (1): the transducer's T''
            p_cu = p.k_cu * (1 + p.alpha_cu * (temps[0] - 20.0)) * t_m**2
            p_fe = p.k_h * abs(omega) + p.k_e * omega**2
            p_elec = t_m * omega + p_cu + p_fe + p.p_0_w
            temps = phi_th @ temps + gam_th @ np.array([p_cu, p_fe + p.p_0_w + p.t_amb_c / p.r_ha])
            row = (
                omega / RPM_TO_RAD_S,
                t_sh,
                w[0],
                w[1] / RPM_TO_RAD_S,
                p.v_dc_v,
                p_elec / p.v_dc_v,
                temps[0],
                temps[1],
                t_m,
                x[_TD],
                p_elec,
                t_sh * omega,
                p.k_cu * (1 + p.alpha_cu * (temps[0] - 20.0)) * t_m**2,
                p_fe,
            )
            for name, value in zip(names, row, strict=True):
                truth[name][k] = value
        self._z[:5] = x
        self._tw, self._th = float(temps[0]), float(temps[1])
        channels = {k: truth[k].copy() for k in names[:10]}
        if self.noise:
            spec = _noise_spec(p)
            for k in range(n):  # one draw per sample, as a per-sample loop would do it
                draws = self._rng.standard_normal(len(spec))
                for (name, (sigma, q)), d in zip(spec.items(), draws, strict=True):
                    v = channels[name][k] + sigma * d
                    channels[name][k] = round(v / q) * q if q > 0 else v
        t_s = (self._k + np.arange(1, n + 1, dtype=np.float64)) * dt
        self._k += n
        return SimBlock(t_s=t_s, channels=channels, truth=truth)


def _refuse_unmodelled(p: SimParams, dt_s: float) -> None:
    """The reference models the paper's loop (delays of whole samples); refuse the rest (issue
    11's realism is checked against closed forms and its own independent loops in the tests)."""
    from sim.params import ParamError

    for name, off in (
        ("loop_sample_s", 0.0),
        ("speed_meas_tau_s", 0.0),
        ("encoder_counts_per_rev", 0.0),
        ("speed_meas_noise_rpm", 0.0),
        ("shaft_stiffness_nm_per_rad", None),
        ("t_aw_after_decoupler_s", None),
    ):
        if getattr(p, name) != off:
            raise ParamError(name, getattr(p, name), f"{off} in the per-sample reference")
    for name in ("delay_m_s", "delay_d_s"):
        ratio = getattr(p, name) / dt_s
        if abs(ratio - round(ratio)) > 1e-9:
            raise ParamError(name, getattr(p, name), f"a whole number of dt_s = {dt_s}")


def _step_towards(cur: float, target: float, step: float) -> float:
    if not math.isfinite(step) or abs(target - cur) <= step * (1.0 + 1e-9):
        return target
    return cur + math.copysign(step, target - cur)


def _noise_spec(p: SimParams) -> dict[str, tuple[float, float]]:
    from sim.noise import channel_noise

    return channel_noise(p)
