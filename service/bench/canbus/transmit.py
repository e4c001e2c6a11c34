"""The transmit side of a CAN bench: the command values as sent (:class:`Ramps`) and the thread
that sends them (:class:`Transmitter`).

The transmit thread is ours, not python-can's ``send_periodic``: on a monotonic schedule it
builds every command frame from the *current* set points (ramped here, clamped to the ratings
and signal ranges) and sends it. If the process stalls, the bus falls silent and the drive's own
command timeout trips; ``send_periodic`` would stop silently on the first send error, and on
SocketCAN the kernel would keep repeating the last torque frame. A new set point wakes the loop
at once (:meth:`Transmitter.send_now`), so a step reaches the bus within one command period. The
same thread runs the supervision (``Supervisor.check``, every ``check_period_s``) and the
safe-stop ramp.

After a stall (the pass comes longer than the shortest receive timeout after the previous one,
see ``Supervisor.check_pass``) the first frames are the safe values, never the set points of
before: the stall is judged before anything is built, and frames built before a stall that
caught the loop between building and sending them are dropped.
"""

from __future__ import annotations

import enum
import logging
import threading
import time
from collections.abc import Callable

import can

from service.bench.canbus.codec import MessageCodec
from service.bench.canbus.context import BenchContext
from service.bench.canbus.decoupler import P21, P21Params
from service.bench.canbus.history import History
from service.bench.canbus.profile import SafeStop
from service.bench.canbus.realtime import promote_current_thread
from service.bench.canbus.supervision import (
    SAFE_AT_ONCE,
    SILENCING,
    FaultLatch,
    Liveness,
    Supervisor,
)
from service.bench.commands import Commands, Setpoint, toward
from service.bench.port import BenchFault

log = logging.getLogger(__name__)


class Mode(enum.Enum):
    RUN = "run"  # set points follow command()
    STOPPING = "stopping"  # safe-stop ramp: torque to zero, then speed, then disable
    STOPPED = "stopped"  # safe values sent (drives disabled)
    SILENT = "silent"  # nothing is sent


