"""CAN I/O of the bench backend on python-can's virtual bus: timing, throughput, CPU, losses.

1. Command period jitter: the backend with the in-process emulator (profile
   ``drivebench-default``, its transmit periods set to 5 ms and to 1 ms); a listener on the same
   virtual channel takes the send time stamps the virtual bus puts on every frame. Period error
   = |interval - period|: p50, p99, max.
2. Decode throughput: frames/s through ``MessageCodec.decode`` (cantools, ``decode_choices=False``)
   and through the backend's whole receive path (id lookup, decode, counter check, storage),
   single thread, over the ``labx-inverter-b`` receive messages.
3. CPU share: per-thread CPU time (``/proc/self/task/<tid>/stat``) of the transmit, receive and
   emulator threads during the jitter runs, as % of one core.
4. Losses: a sender plays the ``labx-inverter-b`` devices at 2,000 frames/s (transducer frames
   with rolling counters) for ``--lossless-s``; the backend must receive every frame (frame
   count, counter gaps, no fault).

    .venv/bin/python benchmarks/can_io.py [--jitter-s 10] [--lossless-s 60]

Goals (issue 5): p99 period error < 0.5 ms at 5 ms; decode >= 20,000 frames/s; no frame lost at
2,000 frames/s for 60 s.
"""

from __future__ import annotations

import argparse
import gc
import os
import tempfile
import threading
import time
import uuid
from pathlib import Path

import can
import numpy as np
import yaml

from service.bench.canbus import open_can_bench
from service.bench.canbus.codec import ProfileCodec
from service.bench.canbus.profile import PROFILES_DIR, load_profile
from service.bench.canbus.realtime import promote_current_thread
from service.bench.commands import CommandUpdate, Setpoint

TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")

#: garbage-collection pauses (ms) seen during the runs: they hold every thread
GC_PAUSES_MS: list[float] = []
_gc_start = [0.0]


def _gc_probe(phase: str, info: dict[str, int]) -> None:
    if phase == "start":
        _gc_start[0] = time.perf_counter()
    else:
        GC_PAUSES_MS.append((time.perf_counter() - _gc_start[0]) * 1e3)


