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


def test_unknown_bench_is_404_naming_the_known_ones(api: Api) -> None:
    """Like a stored sequence id that does not exist: the request is well formed, the bench it
    names is not there."""
    for url in ("/runs", "/sequences/validate"):
        r = api.post(url, json={"bench": "nope-9", "sequence": TINY_MAP})
        assert r.status_code == 404, r.text
        assert "'nope-9' does not exist" in r.json()["detail"] and "sim-1" in r.json()["detail"]
    assert api.queued_count() == 0


def test_a_source_given_as_null_is_422(api: Api) -> None:
    """A source not given is left out; null is not a value (the schema says so too)."""
    r = api.post("/runs", json={"bench": "sim-1", "sequence": None, "library": "efficiency_map"})
    assert r.status_code == 422 and problems(r)[0]["loc"] == ["body", "sequence"]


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


# --- text that is not text, bodies that are not JSON, holds that never end (issue 9) ----------

NUL_LABEL = (
    '{"bench": "sim-1", "sequence": {"name": "t", "version": 1, "steps": ['
    '{"type": "set_point", "speed_rpm": 500, "torque_nm": 10, "label": "%s"}, '
    '{"type": "measure"}]}}'
)


def post_raw(api: Api, url: str, body: str | bytes, role: str = "operator") -> Any:
    headers = {**api.headers(role), "Content-Type": "application/json"}
    return api.client.post(url, content=body, headers=headers)


@pytest.mark.parametrize(
    ("escaped", "what"),
    [
        ("point\\u0000one", "NUL"),
        ("point\\ud800one", "lone surrogate"),
        ("\\udfff", "lone surrogate"),
    ],
)
def test_text_that_is_not_text_in_a_step_label_is_422_naming_the_field(
    api: Api, escaped: str, what: str
) -> None:
    """A NUL was accepted and failed the run on PostgreSQL after the bench had moved; a lone
    surrogate was a 500. Now: 422 at POST, naming the field, and nothing is queued."""
    for url in ("/runs", "/sequences/validate", "/sequences/preview"):
        r = post_raw(api, url, NUL_LABEL % escaped)
        assert r.status_code == 422, (url, r.text)
        (problem,) = problems(r)
        assert problem["loc"] == ["body", "sequence", "steps", 0, "label"]
        assert problem["msg"].startswith("label: ") and what in problem["msg"]
    document = (
        '{"name": "t", "version": 1, "steps": [{"type": "hold", "duration_s": 1, "label": "%s"}]}'
    )
    stored = post_raw(api, "/sequences", document % escaped)
    assert stored.status_code == 422
    assert problems(stored)[0]["loc"] == ["body", "steps", 0, "label"]
    assert api.queued_count() == 0
    assert api.repo.list_sequences().total == 0


def test_text_that_is_not_text_anywhere_in_a_body_is_422(api: Api) -> None:
    bad_key = '{"bench": "sim-1", "sequence": {"na\\u0000me": "t"}}'
    r = post_raw(api, "/runs", bad_key)
    assert r.status_code == 422 and problems(r)[0]["loc"] == ["body", "sequence", "(key)"]
    r = post_raw(api, "/runs", '{"bench": "sim\\ud83d", "library": "efficiency_map"}')
    assert r.status_code == 422 and problems(r)[0]["loc"] == ["body", "bench"]
    r = post_raw(api, "/runs/1/pause", '{"reason": "x\\u0000"}')
    assert r.status_code == 422 and problems(r)[0]["loc"] == ["body", "reason"]
    r = post_raw(api, "/tokens", '{"role": "viewer", "name": "a\\u0000"}', role="admin")
    assert r.status_code == 422 and problems(r)[0]["loc"] == ["body", "name"]
    # a complete surrogate pair is a character like any other
    ok = post_raw(api, "/runs", NUL_LABEL % "point \\ud83d\\ude00")
    assert ok.status_code == 202, ok.text
    assert api.queued_count() == 1


def test_a_nul_in_a_query_parameter_is_422_not_500(api: Api) -> None:
    r = api.get("/sequences", params={"name": "map\x00"})
    assert r.status_code == 422, r.text  # PostgreSQL refused the query: 500
    assert problems(r)[0]["loc"] == ["query", "name"] and "NUL" in problems(r)[0]["msg"]


def test_a_body_that_is_not_utf8_or_too_deep_is_422(api: Api) -> None:
    r = post_raw(api, "/runs", b'{"bench": "sim-1", "library": "\xed\xa0\x80"}')
    assert r.status_code == 422, r.text  # was 500
    assert "not UTF-8" in problems(r)[0]["msg"]
    r = post_raw(api, "/runs", "[" * 1200)
    assert r.status_code == 422, r.text  # was 400, a status no route declares
    assert "nested too deeply" in problems(r)[0]["msg"]
    deep: Any = "x"
    for _ in range(40):
        deep = {"a": deep}
    r = api.post("/runs", json={"bench": "sim-1", "sequence": deep})
    assert r.status_code == 422 and "nested deeper than 32" in problems(r)[0]["msg"]
    assert api.queued_count() == 0


def test_an_abort_whose_body_cannot_be_parsed_still_aborts(api: Api) -> None:
    """1,200 nested '[' made the abort a 500 that aborted nothing (the reason was parsed first).
    The abort is recorded whatever the body (read for at most 1 s, never parsed by anything that
    can fail): the queued run and the executing one end aborted."""
    from service.runs.operations import claim_next
    from service.runs.states import RunState

    queued = api.start()
    r = post_raw(api, f"/runs/{queued['id']}/abort", "[" * 1200)
    assert r.status_code == 202, r.text
    assert r.json()["state"] == "aborted" and r.json()["reason"] == "aborted by operator-1"

    running = api.start()
    claimed = claim_next(api.repo, "sim-1")
    assert claimed is not None and claimed.id == running["id"]
    for body in ("[" * 1200, b"\xff\xfe", '{"reason": "smoke\\u0000 and \\ud800"}'):
        r = post_raw(api, f"/runs/{running['id']}/abort", body)
        assert r.status_code == 202, (body, r.text)
        assert r.json()["requested_action"] == "abort"
    final = api.workers["sim-1"].execute(claimed)
    assert final.state == RunState.ABORTED and final.points_done == 0


@pytest.mark.parametrize(
    ("step", "field"),
    [
        ({"type": "hold", "duration_s": 1e9}, "duration_s"),
        ({"type": "thermal_hold", "max_s": 1e7, "interval_s": 900}, "max_s"),
        ({"type": "wait_steady", "max_s": 1e6}, "max_s"),
    ],
)
def test_a_hold_longer_than_a_day_is_422_naming_field_value_and_limit(
    api: Api, step: dict[str, Any], field: str
) -> None:
    seq = {
        "name": "long",
        "version": 1,
        "steps": [{"type": "set_point", "speed_rpm": 500, "torque_nm": 5}, step],
    }
    r = api.post("/runs", json={"bench": "sim-1", "sequence": seq})
    assert r.status_code == 422, r.text
    (problem,) = problems(r)
    assert problem["loc"] == ["body", "sequence", "steps", 1, field]
    assert problem["limit"] == 86400 and problem["value"] == step[field]
    assert "86400" in problem["msg"] and field in problem["msg"]
    assert api.queued_count() == 0
