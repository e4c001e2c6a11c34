"""Schemathesis against the app's own OpenAPI schema (simulated bench only): no server error, no
response that breaks the schema, for every operation.

Bounded (``MAX_EXAMPLES`` per operation) so it finishes in a minute or two. The SSE stream is left
out: for a run that never ends (paused) it rightly never ends either; tests/api/test_runs.py
covers it. The ``positive_data_acceptance`` check is left out: a sequence document that fits the
JSON schema can still break the bench ratings (or the language's cross-field rules), and then 422
is the right answer, not a defect.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance
from sqlalchemy import Engine

from service.api.app import create_app
from service.settings import Settings
from service.store import Repository, connect
from service.store.testing import fresh_database

MAX_EXAMPLES = 100


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Any, str]]:
    directory: Path = tmp_path_factory.mktemp("schemathesis")
    engines: list[Engine] = []
    with fresh_database("sqlite", directory) as url:
        engine, sessions = connect(url)
        engines.append(engine)
        repo = Repository(sessions)
        secret, _ = repo.create_token("operator", "schemathesis")
        app = create_app(Settings(database_url=url, benches=["sim"]), repo=repo)
        # one finished run so that /runs/1/... has something to show
        from fastapi.testclient import TestClient

        with TestClient(app) as client:
            headers = {"Authorization": f"Bearer {secret}"}
            r = client.post(
                "/runs",
                headers=headers,
                json={
                    "bench": "sim-1",
                    "sequence": {
                        "name": "st",
                        "version": 1,
                        "steps": [
                            {
                                "type": "efficiency_map",
                                "speeds_rpm": [500, 1000],
                                "torques_nm": [10],
                            }
                        ],
                    },
                },
            )
            assert r.status_code == 202, r.text
            yield app, secret
    for e in engines:
        e.dispose()


def test_api_conforms_to_its_schema(served: tuple[Any, str]) -> None:
    app, secret = served
    headers = {"Authorization": f"Bearer {secret}"}
    api_schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    failures: list[str] = []
    tested: list[str] = []
    statuses: Counter[int] = Counter()
    for result in api_schema.get_all_operations():
        operation = result.ok()
        if operation.path.endswith("/stream"):
            continue
        tested.append(operation.label)

        @given(case=operation.as_strategy())
        @settings(
            max_examples=MAX_EXAMPLES,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            derandomize=True,
            database=None,
        )
        def check(case: Any) -> None:
            response = case.call_and_validate(
                headers=headers, excluded_checks=[positive_data_acceptance]
            )
            statuses[response.status_code // 100] += 1

        try:
            check()
        except BaseException as exc:  # collect every operation's failures, report them all
            if isinstance(exc, KeyboardInterrupt):
                raise
            failures.append(f"{operation.label}: {exc}")
    assert len(tested) >= 21
    assert not failures, "\n\n".join(failures)
    assert statuses[2] > 100 and statuses[4] > 100, statuses  # it did reach the handlers
    assert statuses[5] == 0