def thread_cpu_s(native_id: int | None) -> float:
    if native_id is None:
        return 0.0
    try:
        fields = Path(f"/proc/self/task/{native_id}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) * TICK_S  # utime + stime


def profile_with_period(directory: Path, period_s: float) -> Path:
    data = yaml.safe_load((PROFILES_DIR / "drivebench-default.yaml").read_text())
    data["dbc"] = str(PROFILES_DIR / data["dbc"])
    for spec in data["transmit"].values():
        spec["period_s"] = period_s
    path = directory / f"default-{period_s * 1e3:g}ms.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def jitter(profile: Path, period_s: float, seconds: float) -> dict[str, float]:
    channel = f"bench-{uuid.uuid4().hex[:8]}"
    listener = can.Bus(interface="virtual", channel=channel)
    stamps: list[float] = []
    stop = threading.Event()

    def listen() -> None:
        while not stop.is_set():
            msg = listener.recv(0.05)
            if msg is not None and msg.arbitration_id == 0x100:
                stamps.append(msg.timestamp)

    t = threading.Thread(target=listen, daemon=True)
    t.start()
    bench = open_can_bench(profile, channel=channel, seed=0)
    try:
        bench.command(
            CommandUpdate(
                speed_rpm=Setpoint.ramp(1000.0, 2000.0),
                drive_torque_nm=Setpoint.ramp(20.0, 100.0),
                enabled=True,
            )
        )
        emulator = bench.emulator
        threads = {
            "transmit": bench._tx.thread.native_id if bench._tx.thread else None,
            "receive": next((t.native_id for t in bench._rx.threads()), None),
            "emulator": emulator._thread.native_id if emulator and emulator._thread else None,
        }
        cpu0 = {k: thread_cpu_s(v) for k, v in threads.items()}
        GC_PAUSES_MS.clear()
        gc.callbacks.append(_gc_probe)
        proc0, wall0 = time.process_time(), time.monotonic()
        t_end = wall0 + seconds
        faults = 0
        while time.monotonic() < t_end:
            try:
                bench.read(0.1)  # the engine's block size
            except Exception:
                faults += 1
                bench.reset()
                bench.command(
                    CommandUpdate(
                        speed_rpm=Setpoint.step(1000.0),
                        drive_torque_nm=Setpoint.step(20.0),
                        enabled=True,
                    )
                )
        wall = time.monotonic() - wall0
        cpu = {k: (thread_cpu_s(v) - cpu0[k]) / wall * 100 for k, v in threads.items()}
        proc = (time.process_time() - proc0) / wall * 100
        overruns = bench.stats["tx_overruns"]
        stalls = bench.stats["process_stalls"]
        gc.callbacks.remove(_gc_probe)
    finally:
        bench.close()
        stop.set()
        t.join()
        listener.shutdown()
    ts = np.asarray(stamps)
    err_ms = np.abs(np.diff(ts) - period_s) * 1e3
    return {
        "frames": float(len(ts)),
        "p50_ms": float(np.percentile(err_ms, 50)),
        "p99_ms": float(np.percentile(err_ms, 99)),
        "max_ms": float(err_ms.max()),
        "max_at_s": float(ts[int(np.argmax(err_ms))] - ts[0]),
        "span_s": float(ts[-1] - ts[0]),
        "overruns": float(overruns),
        "process_stalls": float(stalls),
        "gc_pauses": float(len(GC_PAUSES_MS)),
        "gc_max_ms": max(GC_PAUSES_MS, default=0.0),
        "faults": float(faults),
        "cpu_process_pct": proc,
        **{f"cpu_{k}_pct": v for k, v in cpu.items()},
    }


def decode_throughput(n: int = 200_000) -> dict[str, float]:
    profile = load_profile("labx-inverter-b")
    codec = ProfileCodec(profile)
    sender = ProfileCodec(profile)
    values = {
        "torque_nm": 20.0,
        "dc_voltage_v": 400.0,
        "dc_current_a": 5.0,
        "winding_temp_c": 60.0,
        "housing_temp_c": 40.0,
        "drive_state": 1.0,
        "fault_code": 0.0,
    }
    frames = [
        c.frame({**values, "speed_rpm": 900.0 + k}) for c in sender.rx.values() for k in range(16)
    ]
    msgs = [frames[i % len(frames)] for i in range(n)]
    t0 = time.perf_counter()
    for m in msgs:
        codec.rx_by_id[m.arbitration_id].decode(m.data)
    codec_rate = n / (time.perf_counter() - t0)
    # the backend's receive path, on a bus nobody else talks on (no emulator)
    bench = open_can_bench(profile, channel=f"dec-{uuid.uuid4().hex[:8]}", emulate=False)
    try:
        t0 = time.perf_counter()
        for m in msgs:
            bench._rx.on_frame(m)
        path_rate = n / (time.perf_counter() - t0)
    finally:
        bench.close()
    return {"codec_frames_per_s": codec_rate, "receive_path_frames_per_s": path_rate}


def lossless(seconds: float, rate_hz: float = 2000.0) -> dict[str, float]:
    """Play the labx devices at ``rate_hz`` frames/s; count what the backend received."""
    profile = load_profile("labx-inverter-b")
    channel = f"loss-{uuid.uuid4().hex[:8]}"
    player = can.Bus(interface="virtual", channel=channel)
    codecs = ProfileCodec(profile).rx
    values = {
        "speed_rpm": 0.0,
        "torque_nm": 0.0,
        "dc_voltage_v": 400.0,
        "dc_current_a": 0.1,
        "winding_temp_c": 25.0,
        "housing_temp_c": 25.0,
        "drive_state": 0.0,
        "fault_code": 0.0,
    }
    sent = 0
    stop = threading.Event()
    # per 5 ms slot: 10 frames, transducer frames but for the status frame every 4th slot
    # (20 ms, its period in the profile) and the temperature frame every 10th (50 ms)
    per_slot = round(rate_hz * 0.005)

    def play() -> None:
        nonlocal sent
        promote_current_thread()  # the player stands for hardware: keep its schedule
        slot = 0
        next_t = time.monotonic()
        while not stop.is_set():
            names = ["TQS_DATA"] * per_slot
            if slot % 4 == 0:
                names[-1] = "INVB_STAT"
            if slot % 10 == 0:
                names[-2] = "INVB_TEMP"
            for name in names:
                player.send(codecs[name].frame(values))
                sent += 1
            slot += 1
            next_t += 0.005
            delay = next_t - time.monotonic()
            if delay > 0:
                stop.wait(delay)

    go = threading.Event()
    t = threading.Thread(target=lambda: (go.wait(), play()), daemon=True)
    # open first (it finds no devices yet: stale data), then play and reset: every frame the
    # player sends from then on reaches the bench's bus
    bench = open_can_bench(profile, channel=channel, emulate=False)
    faults = 0
    try:
        t.start()
        go.set()
        bench.reset()
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            try:
                bench.read(0.1)
            except Exception:
                faults += 1
                bench.reset()
        stop.set()
        t.join()
        t_stop = time.monotonic()
        while bench.stats["frames_received"] < sent and time.monotonic() < t_stop + 5.0:
            bench.read(0.001)
        drain_s = time.monotonic() - t_stop
        stats = dict(bench.stats)
    finally:
        bench.close()
        player.shutdown()
    received = stats["frames_received"] + stats["malformed_frames"]
    return {
        "seconds": seconds,
        "offered_frames_per_s": sent / seconds,
        "drain_s": drain_s,
        "sent": float(sent),
        "received": float(received),
        "counter_gaps": float(stats["lost_frames"]),
        "malformed": float(stats["malformed_frames"]),
        "faults": float(faults),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jitter-s", type=float, default=10.0)
    ap.add_argument("--lossless-s", type=float, default=60.0)
    args = ap.parse_args()
    print(f"CPUs: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        for period in (0.005, 0.001):
            r = jitter(profile_with_period(Path(tmp), period), period, args.jitter_s)
            print(
                f"command period {period * 1e3:.0f} ms over {args.jitter_s:.0f} s "
                f"({r['frames']:.0f} frames): period error p50 {r['p50_ms']:.3f} ms, "
                f"p99 {r['p99_ms']:.3f} ms, max {r['max_ms']:.3f} ms (at {r['max_at_s']:.2f} s of "
                f"{r['span_s']:.2f} s); overruns "
                f"{r['overruns']:.0f}; faults {r['faults']:.0f}"
            )
            print(
                f"  process stalls longer than a receive timeout (each a process_stall fault): "
                f"{r['process_stalls']:.0f}; "
                f"garbage collections {r['gc_pauses']:.0f}, longest {r['gc_max_ms']:.1f} ms"
            )
            print(
                f"  CPU (% of one core): process {r['cpu_process_pct']:.1f} (backend + "
                f"emulator + simulator), transmit thread {r['cpu_transmit_pct']:.1f}, "
                f"receive thread {r['cpu_receive_pct']:.1f}, emulator thread "
                f"{r['cpu_emulator_pct']:.1f}"
            )
    d = decode_throughput()
    print(
        f"decode throughput: codec {d['codec_frames_per_s']:,.0f} frames/s; backend receive "
        f"path {d['receive_path_frames_per_s']:,.0f} frames/s (goal 20,000)"
    )
    lo = lossless(args.lossless_s)
    verdict = (
        "no frame lost"
        if lo["received"] == lo["sent"] and lo["counter_gaps"] == 0
        else "FRAMES LOST"
    )
    print(
        f"losses at {lo['offered_frames_per_s']:,.0f} frames/s for {lo['seconds']:.0f} s: sent "
        f"{lo['sent']:.0f}, received {lo['received']:.0f}, counter gaps "
        f"{lo['counter_gaps']:.0f}, stale-data faults {lo['faults']:.0f}, backlog drained in "
        f"{lo['drain_s'] * 1e3:.0f} ms: {verdict}"
    )


if __name__ == "__main__":
    main()
