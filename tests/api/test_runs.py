"""Runs over HTTP: roles, the queue, operator actions, results, the live stream, resume."""

from __future__ import annotations

import io
import json
import threading
from collections.abc import Iterator
from typing import Any

import pandas as pd

from service.runs.operations import claim_next, mark_interrupted
from service.runs.states import RunState
from tests.api.conftest import TINY_MAP, Api


def read_sse(lines: Iterator[str]) -> Iterator[tuple[str, dict[str, Any]]]:
    """(event type, data) from a text/event-stream."""
    kind: str | None = None
    for line in lines:
        if line.startswith("event: "):
            kind = line[len("event: ") :]
        elif line.startswith("data: ") and kind is not None:
            yield kind, json.loads(line[len("data: ") :])
            kind = None


# --- roles ------------------------------------------------------------------------------


def test_health_needs_no_token(api: Api) -> None:
    r = api.client.get("/health")
    assert r.status_code == 200
    assert r.json()["database"] == "ok" and r.json()["benches"] == {"sim-1": "idle"}


def test_missing_or_bad_token_is_401(api: Api) -> None:
    r = api.client.get("/runs")
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    r = api.client.get("/runs", headers={"Authorization": "Bearer dbt_not-a-token"})
    assert r.status_code == 401
    r = api.client.post("/runs/1/abort")
    assert r.status_code == 401


def test_viewer_reads_but_may_not_act_and_the_refusal_is_audited(api: Api) -> None:
    assert api.get("/runs", role="viewer").status_code == 200
    assert api.get("/benches/sim-1", role="viewer").status_code == 200
    r = api.post("/runs", role="viewer", json={"bench": "sim-1", "sequence": TINY_MAP})
    assert r.status_code == 403 and "operator" in r.json()["detail"]
    run = api.start()
    for action in ("pause", "resume", "abort", "stop"):
        r = api.post(f"/runs/{run['id']}/{action}", role="viewer")
        assert r.status_code == 403, action
    assert api.repo.get_run(run["id"]).state == RunState.QUEUED
    refused = [a for a in api.repo.list_audit().items if a.outcome == "refused"]
    assert len(refused) == 5 and {a.actor_role for a in refused} == {"viewer"}
    assert sum(a.run_id == run["id"] for a in refused) == 4
    assert api.queued_count() == 1


# --- the queue and the results ----------------------------------------------------------


def test_run_executes_and_results_come_back_as_json_csv_png(api: Api) -> None:
    run = api.start()
    assert run["state"] == "queued" and run["progress"]["points_total"] == 4
    assert api.run_next()
    done = api.get(f"/runs/{run['id']}").json()
    assert done["state"] == "completed", done
    assert done["progress"]["points_done"] == 4 and done["progress"]["bench_time_s"] > 0

    points = api.get(f"/runs/{run['id']}/points").json()
    assert sorted(p["index"] for p in points) == [0, 1, 2, 3]
    assert all(0.3 < p["efficiency"] < 1.0 for p in points)

    csv = api.get(f"/runs/{run['id']}/efficiency-map.csv")
    assert csv.status_code == 200 and csv.headers["content-type"].startswith("text/csv")
    frame = pd.read_csv(io.StringIO(csv.text))
    assert len(frame) == 4
    assert {"speed_rpm", "torque_nm", "efficiency_pct"} <= set(frame.columns)
    assert frame["speed_rpm"].dtype.kind == "f"
    assert abs(frame["speed_rpm"].max() - 1000) < 5

    png = api.get(f"/runs/{run['id']}/efficiency-map.png")
    assert png.status_code == 200 and png.content.startswith(b"\x89PNG\r\n\x1a\n")

    events = api.get(f"/runs/{run['id']}/events", params={"kind": "state"}).json()
    assert [e["data"]["to"] for e in events] == ["queued", "running", "completed"]


def test_list_runs_filters_and_paginates(api: Api) -> None:
    ids = [api.start()["id"] for _ in range(3)]
    assert api.run_next()  # the oldest completes
    page = api.get("/runs", params={"limit": 2}).json()
    assert page["total"] == 3 and [r["id"] for r in page["items"]] == ids[::-1][:2]
    page2 = api.get("/runs", params={"limit": 2, "offset": 2}).json()
    assert [r["id"] for r in page2["items"]] == [ids[0]]
    queued = api.get("/runs", params={"state": "queued", "bench": "sim-1"}).json()
    assert queued["total"] == 2
    assert api.get("/runs", params={"bench": "other"}).json()["total"] == 0
    assert api.get("/runs", params={"state": "sleeping"}).status_code == 422


