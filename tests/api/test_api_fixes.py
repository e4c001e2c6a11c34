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