class Ramps:
    """The command values as sent (channel units), the :class:`Mode` they follow and the
    safe-stop sequence. State only, under the bench's lock: :meth:`advance` moves it to the
    monotonic time of a transmit pass, so it runs as well on a simulated clock.

    In ``RUN`` each value moves from where it is towards its set point (clamped to what the bus
    may carry) at the set point's ramp, or jumps there for a step; a set point an update kept is
    the same object, so its ramp goes on where it was. In ``STOPPING`` the torque ramps to zero
    at ``safe_stop.torque_ramp_nm_per_s``, then the speed at ``speed_ramp_rpm_per_s``; once the
    measured shaft speed stayed within ``stopped_rpm`` for ``settle_s`` (or after
    ``max_settle_s``; with no fresh speed, ``settle_s``) the mode is ``STOPPED``.
    """

    def __init__(
        self, name: str, stop: SafeStop, clamp: Callable[[str, Setpoint], Setpoint]
    ) -> None:
        self._name = name
        self._stop = stop
        self._clamp = clamp
        self._stop_torque = Setpoint(0.0, stop.torque_ramp_nm_per_s)
        self._stop_speed = Setpoint(0.0, stop.speed_ramp_rpm_per_s)
        self.mode = Mode.STOPPED
        self.torque_nm = 0.0
        self.speed_rpm = 0.0
        self._t: float | None = None
        self._settle_since: float | None = None
        self._still_since: float | None = None
        #: set once a safe stop completed (or nothing more will be sent)
        self.stopped = threading.Event()

    def follow(self) -> None:
        """Stopped drives follow the set points again (a new command)."""
        if self.mode is Mode.STOPPED:
            self.mode = Mode.RUN
            self.stopped.clear()

    def begin_stop(self, enabled: bool) -> None:
        """Start the safe-stop ramp; drives that are not enabled are stopped at once."""
        if enabled:
            self.mode = Mode.STOPPING
            self._settle_since = None
            self._still_since = None
            self.stopped.clear()
        else:
            self.mode = Mode.STOPPED
            self.stopped.set()

    def reset(self) -> None:
        """Start over from stopped: values zero, drives disabled."""
        self.torque_nm = self.speed_rpm = 0.0
        self.mode = Mode.STOPPED
        self.stopped.set()

    def stop_at_once(self) -> None:
        """Safe values from the next frame on, without a ramp (after a process stall); nothing
        changes if nothing is sent anyway."""
        if self.mode is not Mode.SILENT:
            if self.mode is not Mode.STOPPED:
                log.warning("%s: safe values sent at once (drives disabled, no ramp)", self._name)
            self.reset()

    def stop_bound_s(self) -> float:
        """How long the safe stop from here may take, at most (with a second to spare)."""
        cfg = self._stop
        return (
            abs(self.torque_nm) / cfg.torque_ramp_nm_per_s
            + abs(self.speed_rpm) / cfg.speed_ramp_rpm_per_s
            + cfg.max_settle_s
            + 1.0
        )

    def advance(
        self,
        now: float,
        commands: Commands,
        measured_speed_rpm: Callable[[float], float | None],
    ) -> None:
        """Move the values to ``now``; ``measured_speed_rpm(now)`` is the shaft speed, ``None``
        while it is stale (asked only while the stop waits for the shaft to be still)."""
        dt = 0.0 if self._t is None else max(0.0, now - self._t)
        self._t = now
        if self.mode is Mode.RUN:
            tq = self._clamp("drive_torque_nm", commands.drive_torque_nm)
            sp = self._clamp("speed_rpm", commands.speed_rpm)
            self.torque_nm = toward(self.torque_nm, tq, dt)
            self.speed_rpm = toward(self.speed_rpm, sp, dt)
        elif self.mode is Mode.STOPPING:
            if self.torque_nm != 0.0:
                self.torque_nm = toward(self.torque_nm, self._stop_torque, dt)
            elif self.speed_rpm != 0.0:
                self.speed_rpm = toward(self.speed_rpm, self._stop_speed, dt)
            else:
                self._settle(now, measured_speed_rpm(now))

    def _settle(self, now: float, speed_rpm: float | None) -> None:
        cfg = self._stop
        if self._settle_since is None:
            self._settle_since = now
        if speed_rpm is None:
            # no speed to judge by: give the dynamometer settle_s, as if it were still
            self._still_since = self._settle_since
        elif abs(speed_rpm) > cfg.stopped_rpm:
            self._still_since = None
        elif self._still_since is None:
            self._still_since = now
        still = self._still_since is not None and now - self._still_since >= cfg.settle_s
        if still or now - self._settle_since > cfg.max_settle_s:
            self.mode = Mode.STOPPED
            self.stopped.set()
            log.info("%s: safe stop complete; drives disabled", self._name)


