"""drivebench serve and its worker processes, as a lab runs them: the shutdown order with a
stream open, a worker that dies while the API stays up, a second serve on the same bench."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import httpx

from service.runs.states import RunState
from service.store import Repository, connect
from tests.api.test_serve import DRIVEBENCH, Server, drivebench, free_port, sse
from tests.netcut import wait_for


def _token(tmp_path: Path, url: str) -> dict[str, str]:
    made = drivebench(
        "token", "create", "--database-url", url, "--role", "operator", "--name", "op", cwd=tmp_path
    )
    assert made.returncode == 0, made.stderr
    return {"Authorization": f"Bearer {made.stdout.strip()}"}


def _start_map(http: httpx.Client) -> int:
    r = http.post("/runs", json={"bench": "sim-1", "library": "efficiency_map"})
    assert r.status_code == 202, r.text
    run_id: int = r.json()["id"]
    return run_id


def test_sigterm_with_a_stream_open_stops_the_bench_first_and_exits_0(tmp_path: Path) -> None:
    """Before: with one SSE client open, SIGTERM left the bench running for 10 s (38 more points
    measured) and serve exited -15. Now the worker stops first (safe stop, run interrupted with
    the shutdown as its reason), then the stream ends, then HTTP: exit status 0."""
    url = f"sqlite:///{tmp_path / 'term.db'}"
    headers = _token(tmp_path, url)
    server = Server(tmp_path, "--database-url", url, "--pace", "15")
    server.wait_ready()
    try:
        with httpx.Client(base_url=server.url, headers=headers, timeout=30) as http:
            run_id = _start_map(http)
            points_seen = 0
            with http.stream("GET", f"/runs/{run_id}/stream") as stream:
                t_term = 0.0
                for kind, _data in sse(stream):
                    if kind == "point":
                        points_seen += 1
                        if points_seen == 3:
                            t_term = time.monotonic()
                            server.proc.send_signal(signal.SIGTERM)
                # the stream ended: serve closed it on shutdown (it did not wait for the client)
            code = server.proc.wait(timeout=30)
            stopped_s = time.monotonic() - t_term
    finally:
        server.stop()
    assert code == 0
    assert stopped_s < 15.0
    engine, sessions = connect(url)
    try:
        repo = Repository(sessions)
        run = repo.get_run(run_id)
        assert run.state == RunState.INTERRUPTED and "service was stopped" in (run.reason or "")
        committed = len(repo.committed_point_indices(run_id))
        assert 3 <= committed <= 4  # the point in flight at most, not 38 more
    finally:
        engine.dispose()


def test_a_dead_worker_s_run_is_reconciled_by_the_api_without_a_restart(tmp_path: Path) -> None:
    """The bench's worker process dies (-9) while the API keeps serving. Before: the run stayed
    `running` forever and an abort did nothing. Now the API sees the bench's lease free within
    seconds and marks the run interrupted; a second run with an abort pending ends aborted."""
    url = f"sqlite:///{tmp_path / 'orphan.db'}"
    headers = _token(tmp_path, url)
    env = {**os.environ, "DRIVEBENCH_DATABASE_URL": url, "DRIVEBENCH_PACE": "15"}
    server = Server(tmp_path, "--database-url", url, "--no-workers")
    server.wait_ready()

    def worker() -> subprocess.Popen[str]:
        return subprocess.Popen(
            [*DRIVEBENCH, "worker", "--bench", "sim"],
            cwd=tmp_path,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )

    try:
        with httpx.Client(base_url=server.url, headers=headers, timeout=30) as http:
            assert http.get("/benches/sim-1").json()["state"] == "offline"  # no owner yet
            proc = worker()
            assert proc.stdout is not None and "ready" in proc.stdout.readline()
            assert wait_for(lambda: http.get("/benches/sim-1").json()["state"] == "idle", 10.0)
            bench = http.get("/benches/sim-1").json()
            assert bench["owner"]["pid"] == proc.pid
            run_id = _start_map(http)
            assert wait_for(
                lambda: http.get(f"/runs/{run_id}").json()["progress"]["points_done"] > 0, 30.0
            )
            proc.kill()
            proc.wait()
            t_kill = time.monotonic()
            assert wait_for(
                lambda: http.get(f"/runs/{run_id}").json()["state"] == "interrupted", 10.0
            )
            found_s = time.monotonic() - t_kill
            assert found_s < 6.0
            assert http.get("/benches/sim-1").json()["state"] == "offline"

            # an abort on a run whose worker died: carried out
            proc = worker()
            assert proc.stdout is not None and "ready" in proc.stdout.readline()
            second = _start_map(http)
            assert wait_for(lambda: http.get(f"/runs/{second}").json()["state"] == "running", 10.0)
            proc.send_signal(signal.SIGSTOP)  # stalled: it cannot act on the abort
            assert http.post(f"/runs/{second}/abort").status_code == 202
            proc.kill()
            proc.wait()
            assert wait_for(lambda: http.get(f"/runs/{second}").json()["state"] == "aborted", 10.0)
    finally:
        server.stop()


def test_a_second_serve_on_the_same_bench_refuses_it_and_leaves_the_run_alone(
    tmp_path: Path,
) -> None:
    """Before: a second `drivebench serve` on the same database and bench marked the live run
    interrupted, probed the bus and then both executed runs on the one bench. Now its worker
    cannot take the bench's lease: serve exits non-zero naming the holder, and the first run
    carries on."""
    url = f"sqlite:///{tmp_path / 'two.db'}"
    headers = _token(tmp_path, url)
    first = Server(tmp_path, "--database-url", url, "--pace", "15")
    first.wait_ready()
    try:
        with httpx.Client(base_url=first.url, headers=headers, timeout=30) as http:
            run_id = _start_map(http)
            assert wait_for(
                lambda: http.get(f"/runs/{run_id}").json()["progress"]["points_done"] > 0, 30.0
            )
            (worker,) = first.workers()
            second = drivebench(
                "serve", "--database-url", url, "--port", str(free_port()), cwd=tmp_path
            )
            assert second.returncode == 4, second.stderr
            assert "'sim-1' is owned by" in second.stderr and f"pid {worker}" in second.stderr
            run = http.get(f"/runs/{run_id}").json()
            assert run["state"] == "running"  # untouched
            before = run["progress"]["points_done"]
            assert wait_for(
                lambda: http.get(f"/runs/{run_id}").json()["progress"]["points_done"] > before, 30.0
            )
            events = http.get(f"/runs/{run_id}/events", params={"kind": "state"}).json()
            assert [e["data"]["to"] for e in events] == ["queued", "running"]
    finally:
        first.stop()


def test_large_requests_do_not_starve_a_can_run(tmp_path: Path) -> None:
    """Before: 16 large /sequences/validate requests starved the interpreter lock the CAN bench
    shared with the API, and a run aborted on stale data (107 ms without a frame, the shipped
    40-50 ms timeouts). Now the bench is driven from its worker's process, scheduled SCHED_FIFO
    (without it, on this two-core machine at load average 6, 2 runs in 3 faulted: 83 and 181 ms
    without a frame): the same load leaves the run untouched."""
    import threading

    url = f"sqlite:///{tmp_path / 'can.db'}"
    headers = _token(tmp_path, url)
    server = Server(tmp_path, "--database-url", url, "--bench", "drivebench-default", "--emulate")
    server.wait_ready()
    (worker,) = server.workers()
    assert os.sched_getscheduler(worker) == os.SCHED_FIFO  # runs before any other load
    big = {
        "name": "big",
        "version": 1,
        "steps": [
            {"type": "set_point", "speed_rpm": 500 + i % 1000, "torque_nm": 5 + i % 30}
            for i in range(4000)
        ],
    }
    tiny = {
        "name": "tiny",
        "version": 1,
        "steps": [{"type": "efficiency_map", "speeds_rpm": [500, 800], "torques_nm": [10, 20]}],
    }
    stop = threading.Event()
    sent: list[int] = []

    def hammer() -> None:
        with httpx.Client(base_url=server.url, headers=headers, timeout=60) as c:
            while not stop.is_set():
                body = {"bench": "drivebench-default", "sequence": big}
                sent.append(c.post("/sequences/validate", json=body).status_code)

    threads = [threading.Thread(target=hammer, daemon=True) for _ in range(16)]
    try:
        with httpx.Client(base_url=server.url, headers=headers, timeout=60) as http:
            for t in threads:
                t.start()
            r = http.post("/runs", json={"bench": "drivebench-default", "sequence": tiny})
            run_id = r.json()["id"]
            assert wait_for(
                lambda: (
                    http.get(f"/runs/{run_id}").json()["state"]
                    in ("completed", "failed", "aborted", "interrupted")
                ),
                120.0,
            )
            stop.set()
            run = http.get(f"/runs/{run_id}").json()
            faults = http.get(f"/runs/{run_id}/events", params={"kind": ["fault", "limit_alarm"]})
            assert run["state"] == "completed", run["reason"]
            assert faults.json() == []
            assert len(http.get(f"/runs/{run_id}/points").json()) == 4
        assert len(sent) >= 16 and set(sent) == {200}  # the load was real
    finally:
        stop.set()
        server.stop()
