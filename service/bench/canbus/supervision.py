"""Supervision of a CAN bench: receive timeouts, stalls of the process, thread liveness, bus
state, and the latch that holds the first fault.

The transmit thread runs :meth:`Supervisor.check` every ``supervision.check_period_s`` (so a
dead receive thread is found well within 0.5 s); ``read`` checks that the transmit loop itself
still runs and that what it returns is fresh. Faults are *latched*: until the operator's reset
(``CanBench.reset``) every ``read`` raises the first one.

=================  ===========================================  =================================
limit              cause                                        commands
=================  ===========================================  =================================
``stale_data``     a receive message (or a page of a            ramp to zero (safe stop), safe
                   multiplexed one) older than its timeout
``process_stall``  this process did not run for longer than     safe values at once (drives off)
                   the shortest receive timeout
``drive_fault``    a fault word of the drive is non-zero        ramp to zero (safe stop), safe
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

A gap is never excused. Time during which this process did not run (stopped with SIGSTOP, a
garbage collection or a C call holding the interpreter lock, the machine swapping) is time in
which nobody watched the devices and nobody refreshed the commands: the devices' own command
timeouts may have tripped, and whatever the interface queued meanwhile is old. Whichever of the
bench's threads runs first afterwards finds it (the transmit loop by the gap since its own last
pass, the receive thread by the gap between two frames of a message, ``read`` by the age of the
newest frame) and latches ``process_stall``; the transmit loop sends the safe values before
anything else (never the old torque with the drives enabled), and no ``read`` returns data from
the gap.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING

import can

from service.bench.canbus.context import BenchContext
from service.bench.canbus.profile import page_key, watched
from service.bench.port import BenchFault, StaleData

if TYPE_CHECKING:
    from service.bench.canbus.receive import Receiver

log = logging.getLogger(__name__)

#: the transmit loop counts as stalled when it has not run for this many of its periods
#: (and at least TX_STALL_MIN_S)
TX_STALL_PERIODS = 10.0
TX_STALL_MIN_S = 0.1

#: faults after which nothing more is sent (the bus itself is the problem)
SILENCING = frozenset({"bus_off", "bus_error", "send_error", "transmit_stall", "transmit_error"})
#: faults after which the safe values are sent at once, without a ramp: the commands were not
#: refreshed for longer than a receive timeout, so the drives may have timed out by themselves,
#: and a ramp would first send the old torque with the drives enabled again
SAFE_AT_ONCE = frozenset({"process_stall"})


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
            first = self.fault is None
            for react in self._reactions:
                react(fault)
            # visible (to readers that do not take the lock) only once it has been reacted to:
            # whoever sees the fault sees the bench already silent or stopping
            if first:
                self.fault = fault
                log.error("%s: fault %s: %s", self._name, fault.limit, fault)
        self.event.set()

    def raise_if_latched(self) -> None:
        fault = self.fault
        if fault is not None:
            raise fault

    def clear(self) -> None:
        self.fault = None
        self.event.clear()


class Liveness:
    """The evidence the supervisor judges: when each receive message last arrived, and when the
    receive and transmit threads last ran (monotonic times). Written by those threads, per
    message under the bench's lock."""

    def __init__(self, messages: Iterable[str], t_open: float) -> None:
        self.last_rx: dict[str, float | None] = dict.fromkeys(messages)
        #: a message not seen yet is as old as the time since this (the opening, a reset)
        self.since = t_open
        self.rx_heartbeat = t_open
        self.tx_heartbeat = t_open
        #: the receive thread's longest gap between frames since the transmit loop last looked
        self.rx_max_gap_s = 0.0

    def frame_arrived(self, now: float) -> None:
        gap_s = now - self.rx_heartbeat
        if gap_s > self.rx_max_gap_s:
            self.rx_max_gap_s = gap_s
        self.rx_heartbeat = now

    def message_seen(self, name: str, now: float) -> float | None:
        """A frame of ``name`` arrived; the gap since its previous frame (``None``: the first)."""
        last = self.last_rx[name]
        self.last_rx[name] = now
        return None if last is None else now - last

    def rx_gap(self, now: float) -> float:
        """The receive thread's longest gap since the transmit loop last looked (counting the
        one running)."""
        return max(self.rx_max_gap_s, now - self.rx_heartbeat)

    def take_rx_gap(self, now: float) -> float:
        """:meth:`rx_gap`, and start over (the transmit loop, once per pass)."""
        gap_s = self.rx_gap(now)
        self.rx_max_gap_s = 0.0
        return gap_s

    def all_seen(self) -> bool:
        return all(t is not None for t in self.last_rx.values())

    def restart(self, now: float) -> None:
        """Start over at ``now`` (an operator reset): no message seen yet, timeouts counted from
        now."""
        self.last_rx = dict.fromkeys(self.last_rx)
        self.since = self.rx_heartbeat = self.tx_heartbeat = now
        self.rx_max_gap_s = 0.0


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
        #: the shortest receive timeout: a gap in this process's running longer than this is a
        #: ``process_stall`` (a device could have fallen silent unnoticed for longer than that)
        #: every supervised receive message, or page of a multiplexed one, and its timeout
        self._timeouts = watched(profile)
        self._shortest, self.unsupervised_s = min(self._timeouts.items(), key=lambda kv: kv[1])
        speed = profile.measurements["speed_rpm"]
        self._speed_message = page_key(speed.message.name, speed.mux)
        reg = profile.measurements.get("dyno_regulator_nm")
        self._regulator_message = None if reg is None else page_key(reg.message.name, reg.mux)

    # --- the transmit loop -------------------------------------------------------------------

    def check_pass(self, gap_s: float, now: float) -> None:
        """The transmit loop's pass at ``now`` came ``gap_s`` after its previous one (called
        before anything is sent). If that is longer than the shortest receive timeout and the
        receive thread did not run either (its longest gap between frames spans at least half
        of it), the whole process stalled: ``process_stall``. If the receive thread kept
        receiving, only this loop was late (a slow ``send``): that is ``transmit_stall``'s
        business (``check_transmit``), judged by ``read``."""
        rx_gap_s = self._live.take_rx_gap(now)
        if gap_s > self.unsupervised_s and rx_gap_s >= gap_s / 2:
            self.process_stall(gap_s, now, "the transmit loop's gap between two passes")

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
        self.check_ages(now)

    # --- any thread ----------------------------------------------------------------------------

    def check_ages(self, now: float) -> None:
        """Every receive message's newest frame is within its timeout (also before its first
        frame). Past it: ``stale_data``, or ``process_stall`` if the transmit loop did not run
        either for longer than the shortest timeout (``read`` got here first after a stall)."""
        ctx = self._ctx
        if self._faults.fault is not None:
            return
        for name, timeout_s in self._timeouts.items():
            last = self._live.last_rx[name]
            age = now - (self._live.since if last is None else last)
            if age <= timeout_s:
                continue
            tx_age = now - self._live.tx_heartbeat
            if tx_age > self.unsupervised_s:
                self.process_stall(
                    tx_age, now, f"the newest frame of {name} is {age * 1e3:.0f} ms old"
                )
                return
            what = "no frame yet" if last is None else "no frame"
            self._faults.latch(
                StaleData(
                    f"bench {ctx.name}: receive message {name}: {what} for "
                    f"{age * 1e3:.0f} ms (timeout_s {timeout_s * 1e3:.0f} ms)",
                    value=age,
                    t_s=ctx.clock.bench_s(now),
                )
            )
            return

    def frame_gap(self, name: str, gap_s: float, now: float) -> None:
        """A frame of ``name`` arrived ``gap_s`` after its previous one (the receive thread).
        Longer than its timeout: ``stale_data``, or ``process_stall`` if the transmit loop did
        not run either meanwhile; the frame and what follows it are not data until a reset."""
        if self._faults.fault is not None:
            return
        timeout_s = self._timeouts[name]
        if gap_s <= timeout_s:
            return
        tx_age = now - self._live.tx_heartbeat
        if tx_age >= gap_s / 2 and tx_age > self.unsupervised_s:
            self.process_stall(
                gap_s, now, f"a gap of {gap_s * 1e3:.0f} ms between frames of {name}"
            )
            return
        self._faults.latch(
            StaleData(
                f"bench {self._ctx.name}: receive message {name}: a gap of {gap_s * 1e3:.0f} ms "
                f"between two frames (timeout_s {timeout_s * 1e3:.0f} ms)",
                value=gap_s,
                t_s=self._ctx.clock.bench_s(now),
            )
        )

    def process_stall(self, gap_s: float, now: float, evidence: str) -> None:
        ctx = self._ctx
        if self._faults.fault is None:
            ctx.stats["process_stalls"] += 1
        self._faults.latch(
            BenchFault(
                "process_stall",
                f"bench {ctx.name}: this process did not run for {gap_s * 1e3:.0f} ms "
                f"({evidence}), longer than the shortest receive timeout "
                f"({self.unsupervised_s * 1e3:.0f} ms, {self._shortest}): the devices went "
                "unwatched and their commands unrefreshed; the safe values were sent and what "
                "arrived meanwhile is not used. Reset the bench to go on",
                value=gap_s,
                t_s=ctx.clock.bench_s(now),
            )
        )

    # --- read ----------------------------------------------------------------------------------

    def check_transmit(self, thread_alive: bool, late_s: float = 0.0) -> None:
        """``transmit_stall`` if the transmit thread died, or has not run for ``stall_s`` while
        the rest of the process ran. If the process did not run either (the receive thread's
        gap, or the caller's own lateness ``late_s``, spans at least half of it), it is a
        ``process_stall``."""
        if self._faults.fault is not None:
            return
        now = time.monotonic()
        age = now - self._live.tx_heartbeat
        if thread_alive and age <= self.stall_s:
            return
        stalled = max(self._live.rx_gap(now), late_s) >= age / 2
        if thread_alive and stalled:
            if age > self.unsupervised_s:
                self.process_stall(age, now, "the transmit loop had not run since")
            return
        self._faults.latch(
            BenchFault(
                "transmit_stall",
                f"bench {self._ctx.name}: the transmit loop has not run for "
                f"{age * 1e3:.0f} ms (limit {self.stall_s * 1e3:.0f} ms); commands stopped",
                value=age,
                t_s=self._ctx.clock.bench_s(now),
            )
        )

    def measured_speed_rpm(self, now: float) -> float | None:
        """The last shaft speed received, ``None`` while its message is overdue."""
        name = self._speed_message
        last = self._live.last_rx[name]
        timeout_s = self._timeouts[name]
        if last is None or now - last > timeout_s:
            return None
        return self._receiver.last_speed_rpm

    def regulator_output_nm(self, now: float) -> float | None:
        """The dynamometer's last speed regulator output received (P21's input), ``None``
        while there is none or its message is overdue (the profile maps none: always)."""
        name = self._regulator_message
        if name is None:
            return None
        last = self._live.last_rx[name]
        if last is None or now - last > self._timeouts[name]:
            return None
        value = self._receiver.last_regulator_nm
        return None if math.isnan(value) else value
