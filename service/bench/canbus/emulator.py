"""The emulated bench: the simulated test bed behind a bench profile, on any python-can bus.

It plays the drive inverter, the dynamometer drive and the torque/speed transducer: it decodes
the profile's *transmit* messages (the commands), advances :class:`sim.Simulator` in real time
and encodes the profile's *receive* messages (the measurements) at their periods, with rolling
counters where the profile has them.

Like real drives, the two emulated drives have their own command timeout
(``emulator.command_timeout_s`` in the profile), each on its own command message: the one that
carries ``drive_torque_nm`` for the drive, the one that carries ``speed_rpm`` for the
dynamometer. If no fresh frame of it arrives for that long (a frame whose rolling counter did
not advance is not fresh), the drive's torque goes to zero and ``drive_state`` reports
``COMMAND_TIMEOUT``; the dynamometer drops its torque feed-forward and ramps its speed to zero
at ``emulator.dyno_stop_ramp_rpm_per_s``. Both follow their commands again once fresh frames
come. The timeouts run on their own clock, as a device's do: time in which this process did not
run is not excused, and the simulation catching up after such a stall has each timeout trip at
the instant it fell due.

Decoupling: a dynamometer torque feed-forward equal to ``-mu_c1`` (what the backend sends in
``p12`` mode, eq. (9) with ``P12 = -1``) is the simulator's ``p12`` mode, so the physics is
exactly the simulator's; any other feed-forward value is added to the dynamometer's torque
reference as the simulator's external feed-forward (``dyno_ff_nm``, through G_D). The
dynamometer reports its speed regulator's output (``dyno_regulator_nm``, the simulator's PI
output ``mu_c2``), so ``full`` decoupling computes P21 on the host: the drive torque then
carries ``mu_c1 + P21 mu_c2`` and the feed-forward ``-mu_c1``, which is the simulator's
``full`` with P21 moved to the host.

Fault injection (``drivebench emulate --drop/--freeze-drive/--bus-off``, and tests):
:meth:`Emulator.silence` stops sending receive messages, :meth:`Emulator.ignore` stops
receiving command messages, :meth:`Emulator.freeze` hangs the drive (its messages repeat the
same bytes, rolling counters included, and it no longer reacts to commands),
:meth:`Emulator.bus_off` takes the devices off the bus (an error frame with ``CAN_ERR_BUSOFF``
where the interface can send one, then nothing is sent or received), :meth:`Emulator.inject_fault`
reports a fault code.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import can

from service.bench.canbus.codec import FrameError, MessageCodec, ProfileCodec
from service.bench.canbus.emulated_devices import InverterProtocol
from service.bench.canbus.profile import Profile, fault_channel
from service.bench.canbus.realtime import limit_blas_threads, promote_current_thread
from sim import SimParams, Simulator
from sim.model import load_long_span_filters

log = logging.getLogger(__name__)

#: drive_state codes the emulator reports (the shipped DBCs name them in VAL_ tables)
DISABLED, ENABLED, COMMAND_TIMEOUT, FAULT = 0, 1, 2, 3
#: the emulated devices that watch a command message, and the command channel that names it
DEVICES = {"drive": "drive_torque_nm", "dyno": "speed_rpm"}
#: measured channels the drive inverter reports (a receive message with any of them is the
#: drive's: it freezes with the drive)
DRIVE_CHANNELS = frozenset(
    {
        "dc_voltage_v",
        "dc_current_a",
        "winding_temp_c",
        "housing_temp_c",
        "drive_state",
        "fault_code",
    }
)
#: error-frame id bit for bus-off (Linux SocketCAN ``CAN_ERR_BUSOFF``)
CAN_ERR_BUSOFF = 0x40
#: an interface's time stamp of a frame is taken if it lies this close before now (a stamp on
#: another clock, such as a device's time since power-up, is not)
STAMP_TRUSTED_S = 60.0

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
        latency_s: float | None = None,
    ) -> None:
        self.profile = profile
        self._realtime = realtime
        self.bus = bus
        self._owns_bus = owns_bus
        self.params = make_params(params)
        self.sim = Simulator(self.params, seed=seed, noise=noise, dt_s=1e-3)
        load_long_span_filters()  # never mid-run (a catch-up after a stall needs them)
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
        #: the command message each device watches, and when a fresh frame of it last came
        self._device_msg = {
            dev: self._cmd_id(profile.commands[ch].message.name) for dev, ch in DEVICES.items()
        }
        self._last_fresh: dict[str, float | None] = dict.fromkeys(DEVICES)
        self._timed_out: dict[str, bool] = dict.fromkeys(DEVICES, False)
        #: the fault words reported (channel -> value; ``inject_fault``)
        self._fault_words: dict[str, float] = {}
        self._silent_ids: set[int] | None = None  # None: all talk; empty set: all silent
        self._ignored_ids: set[int] = set()
        self._drive_ids = {
            c.frame_id
            for c in self._meas.values()
            if any(
                s.channel in DRIVE_CHANNELS or s.channel.startswith("fault_code")
                for s in c.channels
            )
        }
        #: while the drive is frozen: the frame each of its messages repeats (None: not frozen)
        self._frozen: dict[int, can.Message] | None = None
        self._bus_off = False
        self._latest: dict[str, float] = {}
        self._state = DISABLED
        self._t0 = 0.0
        self._done = 0  # simulator samples computed
        # the device protocol (protocol.emulated): the inverter's state machine, the messages
        # sent only when asked (by remote frame or request id), the transport latency
        protocol = profile.protocol
        self.device = InverterProtocol(protocol)
        self._polled = {p.message.name for p in protocol.polled}
        self._poll_ids = {
            (
                int(p.request.frame_id) if p.request else int(p.message.frame_id),
                p.request is None,
            ): p.message.name
            for p in protocol.polled
        }
        emulated = protocol.emulated
        default_latency = emulated.latency_s if emulated else 0.0
        #: each way: commands act this long after they arrive, frames leave this long late
        self.latency_s = default_latency if latency_s is None else float(latency_s)
        self._inbox: deque[tuple[float, can.Message]] = deque()
        self._outbox: deque[tuple[float, can.Message]] = deque()
        self.stats: dict[str, int] = {
            "command_frames": 0,
            "stale_counter_frames": 0,
            "malformed_frames": 0,
            "ignored_frames": 0,
            "command_timeouts": 0,
            "frames_sent": 0,
            "send_errors": 0,
            "polls_answered": 0,
        }
        tq = profile.commands["drive_torque_nm"]
        ff = profile.commands.get("dyno_torque_ff_nm")
        self._ff_tol = abs(tq.signal.scale * tq.scale) + (
            abs(ff.signal.scale * ff.scale) if ff else 0.0
        )

    def _cmd_id(self, name: str) -> int:
        return next(fid for fid, c in self._cmd.items() if c.message.name == name)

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

    @property
    def command_timed_out(self) -> bool:
        """A device's command timeout has tripped (the drive's or the dynamometer's)."""
        return any(self._timed_out.values())

    @property
    def timed_out(self) -> dict[str, bool]:
        """Per device (``drive``, ``dyno``): its command timeout has tripped."""
        return dict(self._timed_out)

    def receive_messages(self) -> list[str]:
        return list(self._meas)

    def command_messages(self) -> list[str]:
        return [c.message.name for c in self._cmd.values()]

    def silence(self, messages: Iterable[str] | None = None) -> None:
        """Stop sending the named receive messages (all of them with ``None``): a dead link."""
        with self._lock:
            self._silent_ids = (
                set() if messages is None else {self._meas[m].frame_id for m in messages}
            )

    def unsilence(self) -> None:
        with self._lock:
            self._silent_ids = None

    def ignore(self, messages: Iterable[str] | None) -> None:
        """Stop receiving the named command messages (``None``: receive all again): the device
        that watches one sees no command and its timeout trips."""
        names = {c.message.name: fid for fid, c in self._cmd.items()}
        with self._lock:
            self._ignored_ids = set() if messages is None else {names[m] for m in messages}

    def freeze(self, frozen: bool = True) -> None:
        """Hang the drive inverter (``False``: let it go on): each of its messages repeats the
        bytes of its first frame since (rolling counters included: a stuck controller whose CAN
        mailbox keeps sending), and it no longer reacts to commands (its torque stays as it
        was, its command timeout does not trip). The dynamometer and the transducer go on."""
        with self._lock:
            if not frozen and self._frozen is not None and self._last_fresh["drive"] is not None:
                self._last_fresh["drive"] = time.monotonic()  # its timeout counts from now
            self._frozen = {} if frozen else None

    def bus_off(self, off: bool = True) -> bool:
        """Take the devices off the bus (``False``: back on): an error frame with
        ``CAN_ERR_BUSOFF`` first, then nothing is sent or received (so the drives' command
        timeouts trip). ``False`` if the interface could not send the error frame (most real
        ones cannot: then the devices only fall silent)."""
        sent = True
        if off and not self._bus_off:
            try:
                self.bus.send(
                    can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, data=bytes(8)),
                    timeout=0.01,
                )
            except (can.CanError, OSError, ValueError) as exc:
                sent = False
                log.warning("emulator: this interface cannot send an error frame (%s)", exc)
        self._bus_off = off
        return sent

    def inject_fault(self, code: float, word: int = 0) -> None:
        """Report ``code`` in fault word ``word`` (0-based, in the order of the profile's
        ``fault_code`` list; 0 clears it); while any word is non-zero the drive stops producing
        torque."""
        channel = fault_channel(word)
        if channel not in self.profile.measurements:
            raise ValueError(
                f"fault word {word}: profile {self.profile.name} has "
                f"{len(self.profile.fault_words)} fault word(s)"
            )
        with self._lock:
            self._fault_words[channel] = float(code)

    @property
    def _fault_code(self) -> bool:
        return any(self._fault_words.values())

    @property
    def latest(self) -> dict[str, float]:
        with self._lock:
            return dict(self._latest)

    # --- loop ---------------------------------------------------------------------------------

    def _loop(self) -> None:
        if self._realtime:
            promote_current_thread()
        tick = self._settings.tick_s
        self._t0 = time.monotonic()
        # the polled messages are sent when asked, not on a schedule
        next_due = {name: self._t0 for name in self._meas if name not in self._polled}
        specs = self.profile.rx
        while not self._stop.is_set():
            self._drain()
            now = time.monotonic()
            self._catch_up(now)
            self._apply_commands(now)
            self._advance_to(now + self.sim.dt_s)  # lead by one sample: never send empty
            for name in next_due:
                if next_due[name] <= now:
                    codec = self._meas[name]
                    for _page in range(codec.frames_per_period):  # each page once a period
                        self._send(codec)
                    nd = next_due[name] + specs[name].period_s
                    next_due[name] = nd if nd > now else now + specs[name].period_s
            self._flush(now)
            queued = [q[0][0] for q in (self._inbox, self._outbox) if q]
            wake = min(now + tick, *next_due.values(), *queued)
            delay = wake - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)

    def _advance_to(self, t: float) -> None:
        """Simulate up to monotonic time ``t`` with the inputs as they are."""
        dt = self.sim.dt_s
        target = math.floor((t - self._t0) / dt)
        if target > self._done:
            blk = self.sim.advance((target - self._done) * dt)
            self._done = target
            with self._lock:
                self._latest = {k: float(v[-1]) for k, v in blk.channels.items()}
                # the dynamometer reports its speed regulator's output mu_c2 (P21's input)
                self._latest["dyno_regulator_nm"] = self.sim.regulator_output_nm

    def _catch_up(self, t: float) -> None:
        """The simulation up to monotonic time ``t`` with the commands in force until then,
        each command timeout that fell due on the way tripping at its own instant (after a
        stall of this process, a span of seconds: the devices' clocks did not stop)."""
        self._timeouts_due(t)
        self._advance_to(t)

    def _timeouts_due(self, now: float) -> None:
        """Command timeouts that fell due since the last pass (late, if the process stalled)
        trip at their own instant: the simulation goes there with the old commands, then on
        with the timeout's."""
        timeout_s = self._settings.command_timeout_s
        hung = self._frozen is not None
        due = sorted(
            last + timeout_s
            for dev, last in self._last_fresh.items()
            if last is not None
            and not self._timed_out[dev]
            and last + timeout_s < now
            and not (hung and dev == "drive")
        )
        for t in due:
            self._advance_to(t)
            self._apply_commands(t + 1e-6)

    def _drain(self) -> None:
        """Take the command frames waiting, each from the moment it arrived (the interface's
        time stamp where it gives one on the wall clock, as the virtual bus and SocketCAN do;
        else the moment it is read): the simulation is caught up to that moment with the
        commands before it first. (A stall between reading a frame and looking at the clock
        would otherwise make a frame of before the stall a fresh command after it.)"""
        while True:
            try:
                msg = self.bus.recv(0)
            except can.CanError as exc:
                log.warning("emulator: receive failed: %s", exc)
                return
            if msg is None:
                break
            t = time.monotonic()
            stamp = msg.timestamp - (time.time() - t)
            if t - STAMP_TRUSTED_S < stamp < t:
                t = stamp
            if not self._bus_off:  # a node that is off the bus hears nothing
                self._inbox.append((t + self.latency_s, msg))  # it acts after the latency
        now = time.monotonic()
        while self._inbox and self._inbox[0][0] <= now:
            t, msg = self._inbox.popleft()
            self._catch_up(t)
            if self._on_command(msg, t):
                self._apply_commands(t)

    def _on_command(self, msg: can.Message, now: float) -> bool:
        """Decode a command frame read at ``now``; ``True`` if it changed the commands."""
        if msg.is_error_frame:
            return False
        polled = self._poll_ids.get((msg.arbitration_id, bool(msg.is_remote_frame)))
        if polled is not None:  # a remote frame or a request: answer it
            self.stats["polls_answered"] += 1
            self._send(self._meas[polled])
            return False
        if msg.is_remote_frame:
            return False
        if self.device.is_fault_clear(msg):
            log.info("emulator: fault cleared (0x%X)", msg.arbitration_id)
            with self._lock:
                self._fault_words.clear()
            return True
        codec: MessageCodec | None = self._cmd.get(msg.arbitration_id)
        if codec is None:
            return False
        fid = msg.arbitration_id
        with self._lock:
            ignored = fid in self._ignored_ids
            frozen = self._frozen is not None and fid == self._device_msg["drive"]
        if ignored or frozen:
            self.stats["ignored_frames"] += 1
            return False
        try:
            frame = codec.decode(msg.data)
        except FrameError:
            self.stats["malformed_frames"] += 1
            return False
        if frame.counter is not None:
            if self._last_counter.get(fid) == frame.counter:
                self.stats["stale_counter_frames"] += 1
                return False  # a repeated frame is not a fresh command
            self._last_counter[fid] = frame.counter
        self.stats["command_frames"] += 1
        self._values.update(frame.channels)
        if frame.enabled is not None:
            self._enabled_by_msg[fid] = frame.enabled
        for dev, dev_fid in self._device_msg.items():
            if dev_fid == fid:
                self._last_fresh[dev] = now
        return True

    def _apply_commands(self, now: float) -> None:
        timeout_s = self._settings.command_timeout_s
        frozen = self._frozen is not None
        for dev, last in self._last_fresh.items():
            if frozen and dev == "drive":
                continue  # a hung drive does not time out either
            timed_out = last is not None and now - last > timeout_s
            if timed_out and not self._timed_out[dev]:
                self.stats["command_timeouts"] += 1
                log.warning(
                    "emulator: %s command timeout; %s",
                    dev,
                    "drive torque to zero" if dev == "drive" else "dynamometer speed ramps to zero",
                )
            self._timed_out[dev] = timed_out
        drive_out, dyno_out = self._timed_out["drive"], self._timed_out["dyno"]
        enabled = bool(self._enabled_by_msg) and all(self._enabled_by_msg.values())
        torque = self._values.get("drive_torque_nm", 0.0)
        ff = self._values.get("dyno_torque_ff_nm", 0.0)
        if drive_out or self._fault_code:
            torque, ff = 0.0, 0.0
        if not frozen:  # the inverter's protocol: a refused enable gives no torque
            drive_on = self._enabled_by_msg.get(self._device_msg["drive"], enabled)
            commanded = self._last_fresh["drive"] is not None and not drive_out
            if not self.device.gate(drive_on, commanded, bool(self._fault_code), now) and drive_on:
                torque, ff = 0.0, 0.0
        if dyno_out:
            ff = 0.0
        kwargs: dict[str, Any] = {}
        if abs(ff) <= 1e-12:
            kwargs.update(decoupling="none" if torque else None, dyno_ff_nm=0.0)
        elif abs(ff + torque) <= self._ff_tol:
            kwargs.update(decoupling="p12", dyno_ff_nm=0.0)  # mu2 = P12 * mu_c1 + mu_c2, eq. (9)
        else:  # the dynamometer adds the feed-forward to its torque reference (through G_D):
            # under 'full' over CAN the drive's command carries mu_c1 + P21 mu_c2 and this
            # feed-forward -mu_c1 (eq. 9)
            kwargs.update(decoupling="none", dyno_ff_nm=ff)
        if frozen:
            kwargs.pop("decoupling", None)  # the drive's torque (and its mode) stay as they were
        else:
            kwargs["drive_torque_cmd_nm"] = torque
        self.sim.set_inputs(
            speed_cmd_rpm=0.0 if dyno_out else self._values.get("speed_rpm", 0.0),
            torque_ramp_nm_per_s=None,
            # the dynamometer's own ramp to zero after its timeout; commands are steps (the
            # backend ramps them)
            speed_ramp_rpm_per_s=self._settings.dyno_stop_ramp_rpm_per_s if dyno_out else 0.0,
            enabled=enabled,
            **kwargs,
        )
        if not frozen:
            self._state = (
                FAULT
                if self._fault_code
                else COMMAND_TIMEOUT
                if drive_out
                else ENABLED
                if enabled
                else DISABLED
            )

    def _send(self, codec: MessageCodec) -> None:
        if self._bus_off:
            return
        with self._lock:
            silent = self._silent_ids
            if silent is not None and (not silent or codec.frame_id in silent):
                return
            frozen = self._frozen if codec.frame_id in self._drive_ids else None
            msg = None if frozen is None else frozen.get(codec.frame_id)
            if msg is None:
                values = dict(self._latest)
                values["drive_state"] = float(self._state)
                values.update(self._fault_words)
        if msg is None:
            msg = codec.frame(values, overrides=self.device.overrides(codec.message.name))
            if frozen is not None:
                frozen[codec.frame_id] = msg
        if self.latency_s > 0:
            self._outbox.append((time.monotonic() + self.latency_s, msg))
            return
        self._transmit(msg)

    def _flush(self, now: float) -> None:
        """Send the frames whose latency has passed."""
        while self._outbox and self._outbox[0][0] <= now:
            self._transmit(self._outbox.popleft()[1])

    def _transmit(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg, timeout=0.01)
            self.stats["frames_sent"] += 1
        except can.CanError as exc:
            self.stats["send_errors"] += 1
            log.debug("emulator: send failed: %s", exc)
