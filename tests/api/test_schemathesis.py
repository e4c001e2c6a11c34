"""Schemathesis against the app's own OpenAPI schema (simulated bench), as ``st run`` does it:
every phase (examples, coverage, fuzzing; stateful where the schema has links), positive and
negative data, every check (``not_a_server_error``, the conformance of status codes, content
types, headers and response bodies, ``positive_data_acceptance``, ``negative_data_rejection``,
``ignored_auth``, ``unsupported_method``, ...), at a fixed seed: zero failures.

Run twice over the schema: the token routes with an admin token, everything else with an
operator's (the roles are separate duties). The SSE stream is left out: for a run that never
ends (paused) it rightly never ends either; tests/api/test_runs.py covers it.

The sequence language has rules a JSON Schema cannot state: cross-field ones (a grid's stop not
below its start, a thermal hold's spans), the order of steps (a measurement needs an operating
point) and the bench's ratings. The document's schema declares everything else; the generator is
taught the rest (``language_accepts``, schemathesis' ``filter_case`` hook): a *positive* document
is one the language accepts for the bench, so ``positive_data_acceptance`` checks that every such
document is accepted end to end. Negative documents are generated from the schema alone, and the
documents the language refuses are tests/api/test_bad_input.py's.

One client sends every probe here, hundreds of them without a token or with a wrong one on
purpose (``ignored_auth``): the failed-authentication limit is raised for this app so that the
probes keep reaching the handlers (the limit itself: tests/api/test_auth.py).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from fastapi.testclient import TestClient
from schemathesis import GenerationMode
from schemathesis.engine import events
from sqlalchemy import Engine

from sequences import SequenceError
from service import sequencing
from service.api.app import create_app
from service.bench.port import Ratings
from service.settings import Settings
from service.store import NotFound, Repository, connect
from service.store.testing import fresh_database

MAX_EXAMPLES = 100
SEED = 20260115


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Any, dict[str, str]]]:
    directory: Path = tmp_path_factory.mktemp("schemathesis")
    engines: list[Engine] = []
    with fresh_database("sqlite", directory) as url:
        engine, sessions = connect(url)
        engines.append(engine)
        repo = Repository(sessions)
        secrets = {role: repo.create_token(role, f"st-{role}")[0] for role in ("operator", "admin")}
        settings = Settings(database_url=url, benches=["sim"], auth_failures_per_minute=100_000)
        app = create_app(settings, repo=repo)
        with TestClient(app) as client:
            # one finished run so that /runs/1/... has something to show
            r = client.post(
                "/runs",
                headers={"Authorization": f"Bearer {secrets['operator']}"},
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
            yield app, secrets
    for e in engines:
        e.dispose()


#: the operations whose body carries a sequence document (the whole body for POST /sequences)
DOCUMENT_OPERATIONS = {"POST /runs", "POST /sequences/validate", "POST /sequences/preview"}


def language_accepts(case: Any, ratings: Ratings, repo: Repository) -> bool:
    """False for a positive case whose document the language refuses (see the docstring), or
    that names a stored sequence which does not exist (yet: which ids exist depends on what the
    run stored before) or which the language refuses for the bench."""
    meta = case.meta
    if meta is None or not meta.generation.mode.is_positive or not isinstance(case.body, dict):
        return True
    try:
        if case.operation.label == "POST /sequences":
            sequencing.parse(case.body)
        elif case.operation.label in DOCUMENT_OPERATIONS and "sequence" in case.body:
            sequencing.compile_document(case.body["sequence"], ratings)
        elif case.operation.label in DOCUMENT_OPERATIONS and "sequence_id" in case.body:
            try:
                stored = repo.get_sequence(int(case.body["sequence_id"]))
            except (NotFound, TypeError, ValueError, OverflowError):
                return False
            sequencing.compile_document(stored.body, ratings)
    except SequenceError:
        return False
    return True  # anything else the language raises is the server's to answer (a 5xx fails)


def run_schemathesis(
    app: Any, secret: str, only_tokens: bool, statuses: Counter[int]
) -> tuple[list[str], set[str]]:
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    schema.config.update(headers={"Authorization": f"Bearer {secret}"})
    schema.config.generation.update(
        modes=[GenerationMode.POSITIVE, GenerationMode.NEGATIVE], max_examples=MAX_EXAMPLES
    )
    schema.config.seed = SEED
    ratings = app.state.services.benches["sim-1"].ratings

    @schema.hook
    def filter_case(_context: Any, case: Any) -> bool:
        return language_accepts(case, ratings, app.state.services.repo)

    schema = schema.exclude(path_regex=r"/stream$")
    schema = (
        schema.include(path_regex=r"^/tokens")
        if only_tokens
        else schema.exclude(path_regex=r"^/tokens")
    )
    failures: list[str] = []
    tested: set[str] = set()
    for event in schemathesis.engine.from_schema(schema).execute():
        if isinstance(event, events.ScenarioFinished) and event.label:
            tested.add(event.label)
            for interaction in event.recorder.interactions.values():
                if interaction.response is not None:
                    statuses[interaction.response.status_code // 100] += 1
            for checks in event.recorder.checks.values():
                for check in checks:
                    if check.failure_info is not None:
                        failure = check.failure_info.failure
                        failures.append(
                            f"{event.label} [{check.name}] {failure.title}: {failure.message}\n"
                            f"    {check.failure_info.code_sample}"
                        )
        elif isinstance(event, events.NonFatalError | events.FatalError):
            failures.append(f"schemathesis error: {event}")
    return failures, tested


# every route and its probes: about 2 min on a quiet 2-core machine, growing with the routes;
# the suite's 300 s per test would fail it on a loaded one, which says nothing about the API
@pytest.mark.timeout(1200)
def test_api_conforms_to_its_schema(served: tuple[Any, dict[str, str]]) -> None:
    app, secrets = served
    statuses: Counter[int] = Counter()
    failures, tested = run_schemathesis(app, secrets["operator"], False, statuses)
    token_failures, token_tested = run_schemathesis(app, secrets["admin"], True, statuses)
    failures += token_failures
    assert len(tested | token_tested) >= 21
    assert not failures, f"{len(failures)} failures:\n\n" + "\n\n".join(sorted(set(failures)))
    assert statuses[2] > 100 and statuses[4] > 100, statuses  # it did reach the handlers
    assert statuses[5] == 0
