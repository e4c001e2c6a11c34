"""The API fixes of issue 12 (item 2) that a client notices: clipped points refused unless
accepted, YAML wherever a sequence is accepted, enums for library names and bench ids, clear
409 texts, an abort that says what it did."""

from __future__ import annotations

from typing import Any

from tests.api.conftest import Api

#: 200 N m is beyond the simulated bench's 52 N m at both speeds (and 11 kW at 1000 rpm)
CLIPPING_MAP: dict[str, Any] = {
    "name": "clipping-map",
    "version": 1,
    "steps": [{"type": "efficiency_map", "speeds_rpm": [500, 1000], "torques_nm": [10, 200]}],
}


def test_clipped_points_are_refused_with_their_reasons_unless_accepted(api: Api) -> None:
    r = api.post("/runs", json={"bench": "sim-1", "sequence": CLIPPING_MAP})
    assert r.status_code == 422, r.text
    items = r.json()["detail"]
    assert [(i["type"], i["value"]) for i in items] == [
        ("point_clipped", {"speed_rpm": 500.0, "torque_nm": 200.0}),
        ("point_clipped", {"speed_rpm": 1000.0, "torque_nm": 200.0}),
    ]
    assert all(i["loc"] == ["body", "sequence", "steps", 0] for i in items)
    assert all(i["limit_name"].endswith("max_torque_nm") and i["limit"] == 52.0 for i in items)
    assert "max_power_w" in items[1]["msg"]  # 200 N m at 1000 rpm is 20.9 kW > 11 kW too
    assert "accept_clipped: true to run the 2 other points" in items[0]["msg"]
    assert api.queued_count() == 0
    refused = api.repo.list_audit().items[0]
    assert (refused.action, refused.outcome) == ("start", "refused")

    r = api.post("/runs", json={"bench": "sim-1", "sequence": CLIPPING_MAP, "accept_clipped": True})
    assert r.status_code == 202, r.text
    assert r.json()["progress"]["points_total"] == 2


def test_a_map_that_fits_needs_no_acceptance(api: Api) -> None:
    r = api.post("/runs", json={"bench": "sim-1", "library": "efficiency_map"})
    assert r.status_code == 202, r.text
    assert r.json()["progress"]["points_total"] == 105


# --- YAML bodies ---------------------------------------------------------------------------

YAML = {"Content-Type": "application/yaml"}

TINY_MAP_YAML = """\
# the same document as tests.api.conftest.TINY_MAP, as a sequence file holds it
name: tiny-map
version: 1
steps:
  - type: efficiency_map
    speeds_rpm: [500, 1000]
    torques_nm: [10, 20]
"""


def yaml_body(api: Api, url: str, text: str, role: str = "operator") -> Any:
    return api.client.post(url, content=text.encode(), headers={**api.headers(role), **YAML})


def test_yaml_is_accepted_wherever_a_sequence_is(api: Api) -> None:
    from tests.api.conftest import TINY_MAP

    stored = yaml_body(api, "/sequences", TINY_MAP_YAML)
    assert stored.status_code == 201, stored.text
    assert stored.json()["body"] == TINY_MAP
    as_json = api.post("/sequences", json=TINY_MAP)
    assert as_json.json()["id"] == stored.json()["id"]  # the same document: the same row

    nested = "bench: sim-1\nsequence:\n" + "".join(
        f"  {line}\n" for line in TINY_MAP_YAML.splitlines()
    )
    valid = yaml_body(api, "/sequences/validate", nested, role="viewer")
    assert valid.status_code == 200, valid.text
    assert valid.json()["points"] == 4
    preview = yaml_body(api, "/sequences/preview", nested, role="viewer")
    assert preview.status_code == 200 and preview.json()["name"] == "tiny-map"
    run = yaml_body(api, "/runs", nested + "start: queue\n")
    assert run.status_code == 202, run.text
    assert run.json()["progress"]["points_total"] == 4
    library = yaml_body(api, "/runs", "bench: sim-1\nlibrary: step_speed\n")
    assert library.status_code == 202, library.text


def test_yaml_bodies_get_the_checks_json_bodies_get(api: Api) -> None:
    cases = {
        # a NUL (YAML escape) and a lone surrogate: text that is not text
        'bench: sim-1\nsequence: {name: "a\\0b", version: 1, steps: []}\n': "NUL",
        'bench: sim-1\nsequence: {name: "a\\ud800", version: 1, steps: []}\n': "surrogate",
        # deeper than 32 levels, like a JSON body
        "bench: sim-1\nsequence: " + "[" * 40 + "]" * 40 + "\n": "deeper than 32",
        # aliases expand: refused wherever they are
        "a: &x [1, 2]\nb: *x\n": "anchors",
        "bench: sim-1\nbench: sim-2\nlibrary: step_speed\n": "twice",
        "bench: sim-1\nsequence: {name: x, version: .nan, steps: []}\n": "finite",
        "bench: sim-1\nsequence: {name: 2026-01-05, version: 1, steps: []}\n": "a date",
        "{1: a}\n": "key must be text",
        "bench: [unclosed\n": "YAML: line",
    }
    for text, expected in cases.items():
        r = yaml_body(api, "/runs", text)
        assert r.status_code == 422, (text, r.text)
        assert expected in r.text, (text, r.text)
    big = "bench: sim-1\nlibrary: step_speed\n# " + "x" * 1_000_001 + "\n"
    assert yaml_body(api, "/runs", big).status_code == 413
    assert api.queued_count() == 0


