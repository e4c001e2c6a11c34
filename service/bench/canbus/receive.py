"""The receive path of a CAN bench: one ``can.Notifier`` thread with one listener.

Frames are time-stamped on arrival with the monotonic clock, decoded with
``decode_choices=False`` (a state signal with a value table still comes back as a number) and
kept in the bench's :class:`~service.bench.canbus.history.History` until ``read`` resamples
them. Error frames, a non-zero fault signal and interface errors (``on_error``) are latched as
faults; malformed frames and unknown ids are counted and ignored; gaps in rolling counters are
counted as lost frames, and a frame whose rolling counter did not advance (a device that hangs
and repeats its last frame) is not fresh: counted, neither stored nor taken as a sign of life.
A frame that arrives longer than its message's timeout after the previous one is reported to
the supervisor (``on_gap``), which latches the fault: a silence, or a stall of this process,
that ended before the supervision saw it is still a fault.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

import can

from service.bench.canbus.context import BenchContext
from service.bench.canbus.history import History
from service.bench.canbus.profile import FaultWord, page_key, watched
from service.bench.canbus.realtime import promote_current_thread
from service.bench.canbus.supervision import FaultLatch, Liveness
from service.bench.port import BenchFault

log = logging.getLogger(__name__)

#: error-frame id bit for bus-off (Linux SocketCAN ``CAN_ERR_BUSOFF``)
CAN_ERR_BUSOFF = 0x40


class Receiver:
    """Start with :meth:`start`; :meth:`restart` replaces a dead receive thread."""

    def __init__(
        self, ctx: BenchContext, history: History, liveness: Liveness, faults: FaultLatch
    ) -> None:
        self._ctx = ctx
        self._history = history
        self._live = liveness
        self._faults = faults
        self._names = {c.frame_id: n for n, c in ctx.codec.rx.items()}
        #: every supervised message or page (``profile.page_key``) and its timeout
        self._timeouts = watched(ctx.profile)
        self._last_counter: dict[str, int] = {}
        #: the newest value of every fault word (channel -> word)
        self._words: dict[str, int] = {}
        #: the newest shaft speed received (the safe stop waits for the shaft to be still)
        self.last_speed_rpm = math.nan
        #: the newest speed regulator output of the dynamometer (P21's input, ``full``)
        self.last_regulator_nm = math.nan
        self._listener = _Listener(self)
        self._notifier: can.Notifier | None = None
        #: called (receive thread) with a message name (or page, ``profile.page_key``), its gap
        #: since its previous frame and the time of arrival, when the gap exceeds its timeout
        self.on_gap: Callable[[str, float, float], None] = lambda name, gap_s, now: None
        #: called (receive thread, lock held) with a message name and its payload, for every
        #: frame stored (the protocol's wait steps look at raw signals: ``protocol_runtime.py``)
        self.on_payload: Callable[[str, bytes], None] = lambda name, data: None
        #: called (receive thread) when a regulator output of the dynamometer arrived
        self.on_regulator: Callable[[], None] = lambda: None
        #: set while the protocol's start-up sequence runs (it clears the drive's faults): a
        #: fault code then is not latched; the first one after it is
        self.starting_up = False

    # --- the thread -----------------------------------------------------------------------

    def start(self) -> None:
        self._notifier = can.Notifier(self._ctx.bus, [self._listener], timeout=0.1)

    def restart(self) -> None:
        if self._notifier is not None:
            self._notifier.stop(timeout=0.5)
        self.start()

    def stop(self, timeout: float) -> None:
        if self._notifier is not None:
            self._notifier.stop(timeout=timeout)

    def threads(self) -> list[threading.Thread]:
        readers = getattr(self._notifier, "_readers", [])
        return [r for r in readers if isinstance(r, threading.Thread)]

    def alive(self) -> bool:
        notifier = self._notifier
        return (
            notifier is not None
            and all(t.is_alive() for t in self.threads())
            and not notifier.stopped
        )

    @property
    def exception(self) -> Exception | None:
        """What ended the receive thread, if python-can caught it."""
        return None if self._notifier is None else self._notifier.exception

    # --- frames ---------------------------------------------------------------------------

    def on_frame(self, msg: can.Message) -> None:
        ctx = self._ctx
        now = time.monotonic()
        self._live.frame_arrived(now)
        ctx.raw_log.received(msg)
        if msg.is_error_frame:
            ctx.stats["error_frames"] += 1
            bus_off = bool(msg.arbitration_id & CAN_ERR_BUSOFF)
            self._faults.latch(
                BenchFault(
                    "bus_off" if bus_off else "bus_error",
                    f"bench {ctx.name}: error frame 0x{msg.arbitration_id:X} "
                    f"data {bytes(msg.data).hex() or '-'}" + (" (bus-off)" if bus_off else ""),
                    value=float(msg.arbitration_id),
                    t_s=ctx.clock.bench_s(now),
                )
            )
            return
        if msg.is_remote_frame:
            return
        name = self._names.get(msg.arbitration_id)
        if name is None:
            ctx.stats["unknown_frames"] += 1
            return
        codec = ctx.codec.rx[name]
        try:
            if bool(msg.is_extended_id) != bool(codec.message.is_extended_frame):
                raise ValueError("id format differs from the DBC")
            frame = codec.decode(msg.data)
        except ValueError as exc:
            ctx.stats["malformed_frames"] += 1
            log.debug("%s: malformed frame ignored: %s", ctx.name, exc)
            return
        key = page_key(name, frame.page)
        timeout_s = self._timeouts.get(key)
        with ctx.lock:
            if frame.counter is not None:
                last = self._last_counter.get(name)
                if last == frame.counter:  # a device that hangs repeats its last frame
                    ctx.stats["stale_counter_frames"] += 1
                    return
                if last is not None:
                    ctx.stats["lost_frames"] += (frame.counter - last - 1) % codec.counter_modulo
                self._last_counter[name] = frame.counter
            ctx.stats["frames_received"] += 1
            t_b = ctx.clock.bench_s(now)
            self._history.add_frame(t_b, frame.channels)
            self.on_payload(name, bytes(msg.data))
            # a page no channel maps carries nothing to watch
            gap_s = None if timeout_s is None else self._live.message_seen(key, now)
            if "speed_rpm" in frame.channels:
                self.last_speed_rpm = frame.channels["speed_rpm"]
            regulator = "dyno_regulator_nm" in frame.channels
            if regulator:
                self.last_regulator_nm = frame.channels["dyno_regulator_nm"]
            fault = self._fault_words(frame.channels)
        if regulator:
            self.on_regulator()
        if gap_s is not None and timeout_s is not None and gap_s > timeout_s:
            self.on_gap(key, gap_s, now)
        if fault and not self.starting_up:
            self._faults.latch(drive_fault(ctx.name, name, fault, t_b))

    def forget_fault_words(self) -> None:
        """An operator reset: the words received before it are not the drive's state after."""
        self._words.clear()

    def _fault_words(self, channels: dict[str, float]) -> dict[str, tuple[FaultWord, int]]:
        """The fault words in force, if a word in this frame is non-zero (the newest value of
        every word, those other messages carry included); empty otherwise."""
        words = self._ctx.profile.fault_words
        if not words:
            return {}
        fresh = False
        for w in words:
            value = channels.get(w.channel.channel)
            if value is not None:
                self._words[w.channel.channel] = round(value)
                fresh = fresh or value != 0
        if not fresh:
            return {}
        return {
            w.name: (w, self._words[w.channel.channel])
            for w in words
            if self._words.get(w.channel.channel)
        }

    def on_error(self, exc: Exception) -> None:
        self._ctx.stats["receive_errors"] += 1
        self._faults.latch(
            BenchFault(
                "receive_error",
                f"bench {self._ctx.name}: receiving failed: {exc!r}",
                t_s=self._ctx.clock.now_s(),
            )
        )
        if not isinstance(exc, can.CanError):
            raise exc  # not an interface error: let the receive thread die (liveness check)


