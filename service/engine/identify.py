"""Least-squares identification of the test bed's mechanics from an excitation's samples.

The two torque balances of the paper, one per side of the torque transducer (its shaft torque
``T_sh`` is the paper's ``T''``, and ``T' = -T''``), with Coulomb friction ``C sign(omega)`` and a
constant ``d`` (the transducer's offset, the torque estimates' offsets) added::

    eq. (1), drive side:   T_M - T_sh = J_M  domega/dt + B_M omega + C_M sign(omega) + d_M
    eq. (2), dyno side:    T_sh + T_D = J_DN domega/dt + B_D omega + C_D sign(omega) + d_D

``T_M`` is the drive's torque estimate, ``T_D`` the dynamometer's (``J_DN = J_D + J_N``). Both
are linear in the parameters; the derivative is not formed from noisy samples but integrated
away. Over a span ``[a, b]``::

    J (omega(b) - omega(a)) + B int omega + C int sign(omega) + d (b - a) = int y

and averaging that over the ``a`` and ``b`` of two adjacent blocks of ``n`` samples gives one
regression row per pair of blocks, in block means of ``omega`` and of the running integrals
(trapezoidal). Each row is divided by the block length, so rows and the residual are in N m.
Speed noise enters only through two block means per row (not through a difference quotient).

Confidence intervals: adjacent rows share a block, and model error (sensor filters, shaft
compliance) is correlated in time, so the ordinary LS covariance would be too narrow. The
covariance is the Newey-West (Bartlett-weighted) heteroskedasticity- and autocorrelation-
consistent estimate, ``(X'X)^-1 S (X'X)^-1`` with ``S = sum_l w_l sum_t x_t e_t e_(t-l) x_(t-l)'``,
and the 95 % interval uses Student's t at the rows' effective degrees of freedom.

Shaft resonance (compliant shaft): after each drive torque step the shaft torque rings at the
two-mass frequency. The free response after the step is fitted (pooled over the steps) with the
second-order recursion ``x_k = a1 x_(k-1) + a2 x_(k-2) + c + e k`` (one ``c, e`` per step: the slow
speed loop's drift); its poles ``z = exp(s dt)`` give ``omega_n = |s|`` and ``zeta = -Re(s)/|s|``,
and with the identified inertias the stiffness and damping of the shaft::

    omega_n^2 = k / J_red,  2 zeta omega_n = c / J_red,  J_red = J_M J_DN / (J_M + J_DN)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
RPM_TO_RAD_S = 2.0 * math.pi / 60.0

#: two-sided 97.5 % quantiles of Student's t (degrees of freedom -> quantile); above: normal
_T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 8: 2.306, 10: 2.228,
         15: 2.131, 20: 2.086, 30: 2.042, 60: 2.000, 120: 1.980}  # fmt: skip


def t975(dof: float) -> float:
    """The two-sided 95 % quantile of Student's t with ``dof`` degrees of freedom (table, the
    next smaller tabulated dof: conservative)."""
    if dof > 120:
        return 1.960
    keys = [k for k in sorted(_T975) if k <= max(dof, 1)]
    return _T975[keys[-1]]


class IdentificationError(ValueError):
    """The samples cannot determine the parameters (too few, or an excitation that does not
    separate them)."""


@dataclass(frozen=True)
class LinearFit:
    """One least-squares fit: estimates, their 95 % intervals and the residual."""

    names: tuple[str, ...]
    estimate: Array
    ci95: Array  # half-widths
    residual_rms: float  # N m
    rows: int
    dof_eff: float

    def value(self, name: str) -> float:
        return float(self.estimate[self.names.index(name)])

    def half_width(self, name: str) -> float:
        return float(self.ci95[self.names.index(name)])


def newey_west_lags(n: int) -> int:
    """The usual bandwidth, ``floor(4 (n / 100)^(2/9))`` (Newey and West, 1994)."""
    return max(1, int(4.0 * (n / 100.0) ** (2.0 / 9.0)))


def hac_fit(x: Array, y: Array, names: Sequence[str], lags: int | None = None) -> LinearFit:
    """OLS of ``y`` on the columns of ``x`` with the Newey-West covariance (module doc)."""
    n, k = x.shape
    if n <= 2 * k:
        raise IdentificationError(f"{n} rows for {k} parameters: the excitation is too short")
    scale = np.sqrt(np.sum(x * x, axis=0))
    if np.any(scale == 0):
        dead = [names[int(i)] for i in np.flatnonzero(scale == 0)]
        raise IdentificationError(f"the excitation does not excite {', '.join(dead)}")
    xs = x / scale
    q, r = np.linalg.qr(xs)
    if np.min(np.abs(np.diag(r))) < 1e-8 * np.max(np.abs(np.diag(r))):
        raise IdentificationError(f"the excitation does not separate {', '.join(names)}")
    beta_s = np.linalg.solve(r, q.T @ y)
    e = y - xs @ beta_s
    lags = newey_west_lags(n) if lags is None else lags
    u = xs * e[:, None]
    s = u.T @ u
    for lag in range(1, min(lags, n - 1) + 1):
        g = u[lag:].T @ u[:-lag]
        s += (1.0 - lag / (lags + 1.0)) * (g + g.T)
    rinv = np.linalg.inv(r)
    bread = rinv @ rinv.T  # (X'X)^-1 of the scaled columns
    cov_s = bread @ s @ bread * n / (n - k)
    # effective rows: the variance inflation of the mean residual by its autocorrelation
    rho = [float(e[lag:] @ e[:-lag] / (e @ e)) for lag in range(1, min(lags, n - 1) + 1)]
    inflation = max(
        1.0, 1.0 + 2.0 * sum((1.0 - i / (lags + 1.0)) * r_ for i, r_ in enumerate(rho, 1))
    )
    dof = max(1.0, n / inflation - k)
    se = np.sqrt(np.maximum(np.diag(cov_s), 0.0)) / scale
    return LinearFit(
        names=tuple(names),
        estimate=beta_s / scale,
        ci95=t975(dof) * se,
        residual_rms=float(np.sqrt(e @ e / (n - k))),
        rows=n,
        dof_eff=dof,
    )


def _block_means(v: Array, n: int) -> Array:
    m = v.shape[0] // n
    return np.asarray(v[: m * n].reshape(m, n).mean(axis=1), dtype=np.float64)


def _running_integral(v: Array, dt_s: float) -> Array:
    """Trapezoidal running integral, 0 at the first sample."""
    out = np.zeros_like(v)
    out[1:] = np.cumsum(0.5 * (v[1:] + v[:-1])) * dt_s
    return out


def side_rows(
    t_s: Array,
    omega: Array,
    y: Array,
    block: int,
    segment: Array | None = None,
    twist_of: Array | None = None,
) -> tuple[Array, Array]:
    """Regression rows of ``y = J omega' + B omega + C sign(omega) + d`` (module doc): columns
    ``[J, B, C, d]``, in N m. ``segment`` labels contiguous stretches (rows never straddle
    two; label -1: left out).

    ``twist_of`` (the shaft torque): the speed is measured on the other side of a compliant
    shaft, ``omega_own = omega + dtheta/dt`` with the twist ``theta = T_sh / k``, so
    ``J omega_own' = J omega' + (J / k) T_sh''``: a fifth column (its coefficient ``J / k``),
    in the integral form the block means of ``T_sh'``."""
    if segment is None:
        segment = np.zeros(t_s.shape[0], dtype=np.int64)
    xs: list[Array] = []
    ys: list[Array] = []
    for seg in np.unique(segment[segment >= 0]):
        idx = np.flatnonzero(segment == seg)
        if idx.size < 3 * block:
            continue
        t, w, yy = t_s[idx], omega[idx], y[idx]
        dt = float(np.median(np.diff(t)))
        cols = [
            _block_means(w, block),
            _block_means(_running_integral(w, dt), block),
            _block_means(_running_integral(np.sign(w), dt), block),
            _block_means(t, block),
        ]
        if twist_of is not None:
            cols.append(_block_means(np.gradient(twist_of[idx], dt), block))
        target = _block_means(_running_integral(yy, dt), block)
        length = block * dt
        xs.append(np.column_stack([np.diff(c) for c in cols]) / length)
        ys.append(np.diff(target) / length)
    if not xs:
        raise IdentificationError("no stretch of the excitation is long enough to fit")
    return np.vstack(xs), np.concatenate(ys)


