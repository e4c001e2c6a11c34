"""The closed loop as a piecewise-affine state-space system and its exact ZOH discretisation.

States, named after the physics (the first five always, the others when their effect is on)::

    omega    dynamometer-side speed, rad/s        eqs. (1)-(2); the one shaft speed when rigid
    t_m      drive motor torque T_M (G_M output)  first-order lag tau_m
    t_d      dynamometer torque T_D (G_D output)  first-order lag tau_d
    xi_pi    PI integrator state, rad             G_DR
    x_p21    state of the lead-lag P21, eq. (12)  x_p21 = mu_c2 / (J_DN s + B_D)
    omega_m  drive-side speed, rad/s              compliant shaft only
    theta_s  shaft twist theta_M - theta_D, rad   compliant shaft only
    omega_f  the loop's filtered speed, rad/s     speed_meas_tau_s > 0
    theta_d  dynamometer-side angle, rad          encoder_counts_per_rev > 0 (counts)

Inputs (held constant over each sample interval):
``w = [mu_c1, omega_ref, t_f, 1, mu_ff, meas]``; ``mu_ff`` is a torque feed-forward the
dynamometer drive is sent from outside (over CAN: the host's ``P12 mu_c1``), ``meas`` the error
of the loop's speed measurement (noise, encoder quantisation; rad/s).

Signals (rows over ``v = [z | w]``)::

    y     = omega + meas          measured speed (through the filter omega_f if there is one)
    e     = omega_ref - y
    u_pi  = kp*e + ki*xi_pi                              PI before its limit
    mu_c2 = u_pi  or  +-L (PI saturated)                 regulator output
    mu1   = mu_c1 + P21*mu_c2   (full)  or  mu_c1        eq. (9), drive torque command
    mu2   = P12*mu_c1 + mu_c2   (p12, full) or mu_c2     eq. (9), P12 = -1 (eq. 11)
            (+ mu_ff, an external feed-forward, in every mode)
    P21*mu_c2 = (J_M/J_DN)*mu_c2 + (B_M - B_D*J_M/J_DN)*x_p21   eq. (12), decoupler's estimates

Dynamics, rigid shaft (``shaft_stiffness_nm_per_rad`` null, eqs. 1 + 2 added, T' = -T'')::

    J domega/dt   = T_M + T_D + T_F - (B_M + B_D) omega  (J = J_M + J_D + J_N)
    T_sh = T_M - J_M domega/dt - B_M omega               eq. (1)/(4), the transducer's T''

compliant shaft (two masses: J_M, and J_DN = J_D + J_N as the paper lumps the transducer and
couplings into the dynamometer, eq. 2; the spring is the couplings + transducer)::

    T_sh = k theta_s + d (omega_m - omega)               the transducer's T''
    J_M  domega_m/dt = T_M - B_M omega_m - T_sh          eq. (1), T' = -T''
    J_DN domega/dt   = T_D + T_F - B_D omega + T_sh      eq. (2)
    dtheta_s/dt      = omega_m - omega

loops::

    tau_m dt_m/dt = sat(mu1, t_max) - t_m                (delayed by delay_m_s if set)
    tau_d dt_d/dt = sat(mu2, t_max_d) - t_d              (delayed by delay_d_s if set)
    dxi/dt        = e                                    (PI linear)
                  + (mu_c2 - u_pi)/(ki*t_aw)             (PI saturated: back-calculation)
                  + (mu_c2,act - mu_c2)/(ki*t_aw_dec)    (dyno saturated after the decoupler,
                                                          t_aw_after_decoupler_s set)
    J_DN dx_p21/dt = mu_c2 - B_D x_p21                   (full only; held in none/p12)
    tau_f domega_f/dt = omega + meas - omega_f           (continuous loop with a filter)

A *mode* fixes which limits are active: (decoupling, enabled, s_pi, s_m, s_d) with s = -1, 0, +1.
Within a mode the system is affine, so its ZOH discretisation over a sample is exact.

Two kinds of loop. ``loop_sample_s = 0``: the PI, P21 and the filter run in continuous time
(the paper's Simulink model). ``loop_sample_s > 0`` (the simulator then steps at that period): at
each instant the controller reads the measured speed (the digital filter
``y = a y_prev + (1 - a) raw``, ``a = exp(-h/tau_f)``), computes its commands and holds them
over the sample; ``xi`` integrates the held error exactly (forward rectangle), P21 and the plant
run in continuous time on the held values: exact per sample. Transport delays are registers of
held commands; a delay that is not a whole number of samples switches the lag's input from the
older to the newer held command inside the sample, which the discretisation does exactly.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from sim.params import SimParams

Array = NDArray[np.float64]

# state indices (the first five always exist; Layout holds the optional ones)
OMEGA, T_M, T_D, XI_PI, X_P21 = range(5)
N_X = 5
# input indices
MU_C1, OMEGA_REF, T_F, ONE, MU_FF, MEAS = range(6)
N_W = 6
DECOUPLING_MODES = ("none", "p12", "full")
Mode = tuple[str, bool, int, int, int]
_FRAC_EPS = 1e-9


@dataclass(frozen=True)
class Layout:
    """Where the states sit in ``z = [x | reg_m | reg_d]`` for one parameter set and step."""

    h_s: float  # the step of the discretisation (the loop sample when sampled)
    sampled: bool  # the controller runs at h_s (loop_sample_s > 0)
    n_x: int  # states of the plant and the loop (no registers)
    omega_m: int  # drive-side speed (OMEGA on a rigid shaft)
    theta_s: int  # shaft twist, -1 on a rigid shaft
    omega_f: int  # the loop's speed filter, -1 without
    theta_d: int  # dynamometer-side angle for the encoder, -1 without
    n_m: int  # whole samples of the drive's delay
    f_m: float  # fraction of a sample beyond them (0: a whole number)
    n_d: int
    f_d: float
    reg_m: int  # registers of the drive's delay: n_m, or n_m + 1 with a fraction
    reg_d: int
    filter_a: float  # exp(-h/tau_f) of the sampled filter (0 without)

    @property
    def n_z(self) -> int:
        return self.n_x + self.reg_m + self.reg_d

    @property
    def off_m(self) -> int:
        return self.n_x

    @property
    def off_d(self) -> int:
        return self.n_x + self.reg_m


def _split_delay(delay_s: float, h_s: float) -> tuple[int, float]:
    ratio = delay_s / h_s
    n = math.floor(ratio + _FRAC_EPS)
    f = ratio - n
    return n, (0.0 if f < _FRAC_EPS else f)


@lru_cache(maxsize=64)
def layout(p: SimParams, h_s: float) -> Layout:
    """The state layout at step ``h_s`` (the loop sample when the loop is sampled)."""
    n = N_X
    omega_m = theta_s = omega_f = theta_d = -1
    if p.shaft_stiffness_nm_per_rad is not None:
        omega_m, theta_s, n = n, n + 1, n + 2
    else:
        omega_m = OMEGA
    if p.speed_meas_tau_s > 0:
        omega_f, n = n, n + 1
    if p.encoder_counts_per_rev > 0:
        theta_d, n = n, n + 1
    n_m, f_m = _split_delay(p.delay_m_s, h_s)
    n_d, f_d = _split_delay(p.delay_d_s, h_s)
    sampled = p.loop_sample_s > 0
    a = math.exp(-h_s / p.speed_meas_tau_s) if sampled and p.speed_meas_tau_s > 0 else 0.0
    return Layout(
        h_s=h_s,
        sampled=sampled,
        n_x=n,
        omega_m=omega_m,
        theta_s=theta_s,
        omega_f=omega_f,
        theta_d=theta_d,
        n_m=n_m,
        f_m=f_m,
        n_d=n_d,
        f_d=f_d,
        reg_m=n_m + (f_m > 0),
        reg_d=n_d + (f_d > 0),
        filter_a=a,
    )


def delay_samples(p: SimParams, dt_s: float) -> tuple[int, int]:
    """Registers of the delays of G_M and G_D at step dt_s (whole samples, +1 for a fraction)."""
    lay = layout(p, dt_s)
    return lay.reg_m, lay.reg_d


@dataclass(frozen=True)
class Signals:
    """Rows over v = [z | w] of the loop's signals, for one (decoupling, s_pi)."""

    y: Array  # measured speed the PI sees
    u_pi: Array
    mu_c2: Array
    mu1: Array  # before the drive torque limit
    mu2: Array  # before the dynamometer torque limit
    ff2: Array  # mu2 - mu_c2: the feed-forward part of the dyno's command (P12, mu_ff)


