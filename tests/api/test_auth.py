"""Auth and audit over HTTP (issue 9, item 8), on SQLite and the real PostgreSQL server:
revocation at once, token expiry, 429 after too many failed authentications (never for an
operator's abort), separate duties, and one audit row per attempt with its request id, written
with the action."""

from __future__ import annotations

from collections.abc import Callable
from datetime import timedelta
from typing import Any

import pytest
from pydantic import ValidationError
from sqlalchemy import text

from service.api.auth import FailureLimiter, Principal, Role, TokenCache
from service.runs.operations import claim_next
from service.settings import Settings
from service.store import tokens
from service.store.tables import utcnow
from tests.api.conftest import TINY_MAP, Api
from tests.api.test_bad_input import OVER_RATED


class Clock:
    """A clock the test moves (no test sleeps on the wall clock)."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def audit_rows(api: Api, **where: Any) -> list[dict[str, Any]]:
    """The audit table as stored (every column), optionally filtered by column values."""
    with api.repo.reading() as s:
        rows = [dict(r) for r in s.execute(text("SELECT * FROM audit ORDER BY id")).mappings()]
    return [r for r in rows if all(r[k] == v for k, v in where.items())]


def bearer(secret: str, request_id: str | None = None) -> dict[str, str]:
    headers = {"Authorization": f"Bearer {secret}"}
    if request_id is not None:
        headers["X-Request-ID"] = request_id
    return headers


# --- revocation and expiry ---------------------------------------------------------------


def test_a_revoked_token_is_refused_on_the_very_next_request(api: Api) -> None:
    """The token was verified (and so cached) just before; revoked through the API, the next
    request with it is 401. (It used to work for 5 more seconds, long enough to start a run.)"""
    made = api.post("/tokens", role="admin", json={"role": "operator", "name": "mallory"})
    mallory = bearer(made.json()["token"])
    assert api.client.get("/runs", headers=mallory).status_code == 200  # verified, cached
    assert api.post("/tokens/mallory/revoke", role="admin").status_code == 200
    r = api.client.post("/runs", headers=mallory, json={"bench": "sim-1", "sequence": TINY_MAP})
    assert r.status_code == 401 and "revoked" in r.json()["detail"]
    assert api.queued_count() == 0


def test_a_token_revoked_elsewhere_stops_working_within_a_second(api: Api) -> None:
    """Revoked by another process (the CLI, another host): the cache keeps it at most 1 s."""
    clock = Clock()
    api.services.tokens = TokenCache(api.services.settings.token_cache_s, clock=clock)
    viewer = bearer(api.tokens["viewer"])
    assert api.client.get("/runs", headers=viewer).status_code == 200
    api.repo.revoke_token("viewer-1")  # what `drivebench token revoke` does
    clock.now += 1.0
    r = api.client.get("/runs", headers=viewer)
    assert r.status_code == 401 and "revoked" in r.json()["detail"]


def test_the_token_cache_may_not_be_longer_than_a_second() -> None:
    assert Settings().token_cache_s == 1.0
    with pytest.raises(ValidationError, match="less than or equal to 1"):
        Settings(token_cache_s=5)


def test_a_lookup_racing_a_revocation_is_not_cached() -> None:
    cache = TokenCache(1.0, clock=Clock())
    alice = Principal(7, "alice", Role.operator)
    before = cache.epoch()  # a request starts looking alice up...
    cache.forget(7)  # ...while her token is revoked
    cache.put("dbt_alice", alice, epoch=before)
    assert cache.get("dbt_alice") is None
    cache.put("dbt_alice", alice, epoch=cache.epoch())
    assert cache.get("dbt_alice") == alice
    cache.forget(7)
    assert cache.get("dbt_alice") is None


def test_a_cached_token_does_not_outlive_its_expiry() -> None:
    clock = Clock()
    cache = TokenCache(1.0, clock=clock)
    cache.put("dbt_bob", Principal(8, "bob", Role.viewer), expires_in_s=0.25)
    clock.now += 0.3
    assert cache.get("dbt_bob") is None


def test_tokens_expire_and_the_default_is_never(api: Api) -> None:
    forever = api.post("/tokens", role="admin", json={"role": "viewer", "name": "forever"})
    assert forever.status_code == 201 and forever.json()["expires_at"] is None
    day = api.post(
        "/tokens", role="admin", json={"role": "viewer", "name": "d", "expires_in_s": 86400}
    )
    assert day.status_code == 201
    listed = {t["name"]: t for t in api.get("/tokens", role="admin").json()}
    assert listed["forever"]["expires_at"] is None and listed["d"]["expires_at"] is not None
    assert api.client.get("/runs", headers=bearer(day.json()["token"])).status_code == 200
    too_long = api.post("/tokens", role="admin", json={"role": "viewer", "expires_in_s": 10**10})
    assert too_long.status_code == 422 and too_long.json()["detail"][0]["loc"][-1] == "expires_in_s"
    five = api.post("/tokens", role="admin", json={"role": "viewer", "expires_in_s": 5.0})
    assert five.status_code == 201, five.text  # a JSON integer may be written 5.0
    for not_seconds in (True, "60", 1.5):  # not a whole number of seconds: refused, not coerced
        body = {"role": "viewer", "expires_in_s": not_seconds}
        r = api.post("/tokens", role="admin", json=body)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "expires_in_s", r.text

    with api.repo.transaction() as s:  # one that expired a moment ago
        old, _ = tokens.create_token(s, "viewer", "old", expires_at=utcnow() - timedelta(seconds=1))
    r = api.client.get("/runs", headers=bearer(old))
    assert r.status_code == 401 and "expired" in r.json()["detail"]


# --- failed authentications ----------------------------------------------------------------


def test_too_many_failed_authentications_get_429_but_an_operators_abort_goes_through(
    make_api: Callable[..., Api],
) -> None:
    api = make_api(auth_failures_per_minute=5)
    clock = Clock()
    api.app.state.auth_failures = FailureLimiter(5, clock=clock)
    run = api.start()
    wrong = [bearer(f"dbt_guess-{i}") for i in range(8)]
    assert [api.client.get("/runs", headers=h).status_code for h in wrong[:5]] == [401] * 5
    r = api.client.get("/runs", headers=wrong[5])
    assert r.status_code == 429 and int(r.headers["retry-after"]) == 60
    assert "5 within 60 s" in r.json()["detail"]
    assert api.get("/runs", role="viewer").status_code == 429  # the client is locked out
    assert api.client.post(f"/runs/{run['id']}/abort", headers=wrong[6]).status_code == 429
    r = api.post(f"/runs/{run['id']}/abort")  # an operator's abort: never refused
    assert r.status_code == 202 and r.json()["state"] == "aborted"
    clock.now += 60.0
    assert api.get("/runs", role="viewer").status_code == 200

    refused = audit_rows(api, outcome="refused")
    assert [r["detail"].split(" (HTTP")[0] for r in refused[:5]] == ["unknown API token"] * 5
    lockout = refused[5:]
    assert len(lockout) == 1 and "too many failed authentications" in lockout[0]["detail"]
    assert [r["action"] for r in audit_rows(api, outcome="allowed")] == ["start", "abort"]


def test_the_default_limit_is_twenty_a_minute(api: Api) -> None:
    statuses = [
        api.client.get("/runs", headers=bearer(f"dbt_guess-{i}")).status_code for i in range(25)
    ]
    assert statuses == [401] * 20 + [429] * 5


# --- separation of duties --------------------------------------------------------------------


def test_admin_manages_tokens_and_may_not_run_benches(api: Api) -> None:
    r = api.post("/runs", role="admin", json={"bench": "sim-1", "sequence": TINY_MAP})
    assert r.status_code == 403 and "operator runs benches" in r.json()["detail"]
    run = api.start()
    for action in ("pause", "resume", "abort", "stop"):
        assert api.post(f"/runs/{run['id']}/{action}", role="admin").status_code == 403, action
    assert api.post("/sequences", role="admin", json=TINY_MAP).status_code == 403
    assert api.repo.get_run(run["id"]).state.value == "queued"
    assert api.get(f"/runs/{run['id']}", role="admin").status_code == 200  # admin reads
    assert api.get("/tokens", role="admin").status_code == 200
    for role in ("viewer", "operator"):
        assert api.get("/tokens", role=role).status_code == 403
        assert api.post("/tokens", role=role, json={"role": "admin"}).status_code == 403
    refused = audit_rows(api, outcome="refused")
    assert len(refused) == 10
    assert [r["actor_role"] for r in refused] == ["admin"] * 6 + ["viewer", "viewer"] + [
        "operator",
        "operator",
    ]


# --- the audit log: one row per attempt, with its request id ---------------------------------


def test_every_attempt_is_one_audit_row_with_its_request_id(api: Api) -> None:
    op, admin = api.tokens["operator"], api.tokens["admin"]
    attempts: list[tuple[str, str, dict[str, Any]]] = [
        ("start", "post /runs", {"json": {"bench": "sim-1", "sequence": TINY_MAP}}),
        ("start-bad", "post /runs", {"json": {"bench": "sim-1", "sequence": TINY_MAP, "x": 1}}),
        ("start-over", "post /runs", {"json": {"bench": "sim-1", "sequence": OVER_RATED}}),
        ("pause-queued", "post /runs/1/pause", {}),
        ("pause-missing", "post /runs/999/pause", {}),
        ("store", "post /sequences", {"json": TINY_MAP}),
        ("abort", "post /runs/1/abort", {"content": b"[[[["}),
    ]
    for rid, call, kw in attempts:
        method, url = call.split()
        r = getattr(api.client, method)(url, headers=bearer(op, rid), **kw)
        assert r.headers["x-request-id"] == rid, (rid, r.status_code)
    for rid, call, kw in [
        ("mint", "post /tokens", {"json": {"role": "viewer", "name": "zoe"}}),
        ("mint-again", "post /tokens", {"json": {"role": "viewer", "name": "zoe"}}),
        ("revoke", "post /tokens/zoe/revoke", {}),
        ("revoke-missing", "post /tokens/nobody/revoke", {}),
    ]:
        method, url = call.split()
        assert getattr(api.client, method)(url, headers=bearer(admin, rid), **kw).status_code
    assert api.client.get("/runs", headers=bearer("dbt_wrong", "no-token")).status_code == 401
    assert (
        api.client.post(
            "/tokens", headers=bearer(op, "op-mint"), json={"role": "viewer"}
        ).status_code
        == 403
    )
    assert api.client.get("/runs", headers=bearer(op, "a-read")).status_code == 200

    expected = {
        "start": ("start", "run 1", "allowed", "operator-1"),
        "start-bad": ("start", "/runs", "refused", "operator-1"),
        "start-over": ("start", None, "refused", "operator-1"),
        "pause-queued": ("pause", "run 1", "refused", "operator-1"),
        "pause-missing": ("pause", "run 999", "refused", "operator-1"),
        "store": ("store_sequence", "sequence 1", "allowed", "operator-1"),
        "abort": ("abort", "run 1", "allowed", "operator-1"),
        "mint": ("create_token", "token zoe", "allowed", "admin-1"),
        "mint-again": ("create_token", "token zoe", "refused", "admin-1"),
        "revoke": ("revoke_token", "token zoe", "allowed", "admin-1"),
        "revoke-missing": ("revoke_token", "token nobody", "refused", "admin-1"),
        "no-token": ("GET /runs", "/runs", "refused", None),
        "op-mint": ("create_token", "/tokens", "refused", "operator-1"),
    }
    rows = audit_rows(api)
    by_request = {r["request_id"]: r for r in rows}
    assert len(rows) == len(by_request) == len(expected)  # one row per attempt; reads: none
    for rid, (action, target, outcome, actor) in expected.items():
        row = by_request[rid]
        assert (row["action"], row["target"], row["outcome"], row["actor_name"]) == (
            action,
            target,
            outcome,
            actor,
        ), rid
        assert row["at"] is not None
    assert "already exists" in by_request["mint-again"]["detail"]
    assert "not found" in by_request["pause-missing"]["detail"]
    assert "body.x: Extra inputs are not permitted" in by_request["start-bad"]["detail"]
    assert "bench sim-1" in by_request["start-over"]["detail"]  # the use case's own refusal


def test_a_client_reusing_a_request_id_still_gets_one_row_per_attempt(api: Api) -> None:
    """A script that sends the same X-Request-ID every time: an allowed start and then a refused
    one (422, no use case ran) are two rows, not one."""
    same = bearer(api.tokens["operator"], "always-the-same")
    assert api.client.post("/runs", headers=same, json={"bench": "sim-1", "sequence": TINY_MAP})
    r = api.client.post("/runs", headers=same, json={"bench": "sim-1", "priority": 1})
    assert r.status_code == 422
    rows = audit_rows(api, request_id="always-the-same")
    assert [(row["action"], row["outcome"]) for row in rows] == [
        ("start", "allowed"),
        ("start", "refused"),
    ]


def test_a_request_without_an_id_gets_one_and_its_row_carries_it(api: Api) -> None:
    r = api.post("/runs", json={"bench": "sim-1", "sequence": TINY_MAP})
    rid = r.headers["x-request-id"]
    assert len(rid) == 32
    (row,) = audit_rows(api, request_id=rid)
    assert (row["action"], row["outcome"], row["target"]) == (
        "start",
        "allowed",
        f"run {r.json()['id']}",
    )
    unusable = api.client.get("/runs", headers={**api.headers("viewer"), "X-Request-ID": "a b\tc"})
    assert (
        unusable.headers["x-request-id"] != "a b\tc" and len(unusable.headers["x-request-id"]) == 32
    )


def test_an_audit_row_that_cannot_be_written_undoes_the_action(api: Api) -> None:
    """The database refuses audit rows (a trigger stands in for a full disk): a token is not
    created and a run is not queued without the row that says who did it."""
    with api.repo.transaction() as s:
        if s.get_bind().dialect.name == "postgresql":
            s.execute(
                text(
                    "CREATE FUNCTION refuse_audit() RETURNS trigger LANGUAGE plpgsql AS "
                    "$$ BEGIN RAISE EXCEPTION 'audit full'; END $$"
                )
            )
            s.execute(
                text(
                    "CREATE TRIGGER refuse_audit BEFORE INSERT ON audit "
                    "FOR EACH ROW EXECUTE FUNCTION refuse_audit()"
                )
            )
        else:
            s.execute(
                text(
                    "CREATE TRIGGER refuse_audit BEFORE INSERT ON audit "
                    "BEGIN SELECT RAISE(ABORT, 'audit full'); END"
                )
            )
    with pytest.raises(Exception, match="audit full"):
        api.post("/tokens", role="admin", json={"role": "viewer", "name": "ghost"})
    assert "ghost" not in {t.name for t in api.repo.list_tokens()}
    with pytest.raises(Exception, match="audit full"):
        api.post("/runs", json={"bench": "sim-1", "sequence": TINY_MAP})
    assert api.queued_count() == 0


def test_refused_attempts_before_the_use_case_are_audited_too(api: Api) -> None:
    """Pausing a run that is running is allowed and audited by the use case; a body that fails
    validation, refused before any use case ran, gets its row from the request audit."""
    run = api.start()
    assert claim_next(api.repo, "sim-1") is not None
    r = api.post(f"/runs/{run['id']}/pause", json={"reason": 5})
    assert r.status_code == 422
    (row,) = audit_rows(api, request_id=r.headers["x-request-id"])
    assert (row["action"], row["outcome"], row["run_id"]) == ("pause", "refused", run["id"])
    r = api.post(f"/runs/{run['id']}/pause", json={"reason": "coupling"})
    (row,) = audit_rows(api, request_id=r.headers["x-request-id"])
    assert (row["action"], row["outcome"], row["detail"]) == ("pause", "allowed", "coupling")
