"""Two service processes sharing one database, each driving its own bench (a lab with benches
on several hosts). Each app has its own engine, repository, broker and workers, as two processes
would: a run started through one is executed by the other, and operator requests reach the
executing worker through the database (``DbRunControl.poll``), not in memory."""

from __future__ import annotations

import os
from typing import Any

from service.runs.operations import claim_next
from service.runs.states import RunState
from tests.api.conftest import TINY_MAP


def test_a_run_queued_on_one_host_runs_and_aborts_on_the_other(make_api: Any) -> None:
    host_a = make_api(benches=["sim:rig-a"])
    host_b = make_api(benches=["sim:rig-b"])

    listed = {b["id"]: b for b in host_a.get("/benches").json()}
    # rig-b is driven elsewhere: host A knows from its owner's heartbeat (the database)
    assert {k: b["state"] for k, b in listed.items()} == {"rig-a": "idle", "rig-b": "idle"}
    assert listed["rig-b"]["owner"]["pid"] == os.getpid()  # host B's worker is in this process

    # validated against rig-b's registered ratings, queued, executed by host B's worker
    over = {
        **TINY_MAP,
        "steps": [{"type": "set_point", "speed_rpm": 500, "torque_nm": 60}, {"type": "measure"}],
    }
    r = host_a.post("/runs", json={"bench": "rig-b", "sequence": over})
    assert r.status_code == 422 and "52" in r.text
    run = host_a.start(bench="rig-b")
    assert not host_a.run_next("rig-a")  # host A's own worker never takes it
    assert host_b.run_next("rig-b")
    assert host_a.get(f"/runs/{run['id']}").json()["state"] == "completed"
    assert len(host_a.get(f"/runs/{run['id']}/points").json()) == 4

    # abort through host A while host B executes: only the database carries the request
    second = host_a.start(bench="rig-b")
    claimed = claim_next(host_b.repo, "rig-b")
    assert claimed is not None and claimed.id == second["id"]
    assert host_a.post(f"/runs/{second['id']}/abort").status_code == 202
    final = host_b.workers["rig-b"].execute(claimed)
    assert final.state == RunState.ABORTED and final.points_done == 0
    assert "abort" in (final.reason or "")


def test_stream_on_one_host_follows_a_run_executed_by_the_other(make_api: Any) -> None:
    import threading

    from tests.api.test_runs import read_sse

    host_a = make_api(benches=["sim:rig-a"])
    host_b = make_api(benches=["sim:rig-b"])
    run = host_a.start(bench="rig-b")
    worker = threading.Thread(target=host_b.run_next, args=("rig-b",))
    seen: list[tuple[str, dict[str, Any]]] = []
    with host_a.client.stream(
        "GET", f"/runs/{run['id']}/stream", headers=host_a.headers("viewer")
    ) as stream:
        worker.start()  # host A's broker hears nothing of it: only the database tells
        for kind, data in read_sse(stream.iter_lines()):
            seen.append((kind, data))
            if kind == "state" and data["state"] in ("completed", "failed", "aborted"):
                break
    worker.join()
    assert seen[-1][1]["state"] == "completed"
    assert sorted(d["index"] for k, d in seen if k == "point") == [0, 1, 2, 3]