def signal_rows(p: SimParams, lay: Layout, decoupling: str, s_pi: int) -> Signals:
    nz = lay.n_z
    n = nz + N_W
    y = np.zeros(n)
    if lay.omega_f >= 0 and not lay.sampled:  # the continuous filter's output
        y[lay.omega_f] = 1.0
    else:
        a = lay.filter_a  # sampled: y = a y_prev + (1 - a) (omega + meas); a = 0 without filter
        y[OMEGA] = 1.0 - a
        y[nz + MEAS] = 1.0 - a
        if lay.omega_f >= 0:
            y[lay.omega_f] = a
    e = -y
    e[nz + OMEGA_REF] += 1.0
    u_pi = p.kp * e
    u_pi[XI_PI] += p.ki
    if s_pi == 0:
        mu_c2 = u_pi.copy()
    else:
        mu_c2 = np.zeros(n)
        mu_c2[nz + ONE] = s_pi * p.pi_limit_nm
    mu1 = np.zeros(n)
    mu1[nz + MU_C1] = 1.0
    if decoupling == "full":  # eq. (12): P21 = (J_M s + B_M)/(J_DN s + B_D), lead-lag as a state
        jm, bm, jdn, bd = p.decoupler_estimates()
        mu1 = mu1 + (jm / jdn) * mu_c2
        mu1[X_P21] += bm - bd * jm / jdn
    ff2 = np.zeros(n)
    if decoupling in ("p12", "full"):  # eq. (11): P12 = -1
        ff2[nz + MU_C1] = -1.0
    ff2[nz + MU_FF] = 1.0  # the dynamometer's external torque feed-forward
    return Signals(y=y, u_pi=u_pi, mu_c2=mu_c2, mu1=mu1, mu2=mu_c2 + ff2, ff2=ff2)


