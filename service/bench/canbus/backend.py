"""The Bench port over a CAN bus: a bench profile, python-can and cantools.

Threads (one bench, one bus):

* **transmit** (ours, not ``send_periodic``): on a monotonic schedule it builds every command
  frame from the *current* setpoints (ramped here, clamped to the ratings and signal ranges) and
  sends it. If the process stalls, the bus falls silent and the drive's own command timeout
  trips; python-can's ``send_periodic`` would stop silently on the first send error, and on
  SocketCAN the kernel would keep repeating the last torque frame. The same thread supervises:
  receive timeouts, bus state, the receive thread's liveness (every ``check_period_s``, so a dead
  receive thread is found well within 0.5 s) and runs the safe-stop ramp.
* **receive**: one ``can.Notifier`` with :class:`_Listener` (which implements ``on_error``);
  frames are decoded with ``decode_choices=False`` and kept, time-stamped on arrival with the
  monotonic clock, until ``read`` resamples them.

Bench time is monotonic time since the bench was opened (after the first frame of every
receive message arrived, or their timeouts passed). ``read(duration_s)`` waits until that span of
bench time has passed and returns a block on a regular grid (``sample_period_s``, 1 kHz in the
shipped profiles), each channel sample-and-hold from the frames received, so the engine sees the
same shape of block as from the simulator.

Faults are *latched*: until :meth:`CanBench.reset` every ``read`` raises the fault.

=================  ===========================================  =================================
limit              cause                                        commands
=================  ===========================================  =================================
``stale_data``     a receive message older than its timeout     ramp to zero (safe stop), safe
``drive_fault``    the drive's fault signal is non-zero         ramp to zero (safe stop), safe
``receive_error``  the interface raised while receiving         ramp to zero (safe stop), safe
``receive_thread`` the receive thread died                      ramp to zero (safe stop), safe
``bus_off``        bus state ERROR or a bus-off error frame     stop: nothing more is sent
``bus_error``      an error frame                               stop: nothing more is sent
``send_error``     ``max_consecutive_send_errors`` in a row     stop: nothing more is sent
``transmit_stall`` the transmit loop missed its schedule        stop: nothing more is sent
``transmit_error`` the transmit loop raised (and ended)         stop: nothing more is sent
=================  ===========================================  =================================
"""

from __future__ import annotations

import enum
import logging
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
import numpy as np
from numpy.typing import NDArray

from service.bench.base import BenchBase
from service.bench.canbus.codec import MessageCodec, ProfileCodec, rated_limits
from service.bench.canbus.profile import Profile
from service.bench.canbus.rawlog import RawLog
from service.bench.canbus.realtime import promote_current_thread
from service.bench.commands import AT_REST, Commands, CommandUpdate, Setpoint, toward
from service.bench.port import (
    CHANNELS,
    BenchError,
    BenchFault,
    SampleBlock,
    StaleData,
)

if TYPE_CHECKING:
    from service.bench.canbus.emulator import Emulator

log = logging.getLogger(__name__)

#: how long received frames are kept for ``read`` (the engine reads every 50-200 ms)
HISTORY_S = 60.0
#: the transmit loop counts as stalled when it has not run for this many of its periods
#: (and at least TX_STALL_MIN_S)
TX_STALL_PERIODS = 10.0
TX_STALL_MIN_S = 0.1
#: ``read`` waits this long past the end of its span so frames still in flight arrive
RX_LATENCY_S = 0.002
#: a transmit-loop wake-up this late may mean the whole process stalled (see _excuse_own_stall)
STALL_EXCUSE_S = 0.010
#: at most this many receive timeouts of a message are excused as the process's own stalls
#: between two of its frames (a silent device is then found within twice its timeout)
MAX_EXCUSED_TIMEOUTS = 1.0
#: error-frame id bit for bus-off (Linux SocketCAN ``CAN_ERR_BUSOFF``)
CAN_ERR_BUSOFF = 0x40