@dataclass(frozen=True)
class Resonance:
    """The shaft's ringing after the torque steps: natural frequency and damping ratio."""

    omega_n_rad_s: float
    omega_n_ci95: float
    zeta: float
    zeta_ci95: float
    residual_rms: float
    steps: int


def _poles(a1: float, a2: float, dt_s: float) -> tuple[float, float]:
    """(omega_n, zeta) of the recursion's pole pair; NaN without a complex pair."""
    disc = a1 * a1 + 4.0 * a2
    if disc >= 0 or a2 >= 0:
        return math.nan, math.nan
    z = complex(a1 / 2.0, math.sqrt(-disc) / 2.0)
    s = complex(math.log(abs(z)), math.atan2(z.imag, z.real)) / dt_s
    return abs(s), -s.real / abs(s)


def shaft_resonance(
    t_s: Array, torque_nm: Array, step_times_s: Sequence[float], span_s: float, skip_s: float
) -> Resonance | None:
    """The ringing of ``torque_nm`` from ``skip_s`` to ``span_s`` after each step (module doc);
    ``None`` if it does not ring (a rigid shaft: no complex pole pair within the sampling)."""
    dt = float(np.median(np.diff(t_s)))
    rows: list[Array] = []
    ys: list[Array] = []
    n_steps = len(step_times_s)
    for i, t0 in enumerate(step_times_s):
        sel = np.flatnonzero((t_s >= t0 + skip_s) & (t_s < t0 + span_s))
        if sel.size < 10 or np.any(np.diff(sel) != 1):
            continue
        x = torque_nm[sel]
        k = np.arange(sel.size, dtype=np.float64)
        m = sel.size - 2
        block = np.zeros((m, 2 + 2 * n_steps))
        block[:, 0] = x[1:-1]
        block[:, 1] = x[:-2]
        block[:, 2 + 2 * i] = 1.0
        block[:, 3 + 2 * i] = k[2:] / sel.size
        rows.append(block)
        ys.append(x[2:])
    if len(rows) < 2:
        return None
    x_all = np.vstack(rows)
    keep = np.any(x_all != 0, axis=0)
    names = [f"c{j}" for j in range(x_all.shape[1])]
    names[0], names[1] = "a1", "a2"
    try:
        fit = hac_fit(
            x_all[:, keep], np.concatenate(ys), [n for n, kp in zip(names, keep, strict=True) if kp]
        )
    except IdentificationError:
        return None
    a1, a2 = fit.value("a1"), fit.value("a2")
    wn, zeta = _poles(a1, a2, dt)
    if not math.isfinite(wn) or wn * dt > 1.0:
        return None
    # the intervals of omega_n and zeta: the extremes over the corners of the (a1, a2) box
    h1, h2 = fit.half_width("a1"), fit.half_width("a2")
    corners = [_poles(a1 + s1 * h1, a2 + s2 * h2, dt) for s1 in (-1, 1) for s2 in (-1, 1)]
    wns = [c[0] for c in corners if math.isfinite(c[0])]
    zs = [c[1] for c in corners if math.isfinite(c[1])]
    wn_hw = max(abs(w - wn) for w in wns) if len(wns) == 4 else math.inf
    z_hw = max(abs(z - zeta) for z in zs) if len(zs) == 4 else math.inf
    return Resonance(wn, wn_hw, zeta, z_hw, fit.residual_rms, len(rows))