def test_run_reads_answer_404_and_the_thread_pool_is_the_chosen_one(api: Api) -> None:
    from anyio import to_thread

    from service.api.app import API_THREADS

    assert api.get("/runs/999").status_code == 404
    assert api.get("/runs/999/points").status_code == 404
    run = api.start()
    assert api.get(f"/runs/{run['id']}").json() == {**run, "outcome": None}
    assert api.get(f"/runs/{run['id']}/points").json() == []
    assert api.run_next()
    assert api.get(f"/runs/{run['id']}").json()["state"] == "completed"
    assert len(api.get(f"/runs/{run['id']}/points").json()) == 4
    limiter = api.client.portal.call(to_thread.current_default_thread_limiter)  # type: ignore[union-attr]
    assert limiter.total_tokens == API_THREADS


def test_clients_that_miss_the_token_cache_together_share_one_lookup(
    api: Api, monkeypatch: Any
) -> None:
    import asyncio

    import httpx

    from service.api import auth

    secret, _ = api.repo.create_token("viewer", "poller")  # never used: not in the cache
    calls: list[str] = []
    release = threading.Event()
    real = auth._look_up

    def slow_look_up(repo: Any, token: str) -> Any:
        calls.append(token)
        release.wait(10)  # held until the other clients have arrived
        return real(repo, token)

    monkeypatch.setattr(auth, "_look_up", slow_look_up)

    async def poll_together() -> list[int]:
        transport = httpx.ASGITransport(app=api.app)
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as client:
            headers = {"Authorization": f"Bearer {secret}"}
            polls = [asyncio.create_task(client.get("/runs", headers=headers)) for _ in range(10)]
            while not calls:
                await asyncio.sleep(0)
            for _ in range(200):  # the other nine reach the lookup under way
                await asyncio.sleep(0)
            release.set()
            return [r.status_code for r in await asyncio.gather(*polls)]

    assert asyncio.run(poll_together()) == [200] * 10
    assert calls == [secret]


def test_second_run_on_a_busy_bench_409_if_now_else_queued(api: Api) -> None:
    first = api.start()
    r = api.post("/runs", json={"bench": "sim-1", "sequence": TINY_MAP, "start": "now"})
    assert r.status_code == 409 and str(first["id"]) in r.json()["detail"]
    assert api.queued_count() == 1
    second = api.start(start="queue")
    assert second["state"] == "queued"
    assert api.run_next() and api.run_next()
    assert api.repo.get_run(second["id"]).state == RunState.COMPLETED
    third = api.start(start="now")  # the bench is free again
    assert third["state"] == "queued"


def test_pause_of_a_finished_run_is_409(api: Api) -> None:
    run = api.start()
    assert api.run_next()
    for action in ("pause", "resume", "stop"):
        r = api.post(f"/runs/{run['id']}/{action}")
        assert r.status_code == 409, action
        assert "completed" in r.json()["detail"]
    refused = [
        a.action for a in api.repo.list_audit(run_id=run["id"]).items if a.outcome == "refused"
    ]
    assert refused == ["pause", "resume", "stop"]


def test_abort_is_never_blocked(api: Api) -> None:
    queued = api.start()
    r = api.post(f"/runs/{queued['id']}/abort", json={"reason": "wrong coupling"})
    assert r.status_code == 202 and r.json()["state"] == "aborted"

    # a run that is executing: the worker hears the abort within one block
    running = api.start()
    claimed = claim_next(api.repo, "sim-1")
    assert claimed is not None and claimed.id == running["id"]
    r = api.post(f"/runs/{running['id']}/abort")
    assert r.status_code == 202 and r.json()["requested_action"] == "abort"
    final = api.workers["sim-1"].execute(claimed)
    assert final.state == RunState.ABORTED and final.points_done == 0
    assert api.get(f"/runs/{running['id']}/points").json() == []

    # already ended: accepted, nothing changes
    r = api.post(f"/runs/{running['id']}/abort")
    assert r.status_code == 200 and r.json()["state"] == "aborted"
    aborts = [a for a in api.repo.list_audit().items if a.action == "abort"]
    assert [a.outcome for a in aborts] == ["allowed"] * 3  # an abort is never refused
    assert "nothing to abort: the run is aborted" in (aborts[-1].detail or "")


