"""HTTP latency of drivebench against its floor: a bare FastAPI app under uvicorn, same load.

For each load (default: 50 clients @ 0.25 s and 200 clients @ 1 s), one after the other in one
run of this script:

1. drivebench: ``drivebench serve --bench sim --bench sim --pace P`` on a fresh SQLite file
   (``benchmarks/api_load.py``'s start-up); the shipped efficiency map starts on sim-1 and sim-2,
   and every client polls ``GET /runs/{id}`` and ``GET /runs/{id}/points`` (alternating between
   the two runs, one poll every interval, phases spread over one interval) until both runs end;
2. the floor: a FastAPI app with the same two routes, each an ``async def`` returning a small
   JSON object, under uvicorn (one process, same options), polled the same way for as long as
   drivebench was.

Latency is from sending a request to having read the whole response (the load generator shares
the machine's two CPUs with the server). Prints, per load and server, requests, errors, p50,
p99, the serving process's CPU time per request (steadier than latency on a shared machine),
the ratio drivebench/floor (goal: p99 within 3x, no error) and each paced run's wall time from
start to end against its nominal bench time / pace (goal: within 2 %). The load
average is printed before and after. ``--tree DIR`` runs drivebench from another source tree
(a checkout of an earlier commit) with the same script and interpreter, for before/after
figures; ``--compare-tree DIR`` runs both, each load against both trees and the floor.
Usage::

    .venv/bin/python benchmarks/api_floor.py [--loads 50@0.25 200@1] [--pace 20]
        [--compare-tree /tmp/lat-base]
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Awaitable, Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import httpx
from api_load import create_token, free_port, percentile, process_cpu_s, start_runs, start_server

ROOT = Path(__file__).resolve().parents[1]
TERMINAL = {"completed", "failed", "aborted", "interrupted"}
P99_RATIO_GOAL = 3.0
PACE_GOAL = 0.02


def floor_app() -> object:
    """The floor: FastAPI with the two polled routes, each a small JSON object."""
    from fastapi import FastAPI

    app = FastAPI()
    run = {"id": 1, "state": "running", "progress": {"points_done": 3, "points_total": 105}}

    @app.get("/health")
    async def health() -> dict[str, str]:
        return {"status": "ok"}

    @app.get("/runs/{run_id}")
    async def get_run(run_id: int) -> dict[str, object]:
        return {**run, "id": run_id}

    @app.get("/runs/{run_id}/points")
    async def points(run_id: int) -> list[dict[str, object]]:
        return [{"run_id": run_id, "index": 0, "efficiency": 0.9}]

    return app


def serve_floor(port: int) -> None:
    import uvicorn

    uvicorn.run(floor_app(), host="127.0.0.1", port=port, log_level="warning")  # type: ignore[arg-type]


@dataclass
class Load:
    clients: int
    interval_s: float

    @property
    def name(self) -> str:
        return f"{self.clients} @ {self.interval_s:g} s"


@dataclass
class Result:
    server: str
    latencies_ms: list[float]
    errors: list[str]
    wall_s: float
    paced: list[tuple[float, float]]  # per run: (wall from start to end, nominal)
    cpu_s: float  # the serving process's CPU time during the load (not the bench workers')

    @property
    def cpu_ms_per_request(self) -> float:
        return self.cpu_s * 1000 / max(1, len(self.latencies_ms) + len(self.errors))

    def p(self, q: float) -> float:
        return percentile(self.latencies_ms, q)


async def poll(
    base: str,
    headers: dict[str, str],
    run_ids: list[int],
    load: Load,
    until: Callable[[], Awaitable[None]],
) -> tuple[list[float], list[str], float]:
    """``load.clients`` clients, each polling the two routes every ``load.interval_s`` until
    ``until()`` returns."""
    done, start = asyncio.Event(), asyncio.Event()
    latencies: list[float] = []
    errors: list[str] = []

    async def client(offset_s: float, ready: asyncio.Event) -> None:
        async with httpx.AsyncClient(base_url=base, headers=headers, timeout=10) as http:
            await http.get("/health")  # connected before the clock starts
            ready.set()
            await start.wait()
            await asyncio.sleep(offset_s)
            n = 0
            while not done.is_set():
                run_id = run_ids[n % len(run_ids)]
                for path in (f"/runs/{run_id}", f"/runs/{run_id}/points"):
                    t0 = time.perf_counter()
                    try:
                        r = await http.get(path)
                        took = time.perf_counter() - t0
                        if r.status_code == 200:
                            r.json()
                            latencies.append(took * 1000)
                        else:
                            errors.append(f"{path}: {r.status_code}")
                    except httpx.HTTPError as exc:
                        errors.append(f"{path}: {exc!r}")
                n += 1
                await asyncio.sleep(load.interval_s)

    readies = [asyncio.Event() for _ in range(load.clients)]
    tasks = [
        asyncio.create_task(client(i * load.interval_s / load.clients, r))
        for i, r in enumerate(readies)
    ]
    for r in readies:
        await r.wait()
    start.set()
    t0 = time.perf_counter()
    await until()
    done.set()
    await asyncio.gather(*tasks)
    return latencies, errors, time.perf_counter() - t0


@contextmanager
def sources_of(tree: Path) -> Iterator[None]:
    """Child processes started meanwhile import drivebench from ``tree``."""
    saved = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = str(tree)
    try:
        yield
    finally:
        if saved is None:
            del os.environ["PYTHONPATH"]
        else:
            os.environ["PYTHONPATH"] = saved


def run_drivebench(tree: Path, load: Load, pace: float) -> Result:
    with tempfile.TemporaryDirectory(prefix="drivebench-floor-") as tmp:
        workdir = Path(tmp)
        url = f"sqlite:///{workdir / 'load.db'}"
        with sources_of(tree):
            token = create_token(workdir, url)
            proc, base = start_server(workdir, url, pace)
        headers = {"Authorization": f"Bearer {token}"}
        try:
            with httpx.Client(base_url=base, headers=headers, timeout=30) as http:
                ids = start_runs(http)

                async def ended() -> None:
                    async with httpx.AsyncClient(
                        base_url=base, headers=headers, timeout=10
                    ) as watcher:
                        while True:
                            runs = [(await watcher.get(f"/runs/{i}")).json() for i in ids]
                            if all(r["state"] in TERMINAL for r in runs):
                                return
                            await asyncio.sleep(0.2)

                gc.disable()
                cpu0 = process_cpu_s(proc.pid)
                latencies, errors, wall = asyncio.run(poll(base, headers, ids, load, ended))
                cpu_s = process_cpu_s(proc.pid) - cpu0
                gc.enable()
                paced = []
                for i in ids:
                    run = http.get(f"/runs/{i}").json()
                    took = (
                        datetime.fromisoformat(run["ended_at"])
                        - datetime.fromisoformat(run["started_at"])
                    ).total_seconds()
                    paced.append((took, run["progress"]["bench_time_s"] / pace))
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=30)
    return Result(f"drivebench ({tree.name})", latencies, errors, wall, paced, cpu_s)


def run_floor(load: Load, duration_s: float) -> Result:
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, __file__, "--serve-floor", str(port)],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        with httpx.Client(base_url=base, timeout=5) as http:
            for _ in range(400):
                try:
                    if http.get("/health").status_code == 200:
                        break
                except httpx.TransportError:
                    time.sleep(0.05)
            else:
                raise SystemExit("the floor app did not answer /health")

        async def elapsed() -> None:
            await asyncio.sleep(duration_s)

        gc.disable()
        cpu0 = process_cpu_s(proc.pid)
        latencies, errors, wall = asyncio.run(poll(base, {}, [1, 2], load, elapsed))
        cpu_s = process_cpu_s(proc.pid) - cpu0
        gc.enable()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
    return Result("floor (bare FastAPI)", latencies, errors, wall, [], cpu_s)


def parse_load(text: str) -> Load:
    clients, _, interval = text.partition("@")
    return Load(int(clients), float(interval or 1))


def loadavg() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def report(load: Load, results: list[Result]) -> None:
    floor = results[-1]
    print(f"\n{load.name}: each client GET /runs/{{id}} + GET /runs/{{id}}/points per interval")
    print(
        f"  {'server':<28} {'requests':>8} {'errors':>6} {'req/s':>6} {'p50 ms':>7} "
        f"{'p99 ms':>7} {'p99/floor':>9} {'CPU ms/req':>10}   paced runs: wall/nominal"
    )
    for r in results:
        ratio = r.p(99) / floor.p(99)
        paced = ", ".join(f"{w:.2f}/{n:.2f} s ({w / n - 1:+.1%})" for w, n in r.paced)
        print(
            f"  {r.server:<28} {len(r.latencies_ms) + len(r.errors):>8} {len(r.errors):>6} "
            f"{len(r.latencies_ms) / r.wall_s:>6.0f} {r.p(50):>7.1f} {r.p(99):>7.1f} "
            f"{ratio:>8.2f}x {r.cpu_ms_per_request:>10.2f}   {paced}"
        )
    for r in results[:-1]:
        ratio = r.p(99) / floor.p(99)
        worst = max((abs(w / n - 1) for w, n in r.paced), default=float("nan"))
        met = ratio <= P99_RATIO_GOAL and not r.errors and worst <= PACE_GOAL
        print(
            f"  goal {r.server}: p99 <= {P99_RATIO_GOAL:g}x floor ({ratio:.2f}x), 0 errors "
            f"({len(r.errors)}), paced within {PACE_GOAL:.0%} ({worst:.1%}): "
            f"{'met' if met else 'NOT met'}"
        )
        if r.errors:
            print("    first errors:", *r.errors[:3], sep="\n      ")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--loads", nargs="+", type=parse_load, default=[Load(50, 0.25), Load(200, 1.0)]
    )
    parser.add_argument("--pace", type=float, default=20.0, help="simulated benches' pace")
    parser.add_argument("--tree", type=Path, default=ROOT, help="drivebench source tree")
    parser.add_argument("--compare-tree", type=Path, help="another tree, run alongside")
    parser.add_argument("--serve-floor", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve_floor:
        serve_floor(args.serve_floor)
        return 0

    trees = [args.tree.resolve()]
    if args.compare_tree:
        trees.insert(0, args.compare_tree.resolve())
    print(f"load average before: {loadavg()}  ({os.cpu_count()} CPUs, shared with the clients)")
    print(f"drivebench: 2 simulated benches at pace {args.pace:g}, SQLite; trees: {trees}")
    for load in args.loads:
        results = [run_drivebench(tree, load, args.pace) for tree in trees]
        duration = max(r.wall_s for r in results)
        results.append(run_floor(load, duration))
        report(load, results)
        print(f"  load average now: {loadavg()}")
    print(f"\nload average after: {loadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