def test_the_openapi_document_declares_yaml_on_the_sequence_routes(api: Api) -> None:
    paths = api.client.get("/openapi.json").json()["paths"]
    for path in ("/runs", "/sequences", "/sequences/validate", "/sequences/preview"):
        content = paths[path]["post"]["requestBody"]["content"]
        assert content["application/yaml"] == content["application/json"], path
    assert "application/yaml" not in paths["/tokens"]["post"]["requestBody"]["content"]


# --- what a refusal and an action say ------------------------------------------------------


def test_busy_409_names_the_run_that_holds_the_bench_and_its_state(api: Api) -> None:
    from service.runs import operations as ops

    holder = api.start()
    ops.claim_next(api.repo, "sim-1")
    ops.paused(api.repo, holder["id"], reason="paused by test", t_s=1.0)
    queued = api.start()
    r = api.post("/runs", json={"bench": "sim-1", "library": "step_speed", "start": "now"})
    assert r.status_code == 409
    assert r.json()["detail"] == (
        f"bench 'sim-1' is busy: run {holder['id']} holds it (paused: resume or abort it "
        f"first); run {queued['id']} queued behind it; send start='queue' to queue behind them"
    )


def test_busy_409_with_only_queued_runs_says_they_wait(api: Api) -> None:
    first, second = api.start(), api.start()
    r = api.post("/runs", json={"bench": "sim-1", "library": "step_speed", "start": "now"})
    assert r.status_code == 409
    assert f"2 runs ({first['id']}, {second['id']}) queued, waiting" in r.json()["detail"]


def test_an_action_on_a_finished_run_says_what_it_did(api: Api) -> None:
    run = api.start()
    assert api.run_next()
    r = api.post(f"/runs/{run['id']}/abort")
    assert r.status_code == 200
    assert r.json()["state"] == "completed"
    assert r.json()["outcome"] == f"nothing to abort: run {run['id']} had already ended completed"
    r = api.post(f"/runs/{run['id']}/pause")
    assert r.status_code == 409
    assert r.json()["detail"] == (
        f"cannot pause run {run['id']}: it is completed (only a running run can be paused)"
    )
    queued = api.start()
    r = api.post(f"/runs/{queued['id']}/abort")
    assert r.status_code == 202 and r.json()["outcome"] == f"run {queued['id']} is aborted"
    assert api.get(f"/runs/{queued['id']}").json()["outcome"] is None  # reads say nothing


# --- choices in the OpenAPI document ----------------------------------------------------------


def test_openapi_offers_the_benches_and_the_library_as_choices(make_api: Any) -> None:
    from sequences import library_names

    api = make_api(benches=["sim", "sim"])
    spec = api.client.get("/openapi.json").json()
    schemas = spec["components"]["schemas"]
    for name in ("RunCreate", "SequenceCheck"):
        assert schemas[name]["properties"]["bench"]["enum"] == ["sim-1", "sim-2"], name
        assert schemas[name]["properties"]["library"]["enum"] == library_names(), name
    parameters = {
        (path, p["name"]): p["schema"]
        for path, item in spec["paths"].items()
        for op in item.values()
        for p in op.get("parameters", [])
    }
    assert parameters[("/benches/{bench_id}", "bench_id")]["enum"] == ["sim-1", "sim-2"]
    assert parameters[("/benches/{bench_id}/stop", "bench_id")]["enum"] == ["sim-1", "sim-2"]
    # a filter stays free: a bench without runs is an empty page, not an error
    bench_query = parameters[("/runs", "bench")]
    assert all("enum" not in s for s in bench_query["anyOf"])


def test_accept_clipped_is_true_or_false_not_a_number(api: Api) -> None:
    for value in (0, 1, "yes"):
        body = {"bench": "sim-1", "sequence": CLIPPING_MAP, "accept_clipped": value}
        r = api.post("/runs", json=body)
        assert r.status_code == 422 and "accept_clipped" in r.text, value


# --- a thermal hold in progress, and its curve when it does not end ---------------------------


def test_thermal_progress_and_partial_curves_through_the_api(make_api: Any) -> None:
    from tests.api.test_bench_stop import until

    api = make_api(pace=2000.0)  # the 2.5 h hold in about 4.5 s
    worker = api.workers["sim-1"]
    worker.start()
    run = api.start(library="temperature_rise")
    url = f"/runs/{run['id']}"

    def predicting() -> Any:
        progress = api.get(url).json()["progress"]
        thermal = progress["thermal"]
        return thermal and thermal["eta_equilibrium_s"] is not None and progress

    progress = until(predicting)
    assert progress["bench_time_s"] > 300.0  # it said 0.0 during the hold
    assert progress["eta_bench_s"] == progress["thermal"]["eta_equilibrium_s"]
    assert progress["thermal"]["channel"] == "winding_temp_c"
    assert api.post(f"{url}/abort", json={"reason": "smoke"}).status_code == 202
    until(lambda: api.get(url).json()["state"] == "aborted")
    traces = {t["name"]: t for t in api.get(f"{url}/traces").json()}
    assert traces["thermal_0_partial"]["n_rows"] > 100
    assert traces["thermal_0_partial"]["metrics"]["ended_by"] == "smoke"
    csv = api.get(f"{url}/traces/thermal_0_partial.csv")
    assert csv.status_code == 200 and csv.text.startswith("t_s,temp_c")

    # interrupted (the worker stopped, as on SIGTERM): the curve is kept too
    second = api.start(library="temperature_rise")
    until(lambda: api.get(f"/runs/{second['id']}").json()["progress"]["thermal"])
    worker.stop()
    assert api.get(f"/runs/{second['id']}").json()["state"] == "interrupted"
    names = [t["name"] for t in api.get(f"/runs/{second['id']}/traces").json()]
    assert names == ["thermal_0_partial"]
