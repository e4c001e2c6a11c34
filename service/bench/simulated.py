"""The simulated bench: the Bench port over ``sim.Simulator`` (the seed paper's decoupled test bed
with losses and heat).

``pace=None`` computes blocks as fast as the simulator can (a one-hour hold in well under a
second); ``pace=N`` delivers them at N x real time, for demonstrations and for tests of what an
operator sees while a run is in progress. Pacing is the adapter's business: the engine above never
sleeps.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from service.bench.base import BenchBase
from service.bench.commands import AT_REST, KEEP, CommandUpdate, Setpoint
from service.bench.features import check_decoupler_estimates
from service.bench.port import CHANNELS, ChannelResolution, Ratings, SampleBlock
from service.bench.sensors import CALIBRATION_POLICIES, CalibrationPolicy, SensorSpec
from sim import SimParams, Simulator
from sim.fastpath import HoldMeans, hold_means
from sim.noise import channel_noise

log = logging.getLogger(__name__)

#: safe-stop ramps: torque first, then speed (DESIGN.md "safe_stop")
SAFE_TORQUE_RAMP_NM_PER_S = 200.0
SAFE_SPEED_RAMP_RPM_PER_S = 2000.0
SAFE_STOP_BLOCK_S = 0.1
SAFE_STOP_MAX_S = 10.0
#: below this speed the shaft counts as stopped
STOPPED_RPM = 1.0
#: what the bench commands (not measured: a dead sensor link does not blank them)
COMMAND_CHANNELS = frozenset({"drive_torque_cmd_nm", "speed_cmd_rpm"})
#: the measured channels a sensor report period may be given for
SENSOR_CHANNELS = tuple(ch for ch in CHANNELS if ch not in COMMAND_CHANNELS)


#: SimParams field of each measured channel's quantisation step (both temperatures share one)
_Q_FIELDS = {
    "speed_rpm": "q_speed_rpm",
    "torque_nm": "q_torque_nm",
    "dc_voltage_v": "q_voltage_v",
    "dc_current_a": "q_current_a",
    "winding_temp_c": "q_temp_c",
    "housing_temp_c": "q_temp_c",
}


def resolution_settings(
    resolution: Mapping[str, ChannelResolution],
    params: SimParams | None = None,
    dt_s: float = 1e-3,
) -> tuple[SimParams, dict[str, float]]:
    """The simulator's sensors with another bench's resolution (a CAN profile's): ``params``
    with its quantisation steps (``q_*``; the coarser of the two temperatures) and the
    ``sensor_period_s`` of the channels reported slower than ``dt_s``. So a CAN bench can be
    compared with the simulated one at the same resolution."""
    steps: dict[str, float] = {}
    for ch, r in resolution.items():
        name = _Q_FIELDS.get(ch)
        if name is not None:
            steps[name] = max(steps.get(name, 0.0), r.step)
    periods = {
        ch: r.period_s for ch, r in resolution.items() if ch in _Q_FIELDS and r.period_s > dt_s
    }
    return SimParams.from_mapping(steps, base=params), periods


#: the error bounds the simulated bench declares by default (a data sheet's, not the plant's
#: actual errors, which ``SimParams`` may set anywhere within them, or outside: then the bench
#: warns): a class-0.05 torque transducer over 100 N m (offset and gain parts), an encoder,
#: a power analyser's DC voltage and current channels
DEFAULT_SIM_SENSORS: dict[str, SensorSpec] = {
    "torque_nm": SensorSpec(offset=0.02, gain_error=5e-4, drift_per_h=0.01),
    "speed_rpm": SensorSpec(gain_error=1e-4),
    "dc_voltage_v": SensorSpec(offset=0.2, gain_error=5e-4),
    "dc_current_a": SensorSpec(offset=0.02, gain_error=1e-3, drift_per_h=0.01),
}

#: SimParams fields of the plant's actual sensor errors (when the simulator has them) -> the
#: channel and the declared bound they must lie within
ERROR_FIELDS: dict[str, tuple[str, str]] = {
    "torque_offset_nm": ("torque_nm", "offset"),
    "torque_gain_error": ("torque_nm", "gain_error"),
    "torque_drift_nm_per_h": ("torque_nm", "drift_per_h"),
    "dc_voltage_offset_v": ("dc_voltage_v", "offset"),
    "dc_voltage_gain_error": ("dc_voltage_v", "gain_error"),
    "dc_current_offset_a": ("dc_current_a", "offset"),
    "dc_current_gain_error": ("dc_current_a", "gain_error"),
    "dc_current_drift_a_per_h": ("dc_current_a", "drift_per_h"),
}


def declared_sensors(
    params: SimParams, bounds: Mapping[str, SensorSpec] | None = None, *, noise: bool = True
) -> dict[str, SensorSpec]:
    """What a simulated bench declares: ``bounds`` (default ``DEFAULT_SIM_SENSORS``) with the
    simulator's specified noise and its quantisation step as the sensor's resolution (both
    zero without noise: the simulator then neither adds noise nor quantises)."""
    spec = channel_noise(params)
    chosen = DEFAULT_SIM_SENSORS if bounds is None else bounds
    return {
        ch: s.model_copy(
            update={
                "noise_std": spec[ch][0] if noise else 0.0,
                "resolution": spec[ch][1] if noise else 0.0,
            }
        )
        for ch, s in chosen.items()
    }


def sensors_outside(params: SimParams, sensors: Mapping[str, SensorSpec]) -> list[str]:
    """The plant's actual sensor errors (``SimParams``) that exceed the declared bounds."""
    out: list[str] = []
    for name, (ch, term) in ERROR_FIELDS.items():
        actual = getattr(params, name, None)
        if actual is None:
            continue
        bound = float(getattr(sensors[ch], term)) if ch in sensors else 0.0
        if abs(float(actual)) > bound:
            out.append(f"{name} = {actual:g} exceeds the declared {ch}.{term} = {bound:g}")
    return out


def _ramp_arg(sp: Setpoint) -> float:
    """The simulator's ramp argument for a set point: a step is an infinite rate (the
    simulator's own ``None`` would keep the previous ramp, which is not what a step means)."""
    return math.inf if sp.ramp_per_s is None else sp.ramp_per_s


class SimulatedBench(BenchBase):
    """A Bench backed by the simulator. Thread-compatible: one engine drives it at a time; the
    API may read ``commands``, ``time_s`` and ``last_sample`` from other threads."""

    kind = "simulated"

    def __init__(
        self,
        name: str = "sim-1",
        params: SimParams | None = None,
        *,
        ratings: Ratings | None = None,
        seed: int = 0,
        noise: bool = True,
        dt_s: float = 1e-3,
        pace: float | None = None,
        sensor_period_s: Mapping[str, float] | None = None,
        sensors: Mapping[str, SensorSpec] | None = None,
        calibration_policy: CalibrationPolicy = "refuse",
    ) -> None:
        if pace is not None and not pace > 0:
            raise ValueError(f"pace must be > 0 (a multiple of real time) or None, not {pace}")
        periods = dict(sensor_period_s or {})
        for ch, period in periods.items():
            if ch not in SENSOR_CHANNELS:
                raise ValueError(
                    f"sensor_period_s: {ch!r} is not a measured channel "
                    f"(one of {', '.join(SENSOR_CHANNELS)})"
                )
            if not (math.isfinite(period) and period >= dt_s):
                raise ValueError(
                    f"sensor_period_s.{ch} = {period!r}: must be a finite number of seconds "
                    f">= the sample interval dt_s = {dt_s:g}"
                )
        if calibration_policy not in CALIBRATION_POLICIES:
            raise ValueError(
                f"calibration_policy = {calibration_policy!r}: must be one of "
                f"{', '.join(CALIBRATION_POLICIES)}"
            )
        params = params or SimParams()
        super().__init__(name, ratings or Ratings(max_torque_nm=params.t_max_nm))
        #: the declared error bounds of the sensors (``features.DeclaredSensors``)
        self._sensors = declared_sensors(params, sensors, noise=noise)
        self.calibration_policy: CalibrationPolicy = calibration_policy
        for text in sensors_outside(params, self._sensors):
            log.warning("%s: %s: its points' u95 will not cover that error", name, text)
        self.params = params
        self._seed = seed
        self._noise = noise
        self._dt_s = dt_s
        self.pace = pace
        #: channel -> report period: the sensor's value is taken every period and held between
        self.sensor_period_s = periods
        self._reports: dict[str, tuple[int, float]] = {}  # channel -> (last report, its value)
        self.sim = Simulator(self.params, seed=seed, noise=noise, dt_s=dt_s)
        # the simulator starts enabled with p12 decoupling; the bench starts at rest
        self.sim.set_inputs(decoupling=self._commands.decoupling, enabled=False)
        self._lock = threading.Lock()
        self._stale_after_s: float | None = None
        self._last_sample: dict[str, float] = {}
        self._wall_origin: float | None = None
        self._bench_origin = 0.0
        # ``features.WindowMeans``: the truth of the last block read, while no command came
        # since (the fixed point it shows still holds), and the means' own noise generator
        self._last_truth: dict[str, np.ndarray] | None = None
        self._means_rng = np.random.default_rng([seed, 0x6D65616E])

    # --- Bench port -----------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        return float(self.sim.time_s)

    @property
    def command_period_s(self) -> float:
        return self._dt_s

    @property
    def hold_block_s(self) -> float:
        """Block length the engine should use for holds (``features.HoldBlocks``): computed as
        fast as possible, a 10 s block is a few milliseconds of wall time (and an abort still
        lands within it)."""
        return 10.0 if self.pace is None else 1.0

    @property
    def resolution(self) -> dict[str, ChannelResolution]:
        """Quantisation step (``SimParams.q_*``, applied with the noise) and report period of
        each measured channel (``features.Resolution``)."""
        spec = channel_noise(self.params)
        return {
            ch: ChannelResolution(
                step=spec[ch][1] if self._noise else 0.0,
                period_s=self.sensor_period_s.get(ch, self._dt_s),
                signal="sensor",
            )
            for ch in SENSOR_CHANNELS
        }

    @property
    def sensor_specs(self) -> dict[str, SensorSpec]:
        """The declared bounds of the sensors (``features.DeclaredSensors``), not the plant's
        actual errors."""
        return dict(self._sensors)

    def certify_sensors(self, specs: Mapping[str, SensorSpec]) -> None:
        """The bounds of the run's calibration certificates replace the declared ones, per
        channel (``features.CertifiedSensors``)."""
        self._sensors.update(specs)
        for text in sensors_outside(self.params, self._sensors):
            log.warning("%s: %s: its points' u95 will not cover that error", self.name, text)

    @property
    def last_sample(self) -> dict[str, float]:
        """The newest sample of every channel (``features.LastSample``)."""
        with self._lock:
            return dict(self._last_sample)

    def _applied(self, update: CommandUpdate) -> None:
        kw: dict[str, Any] = {}
        if isinstance(update.drive_torque_nm, Setpoint):
            kw["drive_torque_cmd_nm"] = update.drive_torque_nm.value
            kw["torque_ramp_nm_per_s"] = _ramp_arg(update.drive_torque_nm)
        if isinstance(update.speed_rpm, Setpoint):
            kw["speed_cmd_rpm"] = update.speed_rpm.value
            kw["speed_ramp_rpm_per_s"] = _ramp_arg(update.speed_rpm)
        if update.decoupling is not KEEP:
            kw["decoupling"] = update.decoupling
        if update.enabled is not KEEP:
            kw["enabled"] = update.enabled
        self._last_truth = None
        self.sim.set_inputs(**kw)

    def _read(self, duration_s: float) -> SampleBlock:
        n = max(1, round(duration_s / self._dt_s))
        blk = self.sim.advance(n * self._dt_s)
        channels = dict(blk.channels)
        fresh: dict[str, np.ndarray] = {}
        for ch, period in self.sensor_period_s.items():
            channels[ch], fresh[ch] = self._report(ch, period, blk.t_s, channels[ch])
        if self._stale_after_s is not None:
            dead = blk.t_s > self._stale_after_s
            if dead.any():
                channels = {
                    k: v if k in COMMAND_CHANNELS else np.where(dead, np.nan, v)
                    for k, v in channels.items()
                }
        block = SampleBlock(blk.t_s, channels, dict(blk.truth), fresh)
        self._last_truth = blk.truth
        with self._lock:
            self._last_sample = {k: float(v[-1]) for k, v in channels.items()}
        self._pace_to(block.t_end_s)
        return block

    def read_means(
        self,
        duration_s: float,
        span_s: float,
        accept: Callable[[Mapping[str, float]], bool] | None = None,
    ) -> HoldMeans | None:
        """Means over each ``span_s`` (a thermal step) of the next ``duration_s``, without the
        samples (``features.WindowMeans``, ``sim.fastpath.hold_means``): at a fixed point reached by
        the last block read, without sensor report periods or injected stale data; else
        ``None`` and the bench has not moved."""
        self._check_open()
        truth = self._last_truth
        if truth is None or self.sensor_period_s or self._stale_after_s is not None:
            return None
        if not self._commands.enabled:
            return None
        means = hold_means(self.sim, truth, duration_s, span_s, self._means_rng, accept)
        if means is None:
            return None
        with self._lock:
            self._last_sample = {k: float(v[-1]) for k, v in means.means.items()}
        self._pace_to(means.t_end_s)
        return means

    def _safe_stop(self) -> None:
        """Torque ramps to zero, then speed ramps to zero, then the drives are disabled."""
        if self._commands.enabled:
            self.command(CommandUpdate(drive_torque_nm=Setpoint(0.0, SAFE_TORQUE_RAMP_NM_PER_S)))
            self._advance_until(lambda b: abs(b["drive_torque_cmd_nm"][-1]) < 1e-9)
            self.command(CommandUpdate(speed_rpm=Setpoint(0.0, SAFE_SPEED_RAMP_RPM_PER_S)))
            # at rest: the speed command is zero and the shaft has stayed within STOPPED_RPM
            # for a whole block (not just crossing zero while the dynamometer still brakes it)
            self._advance_until(
                lambda b: (
                    abs(b["speed_cmd_rpm"][-1]) < 1e-9
                    and bool(np.all(np.abs(b.truth.get("speed_rpm", b["speed_rpm"])) < STOPPED_RPM))
                )
            )
        # at rest, as every bench after a safe stop: zero set points, drives off, no decoupling
        self.command(
            CommandUpdate(
                drive_torque_nm=AT_REST.drive_torque_nm,
                speed_rpm=AT_REST.speed_rpm,
                decoupling=AT_REST.decoupling,
                enabled=AT_REST.enabled,
            )
        )

    def _force_off(self) -> None:
        super()._force_off()
        self.sim.set_inputs(drive_torque_cmd_nm=0.0, speed_cmd_rpm=0.0, enabled=False)

    def snapshot(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "name": self.name,
            "ratings": self._ratings.model_dump(),
            "params": self.params.to_dict(),
            "seed": self._seed,
            "noise": self._noise,
            "dt_s": self._dt_s,
            "pace": self.pace,
            "sensor_period_s": dict(self.sensor_period_s),
            "sensors": {ch: spec.model_dump() for ch, spec in self._sensors.items()},
            "calibration_policy": self.calibration_policy,
        }

    @property
    def decoupler_estimates(self) -> tuple[float, float, float, float]:
        """(J_M, B_M, J_DN, B_D) the simulator's P21 uses (``features.DecouplerTuning``)."""
        return self.sim.params.decoupler_estimates()

    def set_decoupler_estimates(self, j_m: float, b_m: float, j_dn: float, b_d: float) -> None:
        """P21's estimates from the next sample on (``features.DecouplerTuning``)."""
        check_decoupler_estimates(j_m, b_m, j_dn, b_d)
        self.sim.set_decoupler_estimates(float(j_m), float(b_m), float(j_dn), float(b_d))
        self.params = self.sim.params

    # --- test and demo hooks ------------------------------------------------------------------

    def inject_stale_data(self, after_s: float | None) -> None:
        """From bench time ``after_s`` on every measured channel reads NaN, as a dead sensor link
        would (``None`` heals it); the command channels go on saying what the bench commands
        (it knows that without a sensor). For tests of the stale-data supervision."""
        self._stale_after_s = after_s

    # --- internals ------------------------------------------------------------------------------

    def _report(
        self, ch: str, period_s: float, t_s: np.ndarray, values: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """A sensor that reports every ``period_s``: the sample at the first grid time of each
        report interval ``[k period_s, (k + 1) period_s)`` is fresh, and held until the next
        (as a CAN bench holds its frames onto the grid)."""
        last_k, last_v = self._reports.get(ch, (-1, math.nan))
        k = np.floor(t_s / period_s + 1e-9).astype(np.int64)
        fresh = k != np.concatenate(([last_k], k[:-1]))
        pos = np.where(fresh, np.arange(k.size), -1)
        np.maximum.accumulate(pos, out=pos)
        held = np.where(pos >= 0, values[np.maximum(pos, 0)], last_v)
        if k.size:
            self._reports[ch] = (int(k[-1]), float(held[-1]))
        return held, fresh

    def _advance_until(self, done: Callable[[SampleBlock], bool]) -> None:
        t_end = self.time_s + SAFE_STOP_MAX_S
        while self.time_s < t_end:
            blk = self.sim.advance(SAFE_STOP_BLOCK_S)
            if done(SampleBlock(blk.t_s, blk.channels, blk.truth)):
                return
        log.warning("%s: safe-stop ramp did not finish within %.0f s", self.name, SAFE_STOP_MAX_S)

    def _pace_to(self, bench_t_s: float) -> None:
        if self.pace is None:
            return
        now = time.monotonic()
        if self._wall_origin is None:
            self._wall_origin, self._bench_origin = now, bench_t_s
            return
        due = self._wall_origin + (bench_t_s - self._bench_origin) / self.pace
        if due > now:
            time.sleep(due - now)  # pacing a simulator to N x real time is what it is asked for
        elif now - due > 1.0:  # fell far behind (e.g. the engine was paused): re-anchor
            self._wall_origin, self._bench_origin = now, bench_t_s