def _limited(row: Array, s: int, limit: float, one: int) -> Array:
    if s == 0:
        return row
    out = np.zeros_like(row)
    out[one] = s * limit
    return out


@dataclass(frozen=True)
class _Loop:
    """One mode's rows over v of what drives the states: limited commands, PI rate, P21 input."""

    r_m: Array  # limited mu1, the drive lag's command
    r_d: Array  # limited mu2
    dxi: Array  # dxi/dt
    mu_c2: Array  # P21's input
    y: Array


def loop_rows(p: SimParams, lay: Layout, mode: Mode) -> _Loop:
    decoupling, enabled, s_pi, s_m, s_d = mode
    n = lay.n_z + N_W
    one = lay.n_z + ONE
    sig = signal_rows(p, lay, decoupling, s_pi)
    if not enabled:  # both drives produce zero torque, PI held (xi_pi frozen, reset by the sim)
        zero = np.zeros(n)
        return _Loop(r_m=zero, r_d=zero, dxi=zero, mu_c2=zero, y=sig.y)
    r_m = _limited(sig.mu1, s_m, p.t_max_nm, one)
    r_d = _limited(sig.mu2, s_d, p.t_max_d_nm, one)
    e = -sig.y
    e[lay.n_z + OMEGA_REF] += 1.0
    dxi = e
    if s_pi != 0:  # back-calculation on the PI's own limit
        dxi = dxi + (sig.mu_c2 - sig.u_pi) / (p.ki * p.t_aw_s)
    if s_d != 0 and p.t_aw_after_decoupler_s is not None:
        # the regulator output the dynamometer really applies: its limited command minus the
        # feed-forward part (P12's -mu_c1, mu_ff); back-calculation towards it
        mu_c2_act = r_d - sig.ff2
        dxi = dxi + (mu_c2_act - sig.mu_c2) / (p.ki * p.t_aw_after_decoupler_s)
    return _Loop(r_m=r_m, r_d=r_d, dxi=dxi, mu_c2=sig.mu_c2, y=sig.y)


def plant_matrices(p: SimParams, lay: Layout) -> tuple[Array, Array]:
    """Continuous mechanics ``x' = A x + B w`` without the loops (the lag rows hold -1/tau)."""
    n = lay.n_x
    a = np.zeros((n, n))
    b = np.zeros((n, N_W))
    k = p.shaft_stiffness_nm_per_rad
    if k is None:
        j = p.j_total
        # eqs. (1)+(2): J domega/dt = T_M + T_D + T_F - (B_M + B_D) omega
        a[OMEGA, OMEGA] = -p.b_total / j
        a[OMEGA, T_M] = 1.0 / j
        a[OMEGA, T_D] = 1.0 / j
        b[OMEGA, T_F] = 1.0 / j
    else:
        d, om, th = p.shaft_damping_nm_s_per_rad, lay.omega_m, lay.theta_s
        jm, jdn = p.j_m, p.j_dn
        # eq. (2): J_DN domega/dt = T_D + T_F - B_D omega + T_sh, T_sh = k theta_s + d (om - o)
        a[OMEGA, OMEGA] = (-p.b_d - d) / jdn
        a[OMEGA, om] = d / jdn
        a[OMEGA, th] = k / jdn
        a[OMEGA, T_D] = 1.0 / jdn
        b[OMEGA, T_F] = 1.0 / jdn
        # eq. (1): J_M domega_m/dt = T_M - B_M omega_m - T_sh
        a[om, om] = (-p.b_m - d) / jm
        a[om, OMEGA] = d / jm
        a[om, th] = -k / jm
        a[om, T_M] = 1.0 / jm
        a[th, om] = 1.0
        a[th, OMEGA] = -1.0
    if lay.theta_d >= 0:
        a[lay.theta_d, OMEGA] = 1.0
    a[T_M, T_M] = -1.0 / p.tau_m_s
    a[T_D, T_D] = -1.0 / p.tau_d_s
    return a, b


