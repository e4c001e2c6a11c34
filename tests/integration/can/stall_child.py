"""The process the SIGSTOP test (``test_stall.py``) stops: a CAN bench with its emulator, as
``drivebench serve --emulate`` runs it (the virtual bus is in-process, so bench and emulator share
the process), executing one operating point through the engine, with a recorder on the bus.

``python -m tests.integration.can.stall_child --profile FILE --out RESULT.json``

It prints ``MEASURING`` once the point is steady and its measuring window begins (the parent
stops the process then), runs the point to its end, and writes what it saw as JSON:

* ``frames``: every frame on the bus as ``[arrival, sent, id, data hex]``; ``arrival`` is the
  recorder's monotonic time, ``sent`` the virtual bus's stamp at ``send`` (wall clock) converted
  to monotonic time with ``wall_minus_mono``;
* ``blocks``: ``[t0, t_end]`` (monotonic) of every block ``read`` returned to the engine;
* ``points``: the records the run stored; ``outcome``; ``events``;
* ``fault``: the bench's latched fault (``limit``, ``value``, ``t_mono``), ``mode``, ``stats``.

With ``--stop-self`` the engine's thread stops the process itself (``SIGSTOP`` to its own pid, in
the second block of the measuring window, after printing ``STOPPING`` in the first), holding the
interpreter lock, with a switch interval longer than the stall: when the process continues, the
engine's thread runs first and keeps running until it blocks, as after a garbage collection or a
long C call in that thread. Its next ``read`` comes before any of the bench's own threads has
run, and (before issue 9) returned the stall's span as data and completed the point with it.

:func:`run_stalled` is the parent's side (``test_stall.py``, ``benchmarks/can_stall.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import can

from sequences.steps import (
    BeginPoint,
    ChannelCriterion,
    Measure,
    SetPoint,
    SteadyCriteria,
    WaitSteady,
)
from service.bench.canbus import open_can_bench
from service.bench.port import SampleBlock
from service.engine.records import EventRecord, MemorySink
from service.engine.runner import Runner


class Recorder:
    """Every frame on the channel, stamped on arrival (monotonic) and with its send stamp."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frames: list[tuple[float, float, int, str]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is not None:
                with self._lock:
                    self.frames.append(
                        (time.monotonic(), msg.timestamp, msg.arbitration_id, bytes(msg.data).hex())
                    )

    def count(self) -> int:
        with self._lock:
            return len(self.frames)

    def close(self) -> list[tuple[float, float, int, str]]:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.bus.shutdown()
        return self.frames


class _Sink(MemorySink):
    """Says when the measuring window begins (the steady decision is its last event)."""

    measuring = False

    def event(self, record: EventRecord) -> None:
        super().event(record)
        if record.kind == "steady":
            self.measuring = True
            print("MEASURING", flush=True)


def steps(measure_s: float) -> list[Any]:
    criteria = SteadyCriteria(
        channels=(ChannelCriterion("speed_rpm", max_slope_per_s=50.0, band=10.0),),
        method="slope",
        window_s=0.3,
    )
    return [
        BeginPoint(
            index=0,
            kind="setpoint",
            label="500 rpm 10 N m",
            speed_rpm=500.0,
            torque_nm=10.0,
            quadrant="motoring",
        ),
        SetPoint(
            speed_rpm=500.0, torque_nm=10.0, speed_ramp_rpm_per_s=5000.0, torque_ramp_nm_per_s=200.0
        ),
        WaitSteady(criteria, min_s=0.3, max_s=10.0),
        Measure(window_s=measure_s),
    ]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--measure-s", type=float, default=3.0)
    ap.add_argument("--stop-self", action="store_true")
    args = ap.parse_args()
    for _ in range(ATTEMPTS):
        result = attempt(args)
        if result is not None:
            args.out.write_text(json.dumps(result))
            return
    raise SystemExit(f"this process stalled before measuring in {ATTEMPTS} attempts")


#: a loaded machine may stall this process before the point is steady (a process_stall of its
#: own, correctly): then the run is tried again on a fresh bench, at most this many times
ATTEMPTS = 3