def drive_fault(
    bench: str, message: str, words: dict[str, tuple[FaultWord, int]], t_s: float
) -> BenchFault:
    """``drive_fault`` naming every non-zero fault word and the bits set in it; ``details``
    carries them (``fault_words``: signal -> word, ``fault_bits``: signal -> bit names) for the
    run's events."""
    parts = []
    for name, (w, value) in words.items():
        width = (w.channel.signal.length + 3) // 4
        bits = w.set_bits(value)
        parts.append(f"{name}=0x{value:0{width}X} ({', '.join(bits)})")
    first = next(iter(words.values()))[1]
    return BenchFault(
        "drive_fault",
        f"bench {bench}: {message} reports drive fault: {'; '.join(parts)}",
        value=float(first),
        t_s=t_s,
        details={
            "fault_words": {name: value for name, (_w, value) in words.items()},
            "fault_bits": {name: w.set_bits(value) for name, (w, value) in words.items()},
        },
    )


class _Listener(can.Listener):
    """The Notifier's one listener: decode, store, supervise (``on_error``)."""

    def __init__(self, receiver: Receiver) -> None:
        self._receiver = receiver
        self._realtime = receiver._ctx.realtime
        self._promoted: set[int] = set()

    def on_message_received(self, msg: can.Message) -> None:
        if self._realtime:
            ident = threading.get_ident()
            if ident not in self._promoted:  # the Notifier's thread: promote it once
                self._promoted.add(ident)
                promote_current_thread()
        self._receiver.on_frame(msg)

    def on_error(self, exc: Exception) -> None:
        self._receiver.on_error(exc)

    def stop(self) -> None:
        pass
