"""Process and thread settings that let a Python process keep a CAN schedule.

Measured on the project's 2-core machines under load from other work (see
``benchmarks/can_io.py``): with CPython's default 5 ms GIL switch interval, multithreaded
OpenBLAS and normal scheduling, the emulator's 5 ms frames showed gaps up to 87 ms and tripped
40 ms receive timeouts. Each setting here is best effort: without the privilege (CAP_SYS_NICE) a
thread simply keeps normal scheduling.
"""

from __future__ import annotations

import ctypes
import gc
import logging
import os
import sys
import threading

log = logging.getLogger(__name__)

#: GIL switch interval for processes that drive a bus (CPython's default is 5 ms)
SWITCH_INTERVAL_S = 0.0005
#: SCHED_FIFO priority of the transmit, receive and emulator threads (1..99; low on purpose)
RT_PRIORITY = 10

_tuned = False
_tune_lock = threading.Lock()


def tune_process() -> bool:
    """A 0.5 ms GIL switch interval (so one busy thread cannot hold the transmit thread off for
    5 ms), single-threaded OpenBLAS, and ``gc.freeze()`` so the cyclic garbage collector stops
    rescanning everything imported so far (in a pytest process with the web stack loaded,
    generation-2 collections were measured at up to 105 ms, all threads held).

    Process-wide, so applied once per process: the first call tunes and returns ``True``, later
    ones (every bench opened afterwards) change nothing and return ``False``. A full collection
    and a freeze per bench would pause every thread once per run, and in a test session once
    per test, and would freeze whatever the process holds at that moment for good."""
    global _tuned
    with _tune_lock:
        if _tuned:
            return False
        _tuned = True
    if sys.getswitchinterval() > SWITCH_INTERVAL_S:
        sys.setswitchinterval(SWITCH_INTERVAL_S)
    limit_blas_threads()
    gc.collect()  # what is garbage now goes; the survivors are frozen
    gc.freeze()
    log.info("process tuned for a CAN schedule: GIL switch interval, BLAS threads, gc.freeze")
    return True


def promote_current_thread(priority: int = RT_PRIORITY) -> bool:
    """Give the calling thread SCHED_FIFO ``priority`` if allowed. The loops that call this
    always block between frames, and Linux' RT throttling bounds them anyway."""
    if not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, PermissionError) as exc:
        log.debug("real-time priority not available: %s", exc)
        return False
    return True


def limit_blas_threads() -> int:
    """Run OpenBLAS single-threaded in this process; returns how many libraries were set.

    The simulator's small matrix products gain nothing from BLAS threads, but on a loaded
    2-core machine OpenBLAS' thread hand-offs stall ``Simulator.advance`` for up to ~20 ms
    (measured: p99 4.3 ms, max 19 ms per 2 ms step, against p99 0.4 ms, max 1.9 ms with one
    thread). Same effect as ``OPENBLAS_NUM_THREADS=1``.
    """
    count = 0
    try:
        with open("/proc/self/maps", encoding="ascii", errors="replace") as maps:
            paths = {line.split()[-1] for line in maps if "openblas" in line.lower()}
    except OSError:
        return 0
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for sym in (
            "scipy_openblas_set_num_threads64_",
            "scipy_openblas_set_num_threads",
            "openblas_set_num_threads64_",
            "openblas_set_num_threads",
        ):
            fn = getattr(lib, sym, None)
            if fn is not None:
                fn(ctypes.c_int(1))
                count += 1
                break
    return count