class Transmitter:
    """The transmit thread. :meth:`start` (again after it died: an operator reset),
    :meth:`close` once."""

    def __init__(
        self,
        ctx: BenchContext,
        ramps: Ramps,
        commands: Callable[[], Commands],
        history: History,
        liveness: Liveness,
        supervisor: Supervisor,
        faults: FaultLatch,
    ) -> None:
        self._ctx = ctx
        self._ramps = ramps
        self._commands = commands
        self._history = history
        self._live = liveness
        self._supervisor = supervisor
        self._faults = faults
        self._wake = threading.Event()
        self._send_now = False
        self._closing = False
        self._consecutive_send_errors = 0
        params = ctx.profile.p21
        #: P21 on the host (``full`` decoupling; None: the profile gives no parameters)
        self._p21 = None if params is None else P21(params)
        #: the message carrying the drive torque: sent as soon as a new regulator output came
        #: while P21 runs (the P21 path then waits for no transmit period)
        self._p21_message = ctx.profile.commands["drive_torque_nm"].message.name
        self._p21_due = False
        self.thread: threading.Thread | None = None

    @property
    def p21_params(self) -> P21Params | None:
        """The estimates P21 uses (None: the profile gives none)."""
        return None if self._p21 is None else self._p21.params

    def retune_p21(self, params: P21Params) -> None:
        """New P21 estimates (the caller holds the bench's lock)."""
        if self._p21 is None:
            self._p21 = P21(params)
        else:
            self._p21.retune(params)

    def start(self) -> None:
        self.thread = threading.Thread(
            target=self._loop, name=f"can-tx-{self._ctx.name}", daemon=True
        )
        self.thread.start()

    @property
    def alive(self) -> bool:
        return self.thread is not None and self.thread.is_alive()

    def send_now(self) -> None:
        """Send every command frame at once, not at its next period (a new set point)."""
        self._send_now = True
        self._wake.set()

    def regulator_arrived(self) -> None:
        """A new regulator output of the dynamometer came (receive thread): while P21 runs, the
        drive torque frame goes out with it now, not at its next period."""
        if self._p21 is not None and self._p21.running:
            self._p21_due = True
            self._wake.set()

    def on_fault(self, fault: BenchFault) -> None:
        """A fault was latched (lock held): after a silencing one nothing more is sent; after a
        process stall the safe values go out at once; after any other the drives ramp down,
        the first ramp frame at once."""
        ramps = self._ramps
        if fault.limit in SILENCING:
            ramps.mode = Mode.SILENT
            ramps.stopped.set()
        elif fault.limit in SAFE_AT_ONCE:
            ramps.stop_at_once()
            self._send_now = True
        elif ramps.mode is Mode.RUN:
            ramps.begin_stop(self._commands().enabled)
            self._send_now = True
        self._wake.set()

    def clear_send_errors(self) -> None:
        self._consecutive_send_errors = 0

    def close(self, timeout: float) -> None:
        self._closing = True
        self._wake.set()
        if self.thread is not None:
            self.thread.join(timeout=timeout)

    # --- the thread -----------------------------------------------------------------------

    def _loop(self) -> None:
        """Whatever the schedule raises (a frame that does not encode, an interface that raises
        something other than ``CanError``) latches ``transmit_error``: supervision ends with
        this thread, so the bench must not look healthy."""
        try:
            self._schedule()
        except Exception as exc:
            log.exception("%s: the transmit loop failed", self._ctx.name)
            self._faults.latch(
                BenchFault(
                    "transmit_error",
                    f"bench {self._ctx.name}: the transmit loop failed and ended: {exc!r}; "
                    "commands stopped",
                    t_s=self._ctx.clock.now_s(),
                )
            )

    def _schedule(self) -> None:
        ctx = self._ctx
        stats = ctx.stats
        if ctx.realtime:
            promote_current_thread()
        specs = list(ctx.profile.tx.items())
        start = time.monotonic()
        next_due = {name: start for name, _ in specs}
        check = ctx.profile.model.supervision.check_period_s
        next_check = start
        unsupervised_s = self._supervisor.unsupervised_s
        while not self._closing:
            now = time.monotonic()
            # judged before the heartbeat moves: a thread that runs meanwhile sees the stall too
            self._supervisor.check_pass(now - self._live.tx_heartbeat, now)
            self._live.tx_heartbeat = now
            if self._send_now:
                self._send_now = False
                next_due = dict.fromkeys(next_due, now)
            if self._p21_due:
                self._p21_due = False
                next_due[self._p21_message] = now
            if now >= next_check:
                self._supervisor.check(now)
                next_check = max(next_check + check, now)
            due = [(n, s) for n, s in specs if next_due[n] <= now]
            if due:
                frames = self._build_frames(now, [n for n, _ in due])
                for (name, spec), msg in zip(due, frames, strict=True):
                    if msg is not None and time.monotonic() - now <= unsupervised_s:
                        self._send(msg)  # (not a frame built before a stall: the next pass
                        # finds the stall and sends the safe values instead)
                    nd = next_due[name] + spec.period_s
                    if nd <= now:  # fell a whole period behind: skip, do not burst
                        stats["tx_overruns"] += 1
                        nd = now + spec.period_s
                    next_due[name] = nd
            wake = min(next_check, *next_due.values())
            delay = wake - time.monotonic()
            if delay > 0:
                self._wake.wait(delay)
                self._wake.clear()
            late_s = time.monotonic() - max(wake, now)
            if late_s * 1e6 > stats["tx_max_late_us"]:  # how late checks may have run
                stats["tx_max_late_us"] = round(late_s * 1e6)

    def _build_frames(self, now: float, names: list[str]) -> list[can.Message | None]:
        ctx = self._ctx
        ramps = self._ramps
        with ctx.lock:
            if ramps.mode is Mode.SILENT:
                return [None] * len(names)
            c = self._commands()
            ramps.advance(now, c, self._supervisor.measured_speed_rpm)
            mode, torque, speed = ramps.mode, ramps.torque_nm, ramps.speed_rpm
            enabled = (mode is Mode.RUN and c.enabled) or mode is Mode.STOPPING
            safe = mode is Mode.STOPPED
            ff = -torque if c.decoupling in ("p12", "full") else 0.0  # eq. (9): P12 = -1
            drive = torque  # eq. (9): mu1 = mu_c1 + P21 mu_c2 (P21 steps once per drive frame)
            if self._p21_message in names:
                drive += self._p21_nm(now, mode, c)
            if safe:
                self._history.add_sent(ctx.clock.bench_s(now), 0.0, 0.0)
            else:
                self._history.add_sent(ctx.clock.bench_s(now), torque, speed)
            overrides = {n: dict(ctx.overrides[n]) for n in names if n in ctx.overrides}
        values = {"drive_torque_nm": drive, "speed_rpm": speed, "dyno_torque_ff_nm": ff}
        out: list[can.Message | None] = []
        for name in names:
            codec: MessageCodec = ctx.codec.tx[name]
            out.append(
                codec.frame(values, enabled=enabled, safe=safe, overrides=overrides.get(name))
            )
        return out

    def _p21_nm(self, now: float, mode: Mode, c: Commands) -> float:
        """P21's contribution to the drive torque command (lock held): computed on the newest
        regulator output in ``full`` decoupling with the drives running; its last value ramps
        to zero in a safe stop; zero (and reset) otherwise. The sum is kept within the drive's
        torque rating, as the simulator's drive limits ``mu1``."""
        p21 = self._p21
        if p21 is None:
            return 0.0
        if mode is Mode.RUN and c.enabled and c.decoupling == "full":
            mu_c2 = self._supervisor.regulator_output_nm(now)
            if mu_c2 is not None:
                return p21.step(now, mu_c2)
            # no fresh regulator output: hold the last contribution (stale data faults)
            return p21.output_nm
        if mode is Mode.STOPPING:
            return p21.fade(now, self._ctx.profile.model.safe_stop.torque_ramp_nm_per_s)
        p21.reset()
        return 0.0

    def _send(self, msg: can.Message) -> None:
        ctx = self._ctx
        try:
            ctx.bus.send(msg, timeout=0.01)
        except (can.CanError, OSError) as exc:
            ctx.stats["send_errors"] += 1
            self._consecutive_send_errors += 1
            log.warning("%s: send of 0x%X failed: %s", ctx.name, msg.arbitration_id, exc)
            limit = ctx.profile.model.supervision.max_consecutive_send_errors
            if self._consecutive_send_errors >= limit:
                self._faults.latch(
                    BenchFault(
                        "send_error",
                        f"bench {ctx.name}: {self._consecutive_send_errors} send errors in a "
                        f"row (max_consecutive_send_errors {limit}); last: {exc}",
                        value=float(self._consecutive_send_errors),
                        t_s=ctx.clock.now_s(),
                    )
                )
            return
        self._consecutive_send_errors = 0
        ctx.stats["frames_sent"] += 1
        ctx.raw_log.sent(msg)
