"""``POST /benches/{id}/stop``: a bench brought to a safe stop whatever runs, through the database
and the bench's worker (the API never touches the bench), answered within 100 ms, audited, never
refused by the failed-authentication limit; ``GET /benches/{id}`` shows the stop with the sample
read after it (the bench at rest).

The worker is the in-process one of ``tests/api/conftest.py`` running its loop in a thread (as
in its process); the test waits for what it writes to the database.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any

from service.api.auth import FailureLimiter
from tests.api.conftest import Api
from tests.api.test_auth import Clock, audit_rows, bearer

#: 1500 rpm / 25 N m held for an hour of bench time: at pace 1 it runs until it is stopped
LONG_HOLD: dict[str, Any] = {
    "name": "long-hold",
    "version": 1,
    "steps": [
        {
            "type": "set_point",
            "speed_rpm": 1500,
            "speed_ramp_rpm_per_s": 5000,
            "torque_nm": 25,
            "torque_ramp_nm_per_s": 500,
        },
        {"type": "hold", "duration_s": 3600},
    ],
}


def until(what: Callable[[], Any], timeout_s: float = 20.0) -> Any:
    """``what()`` once it is truthy (the worker thread writes to the database meanwhile)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = what()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"not within {timeout_s} s: {what}")


def at_rest(sample: dict[str, float | None]) -> bool:
    """The bench at rest: no speed, no torque, nothing commanded (the channels' own noise)."""
    return (
        abs(sample["speed_rpm"] or 0.0) < 5.0
        and abs(sample["torque_nm"] or 0.0) < 1.0
        and sample["drive_torque_cmd_nm"] == 0.0
        and sample["speed_cmd_rpm"] == 0.0
    )


def stopped(api: Api, number: int) -> dict[str, Any] | None:
    bench: dict[str, Any] = api.get("/benches/sim-1").json()
    request = bench["stop_request"]
    if request is None or request["number"] < number or request["pending"]:
        return None
    return bench


def test_a_running_bench_is_stopped_its_run_aborted_and_its_queue_too(
    make_api: Callable[..., Api],
) -> None:
    api = make_api(pace=1.0)
    api.workers["sim-1"].start()
    run = api.start(LONG_HOLD)
    queued = api.start(LONG_HOLD)
    until(lambda: (api.get("/benches/sim-1").json()["last_sample"] or {}).get("speed_rpm", 0) > 500)

    began = time.perf_counter()
    r = api.post("/benches/sim-1/stop", json={"reason": "smoke from the coupling"})
    took_s = time.perf_counter() - began
    assert r.status_code == 202, r.text
    body = r.json()
    assert body["aborted_run_ids"] == [run["id"], queued["id"]] or body["aborted_run_ids"] == [
        queued["id"],
        run["id"],
    ]
    assert body["request"]["pending"] is True and body["request"]["by"] == "operator-1"
    assert f"run {run['id']}" in body["outcome"]
    # one measurement, while the in-process worker computes the bench under this interpreter's
    # lock: a loose bound here; benchmarks/bench_stop.py measures with real processes
    assert took_s < 0.3, f"answered in {took_s * 1000:.0f} ms"

    # the queued run does not start by itself after the stop: aborted at once
    assert api.get(f"/runs/{queued['id']}").json()["state"] == "aborted"
    ended = until(lambda: (j := api.get(f"/runs/{run['id']}").json())["state"] == "aborted" and j)
    assert ended["reason"] == "bench stop by operator-1: smoke from the coupling"
    events = until(
        lambda: [
            e
            for e in api.get(f"/runs/{run['id']}/events").json()
            if "the bench is at a safe stop" in e["message"]
        ]
    )
    assert at_rest(events[0]["data"]["sample"]), events[0]
    bench = until(lambda: stopped(api, 1))
    stop = bench["last_stop"]
    assert stop["reason"] == "bench stop by operator-1: smoke from the coupling"
    assert at_rest(stop["sample"]), stop["sample"]
    assert bench["state"] == "idle" and bench["current_run_id"] is None
    actions = [(a["action"], a["target"]) for a in audit_rows(api, outcome="allowed")]
    assert ("bench_stop", "bench sim-1") in actions


def test_an_idle_bench_is_brought_to_rest_and_the_stop_recorded(
    make_api: Callable[..., Api],
) -> None:
    api = make_api()
    api.workers["sim-1"].start()
    assert api.get("/benches/sim-1").json()["last_stop"] is None
    times = []
    for number in range(1, 8):
        began = time.perf_counter()
        r = api.post("/benches/sim-1/stop")
        times.append(time.perf_counter() - began)
        assert r.status_code == 202, r.text
        assert r.json()["aborted_run_ids"] == []
        assert "no run was executing or queued" in r.json()["outcome"]
        bench = until(lambda n=number: stopped(api, n))
        assert bench["last_stop"] is not None, bench
        assert bench["last_stop"]["reason"] == "bench stop by operator-1"
        assert at_rest(bench["last_stop"]["sample"])
        assert bench["last_stop"]["sample_t_s"] is not None
    # the in-process worker shares this interpreter (its bench computes under the same GIL);
    # benchmarks/bench_stop.py measures with real processes. The first request warms up.
    assert statistics.median(times[1:]) < 0.1, [f"{t * 1000:.1f} ms" for t in times]


def test_a_stop_is_for_operators_and_names_an_existing_bench(api: Api) -> None:
    assert api.post("/benches/sim-1/stop", role="viewer").status_code == 403
    assert api.post("/benches/sim-1/stop", role="admin").status_code == 403
    r = api.post("/benches/rig-9/stop")
    assert r.status_code == 404 and "known benches: sim-1" in r.json()["detail"]
    refused = [(a["action"], a["outcome"]) for a in audit_rows(api, action="bench_stop")]
    assert refused == [("bench_stop", "refused")] * 3


def test_a_stop_is_never_refused_for_its_body_nor_by_the_lockout(make_api: Any) -> None:
    api = make_api(auth_failures_per_minute=3)
    api.app.state.auth_failures = FailureLimiter(3, clock=Clock())
    for body in (b"not json", b'{"reason": 42}', b"[1, 2]", b'{"reason": NaN}', b""):
        r = api.client.post(
            "/benches/sim-1/stop",
            content=body,
            headers={**api.headers(), "Content-Type": "application/json"},
        )
        assert r.status_code == 202, (body, r.text)
        assert r.json()["request"]["reason"] is None
    for i in range(4):
        api.client.get("/runs", headers=bearer(f"dbt_guess-{i}"))
    assert api.get("/runs", role="viewer").status_code == 429  # the client is locked out
    r = api.post("/benches/sim-1/stop", json={"reason": "e-stop"})
    assert r.status_code == 202 and r.json()["request"]["number"] == 6