@dataclass(frozen=True)
class Excitation:
    """The samples an identification recorded, and where its torque steps were."""

    t_s: Array
    speed_rpm: Array
    shaft_torque_nm: Array
    drive_torque_nm: Array
    dyno_torque_nm: Array | None
    segment: Array  # contiguous stretch of each sample
    torque_step_times_s: tuple[float, ...]
    drive_torque_source: str
    dyno_torque_source: str | None


def _entry(value: float, half: float) -> tuple[float, list[float]]:
    return value, [value - half, value + half]


def _every_other(ex: Excitation) -> Excitation:
    def half(v: Array) -> Array:
        return v[::2]

    return dataclasses.replace(
        ex,
        t_s=half(ex.t_s),
        speed_rpm=half(ex.speed_rpm),
        shaft_torque_nm=half(ex.shaft_torque_nm),
        drive_torque_nm=half(ex.drive_torque_nm),
        dyno_torque_nm=None if ex.dyno_torque_nm is None else half(ex.dyno_torque_nm),
        segment=ex.segment[::2],
    )


def _fit_sides(ex: Excitation, block: int, lags: int | None) -> dict[str, LinearFit]:
    """Both torque balances: ``m`` (eq. 1, drive side) and, with a dyno torque, ``d`` (eq. 2)."""
    omega = ex.speed_rpm * RPM_TO_RAD_S
    # the speed is the dynamometer side's: the drive side's balance allows for the shaft's twist
    x, y = side_rows(
        ex.t_s,
        omega,
        ex.drive_torque_nm - ex.shaft_torque_nm,
        block,
        ex.segment,
        twist_of=ex.shaft_torque_nm,
    )
    fits = {"m": hac_fit(x, y, ("j", "b", "c", "d", "j_over_k"), lags)}
    if ex.dyno_torque_nm is not None:
        x, y = side_rows(ex.t_s, omega, ex.shaft_torque_nm + ex.dyno_torque_nm, block, ex.segment)
        fits["d"] = hac_fit(x, y, ("j", "b", "c", "d"), lags)
    return fits


