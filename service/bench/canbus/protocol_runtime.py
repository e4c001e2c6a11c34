"""The device protocol on a CAN bench's bus: the port the steps act on (:class:`BusPort`), the
newest raw values of the signals they watch (:class:`SignalBoard`) and the thread that polls
the messages a device sends only when asked (:class:`Poller`).

``CanBench`` builds these from ``profile.protocol`` (``protocol.py``) and runs the sequences:
``startup`` after the first frames (and after a reset, and before the first enable after a
safe stop), ``enable`` after each enable, ``shutdown`` at the end of a safe stop.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from typing import cast

import can
from cantools.database.can import Message

from service.bench.canbus.context import BenchContext
from service.bench.canbus.protocol import DeviceProtocol, Poll, ProtocolFault
from service.bench.canbus.supervision import FaultLatch

log = logging.getLogger(__name__)


class SignalBoard:
    """The newest decoded signal values of the watched receive messages (raw signals, not
    channels: a state code, a lockout flag). Fed by the receive thread with the lock held."""

    def __init__(self, ctx: BenchContext, watched: frozenset[str]) -> None:
        self._messages = {n: ctx.profile.db.get_message_by_name(n) for n in watched}
        self._values: dict[str, Mapping[str, float]] = {}

    def on_payload(self, name: str, data: bytes) -> None:
        msg = self._messages.get(name)
        if msg is None:
            return
        try:
            self._values[name] = cast(
                "Mapping[str, float]", msg.decode(data, decode_choices=False, scaling=True)
            )
        except Exception:  # the receive path counted it already if it is malformed
            log.debug("protocol: %s does not decode", name)

    def get(self, message: str, signal: str) -> float | None:
        values = self._values.get(message)
        return None if values is None else float(values[signal])

    def clear(self) -> None:
        self._values.clear()


def one_frame(message: Message, values: Mapping[str, float]) -> can.Message:
    return can.Message(
        arbitration_id=int(message.frame_id),
        is_extended_id=bool(message.is_extended_frame),
        data=bytes(message.encode(dict(values), scaling=True, strict=True)),
        dlc=int(message.length),
    )


class BusPort:
    """:class:`~service.bench.canbus.protocol.ProtocolPort` over a bench's bus and clock."""

    def __init__(
        self,
        ctx: BenchContext,
        faults: FaultLatch,
        board: SignalBoard,
        send_now: Callable[[], None],
        silent: Callable[[], bool],
    ) -> None:
        self._ctx = ctx
        self._faults = faults
        self._board = board
        self._send_now = send_now
        self._silent = silent
        self._accepted = faults.fault
        self._never = threading.Event()

    def begin(self) -> None:
        """A sequence starts: a fault latched already (the one a safe stop ends) does not stop
        it; one latched from now on does."""
        self._accepted = self._faults.fault

    def now_s(self) -> float:
        return time.monotonic()

    def pause(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            fault = self._faults.fault
            if fault is not None and fault is not self._accepted:
                raise fault
            remaining = end - time.monotonic()
            if remaining <= 0:
                return
            # the latch's event wakes this at a new fault; while one is latched it stays set
            (self._faults.event if fault is None else self._never).wait(remaining)

    def hold(self, message: str, values: Mapping[str, float] | None) -> None:
        with self._ctx.lock:
            if values is None:
                self._ctx.overrides.pop(message, None)
            else:
                self._ctx.overrides[message] = dict(values)
        self._send_now()

    def send_once(self, message: Message, values: Mapping[str, float]) -> None:
        if self._silent():
            raise ProtocolFault(
                f"bench {self._ctx.name}: cannot send {message.name}: nothing is sent after a "
                "bus fault",
                key="send_once",
                value=None,
                t_s=self._ctx.clock.now_s(),
            )
        msg = one_frame(message, values)
        try:
            self._ctx.bus.send(msg, timeout=0.05)
        except (can.CanError, OSError) as exc:
            raise ProtocolFault(
                f"bench {self._ctx.name}: sending {message.name} once failed: {exc}",
                key="send_once",
                value=None,
                t_s=self._ctx.clock.now_s(),
            ) from exc
        self._ctx.stats["frames_sent"] += 1
        self._ctx.raw_log.sent(msg)

    def signal(self, message: str, signal: str) -> float | None:
        with self._ctx.lock:
            return self._board.get(message, signal)


class Poller:
    """Asks for the polled messages at their periods: a remote frame with the message's id, or
    the request message. Nothing is sent while ``silent()`` (after a bus fault). The answers
    are ordinary receive messages: their ``timeout_s`` supervises them."""

    def __init__(
        self, ctx: BenchContext, protocol: DeviceProtocol, silent: Callable[[], bool]
    ) -> None:
        self._ctx = ctx
        self._polls = protocol.polled
        self._silent = silent
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @staticmethod
    def request(poll: Poll) -> can.Message:
        if poll.request is not None:
            return one_frame(poll.request, poll.request_values)
        return can.Message(
            arbitration_id=int(poll.message.frame_id),
            is_extended_id=bool(poll.message.is_extended_frame),
            is_remote_frame=True,
            dlc=int(poll.message.length),
        )

    def start(self) -> None:
        if self._polls and self._thread is None:
            self._thread = threading.Thread(
                target=self._loop, name=f"can-poll-{self._ctx.name}", daemon=True
            )
            self._thread.start()

    def stop(self, timeout: float) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def _loop(self) -> None:
        requests = [(p, self.request(p)) for p in self._polls]
        next_due = [time.monotonic()] * len(requests)
        while not self._stop.is_set():
            now = time.monotonic()
            for i, (poll, msg) in enumerate(requests):
                if next_due[i] > now:
                    continue
                next_due[i] = max(next_due[i] + poll.period_s, now)
                if self._silent():
                    continue
                try:
                    self._ctx.bus.send(msg, timeout=0.01)
                except (can.CanError, OSError) as exc:
                    self._ctx.stats["send_errors"] += 1
                    log.warning("%s: poll of %s failed: %s", self._ctx.name, poll.message.name, exc)
                    continue
                self._ctx.stats["frames_sent"] += 1
                self._ctx.raw_log.sent(msg)
            self._stop.wait(max(0.0, min(next_due) - time.monotonic()))
