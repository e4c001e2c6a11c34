"""A CAN worker's real-time scheduling: taken when permitted, said plainly when not."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

from service.worker.realtime import raise_priority

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _in_thread(priority: int) -> tuple[str, int, int]:
    """raise_priority in a fresh thread (the policy is per thread); what it said, and the policy
    of that thread and of a thread it started afterwards."""
    seen: list[tuple[str, int, int]] = []

    def body() -> None:
        said = raise_priority(priority)
        child: list[int] = []
        t = threading.Thread(target=lambda: child.append(os.sched_getscheduler(0)))
        t.start()
        t.join()
        seen.append((said, os.sched_getscheduler(0), child[0]))

    t = threading.Thread(target=body)
    t.start()
    t.join()
    return seen[0]


def test_zero_leaves_normal_scheduling() -> None:
    said, policy, child = _in_thread(0)
    assert "normal scheduling" in said
    assert policy == child == os.SCHED_OTHER


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs CAP_SYS_NICE (root here)")
def test_fifo_for_the_thread_and_every_thread_it_starts() -> None:
    said, policy, child = _in_thread(7)
    assert said == "SCHED_FIFO priority 7"
    assert policy == child == os.SCHED_FIFO


@pytest.mark.skipif(os.geteuid() != 0, reason="needs to drop to an unprivileged user")
def test_without_the_right_it_says_so_and_runs_normally() -> None:
    script = (
        "import os, resource;"
        "from service.worker.realtime import raise_priority;"
        "resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0));"
        "os.setgid(65534); os.setuid(65534);"
        "print(raise_priority(20)); print(os.sched_getscheduler(0))"
    )
    out = subprocess.run(
        [sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.splitlines()
    assert out[0].startswith("normal scheduling: SCHED_FIFO priority 20 not permitted")
    assert "CAP_SYS_NICE" in out[0] and "rtprio limit of at least 20" in out[0]
    assert int(out[1]) == os.SCHED_OTHER
