"""Reaction figures of issue 9's bad cases, measured with real processes on this machine.

Every case runs ``drivebench serve`` (and, where the case says so, ``drivebench worker``) as
processes of the project's interpreter (``.venv/bin/python -m service.cli ...``) on a fresh
temporary directory and a fresh database: a SQLite file, or on PostgreSQL a schema of its own
(``service.store.testing.fresh_database``: ``options=-csearch_path=<schema>``, dropped
afterwards). Tokens come from ``drivebench token create``; the runs are the shipped efficiency
map (105 points, ~310 bench s) paced at ``--pace`` x real time, except the outage case (a 4 x 4
map of its own, resumed to the end). Every "time until state X" is measured by polling
``GET /runs/{id}`` every 20 ms from the moment the fault was applied.

1. ``abort``: ``POST /runs/{id}/abort`` on a run executing (its first point committed, then a
   further 0.1-0.5 s), to ``aborted`` in ``GET /runs/{id}``; ``--repeats`` runs, median and max.
   The bench time of the safe stop comes from the run's events: the "abort taken at" info
   event (the bench time the engine took the request) to the ``aborted`` state event; the bench
   time from the POST to the end is also estimated as (wall time of that state event - wall
   time of the POST) x pace.
2. ``sigterm``: SIGTERM to serve while a client reads ``GET /runs/{id}/stream`` (after its 3rd
   point): time to exit, exit status, points committed after the signal (their commit time),
   the run's state and reason, and when the stream ended.
3. ``worker-kill``: ``serve --no-workers`` plus ``drivebench worker --bench sim``; the worker is
   killed (-9) mid-map (after 2 points): time from its death until ``GET /runs/{id}`` says
   ``interrupted``; ``--kills`` times (a new worker and run each), median and max.
4. ``second-serve``: a second ``drivebench serve`` on the same database and bench while the first
   runs the map: its exit status, time from its start to its exit, its message, and the first
   run's state events (expected: queued, running) and progress afterwards.
5. ``lease-cut`` (PostgreSQL only): ``pg_terminate_backend`` on the backend holding the bench's
   advisory lock (``pg_locks``: locktype advisory, classid 1684169576, objid the CRC-32 of
   ``<schema>/sim-1``) mid-map (after 2 points): time until ``interrupted``, points committed
   after, whose reason the run carries (its worker's or the API reconciler's), when the worker
   logged the loss and when it owned the bench again; ``--kills`` times.
6. ``outage`` (PostgreSQL only): serve and its worker reach the database through the TCP proxy
   of ``tests/netcut.py`` (``DRIVEBENCH_DATABASE_URL`` = ``net.url()``); after the 2nd point the
   network is cut for ``--outage-s`` (6) s and healed: time from heal to ``interrupted``, then the
   run is resumed to its end; points lost (listed by the API before the cut, or a grid point
   missing at the end) and stored twice (rows per point index > 1). The API is cut off too:
   ``GET /runs/{id}`` answers 503 during the cut.

Times taken from the service's log (the worker's "lease lost", "lease taken again") have its
millisecond resolution; everything else is this script's monotonic clock.

Prints the load average before and after (other work shares this machine) and one table, a
column per backend. Usage::

    .venv/bin/python benchmarks/reliability.py [--backend sqlite|postgresql|both]
        [--case abort|sigterm|worker-kill|second-serve|lease-cut|outage ...]
        [--repeats 5] [--kills 3] [--pace 10] [--outage-s 6]
"""

from __future__ import annotations

import argparse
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
import zlib
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy import text
from sqlalchemy.engine import make_url

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # tests/netcut.py (the TCP proxy the outage case cuts)

from service.store.db import make_engine  # noqa: E402
from service.store.testing import POSTGRES_TEST_URL, fresh_database  # noqa: E402
from tests.netcut import NetCut  # noqa: E402

