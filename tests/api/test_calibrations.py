"""Bench calibrations over HTTP: an ``identify`` run stores one (versioned, with its run), an
operator applies it (audited), and the bench's worker sets its estimates on the decoupler before
the next run."""

from __future__ import annotations

import pytest

from service.cli import main
from tests.api.conftest import Api
from tests.api.test_auth import audit_rows

IDENTIFY = {
    "name": "identify",
    "version": 1,
    "steps": [{"type": "identify", "speeds_rpm": [600, 1200], "cycles": 2}],
}
STEP = {
    "name": "one-step",
    "version": 1,
    "steps": [
        {"type": "set_decoupling", "mode": "full"},
        {
            "type": "step_response",
            "kind": "torque",
            "speed_rpm": 1000,
            "torque_from_nm": 0,
            "torque_to_nm": 20,
            "capture_s": 0.5,
        },
    ],
}


def test_an_identify_run_is_a_calibration_an_operator_applies(api: Api) -> None:
    assert api.get("/benches/sim-1/calibrations").json() == []
    run = api.start(IDENTIFY)
    assert api.run_next()
    (cal,) = api.get("/benches/sim-1/calibrations").json()
    assert (cal["version"], cal["run_id"], cal["in_force"]) == (1, run["id"], False)
    ident = cal["identified"]
    # the simulated bench's defaults (0.042, 0.055, 0.003, 0.005), within 3 %
    assert ident["j_m"] == pytest.approx(0.042, rel=0.03)
    assert ident["j_dn"] == pytest.approx(0.055, rel=0.03)
    assert len(ident["b_d_ci95"]) == 2
    assert api.get("/benches/sim-1/calibrations/1").json()["identified"] == ident
    assert api.get("/benches/sim-1/calibrations/2").status_code == 404
    assert api.get("/benches/nope-9/calibrations").status_code == 404

    assert api.post("/benches/sim-1/calibrations/1/apply", role="viewer").status_code == 403
    r = api.post("/benches/sim-1/calibrations/1/apply")
    assert r.status_code == 200, r.text
    assert r.json()["in_force"] and r.json()["applied_by"].startswith("operator")
    (row,) = audit_rows(api, action="calibration_apply", outcome="allowed")
    assert row["target"] == "bench sim-1" and "calibration v1" in row["detail"]

    nxt = api.start(STEP)
    assert api.run_next()
    events = api.get(f"/runs/{nxt['id']}/events").json()
    items = events["items"] if isinstance(events, dict) else events
    applied = [e for e in items if "calibration v1" in e["message"]]
    assert applied, [e["message"] for e in items]
    assert applied[0]["data"]["decoupler_estimates"]["j_m"] == pytest.approx(ident["j_m"])


def test_the_cli_lists_and_applies_a_calibration_audited(
    api: Api, db_url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    api.start(IDENTIFY)
    assert api.run_next()
    base = ["calibration", "--database-url", db_url]
    assert main([*base, "apply", "--bench", "sim-1", "7"]) == 2  # no such version
    assert "calibration 'sim-1 v7' not found" in capsys.readouterr().err
    assert main([*base, "apply", "--bench", "sim-1", "1"]) == 0
    assert main([*base, "list", "--bench", "sim-1"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("v1\t") and "(in force)" in out
    (row,) = audit_rows(api, action="calibration_apply")
    assert row["actor_role"] == "cli" and row["request_id"].startswith("cli-")
    assert api.get("/benches/sim-1/calibrations/1").json()["in_force"]
