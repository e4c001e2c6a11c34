"""Reactions of the CAN bench to a stall of its process and to a silent device, and the emulated
dynamometer's ramp-down after its own command timeout (issue 9).

1. Stall: a bench and its emulator in a subprocess (``tests/integration/can/stall_child.py``,
   as ``drivebench serve --emulate`` runs them) measure a point at 500 rpm / 10 N m; the
   process is stopped with SIGSTOP for ``--stall-s`` and continued (SIGCONT). From SIGCONT to
   the latched fault (the bench's own time stamp) and to the first command frame sent after
   the stall (the virtual bus's send stamp), and whether that frame and all after it are the
   safe values. Stopped by this process (``parent``: any thread may run first) and by the
   child's engine thread holding the interpreter lock (``engine``: it runs first).
2. Silence: in this process, the drive's status message ``DB_DRIVE_STAT`` stops (the emulator's
   bus drops it). From its last frame (send stamp) to the latched ``stale_data`` (the bench's
   stamp), to the first frame of the torque ramp-down and to the first safe frame (drives
   disabled: after the torque ramp, the speed ramp and the settle time).
3. Dynamometer: in this process, at 500 rpm / 10 N m, the bench's frames stop reaching the bus
   (the service died). From the last command frame to the start of the dynamometer's own
   ramp (speed below 490 rpm), the ramp's duration from 450 to 50 rpm, the time to below
   5 rpm and the undershoot.

Run from the repository root (it uses the test rig of ``tests/``):

    .venv/bin/python benchmarks/can_stall.py [--profile drivebench-default] [--runs 5]
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import can
import numpy as np

from service.bench.canbus import load_profile, open_can_bench
from service.bench.canbus.codec import ProfileCodec
from service.bench.canbus.faultbus import FaultInjectingBus
from service.bench.commands import CommandUpdate, Setpoint
from service.bench.port import BenchFault

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))  # the stall rig of tests/
from tests.integration.can.stall_child import run_stalled  # noqa: E402

DRIVE_CMD, DYNO_CMD, DRIVE_STAT, XDCR = 0x100, 0x101, 0x200, 0x210


def _gap(times: list[float], at_least_s: float) -> tuple[float, float]:
    for a, b in itertools.pairwise(times):
        if b - a >= at_least_s:
            return a, b
    raise RuntimeError(f"no gap of {at_least_s} s")


def stall(profile: Path, stall_s: float, stop_self: bool, out: Path) -> dict[str, Any]:
    r = run_stalled(profile, out, stall_s=stall_s, stop_self=stop_self, measure_s=3.0)
    codec = ProfileCodec(load_profile(profile))
    frames = r["frames"]
    fault = r["fault"] or {}
    first_after: list[float] = []
    safe = True
    for fid in (DRIVE_CMD, DYNO_CMD):
        c = codec.tx_by_id[fid]
        sent = sorted((s, d) for _, s, i, d in frames if i == fid)
        _, after = _gap([s for s, _ in sent], stall_s * 0.9)
        first_after.append(after)
        for s, d in sent:
            if s >= after:
                f = c.decode(bytes.fromhex(d))
                safe &= f.enabled is False and set(f.channels.values()) == {0.0}
    late = [b for _, b in r["blocks"] if b > r["t_stop"] + 0.01]
    return {
        "limit": fault.get("limit"),
        "gap_ms": (fault.get("value") or float("nan")) * 1e3,
        "fault_ms": (fault["t_mono"] - r["t_cont"]) * 1e3 if fault.get("t_mono") else np.nan,
        "first_frame_ms": (min(first_after) - r["t_cont"]) * 1e3,
        "all_safe": safe,
        "blocks_in_stall": len(late),
        "points": len(r["points"]),
        "outcome": r["outcome"]["state"],
    }


class Recorder(can.Listener):
    """Frames with the virtual bus's send stamps (wall clock), converted to monotonic time."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.offset = time.time() - time.monotonic()
        self.frames: list[tuple[float, can.Message]] = []
        self.notifier = can.Notifier(self.bus, [self])

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append((msg.timestamp - self.offset, msg))

    def of(self, fid: int) -> list[tuple[float, can.Message]]:
        return [(t, m) for t, m in list(self.frames) if m.arbitration_id == fid]

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()


def _rig(profile: str) -> tuple[Any, Recorder, dict[str, FaultInjectingBus]]:
    channel = f"bench-{uuid.uuid4().hex[:8]}"
    rec = Recorder(channel)
    wrapped: dict[str, FaultInjectingBus] = {}

    def wrap(key: str) -> Any:
        def _wrap(bus: can.BusABC) -> FaultInjectingBus:
            wrapped[key] = FaultInjectingBus(bus)
            return wrapped[key]

        return _wrap

    bench = open_can_bench(
        profile, channel=channel, bus_wrapper=wrap("bench"), emulator_bus_wrapper=wrap("emu")
    )
    bench.command(CommandUpdate(speed_rpm=Setpoint.ramp(500.0, 5000.0), enabled=True))
    bench.command(CommandUpdate(drive_torque_nm=Setpoint.step(10.0)))
    bench.read(0.5)
    return bench, rec, wrapped


