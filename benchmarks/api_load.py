"""Load on the HTTP service while two runs execute on two simulated benches.

Starts ``drivebench serve --bench sim --bench sim --pace P`` on a fresh SQLite file, then:

1. baseline: the shipped efficiency map on sim-1 and on sim-2 at once, nobody polling;
2. loaded: the same two runs again, while ``--clients`` concurrent clients each poll
   ``GET /runs/{id}`` and ``GET /runs/{id}/points`` (alternating between the two runs, one poll
   every ``--interval`` seconds per client, default 1 s like a dashboard, 0 = back to back;
   the clients' phases are spread over one interval) over loopback until both end.

Latency is from sending the request to having read the whole response (the client's JSON
parsing is outside it). The load generator shares the machine's CPUs with the service.

Prints request count, errors, latency percentiles (goal: p99 < 50 ms, no error) and whether the
runs' bench-time results (bench time, every point's measured values) are identical with and
without load. Usage::

    .venv/bin/python benchmarks/api_load.py [--clients 50] [--interval 1] [--pace 20]
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import math
import os
import queue
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]
TERMINAL = {"completed", "failed", "aborted"}
#: what must not change under load: per point, the measured results
POINT_FIELDS = (
    "index",
    "speed_rpm",
    "torque_nm",
    "p_mech_w",
    "p_elec_w",
    "efficiency",
    "settle_s",
    "t_end_s",
    "steady",
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def start_server(workdir: Path, url: str, pace: float) -> tuple[subprocess.Popen[str], str]:
    port = free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "service.cli",
            "serve",
            "--port",
            str(port),
            "--database-url",
            url,
            "--bench",
            "sim",
            "--bench",
            "sim",
            "--pace",
            str(pace),
            "--log-level",
            "warning",
        ],
        cwd=workdir,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    base = f"http://127.0.0.1:{port}"
    while True:  # 'serve' prints the docs URL just before uvicorn starts listening
        line = lines.get(timeout=60)
        if line is None:
            raise SystemExit("drivebench serve exited before listening")
        if "API docs at" in line:
            break
    with httpx.Client(base_url=base, timeout=5) as http:
        for _ in range(200):
            try:
                if http.get("/health").status_code == 200:
                    return proc, base
            except httpx.TransportError:
                time.sleep(0.05)
    raise SystemExit("the service did not answer /health")


def create_token(workdir: Path, url: str) -> str:
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "service.cli",
            "token",
            "--database-url",
            url,
            "create",
            "--role",
            "operator",
            "--name",
            f"load-{os.getpid()}-{time.monotonic_ns()}",
        ],
        cwd=workdir,
        capture_output=True,
        text=True,
        check=True,
    )
    return done.stdout.strip()


def start_runs(http: httpx.Client) -> list[int]:
    ids = []
    for bench in ("sim-1", "sim-2"):
        r = http.post("/runs", json={"bench": bench, "library": "efficiency_map"})
        r.raise_for_status()
        ids.append(int(r.json()["id"]))
    return ids


def wait_done(http: httpx.Client, run_ids: list[int]) -> None:
    while True:
        states = [http.get(f"/runs/{i}").json()["state"] for i in run_ids]
        if all(s in TERMINAL for s in states):
            return
        time.sleep(0.1)


def results(http: httpx.Client, run_id: int) -> tuple[float, list[tuple[Any, ...]], str]:
    run = http.get(f"/runs/{run_id}").json()
    points = http.get(f"/runs/{run_id}/points").json()
    rows = []
    for p in sorted(points, key=lambda p: p["index"]):
        stats = p["stats"]
        values = {
            **p,
            "speed_rpm": stats.get("speed_rpm", {}).get("mean"),
            "torque_nm": stats.get("torque_nm", {}).get("mean"),
        }
        rows.append(tuple(values[f] for f in POINT_FIELDS))
    return run["progress"]["bench_time_s"], rows, run["state"]


async def client(
    http: httpx.AsyncClient,
    run_ids: list[int],
    interval_s: float,
    offset_s: float,
    ready: asyncio.Event,
    start: asyncio.Event,
    done: asyncio.Event,
    latencies: list[float],
    errors: list[str],
) -> None:
    async with http:
        await http.get("/health")  # connect (and warm up) before the clock starts
        ready.set()
        await start.wait()
        await asyncio.sleep(offset_s)  # pollers are not in lockstep: spread over one interval
        n = 0
        while not done.is_set():
            run_id = run_ids[n % len(run_ids)]
            for path in (f"/runs/{run_id}", f"/runs/{run_id}/points"):
                t0 = time.perf_counter()
                try:
                    r = await http.get(path)  # returns once the whole body is read
                    took = time.perf_counter() - t0
                    ok = r.status_code == 200
                    if ok:
                        r.json()  # a complete JSON document (parsed outside the timing)
                    else:
                        errors.append(f"{path}: {r.status_code}")
                except httpx.HTTPError as exc:
                    errors.append(f"{path}: {exc!r}")
                    ok = False
                if ok:
                    latencies.append(took)
            n += 1
            if interval_s > 0:
                await asyncio.sleep(interval_s)


async def watch(base: str, token: str, run_ids: list[int], done: asyncio.Event) -> None:
    async with httpx.AsyncClient(
        base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=10
    ) as http:
        while True:
            states = [(await http.get(f"/runs/{i}")).json()["state"] for i in run_ids]
            if all(s in TERMINAL for s in states):
                done.set()
                return
            await asyncio.sleep(0.2)


async def load(
    base: str, token: str, run_ids: list[int], clients: int, interval_s: float
) -> tuple[list[float], list[str], float]:
    done, start = asyncio.Event(), asyncio.Event()
    latencies: list[float] = []
    errors: list[str] = []
    headers = {"Authorization": f"Bearer {token}"}
    https = [httpx.AsyncClient(base_url=base, headers=headers, timeout=10) for _ in range(clients)]
    ready = [asyncio.Event() for _ in https]
    tasks = [
        asyncio.create_task(
            client(
                h, run_ids, interval_s, i * interval_s / clients, r, start, done, latencies, errors
            )
        )
        for i, (h, r) in enumerate(zip(https, ready, strict=True))
    ]
    for r in ready:  # every client connected
        await r.wait()
    start.set()
    t0 = time.perf_counter()
    await watch(base, token, run_ids, done)
    await asyncio.gather(*tasks)
    return latencies, errors, time.perf_counter() - t0


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds a process has used (Linux /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return math.nan
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def percentile(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    ordered = sorted(values)
    k = max(0, min(len(ordered) - 1, math.ceil(q / 100 * len(ordered)) - 1))
    return ordered[k]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument(
        "--interval",
        type=float,
        default=1.0,
        help="seconds between one client's polls (0: back to back)",
    )
    parser.add_argument(
        "--pace",
        type=float,
        default=20.0,
        help="simulated benches at N x real time (the map is ~310 bench s)",
    )
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="drivebench-load-") as tmp:
        workdir = Path(tmp)
        url = f"sqlite:///{workdir / 'load.db'}"
        token = create_token(workdir, url)
        proc, base = start_server(workdir, url, args.pace)
        try:
            with httpx.Client(
                base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=30
            ) as http:
                t0 = time.perf_counter()
                baseline_ids = start_runs(http)
                wait_done(http, baseline_ids)
                baseline_wall = time.perf_counter() - t0
                baseline = [results(http, i) for i in baseline_ids]
                cpu_after_baseline_s = process_cpu_s(proc.pid)

                loaded_ids = start_runs(http)
                gc.disable()  # the load generator's own GC pauses are not the service's latency
                latencies, errors, wall = asyncio.run(
                    load(base, token, loaded_ids, args.clients, args.interval)
                )
                gc.enable()
                loaded = [results(http, i) for i in loaded_ids]
                server_cpu_s = process_cpu_s(proc.pid)
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=30)

    ms = [x * 1000 for x in latencies]
    client_cpu_s = sum(os.times()[:2])
    print(
        f"service: drivebench serve, 2 simulated benches, pace {args.pace:g} x real time, "
        f"SQLite, one process; {os.cpu_count()} CPUs shared with the load generator"
    )
    print(
        f"load: {args.clients} clients, each GET /runs/{{id}} + GET /runs/{{id}}/points "
        f"every {args.interval:g} s, alternating between the two runs"
    )
    print(
        f"runs: baseline {baseline_wall:.1f} s wall, loaded {wall:.1f} s wall; "
        f"{len(baseline[0][1])} + {len(baseline[1][1])} points"
    )
    print(
        f"service CPU: {cpu_after_baseline_s:.1f} s for the baseline runs, "
        f"{server_cpu_s - cpu_after_baseline_s:.1f} s for the loaded runs and the requests; "
        f"load generator CPU {client_cpu_s:.1f} s"
    )
    print(
        f"requests: {len(ms) + len(errors)} ok+errors, {len(errors)} errors, "
        f"{len(ms) / wall:.0f} req/s"
    )
    if ms:
        print(
            f"latency ms: p50 {percentile(ms, 50):.1f}  p90 {percentile(ms, 90):.1f}  "
            f"p99 {percentile(ms, 99):.1f}  max {max(ms):.1f}  mean {statistics.fmean(ms):.1f}"
        )
    same = True
    for bench, (b, lo) in zip(("sim-1", "sim-2"), zip(baseline, loaded, strict=True), strict=True):
        identical = b[0] == lo[0] and b[1] == lo[1] and b[2] == lo[2]
        same &= identical
        print(
            f"{bench}: state {b[2]} / {lo[2]}, bench time {b[0]:.2f} s / {lo[0]:.2f} s, "
            f"{len(b[1])} / {len(lo[1])} points, results "
            f"{'identical' if identical else 'DIFFERENT'} (baseline / under load)"
        )
    p99 = percentile(ms, 99)
    verdict = "met" if (p99 < 50 and not errors and same) else "NOT met"
    print(f"goal (p99 < 50 ms, no error, results unchanged): {verdict}")
    if errors:
        print("first errors:", *errors[:5], sep="\n  ")
    return 0


if __name__ == "__main__":
    sys.exit(main())