def test_stream_delivers_state_progress_points_while_the_run_executes(api: Api) -> None:
    run = api.start()
    worker = threading.Thread(target=api.run_next)
    seen: list[tuple[str, dict[str, Any]]] = []
    with api.client.stream(
        "GET", f"/runs/{run['id']}/stream", headers=api.headers("viewer")
    ) as stream:
        assert stream.headers["content-type"].startswith("text/event-stream")
        worker.start()
        for kind, data in read_sse(stream.iter_lines()):
            seen.append((kind, data))
            if kind == "state" and data["state"] in ("completed", "failed", "aborted"):
                break
    worker.join()
    kinds = {k for k, _ in seen}
    assert {"state", "progress", "point", "event"} <= kinds
    points = [d["index"] for k, d in seen if k == "point"]
    assert sorted(points) == [0, 1, 2, 3]  # each point once, replayed or live
    assert seen[-1][1]["state"] == "completed"
    progress = [d for k, d in seen if k == "progress"]
    assert progress[-1]["points_done"] == 4


def test_pause_and_resume_while_running(api: Api) -> None:
    run = api.start()
    assert api.post(f"/runs/{run['id']}/pause").status_code == 409  # queued: the table refuses
    claimed = claim_next(api.repo, "sim-1")  # running: the worker is about to execute it
    assert claimed is not None
    r = api.post(f"/runs/{run['id']}/pause")  # takes effect at the next operating point
    assert r.status_code == 202 and r.json()["requested_action"] == "pause"
    worker = threading.Thread(target=api.workers["sim-1"].execute, args=(claimed,))
    states: list[str] = []
    with api.client.stream(
        "GET", f"/runs/{run['id']}/stream", headers=api.headers("viewer")
    ) as stream:
        worker.start()
        for kind, data in read_sse(stream.iter_lines()):
            if kind != "state":
                continue
            states.append(data["state"])
            if data["state"] == "paused":
                assert api.get("/benches/sim-1").json()["state"] == "paused"
                assert api.repo.get_run(run["id"]).points_done == 0  # before the first point
                assert api.post(f"/runs/{run['id']}/resume").status_code == 202
            elif data["state"] in ("completed", "failed", "aborted"):
                break
    worker.join()
    assert states[-1] == "completed"
    assert "paused" in states
    assert api.repo.get_run(run["id"]).points_done == 4
    kinds = [
        (e.data.get("from"), e.data.get("to"))
        for e in api.repo.list_events(run["id"])
        if e.kind == "state"
    ]
    assert ("running", "paused") in kinds and ("paused", "running") in kinds


def test_resume_of_an_interrupted_run_measures_only_missing_points(api: Api) -> None:
    run = api.start()
    claimed = claim_next(api.repo, "sim-1")
    assert claimed is not None
    # the process "dies" after the run was claimed; a new one finds it at start-up
    changed = mark_interrupted(api.repo, "found at start-up", bench_id="sim-1")
    assert [c.id for c in changed] == [run["id"]]
    got = api.get(f"/runs/{run['id']}").json()
    assert got["state"] == "interrupted" and "start-up" in got["reason"]
    r = api.post(f"/runs/{run['id']}/resume")
    assert r.status_code == 202 and r.json()["state"] == "queued"
    assert api.run_next()
    points = api.get(f"/runs/{run['id']}/points").json()
    assert sorted(p["index"] for p in points) == [0, 1, 2, 3]
    assert api.get(f"/runs/{run['id']}").json()["state"] == "completed"


def test_shipped_library_sequence_starts_by_name(api: Api) -> None:
    library = api.get("/library").json()
    names = {e["name"] for e in library}
    assert "efficiency_map" in names
    check = api.post(
        "/sequences/validate", role="viewer", json={"bench": "sim-1", "library": "efficiency_map"}
    )
    assert check.status_code == 200 and check.json()["points"] >= 100
    preview = api.post("/sequences/preview", role="viewer", json={"library": "efficiency_map"})
    assert preview.status_code == 200
    run = api.start(library="efficiency_map")
    assert run["sequence_name"] == "efficiency_map"
    assert run["progress"]["points_total"] == check.json()["points"]


