"""Fixtures for the HTTP service: a real database (SQLite file and PostgreSQL), the app from
``create_app(settings)``, tokens for every role, and a client.

The app does not drive benches (their workers run in processes of their own): a test gets a
``Worker`` per bench on the same database (``api.workers``), and executes the next queued run in
its own thread with ``api.run_next()``, so nothing waits on the wall clock. Tests that need a run
executing while they talk to the API run the worker in a thread and follow the SSE stream; the
in-process worker shares the app's broker, so the stream hears of each record at once.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import Engine

from service.api.app import create_app
from service.api.services import Services
from service.ownership import Lease, open_lease
from service.settings import Settings
from service.store import Repository, connect
from service.store.testing import fresh_database
from service.worker import Worker

BACKENDS = [
    pytest.param("sqlite", id="sqlite"),
    pytest.param("postgresql", id="postgresql", marks=pytest.mark.postgres),
]

#: a small map the simulator runs in a fraction of a second
TINY_MAP: dict[str, Any] = {
    "name": "tiny-map",
    "version": 1,
    "steps": [{"type": "efficiency_map", "speeds_rpm": [500, 1000], "torques_nm": [10, 20]}],
}


@dataclass
class Api:
    """A client with a token per role and access to the app's services."""

    client: TestClient
    app: FastAPI
    repo: Repository
    tokens: dict[str, str]
    workers: dict[str, Worker]

    @property
    def services(self) -> Services:
        services: Services = self.app.state.services
        return services

    def headers(self, role: str = "operator") -> dict[str, str]:
        return {"Authorization": f"Bearer {self.tokens[role]}"}

    def get(self, url: str, role: str = "viewer", **kw: Any) -> Any:
        return self.client.get(url, headers=self.headers(role), **kw)

    def post(self, url: str, role: str = "operator", **kw: Any) -> Any:
        return self.client.post(url, headers=self.headers(role), **kw)

    def start(self, sequence: dict[str, Any] | None = None, **body: Any) -> dict[str, Any]:
        body.setdefault("bench", "sim-1")
        if "library" not in body and "sequence_id" not in body:
            body["sequence"] = sequence or TINY_MAP
        r = self.post("/runs", json=body)
        assert r.status_code == 202, r.text
        run: dict[str, Any] = r.json()
        return run

    def run_next(self, bench: str = "sim-1") -> bool:
        """Execute the next queued run of ``bench`` to its end, in this thread."""
        return self.workers[bench].run_next()

    def queued_count(self) -> int:
        return self.repo.list_runs().total


@pytest.fixture(params=BACKENDS)
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    with fresh_database(request.param, tmp_path) as url:
        yield url


@pytest.fixture
def sqlite_url(tmp_path: Path) -> Iterator[str]:
    with fresh_database("sqlite", tmp_path) as url:
        yield url


@pytest.fixture
def make_api(db_url: str) -> Iterator[Callable[..., Api]]:
    engines: list[Engine] = []
    clients: list[TestClient] = []
    leases: list[Lease] = []
    all_workers: list[Worker] = []

    def make(**settings: Any) -> Api:
        engine, sessions = connect(db_url)
        engines.append(engine)
        repo = Repository(sessions)
        tokens = {
            role: repo.create_token(role, f"{role}-{len(engines)}")[0]
            for role in ("viewer", "operator", "admin")
        }
        config = Settings(database_url=db_url, **settings)
        app = create_app(config, repo=repo)
        client = TestClient(app)
        client.__enter__()
        clients.append(client)
        services: Services = app.state.services
        workers = {}
        for bench_id, slot in services.benches.items():
            # as a worker process does: the bench's lease first (the app's reconciler would
            # otherwise find its runs without an owner)
            lease = open_lease(repo, db_url, bench_id, engine=engine, takeover_s=0.5)
            lease.acquire()
            leases.append(lease)
            workers[bench_id] = Worker(
                slot,
                repo,
                broker=services.broker,
                lease=lease,
                data_dir=config.data_dir,
                poll_s=0.05,
            )
            workers[bench_id].start_heartbeat()
        all_workers.extend(workers.values())
        return Api(client, app, repo, tokens, workers)

    yield make
    for worker in all_workers:
        worker.stop()
    for client in clients:
        client.__exit__(None, None, None)
    for lease in leases:
        lease.release()
    for engine in engines:
        engine.dispose()


@pytest.fixture
def api(make_api: Callable[..., Api]) -> Api:
    return make_api()
