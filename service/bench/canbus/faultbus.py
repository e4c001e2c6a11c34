"""A python-can bus that wraps another and injects faults: for tests and for commissioning.

It is a real ``can.BusABC`` (so ``can.Notifier`` and the backend use it unchanged) around any
bus, typically ``virtual``. Faults it injects:

* ``drop_ids`` / ``drop_all``: frames passed to ``send`` vanish (a device that went silent);
* ``fail_sends``: the next N sends (or all, with ``-1``) raise ``can.CanOperationError``;
* ``set_state(can.BusState.ERROR)``: the bus reports bus-off through ``state``;
* ``stall_sends()`` / ``release_sends()``: ``send`` blocks (a stalled transmit loop);
* ``send_delay_s``: every ``send`` takes this long (a slow interface: the sender runs late);
* ``raise_on_recv(exc)`` / ``raise_on_send(exc)``: the next ``recv`` / ``send`` raises ``exc``.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import can


class FaultInjectingBus(can.BusABC):
    def __init__(self, inner: can.BusABC, **kwargs: Any) -> None:
        self.inner = inner
        self.drop_ids: set[int] = set()
        self.drop_all = False
        self.fail_sends = 0
        self.sent = 0
        self.send_delay_s = 0.0
        self._state = can.BusState.ACTIVE
        self._go = threading.Event()
        self._go.set()
        self._recv_exc: BaseException | None = None
        self._send_exc: BaseException | None = None
        super().__init__(channel=getattr(inner, "channel_info", "fault"), **kwargs)
        self.channel_info = f"fault-injecting({inner.channel_info})"

    # --- injection ----------------------------------------------------------------------------

    def set_state(self, state: can.BusState) -> None:
        self._state = state

    def stall_sends(self) -> None:
        self._go.clear()

    def release_sends(self) -> None:
        self._go.set()

    def raise_on_recv(self, exc: BaseException) -> None:
        self._recv_exc = exc

    def raise_on_send(self, exc: BaseException) -> None:
        self._send_exc = exc

    # --- BusABC -------------------------------------------------------------------------------

    @property
    def state(self) -> can.BusState:
        return self._state

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        self._state = new_state

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._go.wait(30.0)
        if self.send_delay_s > 0:
            time.sleep(self.send_delay_s)
        exc, self._send_exc = self._send_exc, None
        if exc is not None:
            raise exc
        if self.fail_sends:
            if self.fail_sends > 0:
                self.fail_sends -= 1
            raise can.CanOperationError("injected send error")
        if self.drop_all or msg.arbitration_id in self.drop_ids:
            return
        self.inner.send(msg, timeout)
        self.sent += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        exc, self._recv_exc = self._recv_exc, None
        if exc is not None:
            raise exc
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        self._go.set()
        try:
            self.inner.shutdown()
        finally:
            super().shutdown()
