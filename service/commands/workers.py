"""``drivebench serve``'s bench workers: one ``drivebench worker`` process per configured bench.

Each worker takes its bench's lease before it touches the bus or a run, and prints a ready line;
one that cannot (the bench is owned elsewhere: the message names the holder) exits at once and
its bench is refused. At shutdown the workers stop first: each brings its bench to a safe stop
and leaves its run ``interrupted``; only then do the HTTP server and its streams close.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

from service.settings import Settings
from service.worker.handshake import PARENT_ENV, READY

#: how long serve waits for a worker to own its bench
READY_TIMEOUT_S = 60.0
#: how long a worker may take to stop (a safe stop: torque, then speed, then disable)
STOP_TIMEOUT_S = 30.0


@dataclass
class WorkerProcess:
    bench_id: str
    proc: subprocess.Popen[str]
    ready: threading.Event = field(default_factory=threading.Event)
    refusal: list[str] = field(default_factory=list)


def worker_env(settings: Settings) -> dict[str, str]:
    """The worker's settings: this process's, passed on in the environment."""
    env = dict(os.environ)
    env.update(
        {
            "DRIVEBENCH_DATABASE_URL": settings.database_url,
            "DRIVEBENCH_BENCHES": json.dumps(settings.benches),
            "DRIVEBENCH_EMULATE": json.dumps(settings.emulate),
            "DRIVEBENCH_CAN_INTERFACE": settings.can_interface,
            "DRIVEBENCH_CAN_CHANNEL": settings.can_channel,
            "DRIVEBENCH_DATA_DIR": str(settings.data_dir),
            "DRIVEBENCH_WORKER_POLL_S": str(settings.worker_poll_s),
            "DRIVEBENCH_LEASE_TAKEOVER_S": str(settings.lease_takeover_s),
        }
    )
    if settings.pace is not None:
        env["DRIVEBENCH_PACE"] = str(settings.pace)
    else:
        env.pop("DRIVEBENCH_PACE", None)
    return env


def start_workers(settings: Settings, bench_ids: Iterable[str]) -> list[WorkerProcess]:
    """One worker process per bench; returns once each owns its bench or has exited."""
    env = worker_env(settings)
    env[PARENT_ENV] = str(os.getpid())  # the worker stops (safely) when this process is gone
    started: list[WorkerProcess] = []
    for bench_id in bench_ids:
        proc = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "worker", "--only", bench_id],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,  # a Ctrl-C in the terminal reaches serve, which stops them
        )
        started.append(WorkerProcess(bench_id, proc))
    for w in started:
        threading.Thread(
            target=_follow, args=(w,), daemon=True, name=f"follow-{w.bench_id}"
        ).start()
    deadline = time.monotonic() + READY_TIMEOUT_S
    for w in started:
        while not w.ready.wait(0.05):
            if w.proc.poll() is not None or time.monotonic() > deadline:
                break
    return started


def _follow(w: WorkerProcess) -> None:
    """Pass the worker's output on (its standard error is its log) and spot its ready line."""
    assert w.proc.stdout is not None and w.proc.stderr is not None

    def errors() -> None:
        assert w.proc.stderr is not None
        for line in w.proc.stderr:
            if line.startswith("drivebench worker:"):
                w.refusal.append(line.strip())
            sys.stderr.write(line)

    threading.Thread(target=errors, daemon=True).start()
    for line in w.proc.stdout:
        if line.startswith(READY):
            w.ready.set()
        sys.stderr.write(line)


def stop_workers(workers: Iterable[WorkerProcess], timeout_s: float = STOP_TIMEOUT_S) -> None:
    """SIGTERM to every worker (each stops its bench safely), wait, SIGKILL a straggler."""
    alive = [w for w in workers if w.proc.poll() is None]
    for w in alive:
        w.proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    for w in alive:
        try:
            w.proc.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            sys.stderr.write(
                f"drivebench: the worker of bench {w.bench_id} did not stop within "
                f"{timeout_s:.0f} s: killing it (its run is found interrupted at the next start)\n"
            )
            w.proc.kill()
            w.proc.wait()
