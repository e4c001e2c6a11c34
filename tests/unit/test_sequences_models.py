"""The document: strict parsing, NaN/inf/unknown fields/negative windows rejected, error shape."""

from __future__ import annotations

import json
import math

import pytest

from sequences import (
    SequenceError,
    SequenceParseError,
    SequenceSchemaError,
    load_sequence,
    parse_sequence,
)
from sequences.models import MAX_HOLD_S, MAX_WINDOW_S
from service.jsonsafe import json_safe

HEADER = "name: t\nversion: 1\nsteps:\n"


def schema_error(text: str) -> SequenceSchemaError:
    with pytest.raises(SequenceSchemaError) as info:
        load_sequence(HEADER + text)
    return info.value


def test_minimal_document_loads() -> None:
    seq = load_sequence(HEADER + "  - {type: set_point, speed_rpm: 1000}\n")
    assert seq.name == "t" and seq.version == 1 and len(seq.steps) == 1


@pytest.mark.parametrize("literal", [".nan", ".inf", "-.inf", ".NaN"])
def test_yaml_nan_and_infinity_are_rejected(literal: str) -> None:
    err = schema_error(f"  - {{type: set_point, speed_rpm: 1000, torque_nm: {literal}}}\n")
    (d,) = err.details
    assert (d.step, d.field, d.type) == (0, "torque_nm", "finite_number")


def test_json_nan_and_infinity_are_rejected_everywhere() -> None:
    text = json.dumps(
        {
            "name": "t",
            "version": 1,
            "limits": {"max_power_w": float("inf")},
            "steps": [
                {"type": "hold", "duration_s": float("nan")},
                {
                    "type": "efficiency_map",
                    "speeds_rpm": {"start": 100, "stop": float("inf"), "step": 100},
                    "torques_nm": [5, float("nan")],
                    "reference": {"speed_rpm": 500, "torque_nm": -math.inf, "every_n_points": 5},
                    "cooldown": {"above_c": math.nan, "below_c": 80},
                    "steady": {
                        "channels": [
                            {"channel": "speed_rpm", "max_slope_per_s": 1, "band": math.inf}
                        ]
                    },
                },
            ],
        }
    )
    with pytest.raises(SequenceSchemaError) as info:
        load_sequence(text)
    where = {(d.step, d.field) for d in info.value.details}
    assert where == {
        (None, "limits.max_power_w"),
        (0, "duration_s"),
        (1, "speeds_rpm.stop"),
        (1, "torques_nm.1"),
        (1, "reference.torque_nm"),
        (1, "cooldown.above_c"),
        (1, "steady.channels.0.band"),
    }
    # the details keep what was found, NaN included; the service's one JSON helper makes the
    # body strict JSON where it leaves the process (NaN -> null)
    body = info.value.to_dict()
    (hold,) = [d for d in body["details"] if d["field"] == "duration_s"]
    assert math.isnan(hold["value"]) and "(got 'nan')" in hold["msg"]
    safe = json.loads(json.dumps(json_safe(body), allow_nan=False))
    assert [d["value"] for d in safe["details"] if d["field"] == "duration_s"] == [None]


def test_unknown_field_is_rejected_with_its_name() -> None:
    err = schema_error("  - {type: measure, window_s: 1.0, windw_s: 2.0}\n")
    (d,) = err.details
    assert (d.step, d.field, d.type, d.value) == (1 - 1, "windw_s", "extra_forbidden", 2.0)


def test_unknown_top_level_field_is_rejected() -> None:
    with pytest.raises(SequenceSchemaError) as info:
        load_sequence("name: t\nversion: 1\nauthor: me\nsteps:\n  - {type: hold, duration_s: 1}\n")
    assert info.value.details[0].field == "author"


@pytest.mark.parametrize(
    ("step", "field"),
    [
        ("{type: measure, window_s: -1}", "window_s"),
        ("{type: measure, window_s: 0}", "window_s"),
        ("{type: wait_steady, window_s: -0.5}", "window_s"),
        ("{type: wait_steady, min_s: -1}", "min_s"),
        ("{type: hold, duration_s: -10}", "duration_s"),
        (
            "{type: step_response, kind: torque, speed_rpm: 500, torque_from_nm: 0, "
            "torque_to_nm: 10, capture_s: -1}",
            "capture_s",
        ),
        (
            "{type: step_response, kind: torque, speed_rpm: 500, torque_from_nm: 0, "
            "torque_to_nm: 10, pre_s: -0.1}",
            "pre_s",
        ),
        ("{type: thermal_hold, interval_s: -900}", "interval_s"),
    ],
)
def test_negative_windows_are_rejected(step: str, field: str) -> None:
    err = schema_error(f"  - {step}\n")
    (d,) = err.details
    assert d.step == 0 and d.field == field
    assert d.limit == 0.0 and d.limit_name in ("gt", "ge")
    assert "steps[0]" in d.msg and field in d.msg


def test_unknown_step_type_names_the_choices() -> None:
    err = schema_error("  - {type: launch_rocket}\n")
    (d,) = err.details
    assert d.step == 0 and "launch_rocket" in d.msg and "efficiency_map" in d.msg


def test_a_value_that_fits_no_union_member_gives_one_error() -> None:
    err = schema_error("  - {type: wait_steady, channels: [speed_rpm, sped_rpm]}\n")
    (d,) = err.details
    assert (d.step, d.field, d.value) == (0, "channels.1", "sped_rpm")


