"""The Bench port over a CAN bus: a bench profile, python-can and cantools.

:class:`CanBench` is the façade; its parts, one concern each:

* ``transmit.py``: the command values as sent (set points ramped, clamped to the ratings and
  signal ranges; the safe-stop ramp) and the **transmit** thread (ours, not ``send_periodic``)
  that sends them on a monotonic schedule and also runs the supervision;
* ``receive.py``: the **receive** thread, one ``can.Notifier`` with one listener (which
  implements ``on_error``); frames are decoded with ``decode_choices=False`` and kept,
  time-stamped on arrival with the monotonic clock;
* ``history.py``: what was received and sent, on bench time, until ``read`` resamples it;
* ``supervision.py``: receive timeouts, stalls of the process, thread liveness, bus state,
  the fault latch, and the table of limits (which faults ramp down, which silence the bus);
* ``context.py``: what they share (bus, lock, clock, counters, raw log).

Bench time is monotonic time since the bench was opened (after the first frame of every
receive message arrived, or their timeouts passed). ``read(duration_s)`` waits until that span of
bench time has passed and returns a block on a regular grid (``sample_period_s``, 1 kHz in the
shipped profiles), each channel sample-and-hold from the frames received, so the engine sees the
same shape of block as from the simulator.

Faults are *latched*: until :meth:`CanBench.reset` every ``read`` raises the fault.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
import numpy as np

from service.bench.base import BenchBase
from service.bench.canbus.codec import ProfileCodec
from service.bench.canbus.context import STATS, BenchClock, BenchContext
from service.bench.canbus.decoupler import P21Params
from service.bench.canbus.history import HISTORY_S, History
from service.bench.canbus.profile import Profile, watched
from service.bench.canbus.protocol import Step, run_sequence
from service.bench.canbus.protocol_runtime import BusPort, Poller, SignalBoard
from service.bench.canbus.rawlog import RawLogSlot
from service.bench.canbus.receive import Receiver
from service.bench.canbus.resolution import profile_resolution
from service.bench.canbus.supervision import FaultLatch, Liveness, Supervisor
from service.bench.canbus.transmit import Mode, Ramps, Transmitter
from service.bench.commands import AT_REST, Commands, CommandUpdate
from service.bench.features import check_decoupler_estimates
from service.bench.port import CHANNELS, BenchError, BenchFault, ChannelResolution, SampleBlock
from service.bench.sensors import SensorSpec

if TYPE_CHECKING:
    from service.bench.canbus.emulator import Emulator

__all__ = ["CanBench", "Mode"]

log = logging.getLogger(__name__)

#: ``read`` waits this long past the end of its span so frames still in flight arrive
RX_LATENCY_S = 0.002


class CanBench(BenchBase):
    """A Bench on a CAN bus, described by a resolved :class:`Profile`.

    ``bus`` is any python-can bus (``virtual`` in tests and with the emulator). The bench owns
    it (``shutdown`` on close) unless ``owns_bus=False``. ``on_close`` callbacks run after the
    bus is released (the factory stops the in-process emulator there).
    """

    kind = "can"

    def __init__(
        self,
        profile: Profile,
        bus: can.BusABC,
        *,
        name: str | None = None,
        owns_bus: bool = True,
        on_close: list[Callable[[], None]] | None = None,
        realtime: bool = False,
    ) -> None:
        super().__init__(name or profile.name, profile.ratings)
        self.profile = profile
        self.bus = bus
        self._owns_bus = owns_bus
        self._on_close = list(on_close or [])
        #: the in-process emulator when opened with ``open_can_bench(..., emulate=True)``
        self.emulator: Emulator | None = None
        self.codec = ProfileCodec(profile)
        #: the bounds of the run's calibration certificates, per channel (``certify_sensors``)
        self._certified: dict[str, SensorSpec] = {}
        #: counters (``context.STATS``), updated by the bench's threads
        self.stats: dict[str, int] = dict.fromkeys(STATS, 0)
        self._dt_s = profile.model.sample_period_s
        self._lock = self._command_lock  # one lock: commands, ramps, received data, faults
        self._t_read_s = 0.0
        self._last_sample: dict[str, float] = {}

        ctx = self._ctx = BenchContext(
            name=self.name,
            profile=profile,
            codec=self.codec,
            bus=bus,
            lock=self._lock,
            clock=BenchClock(),
            stats=self.stats,
            raw_log=RawLogSlot(),
            realtime=realtime,
        )
        self._faults = FaultLatch(self.name, self._lock)
        # a channel the bench does not have stays empty: NaN in every block
        self._history = History([*profile.measurements, *sorted(profile.unavailable)])
        self._liveness = Liveness(watched(profile), ctx.clock.t_open)
        self._rx = Receiver(ctx, self._history, self._liveness, self._faults)
        self._supervisor = Supervisor(ctx, self._liveness, self._faults, self._rx)
        self._rx.on_gap = self._supervisor.frame_gap
        # set points: self._commands (BenchBase); the values as sent: self._ramps
        self._ramps = Ramps(self.name, profile.model.safe_stop, self.codec.clamp_setpoint)
        self._tx = Transmitter(
            ctx,
            self._ramps,
            lambda: self._commands,
            self._history,
            self._liveness,
            self._supervisor,
            self._faults,
        )
        self._faults.on_latch(self._tx.on_fault)
        self._rx.on_regulator = self._tx.regulator_arrived
        # the device protocol (protocol.py): raw signals for its waits, polls, its sequences
        protocol = profile.protocol
        self._board = SignalBoard(ctx, protocol.watched)
        self._rx.on_payload = self._board.on_payload
        silent = lambda: self._ramps.mode is Mode.SILENT  # noqa: E731
        self._port = BusPort(ctx, self._faults, self._board, self._tx.send_now, silent)
        self._poller = Poller(ctx, protocol, silent)
        #: the start-up sequence ran (and the shut-down sequence has not since)
        self._started = False
        self._rx.starting_up = bool(protocol.startup)  # until the start-up below ran
        self._rx.start()
        self._tx.start()
        self._poller.start()
        self._wait_first_frames()
        self._start_up()

    # --- Bench port ---------------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        return self._t_read_s

    @property
    def unavailable_channels(self) -> frozenset[str]:
        """Measured channels this bench does not have (``features.PartialChannels``)."""
        return self.profile.unavailable

    def decoupling_missing(self, mode: str) -> list[str]:
        """What the profile lacks for decoupling ``mode`` (``features.PartialDecoupling``)."""
        return self.profile.decoupling_missing(mode)

    @property
    def decoupler_estimates(self) -> tuple[float, float, float, float]:
        """(J_M, B_M, J_DN, B_D) the host's P21 uses (``features.DecouplerTuning``); NaN where
        the profile gives no ``decoupling:`` estimates and none were set."""
        with self._lock:
            p = self._tx.p21_params
        return (math.nan,) * 4 if p is None else (p.j_m, p.b_m, p.j_dn, p.b_d)

    def set_decoupler_estimates(self, j_m: float, b_m: float, j_dn: float, b_d: float) -> None:
        """P21's estimates from the next transmit pass on (``features.DecouplerTuning``)."""
        check_decoupler_estimates(j_m, b_m, j_dn, b_d)
        with self._lock:
            self._tx.retune_p21(P21Params(float(j_m), float(b_m), float(j_dn), float(b_d)))

    @property
    def command_period_s(self) -> float:
        return min(spec.period_s for spec in self.profile.tx.values())

    @property
    def fault(self) -> BenchFault | None:
        """The latched fault, if any (cleared only by :meth:`reset`)."""
        return self._faults.fault

    @property
    def mode(self) -> Mode:
        return self._ramps.mode

    @property
    def resolution(self) -> dict[str, ChannelResolution]:
        """Step and period of each measured channel (``features.Resolution``; see
        ``canbus.resolution.profile_resolution``)."""
        return profile_resolution(self.profile)

    @property
    def last_sample(self) -> dict[str, float]:
        with self._lock:
            return dict(self._last_sample)

    def command(self, update: CommandUpdate) -> None:
        """As the port says; enabling the drives first runs the protocol's start-up sequence
        if it has not run since the last safe stop, and after them its ``enable`` sequence
        (outside the lock: the transmit and receive threads go on). A failing step latches a
        ``protocol`` fault and raises it."""
        enabling = update.enabled is True and not self._commands.enabled
        if enabling and not self._started:
            self._check_open()
            self._start_up()
            self._faults.raise_if_latched()
        super().command(update)
        if enabling and self.profile.protocol.enable:
            self._run_protocol("enable", self.profile.protocol.enable)
            self._faults.raise_if_latched()

    def _start_up(self) -> None:
        """The start-up sequence (the bench is stopped: drives disabled); read() goes on from
        its end, as after a safe stop."""
        try:
            if self._faults.fault is None:
                self._rx.starting_up = True  # a drive fault reported now is what it clears
                self._started = self._run_protocol("startup", self.profile.protocol.startup)
        finally:
            self._rx.starting_up = False
        with self._lock:
            self._t_read_s = max(self._t_read_s, self._grid_at(self.bench_now_s()))

    def _run_protocol(self, phase: str, steps: tuple[Step, ...]) -> bool:
        """Run one of the protocol's sequences; ``False`` if a step failed (its fault is
        latched) or a fault was latched meanwhile."""
        self._port.begin()
        try:
            run_sequence(steps, self._port, bench=self.name, profile=str(self.profile.path))
        except BenchFault as fault:
            if fault.t_s is None:
                fault.t_s = self.bench_now_s()
            self._faults.latch(fault)
            return False
        return True

    def _check(self, new: Commands, update: CommandUpdate) -> None:
        missing = self.decoupling_missing(new.decoupling)
        if missing:
            raise BenchError(
                f"bench {self.name}: decoupling {new.decoupling!r} cannot be realised: profile "
                f"{self.profile.path} has no {'; no '.join(missing)}"
            )

    def _applied(self, update: CommandUpdate) -> None:
        """Called with the lock held. The transmit loop ramps from the values it sends; a new
        set point is sent at once (not at the next period), so a step reaches the bus within
        one command period."""
        if self._faults.fault is None:
            self._ramps.follow()
        if update.changes("drive_torque_nm") or update.changes("speed_rpm"):
            self._tx.send_now()

    def _read(self, duration_s: float) -> SampleBlock:
        n = max(1, round(duration_s / self._dt_s))
        t0 = self._t_read_s
        t_end = t0 + n * self._dt_s
        faults = self._faults
        faults.raise_if_latched()
        supervisor = self._supervisor
        late_s = 0.0
        while True:
            now = time.monotonic()
            remaining = self._ctx.clock.origin + t_end + RX_LATENCY_S - now
            if remaining <= 0:
                break
            wait_s = min(remaining, 0.02)
            faults.event.wait(wait_s)
            # woke this late: this thread (and perhaps the whole process) did not run meanwhile
            late_s = time.monotonic() - now - wait_s
            supervisor.check_transmit(self._tx.alive, late_s)
            faults.raise_if_latched()
        # the last look before the block goes out: the loop runs and every message is fresh
        # (after a stall of the process, whichever thread runs first latches it: here too)
        supervisor.check_transmit(self._tx.alive, late_s)
        supervisor.check_ages(time.monotonic())
        faults.raise_if_latched()
        grid = t0 + self._dt_s * np.arange(1, n + 1, dtype=np.float64)
        with self._lock:
            if t0 < self._history.start_s:
                raise BenchFault(
                    "read_overrun",
                    f"bench {self.name}: read() resumed at bench time {t0:.3f} s but only "
                    f"{HISTORY_S:.0f} s of frames are kept (oldest {self._history.start_s:.3f} s)",
                    t_s=t0,
                )
            channels, fresh = self._history.hold(grid, t0)
            self._history.trim_before(t_end)
            self._t_read_s = t_end
            self._last_sample = {k: float(v[-1]) for k, v in channels.items()}
        ordered = {ch: channels[ch] for ch in CHANNELS}
        ordered.update({k: v for k, v in channels.items() if k not in ordered})
        return SampleBlock(grid, ordered, fresh=fresh)

    def _safe_stop(self) -> None:
        """Torque ramps to zero, then speed, then the drives are disabled; the transmit thread
        executes the ramp and this waits for it."""
        ramps = self._ramps
        with self._lock:
            if ramps.mode in (Mode.RUN, Mode.STOPPING):
                if ramps.mode is Mode.RUN:
                    ramps.begin_stop(self._commands.enabled)
                bound = ramps.stop_bound_s()
            else:
                bound = 0.0
        if bound and not ramps.stopped.wait(bound):
            log.error(
                "%s: safe-stop ramp did not finish within %.1f s; stop transmitting",
                self.name,
                bound,
            )
            with self._lock:
                ramps.mode = Mode.SILENT
        shut_down = self._started and ramps.mode is Mode.STOPPED
        if shut_down and self.profile.protocol.shutdown:  # a failing step is latched, not raised
            self._run_protocol("shutdown", self.profile.protocol.shutdown)
        self._started = self._started and not shut_down
        with self._lock:
            self._commands = AT_REST
            if bound or shut_down:  # the ramp took bench time, as on the simulator: skip it
                self._t_read_s = max(self._t_read_s, self._grid_at(self.bench_now_s()))

    def _force_off(self) -> None:
        """Stop transmitting: the drives' own command timeouts take them to zero torque."""
        self._ramps.mode = Mode.SILENT
        self._commands = AT_REST

    def reset(self) -> None:
        """Operator reset: clear a latched fault and start over from stopped (drives disabled,
        setpoints zero, receive timeouts counted from now). Nothing received before the reset
        is data for after it (what queued up during a stall, the values held through a
        silence): reads go on from the reset, and it returns once every receive message has
        been seen again, as when the bench opened. A cause that persists faults again within
        its timeout."""
        self._check_open()
        if not self._rx.alive():  # restart first: the supervisor must not see the dead one
            self._rx.restart()
        if not self._tx.alive:
            self._tx.start()
        with self._lock:
            if self._faults.fault is not None:
                log.warning(
                    "%s: operator reset clears fault %s", self.name, self._faults.fault.limit
                )
            self._faults.clear()
            self._commands = AT_REST
            self._ramps.reset()
            self._tx.clear_send_errors()
            now = time.monotonic()
            self._liveness.restart(now)
            self._history.clear()
            self._rx.forget_fault_words()
            self._history.add_sent(self._ctx.clock.bench_s(now), 0.0, 0.0)
            self._t_read_s = max(self._t_read_s, self._grid_at(self._ctx.clock.bench_s(now)))
            self._last_sample = {}
            self._board.clear()
            self._ctx.overrides.clear()
            self._started = False
            self._rx.starting_up = bool(self.profile.protocol.startup)
        self._wait_seen(deadline=now + max(s.timeout_s for s in self.profile.rx.values()))
        with self._lock:
            self._t_read_s = max(self._t_read_s, self._grid_at(self.bench_now_s()))
        self._start_up()

    @property
    def sensor_specs(self) -> dict[str, SensorSpec]:
        """The profile's declared sensor error bounds (``features.DeclaredSensors``), with those
        of the run's calibration certificates in their place (``certify_sensors``)."""
        return {**self.profile.model.sensors, **self._certified}

    def certify_sensors(self, specs: Mapping[str, SensorSpec]) -> None:
        """The bounds of the run's calibration certificates replace the profile's, per channel
        (``features.CertifiedSensors``)."""
        self._certified = dict(specs)

    def snapshot(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "name": self.name,
            "ratings": self.ratings.model_dump(),
            "profile": self.profile.snapshot(),
            "interface": type(self.bus).__name__,
            "channel": str(getattr(self.bus, "channel_info", "")),
        }

    def _release(self) -> None:
        self._poller.stop(timeout=1.0)
        self._tx.close(timeout=2.0)
        try:
            self._rx.stop(timeout=1.0)
        except Exception:
            log.exception("%s: stopping the receive thread failed", self.name)
        self.stop_raw_log()
        if self._owns_bus:
            try:
                self.bus.shutdown()
            except Exception:
                log.exception("%s: bus shutdown failed", self.name)
        for cb in self._on_close:
            try:
                cb()
            except Exception:
                log.exception("%s: close callback failed", self.name)

    def bench_now_s(self) -> float:
        """Bench time now (the last ``read`` may be behind it)."""
        return self._ctx.clock.now_s()

    # --- test and demo hooks ------------------------------------------------------------------

    def inject_stale_data(self, after_s: float | None) -> None:
        """From bench time ``after_s`` on the emulated devices stop sending (``None`` heals),
        as a dead link would. Only with the in-process emulator (``emulate=True``)."""
        if self.emulator is None:
            raise BenchError(f"bench {self.name}: inject_stale_data needs the emulator")
        emulator = self.emulator
        if after_s is None:
            emulator.unsilence()
            return
        delay = after_s - self.bench_now_s()
        if delay <= 0:
            emulator.silence()
        else:
            timer = threading.Timer(delay, emulator.silence)
            timer.daemon = True
            timer.start()

    # --- raw log (features.RawLogging) --------------------------------------------------------

    @property
    def raw_log_path(self) -> Path | None:
        """The file of the current (or, after ``stop_raw_log``, the last) raw CAN log."""
        return self._ctx.raw_log.path

    @property
    def raw_log_error(self) -> str | None:
        """Why the current (or last) raw log stopped early, ``None`` while it records every
        frame. Latched until the next ``start_raw_log``: a run whose log stopped can say so."""
        return self._ctx.raw_log.error

    def start_raw_log(self, path: Path | str) -> Path:
        """Record every frame sent and received from now on to ``path`` (``.blf``/``.asc``)."""
        return self._ctx.raw_log.start(path)

    def stop_raw_log(self) -> Path | None:
        return self._ctx.raw_log.stop()

    # --- internals ----------------------------------------------------------------------------

    def _grid_at(self, t_s: float) -> float:
        """The last time of the sample grid at or before bench time ``t_s``."""
        return math.floor(t_s / self._dt_s) * self._dt_s

    def _wait_seen(self, deadline: float) -> None:
        """Until every receive message has been seen, a fault latched, or ``deadline``."""
        while time.monotonic() < deadline:
            if self._liveness.all_seen() or self._faults.fault is not None:
                break
            self._faults.event.wait(0.001)

    def _wait_first_frames(self) -> None:
        """Bench time starts once every receive message has been seen (or timed out)."""
        clock = self._ctx.clock
        self._wait_seen(clock.t_open + max(s.timeout_s for s in self.profile.rx.values()))
        with self._lock:
            shift = time.monotonic() - clock.t_open
            clock.origin = clock.t_open + shift
            self._history.shift(shift)
