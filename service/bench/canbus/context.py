"""What the parts of one CAN bench share: its bus, its lock, its clock, its counters.

:class:`~service.bench.canbus.backend.CanBench` builds one :class:`BenchContext` and hands it to
the receive path (``receive.py``), the transmit loop (``transmit.py``) and the supervisor
(``supervision.py``). One lock guards the commands, the ramps, the received data and the latched
fault, so a thread never sees half of an update.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import can

from service.bench.canbus.codec import ProfileCodec
from service.bench.canbus.profile import Profile
from service.bench.canbus.rawlog import RawLogSlot

#: the counters in ``CanBench.stats``, in the order they are shown
STATS: tuple[str, ...] = (
    "frames_received",  # decoded and stored
    "frames_sent",
    "malformed_frames",  # wrong length or id format: ignored
    "unknown_frames",  # an id no receive message has
    "error_frames",
    "lost_frames",  # gaps in rolling counters
    "stale_counter_frames",  # a rolling counter that did not advance: not fresh, ignored
    "send_errors",
    "receive_errors",
    "tx_overruns",  # transmit slots skipped because the loop fell a whole period behind
    "process_stalls",  # stalls of this process longer than a receive timeout (process_stall)
    "tx_max_late_us",  # the transmit loop's latest wake-up
)


class BenchClock:
    """Bench time: monotonic time since the bench was opened, moved once when the first frame of
    every receive message arrived (or their timeouts passed), see ``CanBench``."""

    def __init__(self) -> None:
        self.t_open = time.monotonic()
        self.origin = self.t_open

    def bench_s(self, monotonic_s: float) -> float:
        """The bench time of a monotonic time stamp."""
        return monotonic_s - self.origin

    def now_s(self) -> float:
        return time.monotonic() - self.origin


@dataclass(frozen=True, slots=True, eq=False)
class BenchContext:
    name: str
    profile: Profile
    codec: ProfileCodec
    bus: can.BusABC
    #: the bench's one lock (``BenchBase._command_lock``, re-entrant)
    lock: threading.RLock
    clock: BenchClock
    stats: dict[str, int]
    raw_log: RawLogSlot
    #: promote the transmit and receive threads to SCHED_FIFO where permitted
    realtime: bool
    #: signal values a protocol step holds in a transmit message's frames, by message name
    #: (``protocol.py``: hold); guarded by ``lock``
    overrides: dict[str, dict[str, float]] = field(default_factory=dict)
