"""Calibration records over HTTP: register and list a bench's sensors, a run refused (or run with
a recorded deviation) while a sensor is past due, the sensors a run used in its snapshot, and
every point's uncertainty in the API and the CSV beside its value."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable
from datetime import timedelta
from typing import Any

import pytest

from service.store.tables import utcnow
from tests.api.conftest import Api


def _sensor(channel: str = "torque_nm", *, due_in_days: int = 365, **over: Any) -> dict[str, Any]:
    today = utcnow().date()
    body: dict[str, Any] = {
        "channel": channel,
        "model": "T40B 100 N m",
        "serial": f"SN-{channel}",
        "certificate": f"CERT-{channel}-2026",
        "calibrated_on": (today - timedelta(days=400)).isoformat(),
        "due_on": (today + timedelta(days=due_in_days)).isoformat(),
        "terms": {"offset": 0.02, "gain_error": 0.0005},
    }
    return body | over


def test_an_admin_registers_sensors_and_a_viewer_lists_them(api: Api) -> None:
    r = api.post("/benches/sim-1/sensors", role="operator", json=_sensor())
    assert r.status_code == 403  # registering a certificate is an admin's
    first = api.post("/benches/sim-1/sensors", role="admin", json=_sensor())
    assert first.status_code == 201, first.text
    again = api.post("/benches/sim-1/sensors", role="admin", json=_sensor(serial="SN-2"))
    assert again.status_code == 201
    listed = api.get("/benches/sim-1/sensors").json()
    assert [(s["channel"], s["serial"], s["past_due"]) for s in listed] == [
        ("torque_nm", "SN-2", False)
    ]  # the new certificate retired the old one
    both = api.get("/benches/sim-1/sensors?include_retired=true").json()
    assert [s["serial"] for s in both] == ["SN-2", "SN-torque_nm"]
    assert both[1]["retired_at"] is not None and both[1]["terms"]["offset"] == 0.02
    audited = [a for a in api.repo.list_audit().items if a.action == "register_sensor"]
    assert [a.outcome for a in audited] == ["refused", "allowed", "allowed"]


def test_a_registration_with_a_bad_field_is_refused_naming_it(api: Api) -> None:
    bad_due = _sensor(due_in_days=-500)  # due before it was calibrated
    r = api.post("/benches/sim-1/sensors", role="admin", json=bad_due)
    assert r.status_code == 422 and "due_on" in r.json()["detail"]
    r = api.post("/benches/sim-1/sensors", role="admin", json=_sensor(channel="winding_temp_c"))
    assert r.status_code == 422 and "channel" in r.text
    r = api.post("/benches/sim-1/sensors", role="admin", json=_sensor(terms={"offset": -1}))
    assert r.status_code == 422 and "offset" in r.text
    assert api.post("/benches/nope/sensors", role="admin", json=_sensor()).status_code == 404


def test_a_run_is_refused_while_a_sensor_is_past_due(api: Api) -> None:
    ok = api.post("/benches/sim-1/sensors", role="admin", json=_sensor("dc_voltage_v"))
    assert ok.status_code == 201
    past = api.post("/benches/sim-1/sensors", role="admin", json=_sensor(due_in_days=-3))
    assert past.status_code == 201
    assert past.json()["past_due"] is True
    r = api.post("/runs", json={"bench": "sim-1", "sequence": _tiny()})
    assert r.status_code == 409
    text = r.json()["detail"]
    today = utcnow().date()
    assert f"sensor {past.json()['id']} (torque_nm, serial SN-torque_nm" in text
    assert (today - timedelta(days=3)).isoformat() in text and today.isoformat() in text
    assert api.repo.list_runs().total == 0  # nothing queued
    refused = [a for a in api.repo.list_audit().items if a.action == "start"]
    assert refused and refused[-1].outcome == "refused" and "was due" in (refused[-1].detail or "")
    # a new certificate: the bench runs again, and the run records what it used
    api.post("/benches/sim-1/sensors", role="admin", json=_sensor(serial="SN-new"))
    run = api.start(_tiny())
    calibration = api.get(f"/runs/{run['id']}/calibration").json()
    assert calibration == api.repo.get_run_documents(run["id"]).bench_snapshot["calibration"]
    assert calibration["policy"] == "refuse" and calibration["past_due"] == []
    used = {s["channel"]: s for s in calibration["sensors"]}
    assert used["torque_nm"]["serial"] == "SN-new"
    assert used["torque_nm"]["certificate"] == "CERT-torque_nm-2026"
    assert set(calibration["unregistered"]) == {"speed_rpm", "dc_current_a"}


def test_policy_deviation_runs_with_a_recorded_deviation(make_api: Callable[..., Api]) -> None:
    api = make_api(sim_calibration_policy="deviation")
    past = api.post("/benches/sim-1/sensors", role="admin", json=_sensor(due_in_days=-1))
    run = api.start(_tiny())
    events = api.get(f"/runs/{run['id']}/events").json()
    deviations = [e for e in events if e["kind"] == "deviation"]
    assert len(deviations) == 1
    assert f"sensor {past.json()['id']}" in deviations[0]["message"]
    assert deviations[0]["data"]["sensor"]["due_on"] == past.json()["due_on"]
    # a kind of its own, so a client can ask for the deviations alone
    only = api.get(f"/runs/{run['id']}/events?kind=deviation")
    assert only.status_code == 200 and only.json() == deviations
    calibration = api.repo.get_run_documents(run["id"]).bench_snapshot["calibration"]
    assert calibration["policy"] == "deviation" and calibration["past_due"] == [past.json()["id"]]


def test_points_show_value_and_u95_side_by_side(api: Api) -> None:
    run = api.start(_tiny())
    assert api.run_next()
    points = api.get(f"/runs/{run['id']}/points").json()
    assert len(points) == 2
    for p in points:
        for q in ("efficiency", "p_mech_w", "p_elec_w", "loss_w"):
            entry = p["evidence"]["uncertainty"][q]
            assert entry["k"] == 2 and entry["u95"] == p[f"{q}_u95"] > 0
            assert entry["value"] == p[q]
            # the stated u95 is k times the root sum of squares of the stored budget
            rss = math.sqrt(sum(u * u for u in entry["budget"].values()))
            assert math.isclose(entry["u95"], 2 * rss, rel_tol=1e-12)
        assert "dc_current_a.offset" in p["evidence"]["uncertainty"]["efficiency"]["budget"]
        assert math.isclose(p["loss_w"], p["p_elec_w"] - p["p_mech_w"], rel_tol=1e-12)
    text = api.get(f"/runs/{run['id']}/efficiency-map.csv").text
    rows = list(csv.DictReader(io.StringIO(text)))
    header = next(csv.reader(io.StringIO(text)))
    for q in ("p_mech_w", "p_elec_w", "loss_w"):
        assert header.index(f"{q}_u95") == header.index(q) + 1
    assert header.index("efficiency_u95_pct") == header.index("efficiency_pct") + 1
    by_index = {p["index"]: p for p in points}
    for row in rows:
        p = by_index[int(row["point_index"])]
        assert float(row["efficiency_u95_pct"]) == 100 * p["efficiency_u95"]
        assert float(row["loss_w_u95"]) == p["loss_w_u95"]


def test_the_certificates_bounds_are_what_the_points_budget_uses(api: Api) -> None:
    """A registered sensor's bounds replace the bench's declared ones for its channel; a
    channel without a certificate keeps the declared bounds."""
    current = _sensor("dc_current_a", terms={"offset": 0.5, "gain_error": 0.002})
    assert api.post("/benches/sim-1/sensors", role="admin", json=current).status_code == 201
    run = api.start(_tiny())
    assert api.run_next()
    for p in api.get(f"/runs/{run['id']}/points").json():
        u = p["evidence"]["uncertainty"]
        assert u["sensors"]["dc_current_a"]["offset"] == 0.5
        assert u["sensors"]["torque_nm"]["offset"] == 0.02  # declared (DEFAULT_SIM_SENSORS)
        volt = p["stats"]["dc_voltage_v"]["mean"]
        assert u["p_elec_w"]["budget"]["dc_current_a.offset"] == pytest.approx(
            volt * 0.5 / math.sqrt(3), rel=1e-9
        )


def _tiny() -> dict[str, Any]:
    return {
        "name": "tiny-map",
        "version": 1,
        "steps": [{"type": "efficiency_map", "speeds_rpm": [1000], "torques_nm": [10, 20]}],
    }
