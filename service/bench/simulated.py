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
from typing import Any

import numpy as np

from service.bench.port import (
    BenchClosed,
    Commands,
    DecouplingMode,
    Ratings,
    SampleBlock,
)
from sim import SimParams, Simulator

log = logging.getLogger(__name__)

#: safe-stop ramps: torque first, then speed (DESIGN.md "safe_stop")
SAFE_TORQUE_RAMP_NM_PER_S = 200.0
SAFE_SPEED_RAMP_RPM_PER_S = 2000.0
SAFE_STOP_BLOCK_S = 0.05
SAFE_STOP_MAX_S = 10.0
#: below this speed the shaft counts as stopped
STOPPED_RPM = 1.0


class SimulatedBench:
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
    ) -> None:
        if pace is not None and not pace > 0:
            raise ValueError(f"pace must be > 0 (a multiple of real time) or None, not {pace}")
        self.name = name
        self.params = params or SimParams()
        self._ratings = ratings or Ratings(max_torque_nm=self.params.t_max_nm)
        self._seed = seed
        self._noise = noise
        self._dt_s = dt_s
        self.pace = pace
        self.sim = Simulator(self.params, seed=seed, noise=noise, dt_s=dt_s)
        self._commands = Commands()
        self._lock = threading.Lock()
        self._closed = False
        self._stale_after_s: float | None = None
        self._last_sample: dict[str, float] = {}
        self._wall_origin: float | None = None
        self._bench_origin = 0.0

    # --- Bench port -----------------------------------------------------------------------

    @property
    def ratings(self) -> Ratings:
        return self._ratings

    @property
    def time_s(self) -> float:
        return float(self.sim.time_s)

    @property
    def commands(self) -> Commands:
        return self._commands

    @property
    def hold_block_s(self) -> float:
        """Block length the engine should use for holds: computed as fast as possible, a 10 s
        block is a few milliseconds of wall time (and an abort still lands within it)."""
        return 10.0 if self.pace is None else 1.0

    @property
    def last_sample(self) -> dict[str, float]:
        """The newest sample of every channel (for ``GET /benches/{id}``)."""
        with self._lock:
            return dict(self._last_sample)

    def set_commands(
        self,
        *,
        drive_torque_nm: float | None = None,
        speed_rpm: float | None = None,
        torque_ramp_nm_per_s: float | None = None,
        speed_ramp_rpm_per_s: float | None = None,
        decoupling: DecouplingMode | None = None,
        enabled: bool | None = None,
    ) -> None:
        self._check_open()
        self._commands = self._commands.updated(
            drive_torque_nm=drive_torque_nm,
            speed_rpm=speed_rpm,
            torque_ramp_nm_per_s=torque_ramp_nm_per_s,
            speed_ramp_rpm_per_s=speed_ramp_rpm_per_s,
            decoupling=decoupling,
            enabled=enabled,
        )
        self.sim.set_inputs(
            drive_torque_cmd_nm=drive_torque_nm,
            speed_cmd_rpm=speed_rpm,
            torque_ramp_nm_per_s=torque_ramp_nm_per_s,
            speed_ramp_rpm_per_s=speed_ramp_rpm_per_s,
            decoupling=decoupling,
            enabled=enabled,
        )

    def read(self, duration_s: float) -> SampleBlock:
        self._check_open()
        if not (duration_s > 0 and math.isfinite(duration_s)):
            raise ValueError(f"duration_s must be a positive finite number, not {duration_s}")
        n = max(1, round(duration_s / self._dt_s))
        blk = self.sim.advance(n * self._dt_s)
        channels = dict(blk.channels)
        if self._stale_after_s is not None:
            dead = blk.t_s > self._stale_after_s
            if dead.any():
                channels = {k: np.where(dead, np.nan, v) for k, v in channels.items()}
        block = SampleBlock(blk.t_s, channels, dict(blk.truth))
        with self._lock:
            self._last_sample = {k: float(v[-1]) for k, v in channels.items()}
        self._pace_to(block.t_end_s)
        return block

    def safe_stop(self) -> None:
        """Torque ramps to zero, then speed ramps to zero, then the drives are disabled.
        Idempotent and never raises."""
        if self._closed:
            return
        try:
            c = self._commands
            if c.enabled:
                self.set_commands(
                    drive_torque_nm=0.0, torque_ramp_nm_per_s=SAFE_TORQUE_RAMP_NM_PER_S
                )
                self._advance_until(lambda b: abs(b["drive_torque_cmd_nm"][-1]) < 1e-9)
                self.set_commands(speed_rpm=0.0, speed_ramp_rpm_per_s=SAFE_SPEED_RAMP_RPM_PER_S)
                self._advance_until(
                    lambda b: (
                        abs(b["speed_cmd_rpm"][-1]) < 1e-9
                        and abs(b.truth.get("speed_rpm", b["speed_rpm"])[-1]) < STOPPED_RPM
                    )
                )
            self.set_commands(drive_torque_nm=0.0, speed_rpm=0.0, enabled=False)
        except Exception:  # safe_stop must never raise; log and force the drives off
            log.exception("%s: safe stop failed; disabling the drives", self.name)
            try:
                self.sim.set_inputs(drive_torque_cmd_nm=0.0, speed_cmd_rpm=0.0, enabled=False)
                self._commands = Commands()
            except Exception:
                log.exception("%s: could not disable the drives", self.name)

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
        }

    def close(self) -> None:
        if self._closed:
            return
        self.safe_stop()
        self._closed = True

    def __enter__(self) -> SimulatedBench:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- test and demo hooks ------------------------------------------------------------------

    def inject_stale_data(self, after_s: float | None) -> None:
        """From bench time ``after_s`` on every channel reads NaN, as a dead sensor link would
        (``None`` heals it). For tests of the stale-data supervision."""
        self._stale_after_s = after_s

    # --- internals ------------------------------------------------------------------------------

    def _advance_until(self, done: Any) -> None:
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

    def _check_open(self) -> None:
        if self._closed:
            raise BenchClosed(f"bench {self.name} is closed")
