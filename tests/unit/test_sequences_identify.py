"""The ``identify`` step as data: its excitation, checked against the ratings with no bench."""

from __future__ import annotations

import pytest

from sequences import SequenceLimitError, SequenceSchemaError, compile_sequence, load_sequence
from sequences.steps import Identify, SetDecoupling
from service.bench.port import Ratings

RATINGS = Ratings()


def _seq(step: str, *more: str) -> str:
    lines = "\n".join(f"  - {s}" for s in (step, *more))
    return f"name: id\nversion: 1\nsteps:\n{lines}\n"


def test_the_excitation_runs_without_decoupling_and_the_next_point_restores_the_mode() -> None:
    plan = compile_sequence(
        load_sequence(
            _seq(
                "{type: set_decoupling, mode: full}",
                "{type: identify, speeds_rpm: [800], cycles: 2}",
                "{type: set_point, speed_rpm: 1000, torque_nm: 5}",
            )
        ),
        RATINGS,
    )
    steps = list(plan.steps)
    ident = next(s for s in steps if isinstance(s, Identify))
    i = steps.index(ident)
    assert steps[i - 1] == SetDecoupling("none")
    assert SetDecoupling("full") in steps[i + 1 :]  # the set point's point is full again
    speeds = [g.speed_rpm for g in ident.segments if g.speed_rpm is not None]
    # 800 rpm +-200 forward, then reverse; each triangle: up, down, ..., back to the speed
    assert max(speeds) == 1000 and min(speeds) == -1000
    assert speeds[:6] == [800, 1000, 600, 1000, 600, 800]
    torques = {g.torque_nm for g in ident.segments if g.torque_nm is not None}
    assert torques == {10.0, -10.0, 0.0}
    assert ident.duration_s > ident.segments[-1].at_s


def test_a_torque_step_beyond_the_power_rating_names_the_field_and_the_limit() -> None:
    with pytest.raises(SequenceLimitError) as info:
        compile_sequence(
            load_sequence(_seq("{type: identify, speeds_rpm: [1500], torque_step_nm: 40}")),
            Ratings(max_power_w=5000.0),  # 40 N m at 1700 rpm is 7.1 kW
        )
    fields = {d.field for d in info.value.details}
    assert "torque_step_nm" in fields
    assert any(d.limit_name == "ratings.max_power_w" for d in info.value.details)


def test_a_swing_through_zero_speed_is_refused() -> None:
    with pytest.raises(SequenceSchemaError, match="speed_swing_rpm"):
        load_sequence(_seq("{type: identify, speeds_rpm: [150, 1000], speed_swing_rpm: 200}"))


def test_tune_decoupler_needs_an_identify_before_it() -> None:
    with pytest.raises(SequenceLimitError, match="no identify step before it"):
        compile_sequence(load_sequence(_seq("{type: tune_decoupler}", "{type: identify}")), RATINGS)
