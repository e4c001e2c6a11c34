"""A CAN bench's points carry the uncertainty of its profile's sensors and signal steps: the
budget's resolution term is the DBC step's, the declared bounds are the profile's, and a channel
the drive does not measure leaves its quantities without a u95 (and without a warning)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from service import sequencing
from service.bench.canbus import load_profile, open_can_bench
from service.bench.canbus.resolution import profile_resolution
from service.engine.execute import execute
from service.engine.records import MemorySink
from tests.can_helpers import relaxed_profile

MAP = {
    "name": "one-point",
    "version": 1,
    "steps": [
        {
            "type": "efficiency_map",
            "speeds_rpm": [1000],
            "torques_nm": [20],
            "steady": {"max_s": 3.0},
            "measure": {"window_s": 1.0},
        }
    ],
}


def _points(path: Path) -> MemorySink:
    sink = MemorySink()
    with open_can_bench(path, seed=2) as bench:
        plan = sequencing.compile_document(dict(MAP), bench.ratings).plan
        outcome = execute(bench, plan, sink)
    assert outcome.state == "completed", outcome.reason
    return sink


def test_profile_sensors_and_dbc_steps_make_the_budget(tmp_path: Path) -> None:
    path = relaxed_profile(tmp_path, 1.0, "drivebench-default")
    profile = load_profile(path)
    (point,) = _points(path).points
    u = point.evidence["uncertainty"]
    assert u["sensors"] == {ch: s.model_dump() for ch, s in profile.model.sensors.items()}
    step_a = profile_resolution(profile)["dc_current_a"].step
    volt = point.mean("dc_voltage_v")
    budget = u["p_elec_w"]["budget"]
    assert step_a == 0.002  # DcCurrent's DBC factor
    assert budget["dc_current_a.resolution"] == pytest.approx(
        abs(volt) * step_a / math.sqrt(12), rel=1e-9
    )
    assert budget["dc_current_a.offset"] == pytest.approx(abs(volt) * 0.02 / math.sqrt(3), rel=1e-9)
    assert point.efficiency_u95 == u["efficiency"]["u95"] > 0
    # the DC values arrive at 50 Hz (DB_DRIVE_STAT): the window counts frames, not grid copies
    assert u["window"]["p_elec_w"]["n"] < 0.1 * point.measure_s * 1000
    assert "warnings" not in u


def test_a_channel_the_drive_does_not_measure_needs_no_sensor(tmp_path: Path) -> None:
    (point,) = _points(relaxed_profile(tmp_path, 1.0, "co402-drive")).points
    u = point.evidence["uncertainty"]
    assert u["p_elec_w"]["u95"] is None and math.isnan(point.p_elec_w_u95)
    assert u["p_mech_w"]["u95"] > 0 and "warnings" not in u