@dataclass(frozen=True)
class Discrete:
    """``z+ = F z + G w`` over one sample, z = [x, reg_m, reg_d] (registers newest first)."""

    f: Array
    g: Array


def _lag_sources(
    lay: Layout, n_del: int, frac: float, off: int, row: Array, closed: bool
) -> list[tuple[float, Array]] | None:
    """The lag's input over the sample as (start fraction, row over v) pieces; None: closed."""
    nv = lay.n_z + N_W
    if n_del == 0 and frac == 0.0:
        return None if closed else [(0.0, row)]

    def reg(i: int) -> Array:
        r = np.zeros(nv)
        r[off + i] = 1.0
        return r

    newer = row if n_del == 0 else reg(n_del - 1)
    if frac == 0.0:
        return [(0.0, newer)]
    # command c(t - D), D = (n + f) h: c_{k-n-1} on [0, f h), c_{k-n} on [f h, h)
    return [(0.0, reg(n_del)), (frac, newer)]


@lru_cache(maxsize=512)
def discrete(p: SimParams, mode: Mode, dt_s: float) -> Discrete:
    """Exact ZOH of the affine mode over one step dt_s, delay registers appended."""
    lay = layout(p, dt_s)
    nx, nz = lay.n_x, lay.n_z
    nv = nz + N_W
    a, b = plant_matrices(p, lay)
    loop = loop_rows(p, lay, mode)
    decoupling = mode[0]
    # inputs held (piecewise) over the sample: each a column of the continuous system and its
    # sources (start fraction, row over v); the rest closes into A (continuous loop)
    a_full = np.zeros((nx, nv))
    a_full[:, :nx] = a
    a_full[:, nz:] = b
    held: list[tuple[Array, list[tuple[float, Array]]]] = []

    def drive(idx: int, coef: float, row: Array, hold: bool) -> None:
        if hold:
            col = np.zeros(nx)
            col[idx] = coef
            held.append((col, [(0.0, row)]))
        else:
            a_full[idx] += coef * row

    sampled = lay.sampled
    for idx, tau, row, n_del, frac, off in (
        (T_M, p.tau_m_s, loop.r_m, lay.n_m, lay.f_m, lay.off_m),
        (T_D, p.tau_d_s, loop.r_d, lay.n_d, lay.f_d, lay.off_d),
    ):
        src = _lag_sources(lay, n_del, frac, off, row, closed=not sampled)
        if src is None:
            a_full[idx] += row / tau
        else:
            col = np.zeros(nx)
            col[idx] = 1.0 / tau
            held.append((col, src))
    drive(XI_PI, 1.0, loop.dxi, sampled)
    if decoupling == "full":  # J_DN dx/dt = mu_c2 - B_D x (decoupler's estimates), full only
        _, _, jdn, bd = p.decoupler_estimates()
        a_full[X_P21, X_P21] -= bd / jdn
        drive(X_P21, 1.0 / jdn, loop.mu_c2, sampled)
    if lay.omega_f >= 0 and not sampled:  # tau_f domega_f/dt = omega + meas - omega_f
        row = np.zeros(nv)
        row[OMEGA] = 1.0
        row[nz + MEAS] = 1.0
        row[lay.omega_f] = -1.0
        a_full[lay.omega_f] += row / p.speed_meas_tau_s
    # pieces of the sample between the switching instants of the held inputs
    breaks = sorted({0.0, 1.0, *(f for _, src in held for f, _ in src)})
    x_of_v = np.zeros((nx, nv))  # x(t) as a linear function of v = [z_k | w_k]
    x_of_v[:, :nx] = np.eye(nx)
    n_h = len(held)
    nc = nv - nx  # registers and inputs: constant over the sample
    cols = np.column_stack([c for c, _ in held]) if n_h else np.zeros((nx, 0))
    for t0, t1 in itertools.pairwise(breaks):
        s = np.zeros((n_h, nv))  # the held inputs over this piece, rows over v
        for i, (_, src) in enumerate(held):
            s[i] = [r for f, r in src if f <= t0][-1]
        m = np.zeros((nx + nc + n_h, nx + nc + n_h))
        m[:nx, :nx] = a_full[:, :nx]
        m[:nx, nx : nx + nc] = a_full[:, nx:]
        m[:nx, nx + nc :] = cols
        e = expm(m * ((t1 - t0) * dt_s))
        nxt = e[:nx, :nx] @ x_of_v
        nxt[:, nx:] += e[:nx, nx : nx + nc]
        if n_h:
            nxt += e[:nx, nx + nc :] @ s
        x_of_v = nxt
    f = np.zeros((nz, nz))
    g = np.zeros((nz, N_W))
    f[:nx] = x_of_v[:, :nz]
    g[:nx] = x_of_v[:, nz:]
    if lay.omega_f >= 0 and sampled:  # the digital filter's new output is the y it computed
        f[lay.omega_f] = loop.y[:nz]
        g[lay.omega_f] = loop.y[nz:]
    for n_reg, off, row in ((lay.reg_m, lay.off_m, loop.r_m), (lay.reg_d, lay.off_d, loop.r_d)):
        if n_reg == 0:
            continue
        f[off] = row[:nz]  # newest entry: the limited command at this sample
        g[off] = row[nz:]
        for i in range(1, n_reg):
            f[off + i, off + i - 1] = 1.0
    return Discrete(f=f, g=g)