#: faults after which nothing more is sent (the bus itself is the problem)
_SILENCING = frozenset({"bus_off", "bus_error", "send_error", "transmit_stall", "transmit_error"})


class Mode(enum.Enum):
    RUN = "run"  # set points follow command()
    STOPPING = "stopping"  # safe-stop ramp: torque to zero, then speed, then disable
    STOPPED = "stopped"  # safe values sent (drives disabled)
    SILENT = "silent"  # nothing is sent


class _Series:
    """Time-stamped values of one channel, appended by the receive thread."""

    __slots__ = ("t", "v")

    def __init__(self) -> None:
        self.t: list[float] = []
        self.v: list[float] = []

    def hold(self, grid: NDArray[np.float64]) -> NDArray[np.float64]:
        """Sample and hold onto ``grid``: the last value at or before each grid time."""
        if not self.t:
            return np.full(grid.shape, np.nan)
        t = np.asarray(self.t)
        v = np.asarray(self.v)
        idx = np.searchsorted(t, grid, side="right") - 1
        out = v[np.maximum(idx, 0)]
        out[idx < 0] = np.nan
        return out

    def trim_before(self, t_s: float) -> None:
        """Drop values no longer needed to hold at ``t_s`` and later."""
        k = int(np.searchsorted(np.asarray(self.t), t_s, side="right")) - 1
        if k > 0:
            del self.t[:k]
            del self.v[:k]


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
        self._realtime = realtime
        self.bus = bus
        self._owns_bus = owns_bus
        self._on_close = list(on_close or [])
        #: the in-process emulator when opened with ``open_can_bench(..., emulate=True)``
        self.emulator: Emulator | None = None
        self.codec = ProfileCodec(profile)
        self._limits = rated_limits(profile.ratings)
        self._dt_s = profile.model.sample_period_s
        self._sup = profile.model.supervision
        self._stop_cfg = profile.model.safe_stop
        self._stop_torque = Setpoint(0.0, self._stop_cfg.torque_ramp_nm_per_s)
        self._stop_speed = Setpoint(0.0, self._stop_cfg.speed_ramp_rpm_per_s)

        self._lock = self._command_lock  # one lock: commands, ramps, received data, faults
        self._fault_event = threading.Event()
        self._stopped_event = threading.Event()
        self._wake_tx = threading.Event()
        self._closing = False

        # set points (self._commands, BenchBase) and ramp state (channel units, as sent)
        self._mode = Mode.STOPPED
        self._torque_now = 0.0
        self._speed_now = 0.0
        self._ramp_t: float | None = None
        self._settle_since: float | None = None
        self._still_since: float | None = None
        self._fault: BenchFault | None = None
        self._warned_full = False
        self._tx_now = False

        # received data
        self._series: dict[str, _Series] = {ch: _Series() for ch in profile.measurements}
        self._cmd_series = {"drive_torque_cmd_nm": _Series(), "speed_cmd_rpm": _Series()}
        self._last_rx: dict[str, float | None] = {n: None for n in profile.rx}
        #: stall time excused per receive message since its last frame (see _excuse_own_stall)
        self._rx_excused: dict[str, float] = dict.fromkeys(profile.rx, 0.0)
        self._last_counter: dict[str, int] = {}
        self._rx_names = {c.frame_id: n for n, c in self.codec.rx.items()}
        self._last_speed_rpm = math.nan
        self._history_start_s = 0.0
        self.stats: dict[str, int] = {
            "frames_received": 0,
            "frames_sent": 0,
            "malformed_frames": 0,
            "unknown_frames": 0,
            "error_frames": 0,
            "lost_frames": 0,
            "send_errors": 0,
            "receive_errors": 0,
            "tx_overruns": 0,
            "process_stalls": 0,
            "excused_stall_us": 0,
            "tx_max_late_us": 0,
        }
        self._consecutive_send_errors = 0
        self._raw_log: RawLog | None = None
        self._raw_log_path: Path | None = None
        self._raw_log_error: str | None = None

        self._t_open = time.monotonic()
        self._origin = self._t_open
        self._t_read_s = 0.0
        self._last_sample: dict[str, float] = {}
        self._tx_heartbeat = self._t_open
        self._rx_heartbeat = self._t_open
        #: the receive thread's longest gap between frames since the transmit loop last looked
        self._rx_max_gap_s = 0.0
        self._listener = _Listener(self)
        self._notifier = can.Notifier(bus, [self._listener], timeout=0.1)
        self._tx_thread = self._start_tx()
        self._wait_first_frames()

    # --- Bench port ---------------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        return self._t_read_s

    @property
    def command_period_s(self) -> float:
        return min(spec.period_s for spec in self.profile.tx.values())

    @property
    def fault(self) -> BenchFault | None:
        """The latched fault, if any (cleared only by :meth:`reset`)."""
        return self._fault

    @property
    def mode(self) -> Mode:
        return self._mode

    @property
    def last_sample(self) -> dict[str, float]:
        with self._lock:
            return dict(self._last_sample)

    def _check(self, new: Commands, update: CommandUpdate) -> None:
        if new.decoupling in ("p12", "full") and "dyno_torque_ff_nm" not in self.profile.commands:
            raise BenchError(
                f"bench {self.name}: decoupling {new.decoupling!r} needs the dynamometer torque "
                f"feed-forward, and profile {self.profile.path} maps no "
                "commands.dyno_torque_ff_nm"
            )

    def _applied(self, update: CommandUpdate) -> None:
        """Called with the lock held. The transmit loop ramps from the values it sends; a new
        set point is sent at once (not at the next period), so a step reaches the bus within
        one command period."""
        if self._mode is Mode.STOPPED and self._fault is None:
            self._mode = Mode.RUN
            self._stopped_event.clear()
        if update.changes("drive_torque_nm") or update.changes("speed_rpm"):
            self._tx_now = True
            self._wake_tx.set()
        if update.decoupling == "full" and not self._warned_full:
            self._warned_full = True
            log.warning(
                "%s: 'full' decoupling over CAN realises P12 only (the dynamometer torque "
                "feed-forward); P21 acts inside the dynamometer's speed regulator",
                self.name,
            )

    def _read(self, duration_s: float) -> SampleBlock:
        n = max(1, round(duration_s / self._dt_s))
        t0 = self._t_read_s
        t_end = t0 + n * self._dt_s
        self._raise_fault()
        while True:
            now = time.monotonic()
            remaining = self._origin + t_end + RX_LATENCY_S - now
            if remaining <= 0:
                break
            wait_s = min(remaining, 0.02)
            self._fault_event.wait(wait_s)
            # if this thread woke late, the process stalled: the transmit thread gets as long
            self._check_transmit_alive(excused_s=time.monotonic() - now - wait_s)
            self._raise_fault()
        self._check_transmit_alive()
        self._raise_fault()
        grid = t0 + self._dt_s * np.arange(1, n + 1, dtype=np.float64)
        with self._lock:
            if t0 < self._history_start_s:
                raise BenchFault(
                    "read_overrun",
                    f"bench {self.name}: read() resumed at bench time {t0:.3f} s but only "
                    f"{HISTORY_S:.0f} s of frames are kept (oldest {self._history_start_s:.3f} s)",
                    t_s=t0,
                )
            channels = {ch: s.hold(grid) for ch, s in self._series.items()}
            channels.update({ch: s.hold(grid) for ch, s in self._cmd_series.items()})
            for s in (*self._series.values(), *self._cmd_series.values()):
                s.trim_before(t_end)
            self._t_read_s = t_end
            self._last_sample = {k: float(v[-1]) for k, v in channels.items()}
        ordered = {ch: channels[ch] for ch in CHANNELS}
        ordered.update({k: v for k, v in channels.items() if k not in ordered})
        return SampleBlock(grid, ordered)

    def _safe_stop(self) -> None:
        """Torque ramps to zero, then speed, then the drives are disabled; the transmit thread
        executes the ramp and this waits for it."""
        with self._lock:
            if self._mode in (Mode.RUN, Mode.STOPPING):
                if self._mode is Mode.RUN:
                    self._begin_stop_locked()
                bound = (
                    abs(self._torque_now) / self._stop_cfg.torque_ramp_nm_per_s
                    + abs(self._speed_now) / self._stop_cfg.speed_ramp_rpm_per_s
                    + self._stop_cfg.max_settle_s
                    + 1.0
                )
            else:
                bound = 0.0
        if bound and not self._stopped_event.wait(bound):
            log.error(
                "%s: safe-stop ramp did not finish within %.1f s; stop transmitting",
                self.name,
                bound,
            )
            with self._lock:
                self._mode = Mode.SILENT
        with self._lock:
            self._commands = AT_REST
            if bound:  # the ramp took bench time, as on the simulator: skip past it
                k = math.floor(self.bench_now_s() / self._dt_s)
                self._t_read_s = max(self._t_read_s, k * self._dt_s)

    def _force_off(self) -> None:
        """Stop transmitting: the drives' own command timeouts take them to zero torque."""
        self._mode = Mode.SILENT
        self._commands = AT_REST

    def reset(self) -> None:
        """Operator reset: clear a latched fault and start over from stopped (drives disabled,
        setpoints zero, receive timeouts counted from now). A cause that persists faults
        again within its timeout."""
        self._check_open()
        if not self._rx_alive():  # restart first: the supervisor must not see the dead one
            self._notifier.stop(timeout=0.5)
            self._notifier = can.Notifier(self.bus, [self._listener], timeout=0.1)
        if not self._tx_thread.is_alive():
            self._tx_thread = self._start_tx()
        with self._lock:
            if self._fault is not None:
                log.warning("%s: operator reset clears fault %s", self.name, self._fault.limit)
            self._fault = None
            self._fault_event.clear()
            self._commands = AT_REST
            self._torque_now = self._speed_now = 0.0
            self._mode = Mode.STOPPED
            self._stopped_event.set()
            self._consecutive_send_errors = 0
            now = time.monotonic()
            self._last_rx = {n: now for n in self._last_rx}
            self._rx_excused = dict.fromkeys(self._rx_excused, 0.0)
            self._tx_heartbeat = now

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
        self._closing = True
        self._wake_tx.set()
        self._tx_thread.join(timeout=2.0)
        try:
            self._notifier.stop(timeout=1.0)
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

    # --- raw log ------------------------------------------------------------------------------

    @property
    def raw_log_path(self) -> Path | None:
        """The file of the current (or, after ``stop_raw_log``, the last) raw CAN log."""
        return self._raw_log_path

    @property
    def raw_log_error(self) -> str | None:
        """Why the current (or last) raw log stopped early, ``None`` while it records every
        frame. Latched until the next ``start_raw_log``: a run whose log stopped can say so."""
        raw = self._raw_log
        return raw.error if raw is not None else self._raw_log_error

    def start_raw_log(self, path: Path | str) -> Path:
        """Record every frame sent and received from now on to ``path`` (``.blf``/``.asc``)."""
        new = RawLog(path)
        with self._lock:
            old, self._raw_log = self._raw_log, new
            self._raw_log_path = new.path
            self._raw_log_error = None
        if old is not None:
            old.close()
        return new.path

    def stop_raw_log(self) -> Path | None:
        with self._lock:
            old, self._raw_log = self._raw_log, None
        if old is not None:
            old.close()
            with self._lock:
                self._raw_log_error = old.error
        return self._raw_log_path

    # --- internals: faults --------------------------------------------------------------------

    def bench_now_s(self) -> float:
        return time.monotonic() - self._origin

    def _latch(self, fault: BenchFault) -> None:
        with self._lock:
            if self._fault is None:
                self._fault = fault
                log.error("%s: fault %s: %s", self.name, fault.limit, fault)
            if fault.limit in _SILENCING:
                self._mode = Mode.SILENT
                self._stopped_event.set()
            elif self._mode is Mode.RUN:
                self._begin_stop_locked()
                self._tx_now = True  # the first ramp frame goes out at once
        self._fault_event.set()
        self._wake_tx.set()

    def _raise_fault(self) -> None:
        fault = self._fault
        if fault is not None:
            raise fault

    def _begin_stop_locked(self) -> None:
        if self._commands.enabled:
            self._mode = Mode.STOPPING
            self._settle_since = None
            self._still_since = None
            self._stopped_event.clear()
        else:
            self._mode = Mode.STOPPED
            self._stopped_event.set()

    def _rx_alive(self) -> bool:
        readers = getattr(self._notifier, "_readers", [])
        threads = [r for r in readers if isinstance(r, threading.Thread)]
        return all(t.is_alive() for t in threads) and not self._notifier.stopped

    def _check_transmit_alive(self, excused_s: float = 0.0) -> None:
        if self._fault is not None:
            return
        min_period = min(s.period_s for s in self.profile.tx.values())
        stall_s = max(TX_STALL_PERIODS * min_period, TX_STALL_MIN_S)
        now = time.monotonic()
        age = now - self._tx_heartbeat
        # the whole process stalled (the receive thread did not run either): not the loop's fault
        others_ran = now - self._rx_heartbeat < stall_s / 2
        if not self._tx_thread.is_alive() or (age > stall_s + max(excused_s, 0.0) and others_ran):
            self._latch(
                BenchFault(
                    "transmit_stall",
                    f"bench {self.name}: the transmit loop has not run for {age * 1e3:.0f} ms "
                    f"(limit {stall_s * 1e3:.0f} ms); commands stopped",
                    value=age,
                    t_s=self.bench_now_s(),
                )
            )

    def _supervise(self, now: float) -> None:
        if self._fault is not None:
            return  # the first fault is latched until reset()
        if not self._rx_alive():
            self._latch(
                BenchFault(
                    "receive_thread",
                    f"bench {self.name}: the CAN receive thread died "
                    f"({self._notifier.exception!r})",
                    t_s=now - self._origin,
                )
            )
        try:
            state = self.bus.state
        except NotImplementedError:
            state = can.BusState.ACTIVE
        if state is can.BusState.ERROR:
            self._latch(
                BenchFault(
                    "bus_off",
                    f"bench {self.name}: bus state is ERROR (bus-off)",
                    t_s=now - self._origin,
                )
            )
        for name, spec in self.profile.rx.items():
            last = self._last_rx[name]
            age = now - (self._t_open if last is None else last)
            excused = self._rx_excused[name]
            if age - excused > spec.timeout_s:
                what = "no frame yet" if last is None else "no frame"
                excuse = (
                    f", {excused * 1e3:.0f} ms of it excused as this process's own stalls"
                    if excused
                    else ""
                )
                self._latch(
                    StaleData(
                        f"bench {self.name}: receive message {name}: {what} for "
                        f"{age * 1e3:.0f} ms (timeout_s {spec.timeout_s * 1e3:.0f} ms{excuse})",
                        value=age,
                        t_s=now - self._origin,
                    )
                )
                break

    # --- internals: transmit ------------------------------------------------------------------

    def _start_tx(self) -> threading.Thread:
        t = threading.Thread(target=self._tx_loop, name=f"can-tx-{self.name}", daemon=True)
        t.start()
        return t

    def _tx_loop(self) -> None:
        """The transmit thread. Whatever it raises (a frame that does not encode, an interface
        that raises something other than ``CanError``) latches ``transmit_error``: supervision
        ends with this thread, so the bench must not look healthy."""
        try:
            self._tx_schedule()
        except Exception as exc:
            log.exception("%s: the transmit loop failed", self.name)
            self._latch(
                BenchFault(
                    "transmit_error",
                    f"bench {self.name}: the transmit loop failed and ended: {exc!r}; "
                    "commands stopped",
                    t_s=self.bench_now_s(),
                )
            )

    def _tx_schedule(self) -> None:
        if self._realtime:
            promote_current_thread()
        specs = list(self.profile.tx.items())
        start = time.monotonic()
        next_due = {name: start for name, _ in specs}
        check = self._sup.check_period_s
        next_check = start
        while not self._closing:
            now = time.monotonic()
            self._tx_heartbeat = now
            if self._tx_now:
                self._tx_now = False
                next_due = dict.fromkeys(next_due, now)
            if now >= next_check:
                self._supervise(now)
                next_check = max(next_check + check, now)
            due = [(n, s) for n, s in specs if next_due[n] <= now]
            if due:
                frames = self._build_frames(now, [n for n, _ in due])
                for (name, spec), msg in zip(due, frames, strict=True):
                    if msg is not None:
                        self._send(msg)
                    nd = next_due[name] + spec.period_s
                    if nd <= now:  # fell a whole period behind: skip, do not burst
                        self.stats["tx_overruns"] += 1
                        nd = now + spec.period_s
                    next_due[name] = nd
            wake = min(next_check, *next_due.values())
            delay = wake - time.monotonic()
            if delay > 0:
                self._wake_tx.wait(delay)
                self._wake_tx.clear()
            after = time.monotonic()
            late_s = after - max(wake, now)
            if late_s * 1e6 > self.stats["tx_max_late_us"]:  # how late checks may have run
                self.stats["tx_max_late_us"] = round(late_s * 1e6)
            self._excuse_own_stall(late_s, after)

    def _excuse_own_stall(self, late_s: float, now: float) -> None:
        """Time this process did not run (GIL held by a long C call, a garbage collection, the
        machine overloaded) is not evidence against the devices: the receive timeouts are
        extended by it.

        Only a stall the receive thread shared counts: its longest gap between frames since
        the transmit loop last looked must span at least half of ``late_s`` (if it kept
        receiving, the process ran and only this loop was late: a slow ``send``, say). And at
        most ``MAX_EXCUSED_TIMEOUTS`` timeouts are excused per message between two of its
        frames, so a silent device is found within twice its timeout however often the
        process stalls."""
        rx_gap_s = max(self._rx_max_gap_s, now - self._rx_heartbeat)
        self._rx_max_gap_s = 0.0
        if late_s <= STALL_EXCUSE_S or rx_gap_s < late_s / 2:
            return
        added = 0.0
        with self._lock:
            for name, spec in self.profile.rx.items():
                room = MAX_EXCUSED_TIMEOUTS * spec.timeout_s - self._rx_excused[name]
                add = min(late_s, max(room, 0.0))
                self._rx_excused[name] += add
                added = max(added, add)
            if added <= 0.0:
                return
            self.stats["process_stalls"] += 1
            self.stats["excused_stall_us"] += round(added * 1e6)
        log.warning(
            "%s: this process stalled for %.0f ms; receive timeouts extended by %.0f ms",
            self.name,
            late_s * 1e3,
            added * 1e3,
        )

    def _build_frames(self, now: float, names: list[str]) -> list[can.Message | None]:
        with self._lock:
            if self._mode is Mode.SILENT:
                return [None] * len(names)
            self._advance_ramps(now)
            mode, c = self._mode, self._commands
            torque, speed = self._torque_now, self._speed_now
            enabled = (mode is Mode.RUN and c.enabled) or mode is Mode.STOPPING
            safe = mode is Mode.STOPPED
            ff = -torque if c.decoupling in ("p12", "full") else 0.0  # eq. (9): P12 = -1
            t_b = now - self._origin
            for ch, v in (("drive_torque_cmd_nm", torque), ("speed_cmd_rpm", speed)):
                s = self._cmd_series[ch]
                s.t.append(t_b)
                s.v.append(0.0 if safe else v)
        values = {"drive_torque_nm": torque, "speed_rpm": speed, "dyno_torque_ff_nm": ff}
        out: list[can.Message | None] = []
        for name in names:
            codec: MessageCodec = self.codec.tx[name]
            out.append(codec.frame(values, enabled=enabled, safe=safe))
        return out

    def _advance_ramps(self, now: float) -> None:
        """Move the sent setpoints towards their targets (caller holds the lock)."""
        dt = 0.0 if self._ramp_t is None else max(0.0, now - self._ramp_t)
        self._ramp_t = now
        if self._mode is Mode.RUN:
            c = self._commands
            tq = self.codec.clamp_setpoint("drive_torque_nm", c.drive_torque_nm)
            sp = self.codec.clamp_setpoint("speed_rpm", c.speed_rpm)
            self._torque_now = toward(self._torque_now, tq, dt)
            self._speed_now = toward(self._speed_now, sp, dt)
        elif self._mode is Mode.STOPPING:
            cfg = self._stop_cfg
            if self._torque_now != 0.0:
                self._torque_now = toward(self._torque_now, self._stop_torque, dt)
            elif self._speed_now != 0.0:
                self._speed_now = toward(self._speed_now, self._stop_speed, dt)
            else:
                if self._settle_since is None:
                    self._settle_since = now
                if self._speed_is_stale(now):
                    # no speed to judge by: give the dynamometer settle_s, as if it were still
                    self._still_since = self._settle_since
                elif abs(self._last_speed_rpm) > cfg.stopped_rpm:
                    self._still_since = None
                elif self._still_since is None:
                    self._still_since = now
                still = self._still_since is not None and now - self._still_since >= cfg.settle_s
                if still or now - self._settle_since > cfg.max_settle_s:
                    self._mode = Mode.STOPPED
                    self._stopped_event.set()
                    log.info("%s: safe stop complete; drives disabled", self.name)

    def _speed_is_stale(self, now: float) -> bool:
        name = self.profile.measurements["speed_rpm"].message.name
        last = self._last_rx[name]
        return last is None or now - last - self._rx_excused[name] > self.profile.rx[name].timeout_s

    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg, timeout=0.01)
        except (can.CanError, OSError) as exc:
            self.stats["send_errors"] += 1
            self._consecutive_send_errors += 1
            log.warning("%s: send of 0x%X failed: %s", self.name, msg.arbitration_id, exc)
            limit = self._sup.max_consecutive_send_errors
            if self._consecutive_send_errors >= limit:
                self._latch(
                    BenchFault(
                        "send_error",
                        f"bench {self.name}: {self._consecutive_send_errors} send errors in a "
                        f"row (max_consecutive_send_errors {limit}); last: {exc}",
                        value=float(self._consecutive_send_errors),
                        t_s=self.bench_now_s(),
                    )
                )
            return
        self._consecutive_send_errors = 0
        self.stats["frames_sent"] += 1
        raw = self._raw_log
        if raw is not None:
            msg.timestamp = time.time()
            msg.is_rx = False
            raw.write(msg)

    # --- internals: receive -------------------------------------------------------------------

    def _on_frame(self, msg: can.Message) -> None:
        now = time.monotonic()
        gap_s = now - self._rx_heartbeat
        if gap_s > self._rx_max_gap_s:
            self._rx_max_gap_s = gap_s
        self._rx_heartbeat = now
        raw = self._raw_log
        if raw is not None:
            raw.write(msg)
        if msg.is_error_frame:
            self.stats["error_frames"] += 1
            bus_off = bool(msg.arbitration_id & CAN_ERR_BUSOFF)
            self._latch(
                BenchFault(
                    "bus_off" if bus_off else "bus_error",
                    f"bench {self.name}: error frame 0x{msg.arbitration_id:X} "
                    f"data {bytes(msg.data).hex() or '-'}" + (" (bus-off)" if bus_off else ""),
                    value=float(msg.arbitration_id),
                    t_s=now - self._origin,
                )
            )
            return
        if msg.is_remote_frame:
            return
        name = self._rx_names.get(msg.arbitration_id)
        if name is None:
            self.stats["unknown_frames"] += 1
            return
        codec = self.codec.rx[name]
        try:
            if bool(msg.is_extended_id) != bool(codec.message.is_extended_frame):
                raise ValueError("id format differs from the DBC")
            frame = codec.decode(msg.data)
        except ValueError as exc:
            self.stats["malformed_frames"] += 1
            log.debug("%s: malformed frame ignored: %s", self.name, exc)
            return
        self.stats["frames_received"] += 1
        fault_code = 0.0
        with self._lock:
            t_b = now - self._origin
            for ch, v in frame.channels.items():
                s = self._series[ch]
                s.t.append(t_b)
                s.v.append(v)
            self._last_rx[name] = now
            self._rx_excused[name] = 0.0
            if frame.counter is not None:
                last = self._last_counter.get(name)
                if last is not None:
                    self.stats["lost_frames"] += (frame.counter - last - 1) % codec.counter_modulo
                self._last_counter[name] = frame.counter
            if "speed_rpm" in frame.channels:
                self._last_speed_rpm = frame.channels["speed_rpm"]
            fault_code = frame.channels.get("fault_code", 0.0)
            if self.stats["frames_received"] % 1024 == 0:
                first = next(iter(self._series.values())).t
                if first and first[-1] - first[0] > 1.5 * HISTORY_S:
                    self._drop_history_locked(t_b - HISTORY_S)
        if fault_code:
            self._latch(
                BenchFault(
                    "drive_fault",
                    f"bench {self.name}: {name} reports fault code {fault_code:g}",
                    value=fault_code,
                    t_s=t_b,
                )
            )

    def _drop_history_locked(self, before_s: float) -> None:
        for s in (*self._series.values(), *self._cmd_series.values()):
            s.trim_before(before_s)
        self._history_start_s = max(self._history_start_s, before_s)

    def _on_rx_error(self, exc: Exception) -> None:
        self.stats["receive_errors"] += 1
        self._latch(
            BenchFault(
                "receive_error",
                f"bench {self.name}: receiving failed: {exc!r}",
                t_s=self.bench_now_s(),
            )
        )
        if not isinstance(exc, can.CanError):
            raise exc  # not an interface error: let the receive thread die (liveness check)

    def _wait_first_frames(self) -> None:
        """Bench time starts once every receive message has been seen (or timed out)."""
        deadline = self._t_open + max(s.timeout_s for s in self.profile.rx.values())
        while time.monotonic() < deadline:
            if all(t is not None for t in self._last_rx.values()) or self._fault is not None:
                break
            self._fault_event.wait(0.001)
        with self._lock:
            shift = time.monotonic() - self._t_open
            self._origin = self._t_open + shift
            for s in (*self._series.values(), *self._cmd_series.values()):
                s.t = [t - shift for t in s.t]


class _Listener(can.Listener):
    """The Notifier's one listener: decode, store, supervise (``on_error``)."""

    def __init__(self, bench: CanBench) -> None:
        self.bench = bench
        self._promoted: set[int] = set()

    def on_message_received(self, msg: can.Message) -> None:
        if self.bench._realtime:
            ident = threading.get_ident()
            if ident not in self._promoted:  # the Notifier's thread: promote it once
                self._promoted.add(ident)
                promote_current_thread()
        self.bench._on_frame(msg)

    def on_error(self, exc: Exception) -> None:
        self.bench._on_rx_error(exc)

    def stop(self) -> None:
        pass
