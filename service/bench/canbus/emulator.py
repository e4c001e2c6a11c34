"""The emulated bench: the simulated test bed behind a bench profile, on any python-can bus.

It plays the drive inverter, the dynamometer drive and the torque/speed transducer: it decodes
the profile's *transmit* messages (the commands), advances :class:`sim.Simulator` in real time
and encodes the profile's *receive* messages (the measurements) at their periods, with rolling
counters where the profile has them.

Like a real inverter it has its own command timeout (``emulator.command_timeout_s`` in the
profile): if no fresh command frame arrives for that long (a frame whose rolling counter did not
advance is not fresh), the drive torque goes to zero and ``drive_state`` reports
``COMMAND_TIMEOUT`` until command frames resume.

Decoupling: a dynamometer torque feed-forward equal to ``-mu_c1`` (what the backend sends in
``p12`` mode, eq. (9) with ``P12 = -1``) is the simulator's ``p12`` mode, so the physics is
exactly the simulator's; any other feed-forward value is applied as the disturbance torque
``T_F`` (eq. 2), i.e. without the dynamometer's torque lag.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import can

from service.bench.canbus.codec import FrameError, MessageCodec, ProfileCodec
from service.bench.canbus.profile import Profile
from service.bench.canbus.realtime import limit_blas_threads, promote_current_thread
from sim import SimParams, Simulator

log = logging.getLogger(__name__)

#: a loop wake-up this late may mean the process stalled; command frames could not come
STALL_EXCUSE_S = 0.010
#: at most this many command timeouts are excused as the process's own stalls between two
#: fresh command frames (a silent sender then trips the timeout within twice its length)
MAX_EXCUSED_TIMEOUTS = 1.0

#: drive_state codes the emulator reports (the shipped DBCs name them in VAL_ tables)
DISABLED, ENABLED, COMMAND_TIMEOUT, FAULT = 0, 1, 2, 3

SimParamsLike = SimParams | Mapping[str, Any] | str | Path | None


def make_params(params: SimParamsLike) -> SimParams:
    if params is None:
        return SimParams()
    if isinstance(params, SimParams):
        return params
    if isinstance(params, str | Path):
        return SimParams.load(params)
    return SimParams.from_mapping(dict(params))


class Emulator:
    """Run with ``start()``/``stop()`` or as a context manager. Thread: ``can-emulator``."""

    def __init__(
        self,
        profile: Profile,
        bus: can.BusABC,
        *,
        params: SimParamsLike = None,
        seed: int = 0,
        noise: bool = True,
        owns_bus: bool = True,
        realtime: bool = True,
    ) -> None:
        self.profile = profile
        self._realtime = realtime
        self.bus = bus
        self._owns_bus = owns_bus
        self.params = make_params(params)
        self.sim = Simulator(self.params, seed=seed, noise=noise, dt_s=1e-3)
        codec = ProfileCodec(profile)  # its own counters, independent of the backend's
        self._cmd = codec.tx_by_id
        self._meas = codec.rx
        self._settings = profile.model.emulator
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # command state, as decoded
        self._values: dict[str, float] = {"drive_torque_nm": 0.0, "speed_rpm": 0.0}
        self._enabled_by_msg: dict[int, bool] = {
            fid: False for fid, c in self._cmd.items() if c.enables
        }
        self._last_counter: dict[int, int] = {}
        self._last_fresh: float | None = None
        self._excused_s = 0.0  # stall time excused since the last fresh command frame
        self.command_timed_out = False
        self._fault_code = 0.0
        self._silent_ids: set[int] | None = None  # None: all talk; empty set: all silent
        self._latest: dict[str, float] = {}
        self._state = DISABLED
        self.stats: dict[str, int] = {
            "command_frames": 0,
            "stale_counter_frames": 0,
            "malformed_frames": 0,
            "command_timeouts": 0,
            "frames_sent": 0,
            "send_errors": 0,
            "process_stalls": 0,
        }
        tq = profile.commands["drive_torque_nm"]
        ff = profile.commands.get("dyno_torque_ff_nm")
        self._ff_tol = abs(tq.signal.scale * tq.scale) + (
            abs(ff.signal.scale * ff.scale) if ff else 0.0
        )

    # --- control ------------------------------------------------------------------------------

    def start(self) -> Emulator:
        if self._thread is None:
            limit_blas_threads()
            self._thread = threading.Thread(target=self._loop, name="can-emulator", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._owns_bus:
            try:
                self.bus.shutdown()
            except Exception:
                log.exception("emulator: bus shutdown failed")

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def silence(self, messages: list[str] | None = None) -> None:
        """Stop sending the named receive messages (all of them with ``None``): a dead link."""
        with self._lock:
            self._silent_ids = (
                set() if messages is None else {self._meas[m].frame_id for m in messages}
            )

    def unsilence(self) -> None:
        with self._lock:
            self._silent_ids = None

    def inject_fault(self, code: float) -> None:
        """Report ``code`` in the fault signal (0 clears it); the drive stops producing torque."""
        with self._lock:
            self._fault_code = float(code)

    @property
    def latest(self) -> dict[str, float]:
        with self._lock:
            return dict(self._latest)

    # --- loop ---------------------------------------------------------------------------------

    def _loop(self) -> None:
        if self._realtime:
            promote_current_thread()
        dt = self.sim.dt_s
        tick = self._settings.tick_s
        t0 = time.monotonic()
        done = 0
        next_due = {name: t0 for name in self._meas}
        specs = self.profile.rx
        while not self._stop.is_set():
            self._drain()
            now = time.monotonic()
            self._apply_commands(now)
            target = math.floor((now - t0) / dt) + 1  # lead by one sample: never send empty
            if target > done:
                blk = self.sim.advance((target - done) * dt)
                done = target
                with self._lock:
                    self._latest = {k: float(v[-1]) for k, v in blk.channels.items()}
            for name, codec in self._meas.items():
                if next_due[name] <= now:
                    self._send(codec)
                    nd = next_due[name] + specs[name].period_s
                    next_due[name] = nd if nd > now else now + specs[name].period_s
            wake = min(now + tick, *next_due.values())
            delay = wake - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            late = time.monotonic() - max(wake, now)
            if late > STALL_EXCUSE_S and self._last_fresh is not None:
                self._excuse_stall(late)

    def _excuse_stall(self, late_s: float) -> None:
        """This loop woke ``late_s`` late. If command frames came meanwhile (they are drained
        first), the sender ran and nothing is excused. If none came, the whole process (which
        also runs the backend) may have stalled: that is not the drive's business, so the
        command timeout is extended by it, by at most ``MAX_EXCUSED_TIMEOUTS`` timeouts between
        two fresh frames (a sender that is really silent is still found)."""
        before = self.stats["command_frames"]
        self._drain()
        if self.stats["command_frames"] != before or self._last_fresh is None:
            return
        room = MAX_EXCUSED_TIMEOUTS * self._settings.command_timeout_s - self._excused_s
        add = min(late_s, max(room, 0.0))
        if add > 0.0:
            self._last_fresh += add
            self._excused_s += add
            self.stats["process_stalls"] += 1

    def _drain(self) -> None:
        while True:
            try:
                msg = self.bus.recv(0)
            except can.CanError as exc:
                log.warning("emulator: receive failed: %s", exc)
                return
            if msg is None:
                return
            self._on_command(msg)

    def _on_command(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame:
            return
        codec: MessageCodec | None = self._cmd.get(msg.arbitration_id)
        if codec is None:
            return
        try:
            frame = codec.decode(msg.data)
        except FrameError:
            self.stats["malformed_frames"] += 1
            return
        fid = msg.arbitration_id
        if frame.counter is not None:
            if self._last_counter.get(fid) == frame.counter:
                self.stats["stale_counter_frames"] += 1
                return  # a repeated frame is not a fresh command
            self._last_counter[fid] = frame.counter
        self.stats["command_frames"] += 1
        self._values.update(frame.channels)
        if frame.enabled is not None:
            self._enabled_by_msg[fid] = frame.enabled
        self._last_fresh = time.monotonic()
        self._excused_s = 0.0

    def _apply_commands(self, now: float) -> None:
        timed_out = (
            self._last_fresh is not None
            and now - self._last_fresh > self._settings.command_timeout_s
        )
        if timed_out and not self.command_timed_out:
            self.stats["command_timeouts"] += 1
            log.warning("emulator: command timeout; drive torque to zero")
        self.command_timed_out = timed_out
        enabled = bool(self._enabled_by_msg) and all(self._enabled_by_msg.values())
        torque = self._values.get("drive_torque_nm", 0.0)
        ff = self._values.get("dyno_torque_ff_nm", 0.0)
        if timed_out or self._fault_code:
            torque, ff = 0.0, 0.0
        kwargs: dict[str, Any] = {}
        if abs(ff) <= 1e-12:
            kwargs.update(decoupling="none" if torque else None, t_f_nm=0.0)
        elif abs(ff + torque) <= self._ff_tol:
            kwargs.update(decoupling="p12", t_f_nm=0.0)  # mu2 = P12 * mu_c1 + mu_c2, eq. (9)
        else:
            kwargs.update(decoupling="none", t_f_nm=ff)  # eq. (2): T_F
        self.sim.set_inputs(
            drive_torque_cmd_nm=torque,
            speed_cmd_rpm=self._values.get("speed_rpm", 0.0),
            torque_ramp_nm_per_s=None,
            speed_ramp_rpm_per_s=None,
            enabled=enabled,
            **kwargs,
        )
        self._state = (
            FAULT
            if self._fault_code
            else COMMAND_TIMEOUT
            if timed_out
            else ENABLED
            if enabled
            else DISABLED
        )

    def _send(self, codec: MessageCodec) -> None:
        with self._lock:
            silent = self._silent_ids
            if silent is not None and (not silent or codec.frame_id in silent):
                return
            values = dict(self._latest)
            values["drive_state"] = float(self._state)
            values["fault_code"] = self._fault_code
        try:
            self.bus.send(codec.frame(values), timeout=0.01)
            self.stats["frames_sent"] += 1
        except can.CanError as exc:
            self.stats["send_errors"] += 1
            log.debug("emulator: send failed: %s", exc)