def attempt(args: argparse.Namespace) -> dict[str, Any] | None:
    """One run; ``None`` if this process stalled before it measured."""
    channel = f"stall-{uuid.uuid4().hex[:8]}"
    wall_minus_mono = time.time() - time.monotonic()
    recorder = Recorder(channel)
    bench = open_can_bench(args.profile, channel=channel, seed=1)
    origin = bench.bench_now_s()
    origin = time.monotonic() - origin  # bench time 0 in monotonic time
    blocks: list[tuple[float, float]] = []
    sink = _Sink()
    stop = {"said": not args.stop_self, "done": not args.stop_self, "t": 0.0}

    def on_block(block: SampleBlock) -> None:
        dt = float(block.t_s[1] - block.t_s[0]) if len(block) > 1 else 0.0
        blocks.append((origin + float(block.t_s[0]) - dt, origin + float(block.t_s[-1])))
        if not sink.measuring or stop["done"]:
            return
        if not stop["said"]:  # one block ahead: printing lets the other threads run
            stop["said"] = True
            print("STOPPING", flush=True)
            return
        stop["done"] = True
        # threads that wait for the interpreter lock from now on ask for it only after 10 s:
        # let those already waiting (with the short interval) through first
        sys.setswitchinterval(10.0)
        time.sleep(0.002)
        stop["t"] = time.monotonic()
        os.kill(os.getpid(), signal.SIGSTOP)  # with the interpreter lock held

    try:
        interval = sys.getswitchinterval()
        outcome = Runner(bench, steps(args.measure_s), sink, block_s=0.05, on_block=on_block).run()
        sys.setswitchinterval(interval)
        fault = bench.fault
        if not sink.measuring and fault is not None and fault.limit == "process_stall":
            print(f"stalled before measuring, again: {fault}", file=sys.stderr)
            return None
        # the frames sent once stopped: a few more command periods
        n = recorder.count()
        t_end = time.monotonic() + 5.0
        while recorder.count() < n + 40 and time.monotonic() < t_end:
            time.sleep(0.005)
        result: dict[str, Any] = {
            "wall_minus_mono": wall_minus_mono,
            "origin": origin,
            "outcome": {"state": outcome.state, "reason": outcome.reason},
            "points": [p.to_json() for p in sink.points],
            "events": [{"t_s": e.t_s, "kind": e.kind, "message": e.message} for e in sink.events],
            "blocks": blocks,
            "fault": None
            if fault is None
            else {
                "limit": fault.limit,
                "message": str(fault),
                "value": fault.value,
                "t_mono": None if fault.t_s is None else origin + fault.t_s,
            },
            "t_stop_self": stop["t"],
            "mode": bench.mode.value,
            "stats": dict(bench.stats),
            "emulator": dict(bench.emulator.stats) if bench.emulator is not None else {},
        }
    finally:
        bench.close()
        frames = recorder.close()
    result["frames"] = [(a, s - wall_minus_mono, i, d) for a, s, i, d in frames]
    return result


def _stopped(pid: int) -> bool:
    """The process is in state T (stopped), by ``/proc/<pid>/stat``."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    return stat[stat.rindex(")") + 2] in "Tt"


def run_stalled(
    profile: Path,
    out: Path,
    *,
    stall_s: float = 2.0,
    stop_self: bool = False,
    measure_s: float = 3.0,
) -> dict[str, Any]:
    """Run the child, stop it for ``stall_s`` once it measures, continue it; its result plus
    ``t_stop``/``t_cont`` (monotonic, the same clock as the child's): when it stopped (the
    parent's ``kill``, or the child's own stamp before it stopped itself) and was continued."""
    root = Path(__file__).resolve().parents[3]
    cmd = [sys.executable, "-m", "tests.integration.can.stall_child", "--profile", str(profile)]
    cmd += ["--out", str(out), "--measure-s", str(measure_s)]
    cmd += ["--stop-self"] if stop_self else []
    child = subprocess.Popen(cmd, cwd=root, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None
        line = child.stdout.readline()  # blocks until the child measures (or dies)
        assert line.strip() == "MEASURING", f"child said {line!r}"
        if stop_self:
            line = child.stdout.readline()
            assert line.strip() == "STOPPING", f"child said {line!r}"
            deadline = time.monotonic() + 30.0
            while not _stopped(child.pid):  # it stops itself one block after saying so
                assert time.monotonic() < deadline, "the child did not stop"
                time.sleep(0.001)
            t_stop = time.monotonic()  # (the child's own stamp replaces it below)
            time.sleep(stall_s)  # the stall itself
        else:
            os.kill(child.pid, signal.SIGSTOP)
            t_stop = time.monotonic()
            time.sleep(stall_s)  # the stall itself
        t_cont = time.monotonic()
        os.kill(child.pid, signal.SIGCONT)
        assert child.wait(timeout=120) == 0
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    result: dict[str, Any] = json.loads(out.read_text())
    result["t_stop"], result["t_cont"] = result["t_stop_self"] or t_stop, t_cont
    return result


if __name__ == "__main__":
    main()
