"""The fast block simulator: exact ZOH per sample, whole spans at once, no Python call per sample.

Within one limit mode the sampled closed loop is linear, ``z[k+1] = F z[k] + G w[k]``
(``sim.plant``, exact ZOH). F is diagonalised once per mode (``F = V diag(lam) V^-1``) and every
eigenmode of the span is a first-order IIR filter (``scipy.signal.lfilter``; real, or complex
for a conjugate pair) driven by the per-sample inputs (steps, ramps); the states are one matmul
of the eigenvectors with the modal responses. Under constant inputs a mode that has decayed to
its fixed point within rounding is not filtered any further, so a settled hold costs next to
nothing. Modes that cannot be diagonalised (transport-delay registers) use a parallel prefix scan.

After a span is computed, the limits are checked on the whole trajectory
(``plant.first_mode_change``); at the first sample whose active limits differ, the span is
cut and the simulation continues from that sample in the new mode. This is the same
sample-by-sample hybrid system the reference loop (``sim.reference``) steps through, so both
agree to rounding.

Losses and heat follow the mechanics: the thermal network runs on ``thermal_dt_s`` steps on the
step-mean losses (``sim.thermal``), temperatures are interpolated to the samples.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim import plant
from sim.noise import SensorNoise
from sim.params import SimParams
from sim.plant import (
    MEAS,
    MU_C1,
    MU_FF,
    N_W,
    N_X,
    OMEGA,
    OMEGA_REF,
    ONE,
    T_D,
    T_F,
    T_M,
    X_P21,
    XI_PI,
)
from sim.sensors import SensorErrors
from sim.steady import RPM_TO_RAD_S, steady_state
from sim.thermal import heat_inputs, run_thermal

log = logging.getLogger(__name__)
Array = NDArray[np.float64]
_MAX_WINDOW = 1 << 16
# a state this close to its fixed point (relative to its largest entry) is held there: floating
# point cannot resolve the last approach of a slow mode (P21's 11 s pole) from the state itself
_FLAT_RTOL = 1e-11
_SCAN_MAX = 512  # spans up to this length use the prefix scan instead of the modal filters
_CHUNK = 65_536  # samples computed at once by advance() (longer spans are split)


@dataclass(frozen=True)
class SimBlock:
    """Samples at ``t_s`` (end of each dt interval): noisy ``channels``, noise-free ``truth``."""

    t_s: Array
    channels: dict[str, Array]
    truth: dict[str, Array]


@dataclass(frozen=True)
class _Modal:
    """Modal form of one mode's ``z+ = F z + G w``: real eigenvalues and one of each complex pair.

    ``z = V_r y_r + 2 Re(V_c y_c)`` with ``y+ = lam y + (V^-1 G) w`` per mode.
    """

    lam_r: Array
    v_r: Array
    vinv_r: Array
    vinv_g_r: Array
    lam_c: NDArray[np.complex128]
    v_c: NDArray[np.complex128]
    vinv_c: NDArray[np.complex128]
    vinv_g_c: NDArray[np.complex128]
    vnorm_r: list[float]  # largest |component| of each eigenvector (for the rounding tolerance)
    vnorm_c: list[float]
    f: Array
    g: Array
    diagonal: bool  # False: eigenvectors too ill-conditioned, step sample by sample


@lru_cache(maxsize=512)
def _modal(p: SimParams, mode: plant.Mode, dt_s: float) -> _Modal:
    d = plant.discrete(p, mode, dt_s)
    lam, v = np.linalg.eig(d.f)
    cond = np.linalg.cond(v)
    ok = bool(np.isfinite(cond) and cond < 1e8)
    if ok:
        vinv = np.linalg.inv(v)
    else:
        log.debug("mode %s: eigenvector condition %.3g, stepping per sample", mode, cond)
        vinv = np.zeros_like(v)
    vinv_g = vinv @ d.g
    real = np.flatnonzero(lam.imag == 0)
    pair = np.flatnonzero(lam.imag > 0)
    return _Modal(
        lam_r=lam[real].real.copy(),
        v_r=v[:, real].real.copy(),
        vinv_r=vinv[real].real.copy(),
        vinv_g_r=vinv_g[real].real.copy(),
        lam_c=lam[pair].astype(np.complex128),
        v_c=v[:, pair].astype(np.complex128),
        vinv_c=vinv[pair].astype(np.complex128),
        vinv_g_c=vinv_g[pair].astype(np.complex128),
        vnorm_r=[max(1e-300, float(np.max(np.abs(v[:, i])))) for i in real],
        vnorm_c=[max(1e-300, float(np.max(np.abs(v[:, i])))) for i in pair],
        f=d.f,
        g=d.g,
        diagonal=ok and len(real) + 2 * len(pair) == len(lam),
    )


def load_long_span_filters() -> None:
    """Import what spans longer than ``_SCAN_MAX`` samples use (``scipy.signal``, 0.5-1.4 s)
    now. A process with a deadline calls this before it starts (the CAN emulator: after a stall
    of its process it catches up seconds at once, and an import then, with the interpreter lock
    contended, kept it from sending for longer than the drives' timeouts)."""
    import scipy.signal  # noqa: F401


def _mode_response(
    lam: complex,
    y0: complex,
    q: NDArray[np.generic],
    const: bool,
    n: int,
    tol: float,
    dtype: type,
) -> NDArray[np.generic] | complex:
    """y[0..n] of ``y+ = lam*y + q[k]`` from y0; a scalar when it stays constant within tol."""
    # imported here, not with the module: scipy.signal costs a process 0.5-1.4 s to import, and
    # only spans longer than _SCAN_MAX samples get here (the engine's 0.1 s blocks never do)
    from scipy.signal import lfilter

    one: NDArray[Any] = np.ones(1, dtype=dtype)
    den: NDArray[Any] = np.array([1.0, -lam], dtype=dtype)
    if const:
        qc = q[0]
        if abs(1.0 - lam) > 1e-300:
            yss = qc / (1.0 - lam)
            dev = abs(y0 - yss)
            if dev < tol:
                return complex(yss)
            mag = abs(lam)
            if mag < 1.0:  # decaying: y = yss + (y0 - yss) lam^k is at yss within tol from k_end
                k_end = int(math.log(tol / dev) / math.log(mag)) + 2 if mag > 0 else 1
                if k_end < n:
                    head: NDArray[Any] = np.full(k_end, qc, dtype=dtype)
                    head[0] = y0
                    y_part: NDArray[Any] = np.full(n + 1, yss, dtype=dtype)
                    y_part[:k_end] = lfilter(one, den, head)
                    return y_part
        src: NDArray[Any] = np.full(n + 1, qc, dtype=dtype)
    else:
        src = np.empty(n + 1, dtype=dtype)
        src[1:] = q
    src[0] = y0
    y: NDArray[Any] = lfilter(one, den, src)
    return y


def _at_fixed_point(m: _Modal, z0: Array, w0: Array, n: int, tol: float) -> bool:
    """Every mode stays within rounding of where it is for n samples of the constant input w0."""
    for lam, y0, q, vnorm in (
        (m.lam_r, m.vinv_r @ z0, m.vinv_g_r @ w0, m.vnorm_r),
        (m.lam_c, m.vinv_c @ z0, m.vinv_g_c @ w0, m.vnorm_c),
    ):
        if not len(lam):
            continue
        scale = np.asarray(vnorm)
        den = 1.0 - lam
        held = np.abs(den) <= 1e-12  # a held state (integrator): at rest only without input
        if np.any(held & (n * np.abs(q) * scale >= 0.5 * tol)):
            return False
        yss = np.where(held, y0, q / np.where(held, 1.0, den))
        # rounding level: of the states (tol) or of the modal coordinates themselves (the
        # eigenvector basis has its own rounding, ~cond(V) eps)
        limit = np.maximum(0.5 * tol / scale, 1e-12 * np.maximum(np.abs(y0), np.abs(yss)))
        if np.any(np.abs(y0 - yss) >= limit):
            return False
    return True


def propagate(m: _Modal, z0: Array, w: Array, const: bool = False) -> tuple[Array, bool]:
    """States z[0..n] (columns) from z0 under inputs w[:, 0..n-1] in one mode.

    ``const``: all input columns are equal (a hold); modes whose deviation from their fixed point
    is below rounding level are then not filtered. Returns (states, whether they are constant).
    """
    n = w.shape[1]
    scale = 1.0 + float(np.max(np.abs(z0)))
    tol = 1e-13 * scale  # a decaying mode below this is at its fixed point (filtering stops)
    if const and m.diagonal and _at_fixed_point(m, z0, w[:, 0], n, _FLAT_RTOL * scale):
        full = np.empty((z0.shape[0], n + 1))
        full[:] = z0[:, None]
        return full, True
    if n <= _SCAN_MAX or not m.diagonal:  # short spans: the scan has less overhead
        return scan(m.f, m.g, z0, w), False
    wq = w[:, :1] if const else w
    base = np.zeros(z0.shape[0])  # modes that stay at their fixed point
    rows: list[NDArray[Any]] = []  # modal responses still moving ...
    cols: list[Array] = []  # ... and their eigenvector columns: z = sum(cols[i] * rows[i])
    y0r, qr = m.vinv_r @ z0, m.vinv_g_r @ wq
    for i, lam in enumerate(m.lam_r):
        y = _mode_response(lam, y0r[i], qr[i], const, n, tol / m.vnorm_r[i], np.float64)
        if isinstance(y, complex):
            base += m.v_r[:, i] * y.real
        else:
            rows.append(y)
            cols.append(m.v_r[:, i])
    # complex @ real matmul has no fast path in numpy: multiply real and imaginary parts
    y0c = m.vinv_c.real @ z0 + 1j * (m.vinv_c.imag @ z0)
    qc = m.vinv_g_c.real @ wq + 1j * (m.vinv_g_c.imag @ wq)
    for i, lam in enumerate(m.lam_c):
        y = _mode_response(lam, y0c[i], qc[i], const, n, 0.5 * tol / m.vnorm_c[i], np.complex128)
        v = m.v_c[:, i]
        if isinstance(y, complex):
            base += 2.0 * (v * y).real
        else:  # a conjugate pair: v y + conj(v y) = 2 Re(v) Re(y) - 2 Im(v) Im(y)
            rows.extend((y.real, y.imag))
            cols.extend((2.0 * v.real, -2.0 * v.imag))
    if not rows:
        full = np.empty((z0.shape[0], n + 1))
        full[:] = base[:, None]
        full[:, 0] = z0
        return full, True
    out: Array = np.column_stack(cols) @ np.vstack(rows)
    out += base[:, None]
    return out, False


def scan(f: Array, g: Array, z0: Array, w: Array) -> Array:
    """States z[0..n] of ``z+ = F z + G w`` by a parallel prefix scan (log2(n) matmuls).

    For modes whose F cannot be diagonalised (transport-delay registers fed by inputs only form
    nilpotent Jordan blocks). After the passes with d = 1, 2, 4, ...:
    ``y[k] = F^k z0 + sum_i F^(k-1-i) G w[i]``, exact up to rounding.
    """
    n = w.shape[1]
    y = np.empty((z0.shape[0], n + 1))
    y[:, 0] = z0
    y[:, 1:] = g @ w
    power, d = f.copy(), 1
    while d <= n:
        y[:, d:] += power @ y[:, :-d]  # the product is formed before the in-place add
        power = power @ power
        d *= 2
    return y


def _ramp(cur: float, target: float, rate_per_s: float, n: int, dt_s: float) -> Array:
    """Command at each sample interval, moving from cur to target at rate_per_s (inf = step)."""
    if cur == target or not math.isfinite(rate_per_s) or rate_per_s <= 0:
        return np.full(n, target)
    k = np.arange(1, n + 1, dtype=float)
    delta = target - cur
    moved = k * (rate_per_s * dt_s)
    return np.where(
        moved >= abs(delta) * (1.0 - 1e-9), target, cur + math.copysign(1.0, delta) * moved
    )


def _substeps(loop_sample_s: float, dt_s: float) -> int:
    """Loop samples per output sample dt_s (1 for a continuous loop)."""
    if loop_sample_s <= 0:
        return 1
    ratio = dt_s / loop_sample_s
    m = round(ratio)
    if m < 1 or abs(ratio - m) > 1e-9 * ratio:
        raise ValueError(
            f"loop_sample_s = {loop_sample_s!r} is invalid: the sample interval dt_s = {dt_s!r}"
            " must be a whole number of loop samples"
        )
    return m


class Simulator:
    """The simulated test bed at sample time ``dt_s``.

    Set commands with :meth:`set_inputs` (or jump to a steady state with :meth:`settle`), then
    :meth:`advance` by a span and get its samples as a :class:`SimBlock`. Defaults: commands 0,
    decoupling ``p12``, enabled, steps (no ramps), temperatures at ambient.
    """

    def __init__(
        self,
        params: SimParams | None = None,
        seed: int | None = 0,
        noise: bool = True,
        dt_s: float = 1e-3,
    ) -> None:
        if not (isinstance(dt_s, float | int) and math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s = {dt_s!r} is invalid: must be a finite number > 0")
        self.params = params if params is not None else SimParams()
        self.dt_s = float(dt_s)
        self.noise = bool(noise)
        self._noise = SensorNoise(self.params, seed)
        self._sensors = SensorErrors(self.params, self.dt_s)  # offsets, gains, drift, ripple
        # a sampled loop steps at its own period, dt_s a whole number of them (outputs decimated)
        self._sub = _substeps(self.params.loop_sample_s, self.dt_s)
        self._h_s = self.dt_s / self._sub
        self._lay = plant.layout(self.params, self._h_s)
        self._z = np.zeros(self._lay.n_z)
        p = self.params
        self._meas_sigma = p.speed_meas_noise_rpm * RPM_TO_RAD_S
        self._meas_rng = np.random.default_rng(None if seed is None else [int(seed), 11])
        self._counts = p.encoder_counts_per_rev
        self._count_prev = 0.0  # encoder count at the last loop sample
        self._k = 0  # samples since start
        self._window = 256  # span tried at once in one limit mode (adapts to mode switches)
        self._at_rest: tuple[plant.Mode, bytes, bytes] | None = None  # last fixed point found
        self._modals: dict[plant.Mode, _Modal] = {}
        self._th_cache: dict[float, tuple[float, ...]] = {}
        rows = plant.output_rows(self.params, self._lay)
        nx = self._lay.n_x
        self._t_sh_x, self._t_sh_w = rows["t_sh"][:nx].copy(), rows["t_sh"][nx:].copy()
        self._torque_target = 0.0
        self._torque_now = 0.0
        self._speed_target = 0.0  # rad/s
        self._speed_now = 0.0
        self._torque_ramp = math.inf  # N m/s
        self._speed_ramp = math.inf  # rad/s^2
        self._t_f = 0.0
        self._dyno_ff = 0.0  # N m, an external torque feed-forward of the dynamometer
        self._decoupling = "p12"
        self._enabled = True
        self._tw = self.params.t_amb_c
        self._th = self.params.t_amb_c

    # ------------------------------------------------------------------ properties
    @property
    def time_s(self) -> float:
        return self._k * self.dt_s

    @property
    def winding_temp_c(self) -> float:
        return self._tw

    @property
    def housing_temp_c(self) -> float:
        return self._th

    @property
    def commands_settled(self) -> bool:
        """True once both ramped commands have reached their targets."""
        return self._torque_now == self._torque_target and self._speed_now == self._speed_target

    @property
    def decoupling(self) -> str:
        return self._decoupling

    @property
    def enabled(self) -> bool:
        return self._enabled

    @property
    def state(self) -> dict[str, float]:
        """The mechanical states by name (omega, t_m, t_d, xi_pi, x_p21; omega_m, theta_s,
        omega_f, theta_d where their effect is on)."""
        names = ("omega", "t_m", "t_d", "xi_pi", "x_p21")
        out = {n: float(self._z[i]) for i, n in enumerate(names)}
        lay = self._lay
        for name, i in (
            ("omega_m", lay.omega_m),
            ("theta_s", lay.theta_s),
            ("omega_f", lay.omega_f),
            ("theta_d", lay.theta_d),
        ):
            if i >= N_X:
                out[name] = float(self._z[i])
        return out

    # ------------------------------------------------------------------ inputs
    def set_inputs(
        self,
        drive_torque_cmd_nm: float | None = None,
        speed_cmd_rpm: float | None = None,
        t_f_nm: float | None = None,
        decoupling: str | None = None,
        torque_ramp_nm_per_s: float | None = None,
        speed_ramp_rpm_per_s: float | None = None,
        enabled: bool | None = None,
        dyno_ff_nm: float | None = None,
    ) -> None:
        """Change commands; None keeps a value. Ramp rates: > 0, ``inf`` or 0 = step.
        ``dyno_ff_nm``: a torque feed-forward sent to the dynamometer drive from outside,
        added to its torque reference (through G_D) in every decoupling mode."""
        for name, val in (
            ("drive_torque_cmd_nm", drive_torque_cmd_nm),
            ("speed_cmd_rpm", speed_cmd_rpm),
            ("t_f_nm", t_f_nm),
            ("dyno_ff_nm", dyno_ff_nm),
        ):
            if val is not None and not math.isfinite(val):
                raise ValueError(f"{name} = {val!r} is invalid: must be finite")
        for name, val in (
            ("torque_ramp_nm_per_s", torque_ramp_nm_per_s),
            ("speed_ramp_rpm_per_s", speed_ramp_rpm_per_s),
        ):
            if val is not None and (math.isnan(val) or val < 0):
                raise ValueError(f"{name} = {val!r} is invalid: must be >= 0 (0 or inf = step)")
        if decoupling is not None:
            if decoupling not in plant.DECOUPLING_MODES:
                raise ValueError(
                    f"decoupling = {decoupling!r} is invalid: must be none, p12 or full"
                )
            if decoupling == "full" and self._decoupling != "full":
                self._start_p21()
            self._decoupling = decoupling
        if drive_torque_cmd_nm is not None:
            self._torque_target = float(drive_torque_cmd_nm)
        if speed_cmd_rpm is not None:
            self._speed_target = float(speed_cmd_rpm) * RPM_TO_RAD_S
        if t_f_nm is not None:
            self._t_f = float(t_f_nm)
        if dyno_ff_nm is not None:
            self._dyno_ff = float(dyno_ff_nm)
        if torque_ramp_nm_per_s is not None:
            self._torque_ramp = torque_ramp_nm_per_s or math.inf
        if speed_ramp_rpm_per_s is not None:
            self._speed_ramp = (speed_ramp_rpm_per_s or math.inf) * RPM_TO_RAD_S
        if enabled is not None and bool(enabled) != self._enabled:
            self._enabled = bool(enabled)
            if not self._enabled:
                self._z[XI_PI] = 0.0  # PI held at zero while disabled
        if not math.isfinite(self._torque_ramp):
            self._torque_now = self._torque_target
        if not math.isfinite(self._speed_ramp):
            self._speed_now = self._speed_target

    def set_decoupler_estimates(self, j_m: float, b_m: float, j_dn: float, b_d: float) -> None:
        """The decoupler's estimates of eq. (12) (``SimParams.dec_*``) from now on; P21's state
        restarts bumplessly at the new estimates if full decoupling runs."""
        self.params = replace(self.params, dec_j_m=j_m, dec_b_m=b_m, dec_j_dn=j_dn, dec_b_d=b_d)
        self._modals.clear()  # the modes' matrices hold the old estimates
        self._at_rest = None
        if self._decoupling == "full":
            self._start_p21()

    @property
    def regulator_output_nm(self) -> float:
        """The dynamometer speed regulator's output ``mu_c2`` now (G_DR, Fig. 3: the PI output
        after its limit; 0 while disabled), the input of P21."""
        p = self.params
        if not self._enabled:
            return 0.0
        lay = self._lay
        y = self._z[lay.omega_f] if lay.omega_f >= 0 else self._z[OMEGA]
        u_pi = p.kp * (self._speed_now - y) + p.ki * self._z[XI_PI]
        return float(max(-p.pi_limit_nm, min(p.pi_limit_nm, u_pi)))

    def _start_p21(self) -> None:
        """Bumpless start of P21's lead-lag: its state at the steady state of the PI output."""
        self._z[X_P21] = self.regulator_output_nm / self.params.decoupler_estimates()[3]

    def settle(
        self, speed_rpm: float, drive_torque_nm: float, decoupling: str | None = None
    ) -> None:
        """Set commands and put the mechanical state at their steady state (temperatures kept)."""
        dec = decoupling or self._decoupling
        ss = steady_state(
            self.params, speed_rpm, drive_torque_nm, dec, self._t_f, winding_temp_c=self._tw
        )
        self.set_inputs(
            drive_torque_cmd_nm=drive_torque_nm,
            speed_cmd_rpm=speed_rpm,
            decoupling=dec,
            enabled=True,
        )
        self._torque_now, self._speed_now = self._torque_target, self._speed_target
        self._z[:] = 0.0
        self._z[OMEGA] = ss.omega_rad_s
        self._z[T_M] = ss.t_m_nm
        self._z[T_D] = ss.t_d_nm
        self._z[XI_PI] = ss.xi_pi
        self._z[X_P21] = ss.x_p21
        lay = self._lay
        if lay.theta_s >= 0:  # the twist that carries the steady shaft torque
            self._z[lay.omega_m] = ss.omega_rad_s
            k = self.params.shaft_stiffness_nm_per_rad
            assert k is not None
            self._z[lay.theta_s] = ss.t_sh_nm / k
        if lay.omega_f >= 0:
            self._z[lay.omega_f] = ss.omega_rad_s
        if lay.theta_d >= 0:  # as if it had turned at this speed for the last loop sample
            self._count_prev = math.floor(
                -ss.omega_rad_s * self._h_s * self._counts / (2.0 * math.pi)
            )
        self._z[lay.off_m : lay.off_d] = ss.t_m_nm
        self._z[lay.off_d :] = ss.t_d_nm

    def set_temperatures(
        self, winding_c: float | None = None, housing_c: float | None = None
    ) -> None:
        if winding_c is not None:
            self._tw = float(winding_c)
        if housing_c is not None:
            self._th = float(housing_c)

    # ------------------------------------------------------------------ simulation
    def _inputs(self, n: int) -> Array:
        """Inputs of n steps of h_s (n / _sub samples)."""
        h = self._h_s
        w = np.empty((N_W, n))
        w[MU_C1] = _ramp(self._torque_now, self._torque_target, self._torque_ramp, n, h)
        w[OMEGA_REF] = _ramp(self._speed_now, self._speed_target, self._speed_ramp, n, h)
        w[T_F] = self._t_f
        w[ONE] = 1.0
        w[MU_FF] = self._dyno_ff
        if self._meas_sigma > 0:  # the loop's speed noise, one draw per loop sample
            w[MEAS] = self._meas_sigma * self._meas_rng.standard_normal(n)
        else:
            w[MEAS] = 0.0
        self._torque_now = float(w[MU_C1, -1])
        self._speed_now = float(w[OMEGA_REF, -1])
        return w

    def _mode_at(self, z: Array, w: Array) -> plant.Mode:
        if not self._enabled:
            return (self._decoupling, False, 0, 0, 0)
        s_pi, s_m, s_d = plant.limit_mode(self.params, self._lay, self._decoupling, z, w)
        return (self._decoupling, True, s_pi, s_m, s_d)

    def _modal(self, mode: plant.Mode) -> _Modal:
        m = self._modals.get(mode)
        if m is None:
            m = self._modals[mode] = _modal(self.params, mode, self._h_s)
        return m

    def _mechanics(self, w: Array) -> Array:
        """States after each interval (columns 1..n; column 0 = the state at the start)."""
        n = w.shape[1]
        if self._counts > 0:
            return self._mechanics_encoder(w)
        out: Array | None = None
        k, window, z = 0, self._window, self._z
        const = bool(np.all(w == w[:, :1]))
        while k < n:
            mode = self._mode_at(z, w[:, k])
            span = min(n - k, window)
            key = (mode, w[:, k].tobytes(), z.tobytes()) if const else None
            if key is not None and key == self._at_rest:  # still at the same fixed point
                traj, flat = np.repeat(z[:, None], span + 1, axis=1), True
            else:
                traj, flat = propagate(self._modal(mode), z, w[:, k : k + span], const)
                self._at_rest = key if flat else None
            accept = span
            if self._enabled and not flat:
                change = plant.first_mode_change(
                    self.params, self._lay, mode, traj[:, :span], w[:, k : k + span]
                )
                if change >= 0:
                    accept = change
            if k == 0 and accept == n:  # the whole block in one mode (the common case)
                out = traj
            else:
                if out is None:
                    out = np.empty((z.shape[0], n + 1))
                    out[:, 0] = z
                out[:, k + 1 : k + accept + 1] = traj[:, 1 : accept + 1]
            z = traj[:, accept]
            k += accept
            window = min(_MAX_WINDOW, window * 2 if accept == span else max(16, 2 * accept))
        self._z = z.copy()
        self._window = window
        if out is None:
            out = np.empty((z.shape[0], 1))
            out[:, 0] = z
        return out

    def _mechanics_encoder(self, w: Array) -> Array:
        """States per loop sample when the loop's speed comes from encoder counts.

        The count is a floor of the dynamometer-side angle, nonlinear in the state: the speed
        the loop sees, ``(count_k - count_k-1) 2 pi / (N h)``, enters each sample as the
        measurement error ``w[MEAS]`` (its difference from the true speed, plus the noise), and
        the exact per-sample map of the mode is applied one sample at a time.
        """
        n = w.shape[1]
        lay, h = self._lay, self._h_s
        per_rad = self._counts / (2.0 * math.pi)
        out = np.empty((lay.n_z, n + 1))
        z = self._z.copy()
        out[:, 0] = z
        wrap = 2.0 * math.pi * 4096.0  # whole revolutions taken off the angle now and then
        for k in range(n):
            count = math.floor(z[lay.theta_d] * per_rad)
            raw = (count - self._count_prev) / (per_rad * h)
            self._count_prev = count
            wk = w[:, k]
            wk[MEAS] += raw - z[OMEGA]
            mode = self._mode_at(z, wk)
            m = self._modal(mode)
            z = m.f @ z + m.g @ wk
            if abs(z[lay.theta_d]) > wrap:
                turns = math.floor(z[lay.theta_d] / (2.0 * math.pi))
                z[lay.theta_d] -= turns * 2.0 * math.pi
                self._count_prev -= turns * self._counts
            out[:, k + 1] = z
        self._z = z.copy()
        self._at_rest = None
        return out

    def advance(self, duration_s: float) -> SimBlock:
        """Simulate the next ``duration_s`` (rounded to whole samples) and return its samples."""
        if not (math.isfinite(duration_s) and duration_s >= 0):
            raise ValueError(f"duration_s = {duration_s!r} is invalid: must be finite and >= 0")
        n = round(duration_s / self.dt_s)
        if n <= _CHUNK:
            return self._advance(n)
        # long spans in cache-sized pieces (the temporaries of a piece stay in cache), joined
        parts = [self._advance(min(_CHUNK, n - k)) for k in range(0, n, _CHUNK)]
        return SimBlock(
            t_s=np.concatenate([b.t_s for b in parts]),
            channels={k: np.concatenate([b.channels[k] for b in parts]) for k in parts[0].channels},
            truth={k: np.concatenate([b.truth[k] for b in parts]) for k in parts[0].truth},
        )

    def _advance(self, n: int) -> SimBlock:
        p, sub, lay = self.params, self._sub, self._lay
        w = self._inputs(n * sub) if n else np.empty((N_W, 0))
        traj = self._mechanics(w) if n else np.empty((self._z.shape[0], 1))
        # the speed the PI saw over each sample (reported only where it is not the true one)
        sensing = lay.sampled or lay.omega_f >= 0 or self._meas_sigma > 0
        y_loop = None
        if sub > 1:  # a sampled loop faster than the samples: every sub-th loop sample
            if sensing:
                y_loop = plant.measured(lay, traj[:, sub - 1 : -1 : sub], w[:, sub - 1 :: sub])
            w = w[:, sub - 1 :: sub]
            z = traj[:, sub::sub]
        else:
            if sensing:
                y_loop = plant.measured(lay, traj[:, :-1], w)
            z = traj[:, 1:]
        omega, t_m, t_d = z[OMEGA], z[T_M], z[T_D]
        # eq. (1): T'' = T_M - J_M w' - B_M w (rigid), the spring + damper torque (compliant)
        t_sh = self._t_sh_x @ z[: lay.n_x] + self._t_sh_w @ w
        omega_drive = z[lay.omega_m]
        # heat: thermal steps of thermal_dt_s over the step-mean losses
        m = max(1, round(p.thermal_dt_s / self.dt_s))
        starts = np.arange(0, n, m)
        tm2 = t_m * t_m
        abs_omega = np.abs(omega_drive)  # the drive motor's own speed (omega when rigid)
        p_fe = abs_omega * (p.k_e * abs_omega + p.k_h)  # = k_h |omega| + k_e omega^2 (P_fe)
        # omega^2 of the drive side (B_M acts there), only for the friction heat (heat_inputs)
        w_sq = omega_drive * omega_drive if p.friction_heat_to_motor_frac > 0 else None
        if 0 < n <= m:  # one thermal step (the usual engine block): no bookkeeping arrays
            q_w, q_h = heat_inputs(
                p, np.array([p_fe.mean()]), None if w_sq is None else np.array([w_sq.mean()])
            )
            tw_b, th_b = run_thermal(
                p,
                self._tw,
                self._th,
                np.array([tm2.mean()]),
                q_h,
                np.array([n * self.dt_s]),
                self._th_cache,
                None if w_sq is None else np.asarray(q_w),
            )
            frac = np.arange(1, n + 1, dtype=float) / n
            tw = tw_b[0] + (tw_b[1] - tw_b[0]) * frac
            th = th_b[0] + (th_b[1] - th_b[0]) * frac
            self._tw, self._th = float(tw_b[1]), float(th_b[1])
        elif n:
            counts = np.diff(np.append(starts, n))
            tm2_mean = np.add.reduceat(tm2, starts) / counts
            pfe_mean = np.add.reduceat(p_fe, starts) / counts
            wsq_mean = None if w_sq is None else np.add.reduceat(w_sq, starts) / counts
            q_w, q_h = heat_inputs(p, pfe_mean, wsq_mean)
            tw_b, th_b = run_thermal(
                p,
                self._tw,
                self._th,
                tm2_mean,
                q_h,
                counts * self.dt_s,
                self._th_cache,
                None if w_sq is None else np.asarray(q_w),
            )
            bounds = np.append(starts, n).astype(float)
            idx = np.arange(1, n + 1, dtype=float)
            tw = np.interp(idx, bounds, tw_b)
            th = np.interp(idx, bounds, th_b)
            self._tw, self._th = float(tw_b[-1]), float(th_b[-1])
        else:
            tw = th = np.empty(0)
        # P_cu = k_cu (1 + alpha_cu (T_w - 20)) T_M^2, P_elec = T_M omega + P_cu + P_fe + P_0
        p_cu = p.k_cu * p.alpha_cu * tw
        p_cu += p.k_cu * (1.0 - 20.0 * p.alpha_cu)
        p_cu *= tm2
        p_elec = t_m * omega_drive
        p_elec += p_cu
        p_elec += p_fe
        p_elec += p.p_0_w
        truth = {
            "speed_rpm": omega / RPM_TO_RAD_S,
            "torque_nm": t_sh,
            "drive_torque_cmd_nm": w[MU_C1].copy(),
            "speed_cmd_rpm": w[OMEGA_REF] / RPM_TO_RAD_S,
            "dc_voltage_v": np.full(n, p.v_dc_v),
            "dc_current_a": p_elec / p.v_dc_v,
            "winding_temp_c": tw,
            "housing_temp_c": th,
            "drive_torque_nm": t_m,
            "dyno_torque_nm": t_d,
        }
        t_s = (self._k + np.arange(1, n + 1, dtype=np.float64)) * self.dt_s
        seen = self._sensors.apply(truth, t_s)  # sim.sensors (all off: truth itself)
        channels = self._noise.apply(seen) if self.noise else {k: v.copy() for k, v in seen.items()}
        truth["p_elec_w"] = p_elec
        truth["p_mech_w"] = t_sh * omega
        if y_loop is not None:
            truth["loop_speed_rpm"] = y_loop / RPM_TO_RAD_S
        if lay.theta_s >= 0:
            truth["drive_speed_rpm"] = omega_drive / RPM_TO_RAD_S
        truth["p_cu_w"] = p_cu
        truth["p_fe_w"] = p_fe
        self._k += n
        return SimBlock(t_s=t_s, channels=channels, truth=truth)
