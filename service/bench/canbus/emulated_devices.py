"""The device side of a profile's protocol, as the emulator plays it (``protocol.emulated``).

:class:`InverterProtocol` is the drive inverter's state machine, a VSM in the manner of
Cascadia Motion/RMS PM inverters::

    power-up --> locked --(enable = off, seen for enable_lockout_s)--> ready
    ready --(enable = on)--> running --(enable = off)--> ready
    locked --(enable = on)--> locked: refused (counted; the off time starts over)
    any --(fault)--> fault --(fault cleared)--> locked (the lockout holds again)

It reports the state in ``state.signal`` (the codes the profile gives) and the lockout in
``lockout`` (1 while it holds). Only ``running`` lets the drive produce torque: a bench that
violates the protocol (enables before the lockout time, enables during a fault) gets no torque
and sees the state and flag say why. "Enable = off seen" counts only while fresh command frames
arrive (a silent bus is not a disable command).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import cast

import can

from service.bench.canbus.protocol import DeviceProtocol, Emulated

log = logging.getLogger(__name__)

LOCKED, READY, RUNNING, FAULT = "locked", "ready", "running", "fault"


class InverterProtocol:
    def __init__(self, protocol: DeviceProtocol) -> None:
        emulated = protocol.emulated
        self._e: Emulated | None = emulated
        self.lockout_s = emulated.enable_lockout_s if emulated else 0.0
        #: the lockout holds at power-up wherever the device has one
        self.locked = self.lockout_s > 0
        self.state = LOCKED if self.locked else READY
        self._off_since: float | None = None
        #: enable requests refused (the protocol was violated)
        self.refused = 0
        self._requested = False
        self._fault_clear = emulated.fault_clear if emulated else None

    def gate(self, enable: bool, commanded: bool, fault: bool, now: float) -> bool:
        """The drive's enable request ``enable`` (``commanded``: fresh command frames arrive)
        at ``now``, with or without an active ``fault``: may the drive produce torque?"""
        requested, self._requested = self._requested, enable and commanded
        if fault:
            if self.state != FAULT:
                log.warning("emulated inverter: fault; the enable lockout holds again")
            self.state, self.locked, self._off_since = FAULT, self.lockout_s > 0, None
            return False
        if not (enable and commanded):
            if not commanded:
                self._off_since = None  # silence is not a disable command
            elif self._off_since is None:
                self._off_since = now
            if self.locked and self._off_since is not None:
                self.locked = now - self._off_since < self.lockout_s
            self.state = LOCKED if self.locked else READY
            return False
        self._off_since = None
        if self.locked:
            if not requested:
                self.refused += 1
                log.warning(
                    "emulated inverter: enable refused: the enable lockout holds (enable must "
                    "be off for %.3f s first)",
                    self.lockout_s,
                )
            self.state = LOCKED
            return False
        self.state = RUNNING
        return True

    def is_fault_clear(self, msg: can.Message) -> bool:
        """``msg`` is the profile's fault-clear frame (``protocol.emulated.fault_clear``)."""
        clear = self._fault_clear
        if clear is None or msg.arbitration_id != clear.message.frame_id or msg.is_remote_frame:
            return False
        try:
            sig = clear.message.decode(bytes(msg.data), decode_choices=False, scaling=True)
        except Exception:
            return False
        values = cast("Mapping[str, float]", sig)
        return all(abs(float(values[k]) - v) < 1e-9 for k, v in clear.values.items())

    def overrides(self, message: str) -> dict[str, float]:
        """The state and lockout signals of ``message``, as the device reports them now."""
        e = self._e
        out: dict[str, float] = {}
        if e is None:
            return out
        if e.state is not None and e.state.message.name == message:
            out[e.state.signal.name] = e.codes[self.state]
        if e.lockout is not None and e.lockout.message.name == message:
            out[e.lockout.signal.name] = 1.0 if self.locked else 0.0
        return out
