"""The closed loop as a piecewise-affine state-space system and its exact ZOH discretisation.

States (continuous), named after the physics::

    omega  shaft speed, rad/s                     eqs. (1)-(2), rigid shaft
    t_m    drive motor torque T_M (G_M output)    first-order lag tau_m
    t_d    dynamometer torque T_D (G_D output)    first-order lag tau_d
    xi_pi  PI integrator state, rad               G_DR
    x_p21  state of the lead-lag P21, eq. (12)    x_p21 = mu_c2 / (J_DN s + B_D)

Inputs (held constant over each sample interval): ``w = [mu_c1, omega_ref, t_f, 1, mu_ff]``;
``mu_ff`` is a torque feed-forward the dynamometer drive is sent from outside (over CAN: the
host's ``P12 mu_c1``, which need not equal this ``mu_c1`` when the host runs P21 itself).

Signals (rows over ``[x | w]``)::

    e     = omega_ref - omega
    u_pi  = kp*e + ki*xi_pi                              PI before its limit
    mu_c2 = u_pi  or  +-L (PI saturated)                 regulator output
    mu1   = mu_c1 + P21*mu_c2   (full)  or  mu_c1        eq. (9), drive torque command
    mu2   = P12*mu_c1 + mu_c2   (p12, full) or mu_c2     eq. (9), P12 = -1 (eq. 11)
            (+ mu_ff, an external feed-forward, in every mode)
    P21*mu_c2 = (J_M/J_DN)*mu_c2 + (B_M - B_D*J_M/J_DN)*x_p21   eq. (12), decoupler's estimates

Dynamics::

    J domega/dt   = T_M + T_D + T_F - (B_M + B_D) omega  (J = J_M + J_D + J_N)
    tau_m dt_m/dt = sat(mu1, t_max) - t_m
    tau_d dt_d/dt = sat(mu2, t_max_d) - t_d
    dxi/dt        = e                                    (PI linear)
                  = e + (mu_c2 - u_pi)/(ki*t_aw)         (PI saturated: back-calculation)
    J_DN dx_p21/dt = mu_c2 - B_D x_p21                   (full only; held in none/p12)
    T_sh = T_M - J_M domega/dt - B_M omega               eq. (1)/(4), the transducer's T''

A *mode* fixes which limits are active: (decoupling, enabled, s_pi, s_m, s_d) with s = -1, 0, +1.
Within a mode the system is affine, so its ZOH discretisation over dt is exact. With transport
delays (``delay_m_s``, ``delay_d_s``) the lag inputs become shift registers of samples of mu1, mu2.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from sim.params import SimParams

Array = NDArray[np.float64]

# state indices
OMEGA, T_M, T_D, XI_PI, X_P21 = range(5)
N_X = 5
# input indices
MU_C1, OMEGA_REF, T_F, ONE, MU_FF = range(5)
N_W = 5
DECOUPLING_MODES = ("none", "p12", "full")
Mode = tuple[str, bool, int, int, int]


def delay_samples(p: SimParams, dt_s: float) -> tuple[int, int]:
    """Transport delays of G_M and G_D as whole samples."""
    return round(p.delay_m_s / dt_s), round(p.delay_d_s / dt_s)


@dataclass(frozen=True)
class Signals:
    """Rows over [x | w] of the signals the limits act on, for one (decoupling, s_pi)."""

    u_pi: Array
    mu_c2: Array
    mu1: Array  # before the drive torque limit
    mu2: Array  # before the dynamometer torque limit


def signal_rows(p: SimParams, decoupling: str, s_pi: int) -> Signals:
    n = N_X + N_W
    e = np.zeros(n)
    e[OMEGA] = -1.0
    e[N_X + OMEGA_REF] = 1.0
    u_pi = p.kp * e
    u_pi[XI_PI] += p.ki
    if s_pi == 0:
        mu_c2 = u_pi.copy()
    else:
        mu_c2 = np.zeros(n)
        mu_c2[N_X + ONE] = s_pi * p.pi_limit_nm
    mu_c1 = np.zeros(n)
    mu_c1[N_X + MU_C1] = 1.0
    mu1 = mu_c1.copy()
    if decoupling == "full":  # eq. (12): P21 = (J_M s + B_M)/(J_DN s + B_D), lead-lag as a state
        jm, bm, jdn, bd = p.decoupler_estimates()
        mu1 = mu1 + (jm / jdn) * mu_c2
        mu1[X_P21] += bm - bd * jm / jdn
    mu2 = mu_c2 - mu_c1 if decoupling in ("p12", "full") else mu_c2.copy()  # eq. (11): P12 = -1
    mu2[N_X + MU_FF] += 1.0  # the dynamometer's external torque feed-forward
    return Signals(u_pi=u_pi, mu_c2=mu_c2, mu1=mu1, mu2=mu2)


def _limited(row: Array, s: int, limit: float) -> Array:
    if s == 0:
        return row
    out = np.zeros_like(row)
    out[N_X + ONE] = s * limit
    return out


def continuous(p: SimParams, mode: Mode, n_m: int, n_d: int) -> tuple[Array, Array, Array, Array]:
    """Continuous-time ``x' = A x + B w + B_a a`` and the rows of the lag inputs.

    Returns (A, B, R_m, R_d): R_m, R_d are rows over [x | w] of the limited mu1 and mu2. Without
    delay they are closed into A, B (B_a unused); with delay a lag's input ``a`` is an external
    register value and A, B get an extra column each (returned as B with 4 + k columns).
    """
    decoupling, enabled, s_pi, s_m, s_d = mode
    a = np.zeros((N_X, N_X))
    b = np.zeros((N_X, N_W + (n_m > 0) + (n_d > 0)))
    if enabled:
        sig = signal_rows(p, decoupling, s_pi)
        r_m = _limited(sig.mu1, s_m, p.t_max_nm)
        r_d = _limited(sig.mu2, s_d, p.t_max_d_nm)
        mu_c2 = sig.mu_c2
    else:  # both drives produce zero torque, PI held (xi_pi frozen, reset by the simulator)
        r_m = np.zeros(N_X + N_W)
        r_d = np.zeros(N_X + N_W)
        mu_c2 = np.zeros(N_X + N_W)
    j = p.j_total
    # eqs. (1)+(2): J domega/dt = T_M + T_D + T_F - (B_M + B_D) omega
    a[OMEGA, OMEGA] = -p.b_total / j
    a[OMEGA, T_M] = 1.0 / j
    a[OMEGA, T_D] = 1.0 / j
    b[OMEGA, T_F] = 1.0 / j
    # G_M, G_D: first-order lags of the limited commands
    col = N_W
    for idx, tau, row, n_del in ((T_M, p.tau_m_s, r_m, n_m), (T_D, p.tau_d_s, r_d, n_d)):
        a[idx, idx] -= 1.0 / tau
        if n_del > 0:
            b[idx, col] = 1.0 / tau
            col += 1
        else:
            a[idx] += row[:N_X] / tau
            b[idx, :N_W] += row[N_X:] / tau
    # G_DR: PI integrator, back-calculation anti-windup when saturated
    if enabled:
        sig_lin = signal_rows(p, decoupling, 0)
        dxi = np.zeros(N_X + N_W)
        dxi[OMEGA] = -1.0
        dxi[N_X + OMEGA_REF] = 1.0
        if s_pi != 0:
            dxi = dxi + (mu_c2 - sig_lin.u_pi) / (p.ki * p.t_aw_s)
        a[XI_PI] = dxi[:N_X]
        b[XI_PI, :N_W] = dxi[N_X:]
    # P21's lead-lag state: J_DN dx/dt = mu_c2 - B_D x (decoupler's estimates), integrated only
    # while full decoupling uses it (held otherwise; the simulator restarts it bumplessly)
    if decoupling == "full":
        _, _, jdn, bd = p.decoupler_estimates()
        a[X_P21] += mu_c2[:N_X] / jdn
        a[X_P21, X_P21] -= bd / jdn
        b[X_P21, :N_W] += mu_c2[N_X:] / jdn
    return a, b, r_m, r_d


@dataclass(frozen=True)
class Discrete:
    """``z+ = F z + G w`` over one sample, z = [x, reg_m (n_m), reg_d (n_d)] (newest first)."""

    f: Array
    g: Array


@lru_cache(maxsize=512)
def discrete(p: SimParams, mode: Mode, dt_s: float) -> Discrete:
    """Exact ZOH of the affine mode over dt_s, with delay registers appended."""
    n_m, n_d = delay_samples(p, dt_s)
    a, b, r_m, r_d = continuous(p, mode, n_m, n_d)
    nb = b.shape[1]
    m = np.zeros((N_X + nb, N_X + nb))
    m[:N_X, :N_X] = a
    m[:N_X, N_X:] = b
    e = expm(m * dt_s)
    phi, gam = e[:N_X, :N_X], e[:N_X, N_X:]
    nz = N_X + n_m + n_d
    f = np.zeros((nz, nz))
    g = np.zeros((nz, N_W))
    f[:N_X, :N_X] = phi
    g[:N_X] = gam[:, :N_W]
    col = N_W
    off = N_X
    for n_del, row in ((n_m, r_m), (n_d, r_d)):
        if n_del == 0:
            continue
        f[:N_X, off + n_del - 1] = gam[:, col]  # the oldest register entry drives the lag
        f[off, :N_X] = row[:N_X]  # newest entry: the limited command at this sample
        g[off] = row[N_X:]
        for i in range(1, n_del):
            f[off + i, off + i - 1] = 1.0
        col += 1
        off += n_del
    return Discrete(f=f, g=g)


def output_rows(p: SimParams) -> dict[str, Array]:
    """Rows over [x | w] of the mechanical outputs (w = the input held over the last interval)."""
    n = N_X + N_W
    j = p.j_total
    domega = np.zeros(n)
    domega[OMEGA] = -p.b_total / j
    domega[T_M] = 1.0 / j
    domega[T_D] = 1.0 / j
    domega[N_X + T_F] = 1.0 / j
    t_sh = -p.j_m * domega
    t_sh[T_M] += 1.0
    t_sh[OMEGA] -= p.b_m
    return {"domega": domega, "t_sh": t_sh}


def _outside(v: Array | float, s: int, limit: float) -> NDArray[np.bool_]:
    """Where v leaves limit state s's region (0: |v| <= limit, 1: v > limit, -1: v < -limit)."""
    if s == 0:
        return np.asarray(np.abs(v) > limit)
    return np.asarray(v <= limit if s > 0 else v >= -limit)


