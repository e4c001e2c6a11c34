"""``drivebench serve`` and ``drivebench token`` as an operator runs them: real processes.

The crash test kills the service with SIGKILL in the middle of the shipped efficiency map and
starts it again: every point committed before the kill is still there, the run is
``interrupted``, and after resume the run completes with each grid point exactly once.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import pytest

from service.runs.states import RunState
from service.store import Repository, connect

DRIVEBENCH = [sys.executable, "-m", "service.cli"]
START_TIMEOUT_S = 60.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def drivebench(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*DRIVEBENCH, *args], cwd=cwd, capture_output=True, text=True, timeout=120, check=False
    )


class Server:
    """A ``drivebench serve`` subprocess; ``lines`` receives its stderr as it comes."""

    def __init__(self, cwd: Path, *args: str) -> None:
        self.port = free_port()
        self.proc = subprocess.Popen(
            [*DRIVEBENCH, "serve", "--port", str(self.port), *args],
            cwd=cwd,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.log: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.put(line)
        self.lines.put(None)

    def wait_ready(self) -> None:
        """Block until uvicorn says it is listening (reads stderr; no polling)."""
        while True:
            line = self.lines.get(timeout=START_TIMEOUT_S)
            if line is None:
                raise AssertionError("serve exited before listening:\n" + "".join(self.log))
            self.log.append(line)
            if "Uvicorn running on" in line:
                return

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def workers(self) -> list[int]:
        """The pids of serve's bench workers (its child processes)."""
        pids: list[int] = []
        for task in Path(f"/proc/{self.proc.pid}/task").iterdir():
            children = (task / "children").read_text().split()
            pids += [int(c) for c in children]
        return pids

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@contextmanager
def serve(cwd: Path, *args: str) -> Iterator[Server]:
    server = Server(cwd, *args)
    try:
        server.wait_ready()
        yield server
    finally:
        server.stop()


def sse(response: httpx.Response) -> Iterator[tuple[str, dict[str, Any]]]:
    kind = None
    for line in response.iter_lines():
        if line.startswith("event: "):
            kind = line[7:]
        elif line.startswith("data: ") and kind:
            yield kind, json.loads(line[6:])
            kind = None


def test_sigkill_mid_map_then_restart_and_resume(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'crash.db'}"
    made = drivebench(
        "token",
        "--database-url",
        url,
        "create",
        "--role",
        "operator",
        "--name",
        "crash-test",
        cwd=tmp_path,
    )
    assert made.returncode == 0, made.stderr
    headers = {"Authorization": f"Bearer {made.stdout.strip()}"}

    # paced so the 105-point map takes ~20 s: the kill lands in the middle of it
    first = Server(tmp_path, "--database-url", url, "--pace", "15")
    try:
        first.wait_ready()
        with httpx.Client(base_url=first.url, headers=headers, timeout=30) as http:
            r = http.post("/runs", json={"bench": "sim-1", "library": "efficiency_map"})
            assert r.status_code == 202, r.text
            run_id, total = r.json()["id"], r.json()["progress"]["points_total"]
            assert total >= 100
            streamed: list[int] = []
            with http.stream("GET", f"/runs/{run_id}/stream") as stream:
                for kind, data in sse(stream):
                    if kind == "point":
                        streamed.append(data["index"])
                    if len(streamed) >= 12:
                        # the power cut: the bench's worker and serve die at once
                        (worker,) = first.workers()
                        os.kill(worker, signal.SIGKILL)
                        os.kill(first.proc.pid, signal.SIGKILL)
                        break
        first.proc.wait(timeout=30)
        assert first.proc.returncode == -signal.SIGKILL
    finally:
        first.stop()

    engine, sessions = connect(url)
    try:
        repo = Repository(sessions)
        before = repo.list_points(run_id)
        assert repo.get_run(run_id).state == RunState.RUNNING  # nobody has looked yet
    finally:
        engine.dispose()
    indices_before = [p.index for p in before]
    assert set(streamed) <= set(indices_before)  # every point announced was committed
    assert 12 <= len(indices_before) < total

    with serve(tmp_path, "--database-url", url) as second:
        assert any(f"run {run_id} on sim-1 was interrupted" in line for line in second.log)
        with httpx.Client(base_url=second.url, headers=headers, timeout=60) as http:
            run = http.get(f"/runs/{run_id}").json()
            assert run["state"] == "interrupted" and "lease was free" in run["reason"]
            kept = http.get(f"/runs/{run_id}/points").json()
            assert [p["index"] for p in kept] == indices_before
            assert [p["efficiency"] for p in kept] == [p.record.efficiency for p in before]

            r = http.post(f"/runs/{run_id}/resume")
            assert r.status_code == 202 and r.json()["state"] == "queued"
            with http.stream("GET", f"/runs/{run_id}/stream") as stream:
                for kind, data in sse(stream):
                    if kind == "state" and data["state"] in ("completed", "failed", "aborted"):
                        assert data["state"] == "completed", data
                        break
            points = http.get(f"/runs/{run_id}/points").json()
            indices = [p["index"] for p in points]
            assert len(indices) == len(set(indices)) == total  # each point exactly once
            assert sorted(indices) == list(range(total))
            assert [p["index"] for p in points[: len(before)]] == indices_before
            events = http.get(f"/runs/{run_id}/events", params={"kind": "info"}).json()
            assert any(f"{len(before)} points already committed" in e["message"] for e in events)
            final = http.get(f"/runs/{run_id}").json()
            assert final["state"] == "completed"
            assert final["progress"]["points_done"] == total