PYTHON = str(ROOT / ".venv" / "bin" / "python") if (ROOT / ".venv").exists() else sys.executable
DRIVEBENCH = [PYTHON, "-m", "service.cli"]
POLL_S = 0.02
#: first key of drivebench's advisory locks ("dbch", ``service.ownership._PG_CLASS``)
PG_LOCK_CLASS = 1684169576
BENCH = "sim-1"
CASES = ("abort", "sigterm", "worker-kill", "second-serve", "lease-cut", "outage")
PG_ONLY = {"lease-cut", "outage"}
#: the outage case's map: small enough to resume to the end within seconds
SMALL_MAP: dict[str, Any] = {
    "name": "outage-map",
    "version": 1,
    "steps": [
        {"type": "set_decoupling", "mode": "p12"},
        {
            "type": "efficiency_map",
            "speeds_rpm": [500, 800, 1100, 1400],
            "torques_nm": [10, 20, 30, 40],
        },
    ],
}


# --- processes ------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def load_average() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


class Proc:
    """A ``drivebench`` subprocess; its stderr (and stdout) lines are collected as they come."""

    started: list[Proc] = []  # noqa: RUF012 (every process this script started, for clean-up)

    def __init__(self, args: list[str], cwd: Path, env: dict[str, str] | None = None) -> None:
        self.args = args
        self.t_start = time.monotonic()
        self.proc = subprocess.Popen(
            [*DRIVEBENCH, *args],
            cwd=cwd,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        Proc.started.append(self)
        self.lines: queue.Queue[str] = queue.Queue()
        self.log: list[str] = []
        for stream in (self.proc.stdout, self.proc.stderr):
            threading.Thread(target=self._pump, args=(stream,), daemon=True).start()

    def _pump(self, stream: Any) -> None:
        for line in stream:
            self.log.append(line)
            self.lines.put(line)

    def wait_line(self, needle: str, timeout_s: float = 90.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            if needle in line:
                return
        raise CaseError(f"{' '.join(self.args[:1])} never printed {needle!r}:\n" + self.tail())

    def tail(self, n: int = 8) -> str:
        return "".join(self.log[-n:])

    def stop(self, timeout_s: float = 30.0) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


class Serve(Proc):
    def __init__(self, cwd: Path, *args: str, env: dict[str, str] | None = None) -> None:
        self.port = free_port()
        super().__init__(
            ["serve", "--port", str(self.port), "--log-level", "warning", *args], cwd, env
        )
        self.url = f"http://127.0.0.1:{self.port}"

    def wait_ready(self) -> None:
        """serve prints the docs URL just before uvicorn listens; then /health answers."""
        self.wait_line("API docs at")
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            with suppress(httpx.TransportError):
                if httpx.get(f"{self.url}/health", timeout=5).status_code == 200:
                    return
            time.sleep(0.05)
        raise CaseError("serve did not answer /health:\n" + self.tail())

    def workers(self) -> list[int]:
        pids: list[int] = []
        for task in Path(f"/proc/{self.proc.pid}/task").iterdir():
            pids += [int(c) for c in (task / "children").read_text().split()]
        return pids


def make_token(cwd: Path, url: str) -> str:
    done = subprocess.run(
        [
            *DRIVEBENCH,
            "token",
            "--database-url",
            url,
            "create",
            "--role",
            "operator",
            "--name",
            "reliability",
        ],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    if done.returncode != 0:
        raise CaseError(f"drivebench token create exited {done.returncode}: {done.stderr}")
    return done.stdout.strip()


# --- measuring ------------------------------------------------------------------------------


class CaseError(Exception):
    """A case could not be measured (a process did not start, a state never came)."""


def wait_until(condition: Callable[[], bool], timeout_s: float, what: str) -> float:
    """Poll ``condition`` every 20 ms; seconds until it held (``CaseError`` past the timeout).
    A condition that raises (the API away during an outage) counts as not yet."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            if condition():
                return time.monotonic() - t0
        except (httpx.HTTPError, ValueError, KeyError):
            pass
        time.sleep(POLL_S)
    raise CaseError(f"{what}: not within {timeout_s:.0f} s")


def client(base: str, token: str) -> httpx.Client:
    return httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=10)


def start_run(http: httpx.Client, body: dict[str, Any] | None = None) -> int:
    r = http.post("/runs", json={"bench": BENCH, **(body or {"library": "efficiency_map"})})
    if r.status_code != 202:
        raise CaseError(f"POST /runs: {r.status_code} {r.text}")
    run_id: int = r.json()["id"]
    return run_id


def run_json(http: httpx.Client, run_id: int) -> dict[str, Any]:
    r = http.get(f"/runs/{run_id}")
    r.raise_for_status()
    body: dict[str, Any] = r.json()
    return body


def state_is(http: httpx.Client, run_id: int, state: str) -> Callable[[], bool]:
    return lambda: run_json(http, run_id)["state"] == state


def state_not(http: httpx.Client, run_id: int, *states: str) -> Callable[[], bool]:
    return lambda: run_json(http, run_id)["state"] not in states


def points_done_at_least(http: httpx.Client, run_id: int, n: int) -> Callable[[], bool]:
    return lambda: run_json(http, run_id)["progress"]["points_done"] >= n


def committed_after(url: str, run_id: int, since: datetime) -> tuple[int, int]:
    """(points of the run committed after ``since``, all its points), read from the database."""
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            stamps = [
                row[0]
                for row in conn.execute(
                    text("SELECT created_at FROM points WHERE run_id = :r"), {"r": run_id}
                )
            ]
    finally:
        engine.dispose()
    aware = [s if isinstance(s, datetime) else datetime.fromisoformat(s) for s in stamps]
    aware = [s if s.tzinfo else s.replace(tzinfo=UTC) for s in aware]
    return sum(s > since for s in aware), len(aware)


def db_run(url: str, run_id: int) -> tuple[str, str]:
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            state, reason = conn.execute(
                text("SELECT state, reason FROM runs WHERE id = :r"), {"r": run_id}
            ).one()
    finally:
        engine.dispose()
    return str(state), str(reason)


def ms(seconds: float) -> str:
    return f"{seconds * 1000:.0f} ms"


def short(message: str, n: int = 90) -> str:
    message = " ".join(message.split())
    return message if len(message) <= n else message[: n - 3] + "..."


def spread(values: list[float | None]) -> str:
    """``median / max (each)`` in seconds; a value that never came is ``-``."""
    got = [v for v in values if v is not None]
    each = ", ".join("-" if v is None else f"{v:.2f}" for v in values)
    if not got:
        return f"none ({each})"
    if len(values) == 1:
        return f"{got[0]:.2f} s"
    return f"{statistics.median(got):.2f} / {max(got):.2f} s ({each})"


def counted(items: Iterable[str]) -> str:
    tally: dict[str, int] = {}
    for item in items:
        tally[item] = tally.get(item, 0) + 1
    return ", ".join(k if len(tally) == 1 and v == 1 else f"{k} x{v}" for k, v in tally.items())


def ended_by(reason: str) -> str:
    """Who ended a run, from its reason: its own worker, or the API's reconciler."""
    if reason.startswith("bench lease lost") or "brought to a safe stop" in reason:
        return "worker"
    if "is gone (its lease is free)" in reason:
        return "reconciler"
    return short(reason, 30)


def logged_after(proc: Proc, needle: str, since: datetime) -> float | None:
    """Seconds from ``since`` (local time, naive, like the service's log) to the first line of
    ``proc``'s log (serve passes its workers' log on) that contains ``needle``, logged then or
    later; None if there is none. Log times have millisecond resolution."""
    for line in list(proc.log):
        if needle not in line:
            continue
        try:
            stamp = datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f")
        except ValueError:
            continue
        delta = (stamp - since).total_seconds()
        if delta >= -0.001:
            return max(delta, 0.0)
    return None


def bench_is(http: httpx.Client, state: str) -> Callable[[], bool]:
    return lambda: http.get(f"/benches/{BENCH}").json()["state"] == state


@dataclass
class Row:
    case: str
    figure: str
    meaning: str
    values: dict[str, str] = field(default_factory=dict)


class Results:
    def __init__(self) -> None:
        self.rows: list[Row] = []
        self.backend = ""  # the column the cases fill now

    def put(self, case: str, figure: str, value: str, meaning: str) -> None:
        for row in self.rows:
            if row.case == case and row.figure == figure:
                row.values[self.backend] = value
                return
        self.rows.append(Row(case, figure, meaning, {self.backend: value}))

    def print(self, backends: list[str]) -> None:
        head = ["case", "figure", *backends, "what it means"]
        body = [
            [r.case, r.figure, *(r.values.get(b, "-") for b in backends), r.meaning]
            for r in self.rows
        ]
        widths = [max(len(x[i]) for x in [head, *body]) for i in range(len(head) - 1)]
        for line in [head, ["-" * w for w in widths] + ["-" * 13], *body]:
            cells = [c.ljust(w) for c, w in zip(line, widths, strict=False)]
            print("  ".join([*cells, line[-1]]).rstrip())


def note(message: str) -> None:
    print(f"  {message}", file=sys.stderr, flush=True)


# --- databases ------------------------------------------------------------------------------


@contextmanager
def database(backend: str, directory: Path) -> Iterator[str]:
    """A fresh migrated database: a SQLite file in ``directory``, or a PostgreSQL schema of its
    own (dropped afterwards)."""
    with fresh_database(backend, directory) as url:
        yield url
    if backend == "postgresql":
        engine = make_engine(POSTGRES_TEST_URL)
        try:
            with engine.connect() as conn:
                left = conn.execute(
                    text("SELECT count(*) FROM information_schema.schemata WHERE schema_name = :s"),
                    {"s": schema_of(url)},
                ).scalar_one()
        finally:
            engine.dispose()
        if left:
            raise CaseError(f"schema {schema_of(url)} was not dropped")


def schema_of(url: str) -> str:
    options = str(make_url(url).query.get("options", ""))
    return options.split("search_path=", 1)[1] if "search_path=" in options else "public"


# --- the cases --------------------------------------------------------------------------------


def case_abort(backend: str, tmp: Path, res: Results, args: argparse.Namespace) -> None:
    with database(backend, tmp) as url:
        token = make_token(tmp, url)
        serve = Serve(tmp, "--database-url", url, "--pace", str(args.pace))
        try:
            serve.wait_ready()
            latencies, post_s, bench_s, ended_t_s = [], [], [], []
            stop_bench_s: list[float] = []
            with client(serve.url, token) as http:
                for i in range(args.repeats):
                    run_id = start_run(http)
                    wait_until(points_done_at_least(http, run_id, 1), 60, "first point")
                    time.sleep(0.1 + 0.1 * (i % 5))  # somewhere inside the next point
                    t_wall = datetime.now(UTC)
                    t0 = time.monotonic()
                    r = http.post(f"/runs/{run_id}/abort")
                    post_s.append(time.monotonic() - t0)
                    if r.status_code != 202:
                        raise CaseError(f"abort: {r.status_code} {r.text}")
                    wait_until(state_is(http, run_id, "aborted"), 30, "aborted")
                    latencies.append(time.monotonic() - t0)
                    events = http.get(f"/runs/{run_id}/events", params={"kind": "state"}).json()
                    end = events[-1]
                    if end["data"].get("to") != "aborted":
                        raise CaseError(f"last state event is not the abort: {end}")
                    end_wall = datetime.fromisoformat(end["wall_at"].replace("Z", "+00:00"))
                    bench_s.append((end_wall - t_wall).total_seconds() * args.pace)
                    ended_t_s.append(end["t_s"])
                    infos = http.get(f"/runs/{run_id}/events", params={"kind": "info"}).json()
                    taken = [e for e in infos if e["data"].get("request") == "abort"]
                    if len(taken) != 1:
                        raise CaseError(f"expected one 'abort taken' event, got {infos}")
                    stop_bench_s.append(end["t_s"] - taken[0]["t_s"])
                    # the bench is idle again before the next run
                    wait_until(bench_is(http, "idle"), 30, "bench idle")
        finally:
            serve.stop()
    n = len(latencies)
    res.put(
        "1 abort",
        f"abort -> aborted, median of {n}",
        ms(statistics.median(latencies)),
        "from sending POST /runs/{id}/abort to GET /runs/{id} saying aborted (20 ms polls)",
    )
    res.put(
        "1 abort",
        f"abort -> aborted, max of {n}",
        ms(max(latencies)),
        "the worst of those",
    )
    res.put(
        "1 abort",
        "POST /abort answered, max",
        ms(max(post_s)),
        "the abort request's own response time (202)",
    )
    res.put(
        "1 abort",
        "bench s abort -> end (est.), median / max",
        f"{statistics.median(bench_s):.2f} / {max(bench_s):.2f} s",
        "bench time from the abort to the run's end: (aborted event's wall_at - POST) x pace; "
        "includes the wait until the engine took it",
    )
    res.put(
        "1 abort",
        "bench s abort taken -> end, median / max",
        f"{statistics.median(stop_bench_s):.2f} / {max(stop_bench_s):.2f} s",
        "the safe stop in bench time, from the run's events: the aborted state event's t_s "
        "- the 'abort taken at' info event's t_s",
    )
    res.put(
        "1 abort",
        "t_s of the aborted event",
        ", ".join(f"{t:.1f}" for t in ended_t_s),
        "bench time at the end (after the safe stop), per run",
    )


def case_sigterm(backend: str, tmp: Path, res: Results, args: argparse.Namespace) -> None:
    with database(backend, tmp) as url:
        token = make_token(tmp, url)
        serve = Serve(tmp, "--database-url", url, "--pace", str(args.pace))
        try:
            serve.wait_ready()
            (worker,) = serve.workers()
            with client(serve.url, token) as http:
                run_id = start_run(http)
                seen = 0
                t_term = 0.0
                t_wall = datetime.now(UTC)
                stream_end = None
                with http.stream("GET", f"/runs/{run_id}/stream", timeout=60) as stream:
                    kind = None
                    for line in stream.iter_lines():
                        if line.startswith("event: "):
                            kind = line[7:]
                        elif line.startswith("data: ") and kind == "point":
                            seen += 1
                            if seen == 3 and not t_term:
                                t_wall = datetime.now(UTC)
                                t_term = time.monotonic()
                                serve.proc.send_signal(signal.SIGTERM)
                    stream_end = time.monotonic() - t_term
                try:
                    code = serve.proc.wait(timeout=60)
                except subprocess.TimeoutExpired as exc:
                    raise CaseError("serve did not exit within 60 s of SIGTERM") from exc
                exit_s = time.monotonic() - t_term
        finally:
            serve.stop()
        worker_gone = not Path(f"/proc/{worker}").exists()
        after, total = committed_after(url, run_id, t_wall)
        state, reason = db_run(url, run_id)
    res.put(
        "2 sigterm",
        "SIGTERM -> serve exited",
        f"{exit_s:.2f} s",
        "serve stops its worker (safe stop), ends the streams, closes HTTP",
    )
    res.put("2 sigterm", "exit status", str(code), "0 expected (was -15 before issue 9)")
    res.put(
        "2 sigterm",
        "points committed after the signal",
        f"{after} (of {total})",
        "commit time after SIGTERM: the point in flight at most (was 38 before)",
    )
    res.put(
        "2 sigterm",
        "SIGTERM -> stream ended",
        f"{stream_end:.2f} s",
        "the open SSE client's stream closed by the server",
    )
    res.put(
        "2 sigterm",
        "run state afterwards",
        f"{state}; worker {'gone' if worker_gone else 'STILL RUNNING'}",
        f"interrupted (resumable) expected; reason: {short(reason, 60)}",
    )


def case_worker_kill(backend: str, tmp: Path, res: Results, args: argparse.Namespace) -> None:
    found: list[float] = []
    reasons: list[str] = []
    benches: list[str] = []
    with database(backend, tmp) as url:
        token = make_token(tmp, url)
        serve = Serve(tmp, "--database-url", url, "--no-workers")
        env = {**os.environ, "DRIVEBENCH_DATABASE_URL": url, "DRIVEBENCH_PACE": str(args.pace)}
        try:
            serve.wait_ready()
            with client(serve.url, token) as http:
                for _ in range(args.kills):
                    worker = Proc(["worker", "--bench", "sim"], tmp, env)
                    worker.wait_line("drivebench worker: ready")
                    wait_until(bench_is(http, "idle"), 30, "bench idle")
                    run_id = start_run(http)
                    wait_until(points_done_at_least(http, run_id, 2), 60, "two points")
                    worker.proc.kill()
                    worker.proc.wait()
                    found.append(
                        wait_until(state_is(http, run_id, "interrupted"), 30, "interrupted")
                    )
                    reasons.append(run_json(http, run_id)["reason"] or "")
                    benches.append(http.get(f"/benches/{BENCH}").json()["state"])
        finally:
            serve.stop()
    res.put(
        "3 worker -9",
        "worker killed -> interrupted",
        spread(found),
        "the API's reconciler (every 1 s) finds the lease free and its heartbeat still for 2 s; "
        "no restart needed",
    )
    res.put(
        "3 worker -9",
        "ended by / bench state after",
        f"{counted(ended_by(r) for r in reasons)} / {counted(benches)}",
        f"bench offline expected; reason: {short(reasons[-1], 55)}",
    )


def case_second_serve(backend: str, tmp: Path, res: Results, args: argparse.Namespace) -> None:
    with database(backend, tmp) as url:
        token = make_token(tmp, url)
        first = Serve(tmp, "--database-url", url, "--pace", str(args.pace))
        try:
            first.wait_ready()
            (worker,) = first.workers()
            with client(first.url, token) as http:
                run_id = start_run(http)
                wait_until(points_done_at_least(http, run_id, 1), 60, "first point")
                second = Serve(tmp, "--database-url", url)
                try:
                    code = second.proc.wait(timeout=120)
                except subprocess.TimeoutExpired:
                    second.stop()
                    code = second.proc.returncode
                refuse_s = time.monotonic() - second.t_start
                time.sleep(0.2)  # the pumps have read the last lines
                message = next((line for line in second.log if "owned by" in line), second.tail(2))
                before = run_json(http, run_id)["progress"]["points_done"]
                state_now = run_json(http, run_id)["state"]
                go_on_s = wait_until(
                    points_done_at_least(http, run_id, before + 1), 60, "a further point"
                )
                events = http.get(f"/runs/{run_id}/events", params={"kind": "state"}).json()
                states = [e["data"]["to"] for e in events]
        finally:
            first.stop()
    res.put(
        "4 second serve",
        "exit status",
        str(code),
        "4 expected: no bench could be owned (its worker exited 5 naming the holder)",
    )
    res.put(
        "4 second serve",
        "start -> refused (exit)",
        f"{refuse_s:.2f} s",
        "from starting the second serve to its exit (includes interpreter start, migrations)",
    )
    res.put(
        "4 second serve",
        "names the holder",
        "yes" if f"pid {worker}" in message else "NO",
        f"message: {short(message.removeprefix('drivebench serve: '), 70)}",
    )
    res.put(
        "4 second serve",
        "first run's state events",
        ", ".join(states),
        f"queued, running expected; run {state_now}, next point {go_on_s:.2f} s later",
    )


def pg_lock_backend(url: str) -> int:
    """The PostgreSQL backend pid holding bench sim-1's advisory lock in ``url``'s schema."""
    objid = zlib.crc32(f"{schema_of(url)}/{BENCH}".encode()) & 0x7FFFFFFF
    engine = make_engine(POSTGRES_TEST_URL)
    try:
        with engine.connect() as conn:
            pids = conn.execute(
                text(
                    "SELECT pid FROM pg_locks WHERE locktype = 'advisory' AND granted "
                    "AND classid = :c AND objid = :o"
                ),
                {"c": PG_LOCK_CLASS, "o": objid},
            ).all()
    finally:
        engine.dispose()
    if len(pids) != 1:
        raise CaseError(f"expected one backend holding the lease, found {pids}")
    return int(pids[0][0])


def case_lease_cut(backend: str, tmp: Path, res: Results, args: argparse.Namespace) -> None:
    stops: list[float] = []
    states: list[str] = []
    reasons: list[str] = []
    noticed: list[float | None] = []
    owned: list[float | None] = []
    cuts: list[tuple[int, datetime]] = []
    with database(backend, tmp) as url:
        token = make_token(tmp, url)
        serve = Serve(tmp, "--database-url", url, "--pace", str(args.pace))
        try:
            serve.wait_ready()
            with client(serve.url, token) as http:
                for _ in range(args.kills):
                    # owned again: after a cut the worker waits out lease_takeover_s (10 s)
                    wait_until(bench_is(http, "idle"), 60, "bench idle (owned)")
                    run_id = start_run(http)
                    wait_until(points_done_at_least(http, run_id, 2), 60, "two points")
                    pid = pg_lock_backend(url)
                    admin = make_engine(POSTGRES_TEST_URL)
                    try:
                        with admin.connect() as conn:
                            t_local, t_wall, t0 = (
                                datetime.now(),
                                datetime.now(UTC),
                                time.monotonic(),
                            )
                            conn.execute(text("SELECT pg_terminate_backend(:p)"), {"p": pid})
                            conn.commit()
                    finally:
                        admin.dispose()
                    cuts.append((run_id, t_wall))
                    stops.append(
                        wait_until(state_not(http, run_id, "running"), 30, "the run's end")
                    )
                    run = run_json(http, run_id)
                    states.append(run["state"])
                    reasons.append(run["reason"] or "")
                    try:
                        wait_until(bench_is(http, "idle"), 30, "owned again")
                        owned.append(time.monotonic() - t0)
                    except CaseError:
                        owned.append(None)
                    noticed.append(logged_after(serve, "lease lost", t_local))
        finally:
            serve.stop()
        after = [committed_after(url, run_id, t) for run_id, t in cuts]
    n = len(stops)
    res.put(
        "5 lease cut",
        f"terminate -> {counted(states)}",
        spread(stops),
        f"{n} cuts; interrupted expected, within a heartbeat (0.5 s) and a safe stop",
    )
    res.put(
        "5 lease cut",
        "ended by",
        counted(ended_by(r) for r in reasons),
        "whose reason the run carries: the worker (lease lost) or the API's reconciler",
    )
    res.put(
        "5 lease cut",
        "terminate -> worker logged lease lost",
        spread(noticed),
        "the worker's heartbeat (every 0.5 s) finds its lock's connection gone (log time, ms)",
    )
    res.put(
        "5 lease cut",
        "points committed after",
        ", ".join(f"{a} (of {t})" for a, t in after),
        "commit time after the lease's connection was terminated: the point in flight at most",
    )
    res.put(
        "5 lease cut",
        "terminate -> bench owned again",
        spread(owned),
        "GET /benches says idle: the worker took its own lease back (no takeover wait: it knows "
        "it stopped)",
    )


def case_outage(backend: str, tmp: Path, res: Results, args: argparse.Namespace) -> None:
    net = NetCut()
    try:
        with database(backend, tmp) as url:
            via = net.url(url)
            token = make_token(tmp, url)
            env = {**os.environ, "DRIVEBENCH_DATABASE_URL": via}
            serve = Serve(tmp, "--pace", str(args.pace), env=env)
            try:
                serve.wait_ready()
                with client(serve.url, token) as http:
                    run_id = start_run(http, {"sequence": SMALL_MAP})
                    total = run_json(http, run_id)["progress"]["points_total"]
                    wait_until(points_done_at_least(http, run_id, 2), 60, "two points")
                    listed = {p["index"] for p in http.get(f"/runs/{run_id}/points").json()}
                    t_cut = datetime.now()
                    net.cut()
                    time.sleep(args.outage_s)
                    during = "?"
                    with suppress(httpx.HTTPError):
                        during = str(http.get(f"/runs/{run_id}", timeout=3).status_code)
                    t_heal = datetime.now()
                    net.heal()
                    healed_s = wait_until(
                        state_not(http, run_id, "running", "paused"), 60, "the run's end after heal"
                    )
                    run = run_json(http, run_id)
                    kept = {p["index"] for p in http.get(f"/runs/{run_id}/points").json()}
                    serve_alive = serve.proc.poll() is None
                    resumed = "not resumed"
                    if run["state"] == "interrupted":
                        r = http.post(f"/runs/{run_id}/resume")
                        if r.status_code == 202:
                            done_s = wait_until(
                                state_not(http, run_id, "queued", "running", "paused"),
                                90,
                                "the resumed run's end",
                            )
                            after = run_json(http, run_id)
                            resumed = f"{after['state']} {done_s:.1f} s after resume"
                            if after["state"] != "completed":
                                resumed += f" ({after['reason']})"
                        else:
                            resumed = f"resume answered {r.status_code}"
            finally:
                serve.stop()
            lost_s = logged_after(serve, "lease lost", t_cut)
            retaken_s = logged_after(serve, "lease taken again", t_heal)
            engine = make_engine(url)
            try:
                with engine.connect() as conn:
                    counts = dict(
                        conn.execute(
                            text(
                                "SELECT point_index, COUNT(*) FROM points WHERE run_id = :r "
                                "GROUP BY point_index"
                            ),
                            {"r": run_id},
                        ).all()
                    )
            finally:
                engine.dispose()
    finally:
        net.close()
    lost_listed = len(listed - kept)
    missing = total - len(counts) if resumed.startswith("completed") else None
    twice = sum(c - 1 for c in counts.values())
    res.put(
        "6 outage",
        f"heal -> {run['state']}",
        f"{healed_s:.2f} s",
        f"{args.outage_s:g} s cut (serve + worker through the proxy); interrupted expected; "
        f"GET /runs during the cut: {during}",
    )
    res.put(
        "6 outage",
        "ended by",
        ended_by(run["reason"] or ""),
        "whose reason the run carries: the worker (lease lost) or the API's reconciler",
    )
    res.put(
        "6 outage",
        "cut -> worker logged lease lost",
        "never" if lost_s is None else f"{lost_s:.2f} s",
        "the worker's heartbeat finds its lock's connection gone: it stops the bench",
    )
    res.put(
        "6 outage",
        "heal -> worker took its lease back",
        "never" if retaken_s is None else f"{retaken_s:.2f} s",
        "from its log; its own lease, so no lease_takeover_s wait (it stopped the bench itself)",
    )
    res.put(
        "6 outage",
        "points lost",
        f"{lost_listed}" + ("" if missing is None else f" + {missing}"),
        "listed by the API before the cut but gone after (+ grid points missing after the "
        "resumed run completed); 0 expected",
    )
    res.put(
        "6 outage",
        "points stored twice",
        str(twice),
        f"rows beyond one per point index, after the resume ({len(counts)} of {total} points); "
        "0 expected",
    )
    res.put(
        "6 outage",
        "resume",
        resumed,
        f"serve {'alive' if serve_alive else 'EXITED'} after the outage; reason: "
        f"{short(run['reason'] or '', 40)}",
    )


RUNNERS: dict[str, Callable[[str, Path, Results, argparse.Namespace], None]] = {
    "abort": case_abort,
    "sigterm": case_sigterm,
    "worker-kill": case_worker_kill,
    "second-serve": case_second_serve,
    "lease-cut": case_lease_cut,
    "outage": case_outage,
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backend", choices=("sqlite", "postgresql", "both"), default="both")
    parser.add_argument(
        "--case", action="append", choices=CASES, help="run only this case (repeatable)"
    )
    parser.add_argument("--repeats", type=int, default=5, help="aborts measured (case 1)")
    parser.add_argument(
        "--kills", type=int, default=3, help="worker kills (case 3) and lease cuts (case 5)"
    )
    parser.add_argument("--pace", type=float, default=10.0, help="simulated bench x real time")
    parser.add_argument("--outage-s", type=float, default=6.0, help="network cut (case 6)")
    args = parser.parse_args()
    backends = ["sqlite", "postgresql"] if args.backend == "both" else [args.backend]
    cases = args.case or list(CASES)

    t_start = time.monotonic()
    load_before = load_average()
    print(f"load average before: {load_before} ({os.cpu_count()} CPUs)", flush=True)
    res = Results()
    failures: list[str] = []
    for backend in backends:
        for case in cases:
            if case in PG_ONLY and backend != "postgresql":
                continue
            print(f"[{backend}] {case} (load {load_average()})", file=sys.stderr, flush=True)
            t0 = time.monotonic()
            res.backend = backend
            try:
                with tempfile.TemporaryDirectory(prefix=f"drivebench-rel-{case}-") as tmp:
                    RUNNERS[case](backend, Path(tmp), res, args)
            except Exception as exc:  # one case that fails is reported, the others still run
                failures.append(f"[{backend}] {case}: {type(exc).__name__}: {exc}")
                note(failures[-1])
            finally:
                for p in Proc.started:  # nothing of this case left running
                    p.stop(timeout_s=10)
                Proc.started.clear()
            note(f"{time.monotonic() - t0:.1f} s")
    print(
        f"service: drivebench serve / worker as processes ({PYTHON}), simulated bench {BENCH} "
        f"at pace {args.pace:g} x real time, a fresh database per case"
    )
    res.print(backends)
    for failure in failures:
        print(f"NOT MEASURED {failure}")
    print(f"load average after: {load_average()} (before: {load_before})")
    print(f"wall time: {time.monotonic() - t_start:.0f} s")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
