"""API tokens: the secret is shown once and only its SHA-256 is stored (both backends)."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import Engine, text

from service.store import NotFound, Repository, TokenNameTaken, connect
from service.store.testing import fresh_database
from service.store.tokens import role_allows

BACKENDS = [
    pytest.param("sqlite", id="sqlite"),
    pytest.param("postgresql", id="postgresql", marks=pytest.mark.postgres),
]


@pytest.fixture(params=BACKENDS)
def store(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[tuple[Repository, Engine]]:
    with fresh_database(request.param, tmp_path) as url:
        engine, sessions = connect(url)
        yield Repository(sessions), engine
        engine.dispose()


def test_only_the_hash_is_stored(store: tuple[Repository, Engine]) -> None:
    repo, engine = store
    secret, row = repo.create_token("operator", name="bench-script")
    assert secret.startswith("dbt_") and len(secret) >= 40
    assert row.name == "bench-script" and row.role == "operator" and row.active
    with engine.connect() as conn:
        stored = conn.execute(text("SELECT * FROM api_tokens")).mappings().all()
    assert len(stored) == 1
    assert stored[0]["token_hash"] == hashlib.sha256(secret.encode()).hexdigest()
    for value in stored[0].values():  # the secret is in no column, whole or in part
        assert secret not in str(value) and secret[4:20] not in str(value)


def test_verify_and_revoke(store: tuple[Repository, Engine]) -> None:
    repo, _ = store
    secret, _row = repo.create_token("viewer")
    other, _ = repo.create_token("admin", name="root")
    found = repo.verify_token(secret)
    assert found is not None and found.role == "viewer" and found.last_used_at is not None
    assert repo.verify_token(secret + "x") is None
    assert repo.verify_token("") is None
    revoked = repo.revoke_token("root")
    assert not revoked.active
    assert repo.verify_token(other) is None
    assert repo.verify_token(secret) is not None
    assert repo.count_tokens() == 1 and repo.count_tokens(active_only=False) == 2
    with pytest.raises(NotFound):
        repo.revoke_token("nobody")


def test_names_are_unique_and_roles_checked(store: tuple[Repository, Engine]) -> None:
    repo, _ = store
    repo.create_token("operator", name="alice")
    with pytest.raises(TokenNameTaken, match="alice"):
        repo.create_token("viewer", name="alice")
    with pytest.raises(ValueError, match="role 'root'"):
        repo.create_token("root")
    names = {repo.create_token("viewer")[1].name for _ in range(3)}
    assert len(names) == 3 and all(n.startswith("viewer-") for n in names)


def test_roles_are_ordered() -> None:
    assert role_allows("admin", "operator") and role_allows("operator", "viewer")
    assert role_allows("operator", "operator")
    assert not role_allows("viewer", "operator") and not role_allows("operator", "admin")
    assert not role_allows("unknown", "viewer")
