"""Real-time scheduling for a CAN bench's worker process.

A CAN bench's frames are due every few milliseconds and its receive timeouts are tens of
milliseconds. A separate process keeps the API's interpreter lock away from them, but not the
rest of the host: on a loaded two-core machine a normal-priority process waits 80-180 ms for a
core (measured: ``tests/api/test_processes.py``, load average 6), longer than the timeouts, and
the run faults on stale data. Under ``SCHED_FIFO`` the worker's threads run before every
normal-priority task on the host; the kernel's real-time throttling
(``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default) still leaves the rest of the machine
a share should one of them spin.

The bus threads themselves (transmit, receive, emulator) raise their own priority above this
one (``service.bench.canbus.realtime.RT_PRIORITY``, 10), so within the worker they still preempt
the engine and the database writes. Simulated benches are never raised: they run flat out, far
faster than real time, and have no deadline to meet.
"""

from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)


def raise_priority(priority: int) -> str:
    """Move the calling thread, and every thread it starts afterwards, to ``SCHED_FIFO`` at
    ``priority`` (1-99; 0 leaves it alone). What happened, for the worker's log: a process
    without the right (``CAP_SYS_NICE``, or an ``rtprio`` limit in
    ``/etc/security/limits.conf``) keeps its normal priority and says so."""
    if priority <= 0:
        return "normal scheduling (worker_rt_priority 0)"
    if not hasattr(os, "sched_setscheduler"):
        return "normal scheduling (no SCHED_FIFO on this platform)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        message = (
            f"normal scheduling: SCHED_FIFO priority {priority} not permitted (give the worker "
            f"CAP_SYS_NICE or an rtprio limit of at least {priority}); other load on this host "
            "can delay its frames"
        )
        log.warning(message)
        return message
    except OSError as exc:
        message = f"normal scheduling: SCHED_FIFO priority {priority}: {exc}"
        log.warning(message)
        return message
    return f"SCHED_FIFO priority {priority}"
