"""Compiling a sequence once into a ``Plan``."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import pytest

from sequences import (
    Sequence,
    SequenceLimitError,
    compile_sequence,
    expand,
    library,
    load_sequence,
    preview,
    preview_plan,
    problems,
    validate,
)
from sequences import planner as planner_module
from sequences.steps import BeginPoint


@dataclass(frozen=True)
class Bench:
    """The default ratings of the bench port (Table 1 of the paper), without importing it."""

    max_torque_nm: float = 52.0
    max_speed_rpm: float = 2000.0
    max_power_w: float = 11000.0
    max_winding_temp_c: float = 155.0
    max_housing_temp_c: float = 100.0


RATINGS = Bench()
LIBRARY = sorted(library())

#: Every kind of document step, a map with clipped points, a reference and a cooldown, a
#: thermal hold with an estimate, and the sequence's own limits.
EVERYTHING = """
name: everything
version: 3
description: every step type
limits: {max_power_w: 9000, max_winding_temp_c: 150, max_speed_error_rpm: 80}
steady: {window_s: 0.8}
measure: {window_s: 2}
steps:
  - {type: set_decoupling, mode: full}
  - {type: hold, duration_s: 2}
  - {type: set_point, speed_rpm: 800, torque_nm: 10, speed_ramp_rpm_per_s: 400}
  - type: wait_steady
    channels: [speed_rpm, {channel: torque_nm, max_slope_per_s: 0.1, band: 0.2}]
  - {type: measure, label: first}
  - {type: thermal_hold, speed_rpm: 1000, torque_nm: 20, interval_s: 60, max_s: 600,
     estimate_s: 300}
  - {type: measure}
  - {type: thermal_hold, interval_s: 60, max_s: 600}
  - {type: set_decoupling, mode: p12}
  - {type: step_response, kind: torque, speed_rpm: 1000, torque_from_nm: 0, torque_to_nm: 30}
  - type: efficiency_map
    label: map
    speeds_rpm: {start: 500, stop: 2000, step: 500}
    torques_nm: [10, 50]
    quadrants: [motoring, generating]
    cooldown: {above_c: 130, below_c: 100}
    reference: {speed_rpm: 1000, torque_nm: 20, every_n_points: 3}
"""


def everything() -> Sequence:
    return load_sequence(EVERYTHING)


# --- compile -------------------------------------------------------------------------------------


def test_a_plan_carries_what_a_run_needs() -> None:
    seq = everything()
    plan = compile_sequence(seq, RATINGS)
    assert (plan.name, plan.version, plan.description) == ("everything", 3, "every step type")
    assert plan.steps == tuple(expand(seq, RATINGS))
    begins = [s for s in plan.steps if isinstance(s, BeginPoint)]
    assert plan.points_total == len(plan.points) == len(begins)
    assert [p.begin for p in plan.points] == begins
    assert plan.limits == {
        "max_power_w": 9000.0,
        "max_winding_temp_c": 150.0,
        "max_speed_error_rpm": 80.0,
    }
    assert plan.ratings == {
        "max_torque_nm": 52.0,
        "max_speed_rpm": 2000.0,
        "max_power_w": 11000.0,
        "max_winding_temp_c": 155.0,
        "max_housing_temp_c": 100.0,
    }
    # 50 N m is over 9 kW from 2000 rpm (9.4 kW) in both quadrants: clipped, with the reason
    assert {(c.speed_rpm, c.torque_nm) for c in plan.clipped} == {(2000.0, 50.0), (2000.0, -50.0)}
    assert {r.limit_name for c in plan.clipped for r in c.reasons} == {"limits.max_power_w"}
    assert plan.thermal_estimates_s == (300.0, None)
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.name = "other"  # type: ignore[misc]


def test_a_sequence_without_limits_has_an_empty_dict() -> None:
    plan = compile_sequence(library()["efficiency_map"], RATINGS)
    assert plan.limits == {} and plan.points_total == 105


BAD = [
    "  - {type: set_point, speed_rpm: 3000}\n  - {type: set_point, torque_nm: 99}\n",
    "  - {type: thermal_hold, speed_rpm: 500, torque_nm: 60}\n",
    "  - {type: efficiency_map, speeds_rpm: [2500], torques_nm: [60]}\n",
    "  - {type: set_point, speed_rpm: 100}\n  - {type: wait_steady, min_s: 40}\n",
]


@pytest.mark.parametrize("steps", BAD)
def test_compile_raises_the_details_validate_reports(steps: str) -> None:
    seq = load_sequence(f"name: t\nversion: 1\nlimits: {{max_torque_nm: 60}}\nsteps:\n{steps}")
    with pytest.raises(SequenceLimitError) as compiled:
        compile_sequence(seq, RATINGS)
    with pytest.raises(SequenceLimitError) as validated:
        validate(seq, RATINGS)
    assert compiled.value.details == validated.value.details == problems(seq, RATINGS)
    assert str(compiled.value) == str(validated.value)
    assert compiled.value.details[0].type == "limit_above_rating"  # 60 N m over the 52 N m rating


@pytest.mark.parametrize("name", LIBRARY)
def test_preview_of_the_plan_is_the_preview_of_the_sequence(name: str) -> None:
    seq = library()[name]
    assert preview_plan(compile_sequence(seq, RATINGS)) == preview(seq, RATINGS)


def test_every_view_walks_the_document_once(monkeypatch: pytest.MonkeyPatch) -> None:
    walks: list[str] = []
    real = planner_module._Planner.run

    def counting(self: Any) -> planner_module.Walk:
        walks.append(self.seq.name)
        return real(self)

    monkeypatch.setattr(planner_module._Planner, "run", counting)
    seq = everything()
    for view in (compile_sequence, validate, problems, preview, lambda s, r: list(expand(s, r))):
        walks.clear()
        view(seq, RATINGS)
        assert walks == ["everything"], view
    plan = compile_sequence(seq, RATINGS)
    walks.clear()
    preview_plan(plan)
    assert walks == []