def test_when_serve_dies_its_worker_stops_the_bench_and_interrupts_the_run(
    tmp_path: Path,
) -> None:
    """serve killed (-9) mid-run: its bench's worker, a process of its own, does not go on
    driving the bench: the kernel tells it (SIGTERM), it brings the bench to a safe stop, the
    run ends interrupted (resumable) and the worker exits. Before, the bench kept running."""
    url = f"sqlite:///{tmp_path / 'orphan.db'}"
    made = drivebench(
        "token", "create", "--database-url", url, "--role", "operator", "--name", "o", cwd=tmp_path
    )
    headers = {"Authorization": f"Bearer {made.stdout.strip()}"}
    server = Server(tmp_path, "--database-url", url, "--pace", "15")
    try:
        server.wait_ready()
        (worker,) = server.workers()
        with httpx.Client(base_url=server.url, headers=headers, timeout=30) as http:
            run_id = http.post(
                "/runs", json={"bench": "sim-1", "library": "efficiency_map"}
            ).json()["id"]
            with http.stream("GET", f"/runs/{run_id}/stream") as stream:
                for kind, _data in sse(stream):
                    if kind == "point":
                        break
        os.kill(server.proc.pid, signal.SIGKILL)
        server.proc.wait(timeout=30)
        deadline = time.monotonic() + 30.0
        while Path(f"/proc/{worker}").exists() and time.monotonic() < deadline:
            time.sleep(0.05)  # waiting for another process to end: nothing else to wait on
        assert not Path(f"/proc/{worker}").exists(), "the orphaned worker is still running"
    finally:
        server.stop()
    engine, sessions = connect(url)
    try:
        run = Repository(sessions).get_run(run_id)
        assert run.state == RunState.INTERRUPTED and "safe stop" in (run.reason or "")
    finally:
        engine.dispose()


def test_database_unreachable_at_start_is_a_clear_message_and_exit_code(tmp_path: Path) -> None:
    for url in (
        "postgresql+psycopg://postgres@127.0.0.1:1/test",
        f"sqlite:///{tmp_path / 'no' / 'such' / 'dir' / 'x.db'}",
    ):
        done = drivebench("serve", "--database-url", url, "--port", str(free_port()), cwd=tmp_path)
        assert done.returncode == 3, done.stderr
        assert "cannot connect to the database" in done.stderr
        assert "DRIVEBENCH_DATABASE_URL" in done.stderr
        assert "Traceback" not in done.stderr


@pytest.mark.parametrize("option", [["--reload"], ["--workers", "2"]])
def test_serve_refuses_reload_and_several_worker_processes(
    tmp_path: Path, option: list[str]
) -> None:
    done = drivebench("serve", *option, cwd=tmp_path)
    assert done.returncode == 2
    assert f"{option[0]} " in done.stderr and "is not supported" in done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "drivebench.db").exists()  # refused before touching anything


def test_token_is_printed_once_and_only_its_hash_is_stored(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'tokens.db'}"
    made = drivebench(
        "token",
        "--database-url",
        url,
        "create",
        "--role",
        "viewer",
        "--name",
        "alice",
        cwd=tmp_path,
    )
    assert made.returncode == 0, made.stderr
    secret = made.stdout.strip()
    assert secret.startswith("dbt_") and len(secret) > 40
    assert secret not in (tmp_path / "tokens.db").read_bytes().decode("latin-1")
    listed = drivebench("token", "--database-url", url, "list", cwd=tmp_path)
    assert "alice\tviewer\tactive" in listed.stdout and secret not in listed.stdout
    again = drivebench(
        "token",
        "--database-url",
        url,
        "create",
        "--role",
        "viewer",
        "--name",
        "alice",
        cwd=tmp_path,
    )
    assert again.returncode == 2 and "already exists" in again.stderr


def test_serve_defaults_sqlite_in_working_directory_and_prints_first_token_hint(
    tmp_path: Path,
) -> None:
    with serve(tmp_path) as server:
        text = "".join(server.log)
        assert "no API token yet" in text and "drivebench token create --role operator" in text
        assert (tmp_path / "drivebench.db").exists()
        health = httpx.get(f"{server.url}/health", timeout=10).json()
        assert health == {**health, "status": "ok", "benches": {"sim-1": "idle"}}


def test_unknown_bench_profile_is_a_clear_message_and_exit_code(tmp_path: Path) -> None:
    done = drivebench(
        "serve",
        "--database-url",
        f"sqlite:///{tmp_path / 'b.db'}",
        "--bench",
        str(tmp_path / "no-such-profile.yaml"),
        "--emulate",
        cwd=tmp_path,
    )
    assert done.returncode == 4, done.stderr
    assert "no-such-profile.yaml" in done.stderr and "cannot read the profile" in done.stderr
    assert "shipped profile" in done.stderr
    assert "Traceback" not in done.stderr


def test_invalid_settings_from_the_environment_are_a_clear_message(tmp_path: Path) -> None:
    env = {**os.environ, "DRIVEBENCH_BENCHES": "sim,sim"}
    done = subprocess.run(
        [*DRIVEBENCH, "serve"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 2 and "DRIVEBENCH_BENCHES are JSON" in done.stderr
    assert "Traceback" not in done.stderr
    done = drivebench("serve", "--pace", "-1", cwd=tmp_path)
    assert done.returncode == 2 and "pace = -1.0" in done.stderr