def first_mode_change(p: SimParams, mode: Mode, x: Array, w: Array) -> int:
    """First sample of (x, w) whose active limits differ from ``mode``'s; -1 if none does.

    The signals are computed with ``mode``'s own formulas: up to the first change they are the
    true ones, which is all that is needed (same decisions as :func:`limit_mode`, per sample).
    """
    decoupling, _, s_pi, s_m, s_d = mode
    lim = p.pi_limit_nm
    u_pi = p.kp * (w[OMEGA_REF] - x[OMEGA])
    u_pi += p.ki * x[XI_PI]
    bad = _outside(u_pi, s_pi, lim)
    mu_c2: Array | float = u_pi if s_pi == 0 else s_pi * lim
    mu1: Array | float = w[MU_C1]
    if decoupling == "full":
        jm, bm, jdn, bd = p.decoupler_estimates()
        mu1 = mu1 + (jm / jdn) * mu_c2 + (bm - bd * jm / jdn) * x[X_P21]
    mu2 = (mu_c2 - w[MU_C1] if decoupling in ("p12", "full") else mu_c2) + w[MU_FF]
    bad = bad | _outside(mu1, s_m, p.t_max_nm) | _outside(mu2, s_d, p.t_max_d_nm)
    i = int(np.argmax(bad))
    return i if bad[i] else -1


def limit_mode(p: SimParams, decoupling: str, z: Array, w: Array) -> tuple[int, int, int]:
    """Active limits (s_pi, s_m, s_d) at one sample, in plain floats (called once per span)."""
    lim = p.pi_limit_nm
    u_pi = p.kp * (float(w[OMEGA_REF]) - float(z[OMEGA])) + p.ki * float(z[XI_PI])
    s_pi = 1 if u_pi > lim else -1 if u_pi < -lim else 0
    mu_c2 = u_pi if s_pi == 0 else s_pi * lim
    mu_c1 = float(w[MU_C1])
    mu1 = mu_c1
    if decoupling == "full":
        jm, bm, jdn, bd = p.decoupler_estimates()
        mu1 += (jm / jdn) * mu_c2 + (bm - bd * jm / jdn) * float(z[X_P21])
    mu2 = (mu_c2 - mu_c1 if decoupling in ("p12", "full") else mu_c2) + float(w[MU_FF])
    s_m = 1 if mu1 > p.t_max_nm else -1 if mu1 < -p.t_max_nm else 0
    s_d = 1 if mu2 > p.t_max_d_nm else -1 if mu2 < -p.t_max_d_nm else 0
    return s_pi, s_m, s_d
