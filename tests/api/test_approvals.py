"""The approval flow over HTTP on the simulated bench: an admin sets the bench's policy, an
operator stores and submits a sequence, an engineer approves it, the operator runs it, the
engineer releases the report. Each refusal is tested with its status and a message naming what
and why; each step has its audit row, with the request's id."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest

from service.cli import main
from tests.api.conftest import TINY_MAP, Api


@pytest.fixture
def gated(make_api: Callable[..., Api]) -> Api:
    api = make_api()
    api.tokens["engineer"] = api.repo.create_token("engineer", "erik")[0]
    r = api.client.put(
        "/benches/sim-1/policy", headers=api.headers("admin"), json={"approval_required": True}
    )
    assert r.status_code == 200 and r.json() == {"bench_id": "sim-1", "approval_required": True}
    return api


def put(api: Api, url: str, role: str, **kw: Any) -> Any:
    return api.client.put(url, headers=api.headers(role), **kw)


def test_the_flow_from_submission_to_a_released_report(gated: Api) -> None:
    api = gated
    r = api.post("/runs", json={"bench": "sim-1", "sequence": TINY_MAP})
    assert r.status_code == 409
    assert "bench 'sim-1' requires approved sequences" in r.json()["detail"]
    assert "'tiny-map'" in r.json()["detail"] and "is not stored" in r.json()["detail"]

    seq = api.post("/sequences", json=TINY_MAP).json()
    r = api.post(f"/sequences/{seq['id']}/approve", role="engineer")
    assert r.status_code == 409 and "never submitted" in r.json()["detail"]
    r = api.post(f"/sequences/{seq['id']}/submit", json={"note": "first map of the DUT"})
    assert r.status_code == 200 and r.json()["state"] == "submitted"
    assert r.json()["content_hash"] == seq["content_hash"]
    r = api.post("/runs", json={"bench": "sim-1", "sequence_id": seq["id"]})
    assert r.status_code == 409 and "awaiting review" in r.json()["detail"]

    for role in ("operator", "viewer", "admin"):  # approving is the engineer's duty alone
        r = api.post(f"/sequences/{seq['id']}/approve", role=role)
        assert r.status_code == 403, role
        assert f"has role {role}; this needs role engineer" in r.json()["detail"]
    r = api.post(f"/sequences/{seq['id']}/approve", role="engineer", json={"note": "limits ok"})
    assert r.status_code == 200, r.text
    approval = r.json()
    assert approval["state"] == "approved" and approval["reviewed_by"] == "erik"
    assert approval["reviewed_role"] == "engineer" and approval["review_note"] == "limits ok"
    assert api.get(f"/sequences/{seq['id']}/approval").json() == approval

    run = api.start(sequence_id=seq["id"])  # 202
    changed = {**TINY_MAP, "steps": [{**TINY_MAP["steps"][0], "torques_nm": [10, 25]}]}
    r = api.post("/runs", json={"bench": "sim-1", "sequence": changed})
    assert r.status_code == 409
    detail = r.json()["detail"]
    assert "changed after approval (hash differs)" in detail
    assert seq["content_hash"][:12] in detail

    r = api.post(f"/runs/{run['id']}/release", role="engineer")
    assert r.status_code == 409 and "it is queued" in r.json()["detail"]
    assert api.run_next()
    assert api.get(f"/runs/{run['id']}").json()["state"] == "completed"
    r = api.post(f"/runs/{run['id']}/release", role="operator")
    assert r.status_code == 403 and "needs role engineer" in r.json()["detail"]
    r = api.post(f"/runs/{run['id']}/release", role="engineer", json={"note": "report checked"})
    assert r.status_code == 201, r.text
    release = r.json()
    assert release["approver"] == "erik" and release["role"] == "engineer"
    assert len(release["record_sha256"]) == 64
    assert api.get(f"/runs/{run['id']}/release").json() == release
    r = api.post(f"/runs/{run['id']}/release", role="engineer")
    assert r.status_code == 409 and "a released report cannot change" in r.json()["detail"]

    rows = api.repo.list_audit(limit=500).items
    actions = {(a.action, a.outcome, a.actor_name) for a in rows}
    assert {
        ("set_policy", "allowed", "admin-1"),
        ("submit_sequence", "allowed", "operator-1"),
        ("approve_sequence", "refused", "operator-1"),
        ("approve_sequence", "allowed", "erik"),
        ("start", "refused", "operator-1"),
        ("start", "allowed", "operator-1"),
        ("release_report", "refused", "operator-1"),
        ("release_report", "allowed", "erik"),
    } <= actions
    refused = next(
        a for a in rows if a.action == "approve_sequence" and a.actor_name == "operator-1"
    )
    assert "needs role engineer" in (refused.detail or "")
    with api.repo.engine.connect() as conn:  # every row of these actions names its request
        ids = conn.exec_driver_sql(
            "SELECT request_id FROM audit WHERE action IN ('submit_sequence', "
            "'approve_sequence', 'release_report', 'set_policy')"
        ).scalars()
        assert all(ids)


def test_the_policy_is_the_admins_and_off_by_default(make_api: Callable[..., Api]) -> None:
    api = make_api()
    api.tokens["engineer"] = api.repo.create_token("engineer", "erik")[0]
    assert api.get("/benches/sim-1/policy").json() == {
        "bench_id": "sim-1",
        "approval_required": False,
    }
    api.start()  # no approval needed: as before
    for role in ("operator", "engineer", "viewer"):
        r = put(api, "/benches/sim-1/policy", role, json={"approval_required": True})
        assert r.status_code == 403 and "needs role admin" in r.json()["detail"], role
    r = put(api, "/benches/nope/policy", "admin", json={"approval_required": True})
    assert r.status_code == 404 and "nope" in r.json()["detail"]
    r = put(api, "/benches/sim-1/policy", "admin", json={"approval_required": "yes"})
    assert r.status_code == 422


def test_an_engineer_reads_and_approves_but_does_not_run(gated: Api) -> None:
    api = gated
    assert api.get("/runs", role="engineer").status_code == 200
    r = api.post("/runs", role="engineer", json={"bench": "sim-1", "sequence": TINY_MAP})
    assert r.status_code == 403 and "needs role operator" in r.json()["detail"]
    seq = api.post("/sequences", json=TINY_MAP).json()
    api.post(f"/sequences/{seq['id']}/submit")
    r = api.post(f"/sequences/{seq['id']}/reject", role="engineer", json={"reason": "no ref"})
    assert r.status_code == 200 and r.json()["state"] == "rejected"
    r = api.post("/runs", json={"bench": "sim-1", "sequence_id": seq["id"]})
    assert r.status_code == 409 and "rejected by erik: no ref" in r.json()["detail"]


def test_the_token_cli_and_api_issue_engineer_tokens(
    make_api: Callable[..., Api], db_url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    api = make_api()
    args = ["token", "--database-url", db_url, "create", "--role", "engineer", "--name", "eve"]
    assert main(args) == 0
    printed = capsys.readouterr()
    assert "token 'eve' (role engineer) created" in printed.err
    api.tokens["eve"] = printed.out.strip()  # the secret, usable at once
    assert api.get("/benches/sim-1/policy", role="eve").status_code == 200
    r = api.post("/runs/1/release", role="eve")
    assert r.status_code == 404 and "run 1" in r.json()["detail"]  # allowed to try: no such run
    assert {t.name: t.role for t in api.repo.list_tokens()}["eve"] == "engineer"
    r = api.post("/tokens", role="admin", json={"role": "engineer", "name": "erika"})
    assert r.status_code == 201 and r.json()["role"] == "engineer"


def test_compare_is_not_shadowed_by_a_run_id(make_api: Callable[..., Api]) -> None:
    api = make_api()
    a, b = api.start(), api.start()
    api.run_next()
    api.run_next()
    r = api.get(f"/runs/compare?a={a['id']}&b={b['id']}")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["comparable"] is True and len(body["points"]) == 4
    # the simulated bench states every point's u95: each difference is judged against it
    assert all(p["note"] is None and p["u95_combined"] > 0 for p in body["points"])
    assert all(
        p["significant"] == (abs(p["difference"]) > p["u95_combined"]) for p in body["points"]
    )
    r = api.get(f"/runs/compare.csv?a={a['id']}&b={b['id']}")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert len(r.text.strip().splitlines()) == 5
    assert api.get(f"/runs/compare?a={a['id']}&b=99999").status_code == 404
    assert api.get("/runs/compare?a=1").status_code == 422