def silence(profile: str) -> dict[str, float]:
    bench, rec, wrapped = _rig(profile)
    codec = ProfileCodec(bench.profile).tx_by_id[DRIVE_CMD]
    try:
        wrapped["emu"].drop_ids = {DRIVE_STAT}
        t_end = time.monotonic() + 2.0
        fault: BenchFault | None = None
        while fault is None and time.monotonic() < t_end:
            try:
                bench.read(0.005)
            except BenchFault as exc:
                fault = exc
        assert fault is not None and fault.t_s is not None
        t_fault = time.monotonic() - bench.bench_now_s() + fault.t_s
        bench.safe_stop()
        time.sleep(0.05)  # a few frames of the stopped bench
        t_last = rec.of(DRIVE_STAT)[-1][0]
        cmds = [(t, codec.decode(m.data)) for t, m in rec.of(DRIVE_CMD) if t > t_last]
        t_ramp = next(t for t, f in cmds if f.channels["drive_torque_nm"] < 10.0 - 1e-6)
        t_safe = next(t for t, f in cmds if f.enabled is False)
        return {
            "limit_ok": float(fault.limit == "stale_data"),
            "fault_ms": (t_fault - t_last) * 1e3,
            "ramp_ms": (t_ramp - t_last) * 1e3,
            "safe_ms": (t_safe - t_last) * 1e3,
            "timeout_ms": bench.profile.rx["DB_DRIVE_STAT"].timeout_s * 1e3,
        }
    finally:
        bench.close()
        rec.close()


def dyno(profile: str) -> dict[str, float]:
    bench, rec, wrapped = _rig(profile)
    c = ProfileCodec(bench.profile).rx_by_id[XDCR]
    emu = bench.profile.model.emulator
    try:
        wrapped["bench"].drop_all = True  # the service is gone
        time.sleep(0.1 + 500.0 / emu.dyno_stop_ramp_rpm_per_s + 1.0)  # the ramp and its tail
        t_last = rec.of(DYNO_CMD)[-1][0]
        sp = [(t - t_last, c.decode(m.data).channels["speed_rpm"]) for t, m in rec.of(XDCR)]
        sp = [(t, v) for t, v in sp if t >= 0]
        t_leave = next(t for t, v in sp if v < 490.0)
        t_450 = next(t for t, v in sp if v < 450.0)
        t_50 = next(t for t, v in sp if v < 50.0)
        t_5 = next(t for t, v in sp if abs(v) < 5.0)
        return {
            "timeout_ms": emu.command_timeout_s * 1e3,
            "ramp_rpm_per_s": emu.dyno_stop_ramp_rpm_per_s,
            "leave_ms": t_leave * 1e3,
            "ramp_450_50_ms": (t_50 - t_450) * 1e3,
            "below_5_ms": t_5 * 1e3,
            "undershoot_rpm": min(v for _, v in sp),
            "settled_within_rpm": max(abs(v) for t, v in sp if t > t_5 + 0.5),
        }
    finally:
        bench.close()
        rec.close()


def _summary(values: list[float]) -> str:
    a = np.asarray(values, dtype=float)
    return f"median {np.median(a):7.1f}  min {a.min():7.1f}  max {a.max():7.1f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="drivebench-default")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--stall-s", type=float, default=2.0)
    args = ap.parse_args()
    profile = load_profile(args.profile)
    print(f"CPUs: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}; profile {profile.name}")

    with tempfile.TemporaryDirectory() as tmp:
        for variant in ("parent", "engine"):
            runs = [
                stall(profile.path, args.stall_s, variant == "engine", Path(tmp) / "r.json")
                for _ in range(args.runs)
            ]
            print(f"\nSIGSTOP {args.stall_s:g} s ({variant} stops), {len(runs)} runs:")
            for r in runs:
                print(
                    f"  fault {r['limit']} (gap {r['gap_ms']:.0f} ms) {r['fault_ms']:.2f} ms "
                    f"after SIGCONT; first command frame {r['first_frame_ms']:.2f} ms after, "
                    f"all safe: {r['all_safe']}; blocks in the stall {r['blocks_in_stall']}, "
                    f"points {r['points']}, run {r['outcome']}"
                )
            print(
                f"  SIGCONT -> fault (ms):               {_summary([r['fault_ms'] for r in runs])}"
            )
            print(
                "  SIGCONT -> first (safe) frame (ms):  "
                f"{_summary([r['first_frame_ms'] for r in runs])}"
            )

    sil = [silence(args.profile) for _ in range(args.runs)]
    print(
        f"\nsilence of DB_DRIVE_STAT (timeout_s {sil[0]['timeout_ms']:.0f} ms), {len(sil)} runs, "
        "from its last frame:"
    )
    print(f"  -> stale_data (ms):                   {_summary([r['fault_ms'] for r in sil])}")
    print(f"  -> first ramp-down frame (ms):        {_summary([r['ramp_ms'] for r in sil])}")
    print(f"  -> first safe frame, disabled (ms):   {_summary([r['safe_ms'] for r in sil])}")

    dy = [dyno(args.profile) for _ in range(args.runs)]
    print(
        f"\nemulated dynamometer, 500 rpm, commands cut (command_timeout_s "
        f"{dy[0]['timeout_ms']:.0f} ms, dyno_stop_ramp {dy[0]['ramp_rpm_per_s']:.0f} rpm/s), "
        f"{len(dy)} runs, from the last command frame:"
    )
    print(f"  -> ramp starts (< 490 rpm) (ms):      {_summary([r['leave_ms'] for r in dy])}")
    print(f"  ramp 450 -> 50 rpm (ms):              {_summary([r['ramp_450_50_ms'] for r in dy])}")
    print(f"  -> below 5 rpm (ms):                  {_summary([r['below_5_ms'] for r in dy])}")
    print(f"  undershoot (rpm):                     {_summary([r['undershoot_rpm'] for r in dy])}")
    print(
        f"  |speed| from 0.5 s after (rpm):       {_summary([r['settled_within_rpm'] for r in dy])}"
    )


if __name__ == "__main__":
    main()
