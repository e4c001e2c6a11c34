"""Supervision of a CAN bench: receive timeouts, the process's own stalls, thread liveness, bus
state, and the latch that holds the first fault.

The transmit thread runs :meth:`Supervisor.check` every ``supervision.check_period_s`` (so a
dead receive thread is found well within 0.5 s); ``read`` checks that the transmit loop itself
still runs. Faults are *latched*: until the operator's reset (``CanBench.reset``) every
``read`` raises the first one.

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

(``drive_fault``, ``receive_error``, ``bus_off``/``bus_error`` from error frames are found by the
receive path, ``send_error`` and ``transmit_error`` by the transmit loop; the rest here.)
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING

import can

from service.bench.canbus.context import BenchContext
from service.bench.port import BenchFault, StaleData

if TYPE_CHECKING:
    from service.bench.canbus.receive import Receiver

log = logging.getLogger(__name__)

#: the transmit loop counts as stalled when it has not run for this many of its periods
#: (and at least TX_STALL_MIN_S)
TX_STALL_PERIODS = 10.0
TX_STALL_MIN_S = 0.1
#: a transmit-loop wake-up this late may mean the whole process stalled (see excuse_own_stall)
STALL_EXCUSE_S = 0.010
#: at most this many receive timeouts of a message are excused as the process's own stalls
#: between two of its frames (a silent device is then found within twice its timeout)
MAX_EXCUSED_TIMEOUTS = 1.0

#: faults after which nothing more is sent (the bus itself is the problem)
SILENCING = frozenset({"bus_off", "bus_error", "send_error", "transmit_stall", "transmit_error"})


class FaultLatch:
    """The first fault, held until :meth:`clear`. Every fault (the first or not) is passed to
    the reactions (under the bench's lock): the transmit loop's starts the safe stop."""

    def __init__(self, name: str, lock: threading.RLock) -> None:
        self._name = name
        self._lock = lock
        self.fault: BenchFault | None = None
        #: set on every latch: ``read`` waits on it, so a fault ends its wait at once
        self.event = threading.Event()
        self._reactions: list[Callable[[BenchFault], None]] = []

    def on_latch(self, reaction: Callable[[BenchFault], None]) -> None:
        self._reactions.append(reaction)

    def latch(self, fault: BenchFault) -> None:
        with self._lock:
            if self.fault is None:
                self.fault = fault
                log.error("%s: fault %s: %s", self._name, fault.limit, fault)
            for react in self._reactions:
                react(fault)
        self.event.set()

    def raise_if_latched(self) -> None:
        fault = self.fault
        if fault is not None:
            raise fault

    def clear(self) -> None:
        self.fault = None
        self.event.clear()


class Liveness:
    """The evidence the supervisor judges: when each receive message last arrived, how much of
    its timeout was excused since, and when the receive and transmit threads last ran
    (monotonic times). Written by those threads, per message under the bench's lock."""

    def __init__(self, messages: Iterable[str], t_open: float) -> None:
        self.last_rx: dict[str, float | None] = dict.fromkeys(messages)
        #: stall time excused per receive message since its last frame (see excuse_own_stall)
        self.excused: dict[str, float] = dict.fromkeys(self.last_rx, 0.0)
        self.rx_heartbeat = t_open
        self.tx_heartbeat = t_open
        #: the receive thread's longest gap between frames since the transmit loop last looked
        self.rx_max_gap_s = 0.0

    def frame_arrived(self, now: float) -> None:
        gap_s = now - self.rx_heartbeat
        if gap_s > self.rx_max_gap_s:
            self.rx_max_gap_s = gap_s
        self.rx_heartbeat = now

    def message_seen(self, name: str, now: float) -> None:
        self.last_rx[name] = now
        self.excused[name] = 0.0

    def take_rx_gap(self, now: float) -> float:
        """The receive thread's longest gap since the last call (counting the one running)."""
        gap_s = max(self.rx_max_gap_s, now - self.rx_heartbeat)
        self.rx_max_gap_s = 0.0
        return gap_s

    def all_seen(self) -> bool:
        return all(t is not None for t in self.last_rx.values())

    def restart(self, now: float) -> None:
        """Timeouts counted from ``now`` (an operator reset)."""
        self.last_rx = dict.fromkeys(self.last_rx, now)
        self.excused = dict.fromkeys(self.excused, 0.0)
        self.tx_heartbeat = now


class Supervisor:
    def __init__(
        self,
        ctx: BenchContext,
        liveness: Liveness,
        faults: FaultLatch,
        receiver: Receiver,
    ) -> None:
        self._ctx = ctx
        self._live = liveness
        self._faults = faults
        self._receiver = receiver
        profile = ctx.profile
        min_period = min(s.period_s for s in profile.tx.values())
        #: how long the transmit loop may not run before it counts as stalled
        self.stall_s = max(TX_STALL_PERIODS * min_period, TX_STALL_MIN_S)
        self._speed_message = profile.measurements["speed_rpm"].message.name

    def check(self, now: float) -> None:
        """Receive thread alive, bus state, receive timeouts (the transmit loop calls this)."""
        ctx = self._ctx
        if self._faults.fault is not None:
            return  # the first fault is latched until reset()
        if not self._receiver.alive():
            self._faults.latch(
                BenchFault(
                    "receive_thread",
                    f"bench {ctx.name}: the CAN receive thread died ({self._receiver.exception!r})",
                    t_s=ctx.clock.bench_s(now),
                )
            )
        try:
            state = ctx.bus.state
        except NotImplementedError:
            state = can.BusState.ACTIVE
        if state is can.BusState.ERROR:
            self._faults.latch(
                BenchFault(
                    "bus_off",
                    f"bench {ctx.name}: bus state is ERROR (bus-off)",
                    t_s=ctx.clock.bench_s(now),
                )
            )
        for name, spec in ctx.profile.rx.items():
            last = self._live.last_rx[name]
            age = now - (ctx.clock.t_open if last is None else last)
            excused = self._live.excused[name]
            if age - excused > spec.timeout_s:
                what = "no frame yet" if last is None else "no frame"
                excuse = (
                    f", {excused * 1e3:.0f} ms of it excused as this process's own stalls"
                    if excused
                    else ""
                )
                self._faults.latch(
                    StaleData(
                        f"bench {ctx.name}: receive message {name}: {what} for "
                        f"{age * 1e3:.0f} ms (timeout_s {spec.timeout_s * 1e3:.0f} ms{excuse})",
                        value=age,
                        t_s=ctx.clock.bench_s(now),
                    )
                )
                break

    def check_transmit(self, thread_alive: bool, excused_s: float = 0.0) -> None:
        """``transmit_stall`` if the transmit thread died or has not run for ``stall_s`` (plus
        ``excused_s``, a stall of the calling thread) while the receive thread ran."""
        if self._faults.fault is not None:
            return
        now = time.monotonic()
        age = now - self._live.tx_heartbeat
        # the whole process stalled (the receive thread did not run either): not the loop's fault
        others_ran = now - self._live.rx_heartbeat < self.stall_s / 2
        if not thread_alive or (age > self.stall_s + max(excused_s, 0.0) and others_ran):
            self._faults.latch(
                BenchFault(
                    "transmit_stall",
                    f"bench {self._ctx.name}: the transmit loop has not run for "
                    f"{age * 1e3:.0f} ms (limit {self.stall_s * 1e3:.0f} ms); commands stopped",
                    value=age,
                    t_s=self._ctx.clock.now_s(),
                )
            )

    def excuse_own_stall(self, late_s: float, now: float) -> None:
        """Time this process did not run (GIL held by a long C call, a garbage collection, the
        machine overloaded) is not evidence against the devices: the receive timeouts are
        extended by it.

        Only a stall the receive thread shared counts: its longest gap between frames since
        the transmit loop last looked must span at least half of ``late_s`` (if it kept
        receiving, the process ran and only this loop was late: a slow ``send``, say). And at
        most ``MAX_EXCUSED_TIMEOUTS`` timeouts are excused per message between two of its
        frames, so a silent device is found within twice its timeout however often the
        process stalls."""
        ctx = self._ctx
        rx_gap_s = self._live.take_rx_gap(now)
        if late_s <= STALL_EXCUSE_S or rx_gap_s < late_s / 2:
            return
        added = 0.0
        with ctx.lock:
            for name, spec in ctx.profile.rx.items():
                room = MAX_EXCUSED_TIMEOUTS * spec.timeout_s - self._live.excused[name]
                add = min(late_s, max(room, 0.0))
                self._live.excused[name] += add
                added = max(added, add)
            if added <= 0.0:
                return
            ctx.stats["process_stalls"] += 1
            ctx.stats["excused_stall_us"] += round(added * 1e6)
        log.warning(
            "%s: this process stalled for %.0f ms; receive timeouts extended by %.0f ms",
            ctx.name,
            late_s * 1e3,
            added * 1e3,
        )

    def measured_speed_rpm(self, now: float) -> float | None:
        """The last shaft speed received, ``None`` while its message is overdue."""
        name = self._speed_message
        last = self._live.last_rx[name]
        timeout_s = self._ctx.profile.rx[name].timeout_s
        if last is None or now - last - self._live.excused[name] > timeout_s:
            return None
        return self._receiver.last_speed_rpm
