"""Bad input and faults (issue 4): each is refused with a status naming the problem, and nothing
is queued."""

from __future__ import annotations

import copy
import json
from typing import Any

import pytest

from tests.api.conftest import TINY_MAP, Api


def with_step(**changes: Any) -> dict[str, Any]:
    seq = copy.deepcopy(TINY_MAP)
    seq["steps"][0].update(changes)
    return seq


def problems(response: Any) -> list[dict[str, Any]]:
    detail = response.json()["detail"]
    assert isinstance(detail, list) and detail, detail
    return detail


OVER_RATED: dict[str, Any] = {
    "name": "too-much",
    "version": 1,
    "steps": [{"type": "set_point", "speed_rpm": 500, "torque_nm": 60}, {"type": "measure"}],
}


def test_sequence_over_the_bench_ratings_is_422_naming_the_limit(api: Api) -> None:
    # (map grid points beyond the envelope are clipped and listed by the preview instead)
    r = api.post("/runs", json={"bench": "sim-1", "sequence": OVER_RATED})
    assert r.status_code == 422, r.text
    found = problems(r)
    over = [p for p in found if "torque" in json.dumps(p)]
    assert over, found
    text = json.dumps(over)
    assert "60" in text and "52" in text  # the value and the rating
    assert over[0]["loc"][:2] == ["body", "sequence"]
    assert api.queued_count() == 0


def test_unknown_field_in_the_sequence_is_422_naming_it(api: Api) -> None:
    r = api.post("/runs", json={"bench": "sim-1", "sequence": with_step(torque_nm_max=5)})
    assert r.status_code == 422, r.text
    assert any("torque_nm_max" in json.dumps(p) for p in problems(r))
    assert api.queued_count() == 0


def test_unknown_field_in_the_request_is_422_naming_it(api: Api) -> None:
    r = api.post("/runs", json={"bench": "sim-1", "sequence": TINY_MAP, "priority": 1})
    assert r.status_code == 422, r.text
    assert any(p["loc"][-1] == "priority" for p in problems(r))
    assert api.queued_count() == 0


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_number_is_422(api: Api, literal: str) -> None:
    body = json.dumps({"bench": "sim-1", "sequence": TINY_MAP}).replace(
        "[10, 20]", f"[10, {literal}]"
    )
    assert literal in body
    r = api.client.post(
        "/runs", content=body, headers={**api.headers(), "Content-Type": "application/json"}
    )
    assert r.status_code == 422, r.text
    msg = problems(r)[0]["msg"]
    assert literal.lstrip("-") in msg and "finite" in msg
    assert api.queued_count() == 0


def test_negative_window_is_422_naming_the_field(api: Api) -> None:
    r = api.post(
        "/runs", json={"bench": "sim-1", "sequence": with_step(measure={"window_s": -1.0})}
    )
    assert r.status_code == 422, r.text
    hits = [p for p in problems(r) if "window_s" in json.dumps(p)]
    assert hits, problems(r)
    assert hits[0]["loc"][:2] == ["body", "sequence"]
    assert api.queued_count() == 0


def test_oversized_body_is_413_by_content_length(make_api: Any) -> None:
    api = make_api(max_body_bytes=2000)
    seq = with_step(description_pad="x" * 5000)
    r = api.post("/runs", json={"bench": "sim-1", "sequence": seq})
    assert r.status_code == 413, r.text
    assert "2000" in r.json()["detail"]
    assert api.queued_count() == 0


def test_oversized_chunked_body_is_413(make_api: Any) -> None:
    api = make_api(max_body_bytes=2000)
    payload = json.dumps({"bench": "sim-1", "sequence": TINY_MAP, "x": "y" * 5000}).encode()

    def chunks() -> Any:  # no Content-Length: the limit is counted while the body arrives
        for i in range(0, len(payload), 500):
            yield payload[i : i + 500]

    r = api.client.post(
        "/runs", content=chunks(), headers={**api.headers(), "Content-Type": "application/json"}
    )
    assert r.status_code == 413, r.text
    assert api.queued_count() == 0


def test_unknown_bench_is_422(api: Api) -> None:
    r = api.post("/runs", json={"bench": "nope-9", "sequence": TINY_MAP})
    assert r.status_code == 422
    assert problems(r)[0]["loc"] == ["body", "bench"]
    assert "sim-1" in problems(r)[0]["msg"]
    assert api.queued_count() == 0


def test_two_sequence_sources_is_422(api: Api) -> None:
    r = api.post(
        "/runs", json={"bench": "sim-1", "sequence": TINY_MAP, "library": "efficiency_map"}
    )
    assert r.status_code == 422
    assert "exactly one" in problems(r)[0]["msg"]


def test_unknown_library_name_is_422(api: Api) -> None:
    r = api.post("/runs", json={"bench": "sim-1", "library": "no_such_map"})
    assert r.status_code == 422
    assert "efficiency_map" in problems(r)[0]["msg"]  # lists what is shipped


def test_unknown_run_is_404(api: Api) -> None:
    for method, url in [
        ("get", "/runs/999"),
        ("get", "/runs/999/points"),
        ("get", "/runs/999/efficiency-map.csv"),
        ("post", "/runs/999/pause"),
        ("post", "/runs/999/abort"),
        ("get", "/runs/999/traces/x.csv"),
    ]:
        r = getattr(api, method)(url)
        assert r.status_code == 404, (url, r.text)
        assert "999" in r.json()["detail"]


def test_validate_reports_every_problem(api: Api) -> None:
    ok = api.post("/sequences/validate", role="viewer", json={"sequence": TINY_MAP})
    assert ok.status_code == 200 and ok.json()["points"] == 4
    bad = api.post("/sequences/validate", role="viewer", json={"sequence": OVER_RATED})
    assert bad.status_code == 422
    assert len(problems(bad)) >= 1


def test_abort_with_an_oversized_body_is_not_refused(make_api: Any) -> None:
    api = make_api(max_body_bytes=2000)
    run = api.start()
    big = json.dumps({"reason": "x" * 5000}).encode()
    r = api.client.post(
        f"/runs/{run['id']}/abort",
        content=big,
        headers={**api.headers(), "Content-Type": "application/json"},
    )
    assert r.status_code == 202 and r.json()["state"] == "aborted"

    def chunks() -> Any:
        for i in range(0, len(big), 500):
            yield big[i : i + 500]

    second = api.start()
    r = api.client.post(
        f"/runs/{second['id']}/abort",
        content=chunks(),
        headers={**api.headers(), "Content-Type": "application/json"},
    )
    assert r.status_code == 202 and r.json()["state"] == "aborted"
    # every other route still refuses it
    r = api.client.post(
        f"/runs/{second['id']}/pause",
        content=big,
        headers={**api.headers(), "Content-Type": "application/json"},
    )
    assert r.status_code == 413
