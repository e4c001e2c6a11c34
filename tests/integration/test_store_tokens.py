"""API tokens: the secret is shown once and only its SHA-256 is stored; expiry; separate duties;
every token change audited in its own transaction, from the API and the CLI; an append-only
audit table (both backends, the real PostgreSQL server)."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import Engine, text
from sqlalchemy.exc import DBAPIError

from service.cli import main as drivebench
from service.store import NotFound, Repository, TokenNameTaken, audit, connect, tokens
from service.store.tables import utcnow
from service.store.testing import fresh_database
from service.store.tokens import TokenAdmin, role_allows

BACKENDS = [
    pytest.param("sqlite", id="sqlite"),
    pytest.param("postgresql", id="postgresql", marks=pytest.mark.postgres),
]


@pytest.fixture(params=BACKENDS)
def database(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    with fresh_database(request.param, tmp_path) as url:
        yield url


@pytest.fixture
def store(database: str) -> Iterator[tuple[Repository, Engine]]:
    engine, sessions = connect(database)
    yield Repository(sessions), engine
    engine.dispose()


def audit_rows(engine: Engine) -> list[dict[str, Any]]:
    with engine.connect() as conn:
        rows = conn.execute(text("SELECT * FROM audit ORDER BY id")).mappings().all()
    return [dict(r) for r in rows]


ALICE = TokenAdmin("alice", "admin", "req-1")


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


def test_roles_are_separate_duties() -> None:
    """viewer reads; operator reads and runs benches; admin reads and manages tokens only."""
    assert role_allows("viewer", "read") and role_allows("operator", "read")
    assert role_allows("admin", "read")
    assert role_allows("operator", "run") and not role_allows("admin", "run")
    assert role_allows("admin", "tokens") and not role_allows("operator", "tokens")
    assert not role_allows("viewer", "run") and not role_allows("viewer", "tokens")
    assert not role_allows("unknown", "read")


def test_an_expired_token_is_refused_and_says_so(store: tuple[Repository, Engine]) -> None:
    repo, _ = store
    with repo.transaction() as s:
        past, _ = tokens.create_token(
            s, "viewer", "old", expires_at=utcnow() - timedelta(seconds=1)
        )
        soon, _ = tokens.create_token(s, "viewer", "new", expires_at=utcnow() + timedelta(hours=1))
    assert repo.verify_token(past) is None
    with repo.transaction() as s:
        check = tokens.check_token(s, past)
    assert check.token is None and "'old' expired at" in (check.refusal or "")
    found = repo.verify_token(soon)
    assert found is not None and found.name == "new"
    with repo.transaction() as s:
        assert tokens.check_token(s, soon, now=utcnow() + timedelta(hours=2)).token is None
        assert tokens.expiries(s)["new"] is not None
    with pytest.raises(ValueError, match="at most 3653 days"):
        tokens.expiry(timedelta(days=4000))


def test_a_token_change_and_its_audit_row_commit_together(
    store: tuple[Repository, Engine],
) -> None:
    repo, engine = store
    with repo.transaction() as s:
        secret, _row = tokens.issue_token(s, ALICE, "operator", "bob")
        withdrawn = tokens.withdraw_token(s, ALICE, "bob")
    assert not withdrawn.active and repo.verify_token(secret) is None
    rows = audit_rows(engine)
    assert [
        (r["action"], r["outcome"], r["target"], r["actor_name"], r["request_id"]) for r in rows
    ] == [
        ("create_token", "allowed", "token bob", "alice", "req-1"),
        ("revoke_token", "allowed", "token bob", "alice", "req-1"),
    ]
    assert all(r["at"] is not None for r in rows)

    # a transaction that fails after the change: neither the token nor its row stays
    with pytest.raises(RuntimeError), repo.transaction() as s:
        tokens.issue_token(s, ALICE, "viewer", "carol")
        raise RuntimeError("the rest of the unit of work failed")
    assert "carol" not in {t.name for t in repo.list_tokens()}
    assert len(audit_rows(engine)) == 2


def test_an_audit_row_that_cannot_be_written_undoes_the_token_change(
    store: tuple[Repository, Engine],
) -> None:
    """The database refuses the audit row (a trigger stands in for a full disk): the token is
    not created either, it was one transaction."""
    repo, engine = store
    with engine.begin() as conn:
        if engine.dialect.name == "postgresql":
            conn.execute(
                text(
                    "CREATE FUNCTION refuse_audit() RETURNS trigger LANGUAGE plpgsql AS "
                    "$$ BEGIN RAISE EXCEPTION 'audit full'; END $$"
                )
            )
            conn.execute(
                text(
                    "CREATE TRIGGER refuse_audit BEFORE INSERT ON audit "
                    "FOR EACH ROW EXECUTE FUNCTION refuse_audit()"
                )
            )
        else:
            conn.execute(
                text(
                    "CREATE TRIGGER refuse_audit BEFORE INSERT ON audit "
                    "BEGIN SELECT RAISE(ABORT, 'audit full'); END"
                )
            )
    with pytest.raises(DBAPIError, match="audit full"), repo.transaction() as s:
        tokens.issue_token(s, ALICE, "operator", "dave")
    assert "dave" not in {t.name for t in repo.list_tokens()}


def test_the_audit_table_is_append_only(store: tuple[Repository, Engine]) -> None:
    """For the service's own role (on PostgreSQL the real server's trigger): UPDATE, DELETE (and
    on PostgreSQL TRUNCATE) are refused; INSERT works."""
    repo, engine = store
    with repo.transaction() as s:
        audit.add_audit(s, "abort", "allowed", actor_name="eve", run_id=3, request_id="r-9")
    attempts = ["UPDATE audit SET outcome = 'refused'", "DELETE FROM audit"]
    if engine.dialect.name == "postgresql":
        attempts.append("TRUNCATE audit")
    for statement in attempts:
        with pytest.raises(DBAPIError, match="append-only"), engine.begin() as conn:
            conn.execute(text(statement))
    (row,) = audit_rows(engine)
    assert (row["action"], row["outcome"], row["target"], row["request_id"]) == (
        "abort",
        "allowed",
        "run 3",
        "r-9",
    )


def test_cli_token_changes_are_audited_with_expiry(
    database: str, store: tuple[Repository, Engine], capsys: pytest.CaptureFixture[str]
) -> None:
    repo, engine = store
    url = ["--database-url", database]
    made = drivebench(
        ["token", *url, "create", "--role", "viewer", "--name", "ci", "--expires-in", "2h"]
    )
    assert made == 0
    secret = capsys.readouterr().out.strip()
    assert repo.verify_token(secret) is not None
    with repo.reading() as s:
        expires = tokens.expiries(s)["ci"]
    assert expires is not None
    assert timedelta(hours=2) - timedelta(minutes=1) < expires - utcnow() <= timedelta(hours=2)
    assert drivebench(["token", *url, "create", "--role", "viewer", "--name", "ci"]) == 2
    assert drivebench(["token", *url, "revoke", "ci"]) == 0
    assert drivebench(["token", *url, "revoke", "nobody"]) == 2
    assert drivebench(["token", *url, "list"]) == 0
    assert "ci\tviewer\trevoked" in capsys.readouterr().out
    rows = audit_rows(engine)
    assert [(r["action"], r["outcome"], r["target"]) for r in rows] == [
        ("create_token", "allowed", "token ci"),
        ("create_token", "refused", "token ci"),
        ("revoke_token", "allowed", "token ci"),
        ("revoke_token", "refused", "token nobody"),
    ]
    assert all(r["actor_name"].startswith("cli:") and r["actor_role"] == "cli" for r in rows)
    assert all(r["request_id"].startswith("cli-") for r in rows)
    assert len({r["request_id"] for r in rows}) == 4  # one id per invocation
    assert "expires" in rows[0]["detail"]


def test_cli_refuses_a_bad_lifetime(database: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        drivebench(
            [
                "token",
                "--database-url",
                database,
                "create",
                "--role",
                "viewer",
                "--expires-in",
                "soon",
            ]
        )
    assert exit_.value.code == 2
    assert "not a duration" in capsys.readouterr().err