def test_strings_are_not_numbers_and_booleans_are_not_numbers() -> None:
    err = schema_error(
        "  - {type: set_point, speed_rpm: '1000'}\n  - {type: hold, duration_s: true}\n"
    )
    assert [(d.step, d.field) for d in err.details] == [(0, "speed_rpm"), (1, "duration_s")]


def test_duplicate_yaml_key_is_a_parse_error() -> None:
    with pytest.raises(SequenceParseError) as info:
        load_sequence("name: a\nname: b\nversion: 1\nsteps: []\n")
    assert "twice" in str(info.value) and "line 2" in str(info.value)


def test_a_mapping_as_a_key_is_a_parse_error() -> None:
    """``{{...}}`` (a template's braces left in) is YAML for a mapping used as a key."""
    with pytest.raises(SequenceParseError) as info:
        load_sequence(HEADER + "  - {{type: hold, duration_s: 5}}\n")
    assert "unhashable key" in str(info.value) and "line 4" in str(info.value)


def test_cross_field_rules() -> None:
    err = schema_error(
        "  - {type: set_point}\n"
        "  - {type: set_point, torque_nm: 5, speed_ramp_rpm_per_s: 100}\n"
        "  - {type: step_response, kind: torque, torque_nm: 5, speed_from_rpm: 1,"
        " speed_to_rpm: 2}\n"
        "  - type: efficiency_map\n"
        "    speeds_rpm: {start: 1000, stop: 500, step: 100}\n"
        "    torques_nm: [5, 5]\n"
        "    cooldown: {above_c: 80, below_c: 90}\n"
        "  - {type: thermal_hold, interval_s: 900, max_s: 1000}\n"
    )
    by_step = {d.step: d for d in err.details}
    assert "speed_rpm, torque_nm or both" in by_step[0].msg
    assert "speed_ramp_rpm_per_s is given but speed_rpm is not" in by_step[1].msg
    assert "a torque step needs" in by_step[2].msg
    map_fields = {d.field for d in err.details if d.step == 3}
    assert map_fields == {"speeds_rpm", "torques_nm", "cooldown"}
    msgs = {d.field: d.msg for d in err.details if d.step == 3}
    assert "stop = 500 is below start = 1000" in msgs["speeds_rpm"]
    assert "listed twice: 5" in msgs["torques_nm"]
    assert "below_c = 90 C must be below above_c = 80 C" in msgs["cooldown"]
    assert "2 x interval_s" in by_step[4].msg


def test_not_a_mapping_and_missing_file() -> None:
    with pytest.raises(SequenceSchemaError):
        parse_sequence(["not", "a", "mapping"])
    with pytest.raises(SequenceParseError) as info:
        load_sequence("/nonexistent/sequence.yaml")
    assert "/nonexistent/sequence.yaml" in str(info.value)


def test_error_hierarchy_and_json_shape() -> None:
    err = schema_error("  - {type: measure, window_s: -1}\n")
    assert isinstance(err, SequenceError)
    body = err.to_dict()
    assert body["error"] == "schema"
    assert set(body["details"][0]) == {
        "type",
        "loc",
        "step",
        "field",
        "value",
        "limit",
        "limit_name",
        "msg",
    }
    assert body["details"][0]["loc"] == ["steps", 0, "window_s"]


@pytest.mark.parametrize(
    ("step", "field"),
    [
        ("{type: hold, duration_s: 90000}", "duration_s"),
        ("{type: thermal_hold, max_s: 1000000, interval_s: 900}", "max_s"),
        ("{type: wait_steady, max_s: 86401}", "max_s"),
        (
            "{type: efficiency_map, speeds_rpm: [500], torques_nm: [10],"
            " cooldown: {above_c: 130, below_c: 100, max_s: 999999999}}",
            "cooldown.max_s",
        ),
        (
            "{type: efficiency_map, speeds_rpm: [500], torques_nm: [10], steady: {max_s: 100000}}",
            "steady.max_s",
        ),
    ],
)
def test_holds_are_at_most_a_day_and_the_error_names_field_value_and_limit(
    step: str, field: str
) -> None:
    """A typo (an hour written as 3.6e6 s) would keep a real bench busy for weeks."""
    (d,) = schema_error(f"  - {step}\n").details
    assert (d.step, d.field, d.limit, d.limit_name) == (0, field, MAX_HOLD_S, "le")
    assert d.value > MAX_HOLD_S
    assert field.split(".")[-1] in d.msg and "86400" in d.msg and f"got {d.value!r}" in d.msg


def test_windows_kept_in_memory_are_at_most_ten_minutes() -> None:
    for step in (
        "{type: measure, window_s: 601}",
        "{type: step_response, kind: torque, speed_rpm: 500, torque_from_nm: 0,"
        " torque_to_nm: 5, capture_s: 3600}",
    ):
        (d,) = schema_error(f"  - {step}\n").details
        assert (d.limit, d.limit_name) == (MAX_WINDOW_S, "le"), step


def test_a_day_long_hold_is_fine() -> None:
    seq = load_sequence(
        HEADER
        + "  - {type: set_point, speed_rpm: 500}\n"
        + f"  - {{type: hold, duration_s: {MAX_HOLD_S:g}}}\n"
        + f"  - {{type: thermal_hold, max_s: {MAX_HOLD_S:g}}}\n"
    )
    assert len(seq.steps) == 3