def output_rows(p: SimParams, lay: Layout) -> dict[str, Array]:
    """Rows over [x | w] of the mechanical outputs (w = the input held over the last interval)."""
    nx = lay.n_x
    n = nx + N_W
    k = p.shaft_stiffness_nm_per_rad
    t_sh = np.zeros(n)
    if k is None:
        j = p.j_total
        domega = np.zeros(n)
        domega[OMEGA] = -p.b_total / j
        domega[T_M] = 1.0 / j
        domega[T_D] = 1.0 / j
        domega[nx + T_F] = 1.0 / j
        t_sh = -p.j_m * domega
        t_sh[T_M] += 1.0
        t_sh[OMEGA] -= p.b_m
    else:  # the transducer measures the spring + damper torque between the two masses
        d = p.shaft_damping_nm_s_per_rad
        t_sh[lay.theta_s] = k
        t_sh[lay.omega_m] += d
        t_sh[OMEGA] -= d
    return {"t_sh": t_sh}


def measured(
    lay: Layout, x: Array, w: Array, omega_f: Array | float | None = None
) -> Array | float:
    """The speed the PI sees, y (the row ``signal_rows(...).y``), at one or many samples."""
    if lay.omega_f >= 0:
        f = x[lay.omega_f] if omega_f is None else omega_f
        if not lay.sampled:
            return f
        a = lay.filter_a
        return a * f + (1.0 - a) * (x[OMEGA] + w[MEAS])
    return x[OMEGA] + w[MEAS]


def _outside(v: Array | float, s: int, limit: float) -> NDArray[np.bool_]:
    """Where v leaves limit state s's region (0: |v| <= limit, 1: v > limit, -1: v < -limit)."""
    if s == 0:
        return np.asarray(np.abs(v) > limit)
    return np.asarray(v <= limit if s > 0 else v >= -limit)


def first_mode_change(p: SimParams, lay: Layout, mode: Mode, x: Array, w: Array) -> int:
    """First sample of (x, w) whose active limits differ from ``mode``'s; -1 if none does.

    The signals are computed with ``mode``'s own formulas: up to the first change they are the
    true ones, which is all that is needed (same decisions as :func:`limit_mode`, per sample).
    """
    decoupling, _, s_pi, s_m, s_d = mode
    lim = p.pi_limit_nm
    u_pi = p.kp * (w[OMEGA_REF] - measured(lay, x, w))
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


def limit_mode(
    p: SimParams, lay: Layout, decoupling: str, z: Array, w: Array
) -> tuple[int, int, int]:
    """Active limits (s_pi, s_m, s_d) at one sample, in plain floats (called once per span)."""
    lim = p.pi_limit_nm
    y = float(measured(lay, z, w))
    u_pi = p.kp * (float(w[OMEGA_REF]) - y) + p.ki * float(z[XI_PI])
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
