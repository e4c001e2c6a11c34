"""A plan on a bench that does not measure every channel: refused where a limit or a step
could never be judged, steady criteria on a missing channel dropped and said so."""

from __future__ import annotations

from typing import Any

import pytest

from sequences import compile_sequence, parse_sequence
from sequences.steps import WaitSteady
from service.bench.port import Ratings
from service.engine.execute import PlanMismatch, check_channels


class _PartialBench:
    """Only what ``check_channels`` asks of a bench (``features.PartialChannels``)."""

    name = "lab-1"
    ratings = Ratings()

    def __init__(self, *unavailable: str) -> None:
        self.unavailable_channels = frozenset(unavailable)


def _plan(steps: list[dict[str, Any]], limits: dict[str, float] | None = None) -> Any:
    doc: dict[str, Any] = {"name": "t", "version": 1, "steps": steps}
    if limits:
        doc["limits"] = limits
    return compile_sequence(parse_sequence(doc), Ratings())


MAP = {"type": "efficiency_map", "speeds_rpm": [600], "torques_nm": [10]}


def test_a_limit_on_a_missing_channel_is_refused_naming_it() -> None:
    plan = _plan([MAP], {"max_housing_temp_c": 80.0})
    with pytest.raises(PlanMismatch) as info:
        check_channels(plan, _PartialBench("housing_temp_c"))  # type: ignore[arg-type]
    assert "limits.max_housing_temp_c" in str(info.value) and "housing_temp_c" in str(info.value)
    steps, _notes = check_channels(plan, _PartialBench("dc_current_a"))  # type: ignore[arg-type]
    assert steps  # the limit's channel is there: accepted


def test_a_thermal_hold_on_a_missing_channel_is_refused() -> None:
    plan = _plan(
        [
            {"type": "set_point", "speed_rpm": 500, "torque_nm": 5},
            {"type": "thermal_hold", "channel": "housing_temp_c", "max_s": 3600},
        ]
    )
    with pytest.raises(PlanMismatch, match=r"thermal_hold.*housing_temp_c"):
        check_channels(plan, _PartialBench("housing_temp_c"))  # type: ignore[arg-type]


def test_default_steady_criteria_on_a_missing_channel_are_dropped_with_a_note() -> None:
    plan = _plan([MAP])
    steps, notes = check_channels(plan, _PartialBench("dc_current_a"))  # type: ignore[arg-type]
    waits = [s for s in steps if isinstance(s, WaitSteady)]
    assert waits and all(
        [c.channel for c in w.criteria.channels] == ["speed_rpm", "torque_nm"] for w in waits
    )
    assert notes == [
        "steady criteria on dc_current_a not judged in 1 wait_steady step(s): bench lab-1 does "
        "not measure it"
    ]


def test_a_wait_steady_only_on_missing_channels_is_refused() -> None:
    plan = _plan([{**MAP, "steady": {"channels": ["dc_current_a"]}}])
    with pytest.raises(PlanMismatch, match="waits only on dc_current_a"):
        check_channels(plan, _PartialBench("dc_current_a"))  # type: ignore[arg-type]


def test_a_bench_with_every_channel_runs_the_plan_as_it_is() -> None:
    plan = _plan([MAP], {"max_housing_temp_c": 80.0})
    steps, notes = check_channels(plan, _PartialBench())  # type: ignore[arg-type]
    assert steps == list(plan.steps) and notes == []
