"""Compiling a sequence once into a ``Plan``, and storing plans as JSON."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest

from sequences import (
    Plan,
    PlanFormatError,
    Sequence,
    SequenceError,
    SequenceLimitError,
    compile_sequence,
    expand,
    library,
    load_sequence,
    plan_from_json,
    plan_to_json,
    preview,
    preview_plan,
    problems,
    validate,
)
from sequences import planner as planner_module
from sequences.codec import PLAN_FORMAT, STEP_TYPES
from sequences.steps import (
    BeginPoint,
    ChannelCriterion,
    Hold,
    SteadyCriteria,
    StepResponse,
    ThermalCriteria,
    ThermalHold,
    WaitSteady,
)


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
  - {type: identify, speeds_rpm: [600, 1200], cycles: 1}
  - {type: tune_decoupler}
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


def plans() -> Iterator[tuple[str, Plan]]:
    for name in LIBRARY:
        yield name, compile_sequence(library()[name], RATINGS)
    yield "everything", compile_sequence(everything(), RATINGS)


def round_trip(plan: Plan) -> Plan:
    """Through JSON text, as a plan stored in the database comes back."""
    text = json.dumps(plan_to_json(plan), allow_nan=False)
    return plan_from_json(json.loads(text))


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


# --- the JSON codec ------------------------------------------------------------------------------


@pytest.mark.parametrize(("name", "plan"), list(plans()), ids=[n for n, _ in plans()])
def test_plans_round_trip_through_json(name: str, plan: Plan) -> None:
    again = round_trip(plan)
    assert again == plan
    assert again.points_total == plan.points_total


def test_the_round_trip_gives_typed_frozen_steps() -> None:
    plan = round_trip(compile_sequence(everything(), RATINGS))
    covered = {type(s) for s in plan.steps}
    assert covered == set(STEP_TYPES.values())  # every step type went through the codec
    wait = next(s for s in plan.steps if isinstance(s, WaitSteady))
    assert isinstance(wait.criteria, SteadyCriteria)
    assert type(wait.criteria.channels) is tuple
    assert all(isinstance(c, ChannelCriterion) for c in wait.criteria.channels)
    assert wait.criteria.window_s == 0.8
    hold = next(s for s in plan.steps if isinstance(s, ThermalHold))
    assert isinstance(hold.criteria, ThermalCriteria) and hold.criteria.interval_s == 60.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        wait.criteria.window_s = 2.0  # type: ignore[misc]


def test_plan_json_is_plain() -> None:
    data = plan_to_json(compile_sequence(everything(), RATINGS))
    assert data["plan_format"] == PLAN_FORMAT == 1
    assert data["points_total"] == len(data["points"])
    assert data["steps"][0] == {"type": "set_decoupling", "mode": "full"}

    def kinds(v: Any) -> set[type]:
        if isinstance(v, dict):
            return {dict}.union(*(kinds(x) for x in v.values()))
        if isinstance(v, list):
            return {list}.union(*(kinds(x) for x in v))
        return {type(v)}

    assert kinds(data) <= {dict, list, str, int, float, bool, type(None)}
    assert json.loads(json.dumps(data, allow_nan=False)) == data


def stored() -> dict[str, Any]:
    """A plan as read back from storage: plain JSON."""
    data: dict[str, Any] = json.loads(
        json.dumps(plan_to_json(compile_sequence(everything(), RATINGS)))
    )
    return data


def index_of(data: dict[str, Any], step_type: str) -> int:
    return next(k for k, s in enumerate(data["steps"]) if s["type"] == step_type)


def format_error(data: Any) -> PlanFormatError:
    with pytest.raises(PlanFormatError) as info:
        plan_from_json(data)
    assert isinstance(info.value, SequenceError) and info.value.to_dict()["error"] == "plan"
    return info.value


def test_an_unknown_step_type_is_named() -> None:
    data = stored()
    data["steps"][3]["type"] = "launch_rocket"
    err = format_error(data)
    assert "steps[3]" in str(err) and "'launch_rocket'" in str(err) and "wait_steady" in str(err)
    (d,) = err.details
    assert (d.loc, d.step, d.value) == (("steps", 3, "type"), 3, "launch_rocket")


@pytest.mark.parametrize("version", [PLAN_FORMAT + 1, 99])
def test_a_newer_format_is_refused_naming_both_versions(version: int) -> None:
    data = stored()
    data["plan_format"] = version
    err = format_error(data)
    assert f"plan_format = {version}" in str(err) and f"up to {PLAN_FORMAT}" in str(err)
    assert err.details[0].value == version


@pytest.mark.parametrize("found", [None, 0, "1", True])
def test_not_a_plan_format(found: Any) -> None:
    data = stored()
    data["plan_format"] = found
    if found is None:
        del data["plan_format"]
    assert "plan_format" in str(format_error(data))


def test_not_a_mapping() -> None:
    assert "expected a JSON object, got list" in str(format_error([1, 2]))


def test_a_field_of_the_wrong_type_names_step_and_field() -> None:
    data = stored()
    k = index_of(data, "wait_steady")
    data["steps"][k]["criteria"]["window_s"] = "0.8"
    (d,) = format_error(data).details
    assert d.step == k and d.field == "criteria.window_s" and d.value == "0.8"
    assert d.loc == ("steps", k, "criteria", "window_s")


def test_unknown_fields_are_refused() -> None:
    data = stored()
    k = index_of(data, "wait_steady")
    data["steps"][k]["criteria"]["channels"][0]["drift"] = 1.0
    (d,) = format_error(data).details
    assert (d.step, d.field, d.value) == (k, "criteria.channels.0.drift", 1.0)
    assert f"steps[{k}].criteria.channels[0].drift: unknown field" in d.msg
    data = stored()
    data["owner"] = "me"
    assert "owner" in str(format_error(data))


def test_a_missing_field_with_a_default_takes_the_default() -> None:
    """A plan stored before a field with a default existed still reads."""
    data = stored()
    k = index_of(data, "step_response")
    del data["steps"][k]["band"]
    step = plan_from_json(data).steps[k]
    assert isinstance(step, StepResponse) and step.band == 2.0
    del data["steps"][index_of(data, "begin_point")]["index"]  # required: no default
    assert "index" in str(format_error(data))


def test_non_finite_numbers_are_refused_where_they_are() -> None:
    data = stored()
    k = index_of(data, "hold")
    data["steps"][k]["duration_s"] = math.nan
    (d,) = format_error(data).details
    assert (d.step, d.field) == (k, "duration_s") and math.isnan(d.value)
    assert f"steps[{k}].duration_s = nan" in d.msg
    plan = compile_sequence(everything(), RATINGS)
    broken = dataclasses.replace(plan, steps=(*plan.steps, Hold(duration_s=math.inf)))
    with pytest.raises(ValueError, match=rf"steps\[{len(plan.steps)}\]\.duration_s = inf"):
        plan_to_json(broken)


def test_points_must_agree_with_the_steps() -> None:
    data = stored()
    data["points_total"] += 1
    assert "points_total" in str(format_error(data))
    data = stored()
    data["points"].pop()
    assert "begin_point" in str(format_error(data))