def identify(
    ex: Excitation,
    *,
    block: int = 20,
    ringing_span_s: float = 0.08,
    ringing_skip_s: float = 0.006,
    correlation_span_s: float | None = None,
) -> dict[str, Any]:
    """Fit both sides (module doc) and, where the shaft rings, its stiffness and damping: the
    ``identified`` record (values with ``_ci95`` intervals [lo, hi], SI units).

    ``correlation_span_s``: the Newey-West bandwidth in bench time (at least the usual one):
    residuals locked to the excitation (its period) are correlated that far."""
    dt = float(np.median(np.diff(ex.t_s)))
    lags = None
    if correlation_span_s is not None:
        n_rows = ex.t_s.shape[0] // block
        lags = max(newey_west_lags(n_rows), math.ceil(correlation_span_s / (block * dt)))
    out: dict[str, Any] = {
        "method": "least squares on eqs. (1), (2) in integral form; 95 % intervals: "
        "Newey-West plus the sampling sensitivity (all samples against every other one)"
    }
    fits = _fit_sides(ex, block, lags)
    # the sampled integrals err where the torques bend within a sample (the torque loops' lags,
    # inputs held per sample): the same fit on every other sample shows how much the result
    # depends on the sampling, and that difference joins the interval (it is not subtracted:
    # the error is not a clean power of the sample interval)
    if block % 2 == 0 and ex.t_s.shape[0] > 12 * block:
        coarse = _fit_sides(_every_other(ex), block // 2, lags)
        for side, fit in fits.items():
            spread = np.abs(fit.estimate - coarse[side].estimate)
            fits[side] = dataclasses.replace(fit, ci95=fit.ci95 + spread)
    drive = fits["m"]
    for side, fit in fits.items():
        j_key = "j_m" if side == "m" else "j_dn"
        for name, key in (("j", j_key), ("b", f"b_{side}"), ("c", f"coulomb_{side}_nm")):
            out[key], out[f"{key}_ci95"] = _entry(fit.value(name), fit.half_width(name))
        out[f"offset_{side}_nm"] = fit.value("d")
        out[f"residual_{side}_nm"] = fit.residual_rms
        out[f"rows_{side}"] = fit.rows
        out[f"dof_eff_{side}"] = fit.dof_eff
    if "d" not in fits:
        for key in ("j_dn", "b_d", "coulomb_d_nm"):
            out[key], out[f"{key}_ci95"] = math.nan, [math.nan, math.nan]
    out["residual_nm"] = max(f.residual_rms for f in fits.values())
    out["drive_torque_source"] = ex.drive_torque_source
    out["dyno_torque_source"] = ex.dyno_torque_source
    res = shaft_resonance(
        ex.t_s, ex.shaft_torque_nm, ex.torque_step_times_s, ringing_span_s, ringing_skip_s
    )
    if res is not None and "d" in fits:
        _shaft(out, res, drive, fits["d"])
    return out


def _shaft(out: dict[str, Any], res: Resonance, drive: LinearFit, dyno: LinearFit) -> None:
    """Stiffness and damping of the shaft from its ringing and the identified inertias."""
    j_m, j_dn = drive.value("j"), dyno.value("j")
    j_red = j_m * j_dn / (j_m + j_dn)
    # relative half-width of J_red (first order, the two inertias' intervals independent)
    rel_j = math.hypot(
        drive.half_width("j") / j_m * j_dn / (j_m + j_dn),
        dyno.half_width("j") / j_dn * j_m / (j_m + j_dn),
    )
    wn, zeta = res.omega_n_rad_s, res.zeta
    rel_wn = res.omega_n_ci95 / wn
    k = wn * wn * j_red
    c = 2.0 * zeta * wn * j_red
    out["resonance_hz"], out["resonance_hz_ci95"] = _entry(
        wn / (2 * math.pi), res.omega_n_ci95 / (2 * math.pi)
    )
    out["shaft_damping_ratio"], out["shaft_damping_ratio_ci95"] = _entry(zeta, res.zeta_ci95)
    out["shaft_stiffness_nm_per_rad"], out["shaft_stiffness_nm_per_rad_ci95"] = _entry(
        k, k * math.hypot(2.0 * rel_wn, rel_j)
    )
    rel_z = res.zeta_ci95 / zeta if zeta > 0 else math.inf
    out["shaft_damping_nm_s_per_rad"], out["shaft_damping_nm_s_per_rad_ci95"] = _entry(
        c, abs(c) * math.hypot(rel_z, rel_wn, rel_j)
    )
    out["resonance_residual_nm"] = res.residual_rms
    out["resonance_steps"] = res.steps


def excitation_from(
    blocks: Mapping[str, Array],
    t_s: Array,
    segment: Array,
    step_times_s: Sequence[float],
) -> Excitation:
    """The excitation's channels from a bench's samples: the drive's torque estimate
    (``drive_torque_nm`` where the bench reports it, else its command ``drive_torque_cmd_nm``)
    and the dynamometer's (``dyno_torque_nm``, else its speed regulator's output
    ``dyno_regulator_nm``: the dynamometer's torque command without decoupling, else none)."""
    drive_src = "drive_torque_nm" if "drive_torque_nm" in blocks else "drive_torque_cmd_nm"
    dyno_src: str | None = None
    for name in ("dyno_torque_nm", "dyno_regulator_nm"):
        if name in blocks and np.all(np.isfinite(blocks[name])):
            dyno_src = name
            break
    return Excitation(
        t_s=t_s,
        speed_rpm=np.asarray(blocks["speed_rpm"], dtype=np.float64),
        shaft_torque_nm=np.asarray(blocks["torque_nm"], dtype=np.float64),
        drive_torque_nm=np.asarray(blocks[drive_src], dtype=np.float64),
        dyno_torque_nm=None if dyno_src is None else np.asarray(blocks[dyno_src], np.float64),
        segment=segment,
        torque_step_times_s=tuple(step_times_s),
        drive_torque_source=drive_src,
        dyno_torque_source=dyno_src,
    )