def test_sequences_are_stored_content_hashed(api: Api) -> None:
    a = api.post("/sequences", json=TINY_MAP)
    assert a.status_code == 201
    again = api.post("/sequences", json=TINY_MAP)
    assert again.json()["id"] == a.json()["id"]
    changed = {**TINY_MAP, "description": "other"}
    b = api.post("/sequences", json=changed).json()
    assert b["name"] == "tiny-map" and b["version"] == 2
    assert api.get(f"/sequences/{b['id']}").json()["body"]["description"] == "other"
    assert api.get("/sequences").json()["total"] == 2
    assert api.get("/sequences/999").status_code == 404
    run = api.start(sequence_id=a.json()["id"])
    assert run["sequence_id"] == a.json()["id"]
    assert api.post("/sequences", json={"name": "x", "steps": []}).status_code == 422


def test_bench_shows_ratings_parameters_and_last_sample(api: Api) -> None:
    bench = api.get("/benches/sim-1").json()
    assert bench["ratings"]["max_torque_nm"] == 52.0 and bench["state"] == "idle"
    assert bench["kind"] == "sim"
    api.start()
    api.run_next()
    bench = api.get("/benches/sim-1").json()
    assert bench["last_sample"]["speed_rpm"] is not None
    assert api.get("/benches/nope").status_code == 404
    assert [b["id"] for b in api.get("/benches").json()] == ["sim-1"]


def test_revoked_token_is_refused(make_api: Any) -> None:
    api = make_api(token_cache_s=0)
    assert api.get("/runs", role="viewer").status_code == 200
    api.repo.revoke_token(api.repo.list_tokens()[0].name)  # the viewer's
    r = api.get("/runs", role="viewer")
    assert r.status_code == 401 and "revoked" in r.json()["detail"]


def test_token_cache_forgets_after_its_time() -> None:
    from service.api.auth import Principal, Role, TokenCache

    now = [100.0]
    cache = TokenCache(ttl_s=5.0, clock=lambda: now[0])
    alice = Principal(1, "alice", Role.operator)
    cache.put("dbt_secret", alice)
    assert cache.get("dbt_secret") == alice and cache.get("dbt_other") is None
    now[0] += 5.0
    assert cache.get("dbt_secret") is None


def test_service_shutdown_mid_run_leaves_it_interrupted_and_resumable(make_api: Any) -> None:
    api = make_api(pace=10.0)  # a point every ~0.6 s of wall time
    api.workers["sim-1"].start()
    run = api.start()
    with api.client.stream(
        "GET", f"/runs/{run['id']}/stream", headers=api.headers("viewer")
    ) as stream:
        for kind, _data in read_sse(stream.iter_lines()):
            if kind == "point":
                break
    api.workers["sim-1"].stop()  # what the worker process does on SIGTERM
    row = api.repo.get_run(run["id"])
    assert row.state == RunState.INTERRUPTED and "resume" in (row.reason or "")
    done_before = len(api.repo.committed_point_indices(run["id"]))
    assert 1 <= done_before < 4
    assert api.post(f"/runs/{run['id']}/resume").status_code == 202
    assert api.run_next()
    points = api.get(f"/runs/{run['id']}/points").json()
    assert sorted(p["index"] for p in points) == [0, 1, 2, 3]
    assert api.get(f"/runs/{run['id']}").json()["state"] == "completed"


def test_abort_is_not_refused_for_its_body(api: Api) -> None:
    for body in (b"not json", b'{"reason": 42}', b"[1, 2]", b'{"reason": NaN}', b""):
        run = api.start()
        r = api.client.post(
            f"/runs/{run['id']}/abort",
            content=body,
            headers={**api.headers(), "Content-Type": "application/json"},
        )
        assert r.status_code == 202, (body, r.text)
        assert r.json()["state"] == "aborted"
    run = api.start()
    r = api.post(f"/runs/{run['id']}/abort", json={"reason": "  smoke from the coupling "})
    assert r.json()["state"] == "aborted"
    audit = api.repo.list_audit(run_id=run["id"]).items
    assert [(a.action, a.detail) for a in audit] == [
        ("start", "bench sim-1"),
        ("abort", "smoke from the coupling"),
    ]


