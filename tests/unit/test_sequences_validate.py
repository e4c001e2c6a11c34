"""Validation against the bench ratings: every error names the step, the field, value and limit."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from sequences import (
    Sequence,
    SequenceLimitError,
    expand,
    load_sequence,
    preview,
    problems,
    validate,
)
from service.bench.port import Ratings

RATINGS = Ratings()  # Table 1: 52 N m, 2000 rpm, 11 kW, 155 C winding, 100 C housing


def seq(steps: str, head: str = "") -> Sequence:
    return load_sequence(f"name: t\nversion: 1\n{head}steps:\n{steps}")


def only_error(steps: str, head: str = "") -> dict[str, object]:
    (d,) = problems(seq(steps, head), RATINGS)
    return d.to_dict()


def test_over_torque_names_index_field_value_limit() -> None:
    d = only_error("  - {type: set_point, speed_rpm: 100}\n  - {type: set_point, torque_nm: -60}\n")
    assert (d["step"], d["field"], d["value"], d["limit"], d["limit_name"]) == (
        1,
        "torque_nm",
        60.0,
        52.0,
        "ratings.max_torque_nm",
    )
    assert d["loc"] == ["steps", 1, "torque_nm"]
    msg = str(d["msg"])
    assert "steps[1]" in msg and "torque_nm" in msg and "-60" in msg and "52" in msg


def test_over_speed() -> None:
    d = only_error("  - {type: set_point, speed_rpm: -2100}\n")
    assert (d["step"], d["field"], d["value"], d["limit"], d["limit_name"]) == (
        0,
        "speed_rpm",
        2100.0,
        2000.0,
        "ratings.max_speed_rpm",
    )


def test_over_power_uses_omega_in_rad_per_s() -> None:
    # 40 N m at 2000 rpm = 8378 W: inside 11 kW; 40 N m at 2000 rpm with limits 8 kW: outside
    steps = "  - {type: set_point, speed_rpm: 2000, torque_nm: 40}\n"
    assert problems(seq(steps), RATINGS) == []
    d = only_error(steps, head="limits: {max_power_w: 8000}\n")
    assert d["field"] == "torque_nm" and d["limit"] == 8000.0
    assert d["limit_name"] == "limits.max_power_w"
    assert math.isclose(float(d["value"]), 40 * 2000 * 2 * math.pi / 60)  # type: ignore[arg-type]


def test_power_breach_by_a_speed_change_names_the_speed() -> None:
    # 52 N m is fine at 1000 rpm (5.4 kW); moving to 2100 rpm breaks speed and power
    errs = problems(
        seq(
            "  - {type: set_point, speed_rpm: 1000, torque_nm: 52}\n"
            "  - {type: set_point, speed_rpm: 2100}\n"
        ),
        RATINGS,
    )
    assert {(e.step, e.field, e.limit_name) for e in errs} == {
        (1, "speed_rpm", "ratings.max_speed_rpm"),
        (1, "speed_rpm", "ratings.max_power_w"),
    }


def test_a_point_exactly_on_the_envelope_is_inside() -> None:
    corner_rpm = 11000.0 / 52.0 * 60 / (2 * math.pi)  # 2020 rpm > max speed, so use the torque
    assert corner_rpm > 2000
    torque_at_2000 = 11000.0 / (2000 * 2 * math.pi / 60)
    s = seq(f"  - {{type: set_point, speed_rpm: 2000, torque_nm: {torque_at_2000!r}}}\n")
    assert problems(s, Ratings(max_torque_nm=60.0)) == []


def test_sequence_limits_are_checked_too() -> None:
    d = only_error(
        "  - {type: set_point, speed_rpm: 1500}\n", head="limits: {max_speed_rpm: 1200}\n"
    )
    assert (d["field"], d["value"], d["limit"], d["limit_name"]) == (
        "speed_rpm",
        1500.0,
        1200.0,
        "limits.max_speed_rpm",
    )


def test_limits_may_not_exceed_the_ratings() -> None:
    d = only_error("  - {type: hold, duration_s: 1}\n", head="limits: {max_torque_nm: 80}\n")
    assert (d["step"], d["field"], d["value"], d["limit"], d["limit_name"]) == (
        None,
        "limits.max_torque_nm",
        80.0,
        52.0,
        "ratings.max_torque_nm",
    )


def test_step_response_checks_both_ends() -> None:
    d = only_error(
        "  - {type: step_response, kind: torque, speed_rpm: 1000, torque_from_nm: 0, "
        "torque_to_nm: 55}\n"
    )
    assert (d["step"], d["field"], d["value"], d["limit"]) == (0, "torque_to_nm", 55.0, 52.0)
    d = only_error(
        "  - {type: step_response, kind: speed, torque_nm: 10, speed_from_rpm: 2500, "
        "speed_to_rpm: 1000}\n"
    )
    assert (d["field"], d["value"], d["limit"]) == ("speed_from_rpm", 2500.0, 2000.0)


def test_thermal_hold_point_is_checked() -> None:
    d = only_error("  - {type: thermal_hold, speed_rpm: 500, torque_nm: 60}\n")
    assert (d["step"], d["field"], d["value"]) == (0, "torque_nm", 60.0)


def test_map_reference_is_rejected_not_clipped_and_cooldown_must_precede_the_alarm() -> None:
    errs = problems(
        seq(
            "  - type: efficiency_map\n"
            "    speeds_rpm: [1000]\n"
            "    torques_nm: [10]\n"
            "    reference: {speed_rpm: 1000, torque_nm: 60, every_n_points: 5}\n"
            "    cooldown: {channel: housing_temp_c, above_c: 100, below_c: 60}\n"
        ),
        RATINGS,
    )
    got = {(e.step, e.field, e.value, e.limit, e.limit_name) for e in errs}
    assert got == {
        (0, "reference.torque_nm", 60.0, 52.0, "ratings.max_torque_nm"),
        (0, "cooldown.above_c", 100.0, 100.0, "ratings.max_housing_temp_c"),
    }


def test_a_map_entirely_outside_the_envelope_is_an_error() -> None:
    d = only_error("  - {type: efficiency_map, speeds_rpm: [2500], torques_nm: [60]}\n")
    assert d["step"] == 0 and d["type"] == "map_empty"


def test_inherited_steady_settings_are_checked_where_used() -> None:
    d = only_error("  - {type: set_point, speed_rpm: 100}\n  - {type: wait_steady, min_s: 40}\n")
    assert (d["step"], d["field"], d["value"], d["limit"]) == (1, "min_s", 40.0, 30.0)
    d = only_error("  - {type: set_point, speed_rpm: 100}\n", head="steady: {window_s: 60}\n")
    assert (d["step"], d["field"], d["value"], d["limit"]) == (None, "steady.window_s", 60.0, 30.0)


def test_validate_expand_and_preview_raise_with_every_problem() -> None:
    s = seq("  - {type: set_point, speed_rpm: 3000}\n  - {type: set_point, torque_nm: 99}\n")
    for call in (validate, expand, preview):
        with pytest.raises(SequenceLimitError) as info:
            call(s, RATINGS)
        assert [d.step for d in info.value.details] == [0, 1, 1]
        assert info.value.to_dict()["error"] == "limit"


@dataclass(frozen=True)
class SmallBench:
    """Not the port's Ratings: anything with the five attributes will do."""

    max_torque_nm: float = 20.0
    max_speed_rpm: float = 3000.0
    max_power_w: float = 2000.0
    max_winding_temp_c: float = 120.0
    max_housing_temp_c: float = 80.0


def test_any_object_with_the_rating_attributes_is_accepted() -> None:
    s = seq("  - {type: set_point, speed_rpm: 2500, torque_nm: 10}\n")
    assert [d.limit_name for d in problems(s, RATINGS)] == ["ratings.max_speed_rpm"]
    (d,) = problems(s, SmallBench())
    assert d.limit_name == "ratings.max_power_w" and d.limit == 2000.0