def test_admin_manages_tokens_and_nobody_else_may(api: Api) -> None:
    for role in ("viewer", "operator"):
        assert api.get("/tokens", role=role).status_code == 403
        r = api.post("/tokens", role=role, json={"role": "admin"})
        assert r.status_code == 403
    made = api.post("/tokens", role="admin", json={"role": "operator", "name": "carol"})
    assert made.status_code == 201
    secret = made.json()["token"]
    listed = api.get("/tokens", role="admin").json()
    assert {"name": "carol", "role": "operator"}.items() <= next(
        t for t in listed if t["name"] == "carol"
    ).items()
    assert all("token" not in t for t in listed)  # the secret is never shown again
    carol = {"Authorization": f"Bearer {secret}"}
    assert (
        api.client.post(
            "/runs", headers=carol, json={"bench": "sim-1", "sequence": TINY_MAP}
        ).status_code
        == 202
    )
    again = api.post("/tokens", role="admin", json={"role": "viewer", "name": "carol"})
    assert again.status_code == 409
    assert api.post("/tokens/carol/revoke", role="admin").json()["revoked_at"] is not None
    assert api.post("/tokens/nobody/revoke", role="admin").status_code == 404


# --- compiled once, and the worker's failure paths ----------------------------------------


def test_a_sequence_is_compiled_once_per_run(api: Api, monkeypatch: Any) -> None:
    """At POST (one walk of the document); the worker executes the plan stored with the run
    (it never compiles again)."""
    import sequences.compiler as compiler

    walks: list[str] = []
    real = compiler.walk

    def counting(seq: Any, ratings: Any) -> Any:
        walks.append(seq.name)
        return real(seq, ratings)

    monkeypatch.setattr(compiler, "walk", counting)
    run = api.start()
    assert api.run_next()
    assert api.get(f"/runs/{run['id']}").json()["state"] == "completed"
    assert walks == ["tiny-map"]


def test_a_plan_for_other_ratings_fails_the_run_before_anything_moves(api: Api) -> None:
    from sqlalchemy import update

    from service.store.tables import RunTable

    run = api.start()
    plan = dict(api.repo.get_run_documents(run["id"]).plan or {})
    plan["ratings"] = {**plan["ratings"], "max_torque_nm": 60.0}
    with api.repo.transaction() as s:
        s.execute(update(RunTable).where(RunTable.id == run["id"]).values(plan=plan))
    assert api.run_next()
    row = api.repo.get_run(run["id"])
    assert row.state == RunState.FAILED and row.ended_at is not None
    assert "other ratings" in (row.reason or "") and "max_torque_nm" in (row.reason or "")
    assert api.repo.list_points(run["id"]) == []
    assert api.get("/benches/sim-1").json()["state"] == "idle"  # the bench is free again


def test_a_run_without_a_plan_fails_with_the_reason(api: Api) -> None:
    from sqlalchemy import update

    from service.store.tables import RunTable

    run = api.start()
    with api.repo.transaction() as s:
        s.execute(update(RunTable).where(RunTable.id == run["id"]).values(plan=None))
    assert api.run_next()
    row = api.repo.get_run(run["id"])
    assert row.state == RunState.FAILED and "no compiled plan" in (row.reason or "")


def test_a_pause_after_a_stop_is_still_a_stop(make_api: Any) -> None:
    """The worker in this process is told the request in force (abort beats stop beats pause),
    not the latest one: a pause sent after a stop must not pause the bench."""
    api = make_api(pace=8.0)
    run = api.start()
    claimed = claim_next(api.repo, "sim-1")
    assert claimed is not None
    worker = threading.Thread(target=api.workers["sim-1"].execute, args=(claimed,))
    worker.start()
    with api.client.stream(
        "GET", f"/runs/{run['id']}/stream", headers=api.headers("viewer")
    ) as stream:
        for kind, _data in read_sse(stream.iter_lines()):
            if kind == "point":  # during point 1
                assert api.post(f"/runs/{run['id']}/stop").status_code == 202
                r = api.post(f"/runs/{run['id']}/pause")
                assert r.status_code == 202 and r.json()["requested_action"] == "stop"
                break
    worker.join()
    row = api.repo.get_run(run["id"])
    assert row.state == RunState.COMPLETED and "stopped" in (row.reason or "")
    states = [e.data.get("to") for e in api.repo.list_events(run["id"]) if e.kind == "state"]
    assert "paused" not in states
