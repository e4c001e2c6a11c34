"""The preview: expanded points and a bench-time estimate that follows its documented model."""

from __future__ import annotations

import math

import pytest

from sequences import format_preview, library, load_sequence, preview
from sequences.preview import TYPICAL_TRANSIENT_S, format_duration
from service.bench.port import Ratings

RATINGS = Ratings()


def test_estimate_of_a_hand_computed_sequence() -> None:
    s = load_sequence(
        "name: t\nversion: 1\nsteps:\n"
        "  - {type: set_point, speed_rpm: 1000, speed_ramp_rpm_per_s: 500,"
        " torque_nm: 10, torque_ramp_nm_per_s: 50}\n"  # max(2 s, 0.2 s) = 2 s
        "  - {type: wait_steady}\n"  # max(0.5, 1 + 1) = 2 s; at most 30 s
        "  - {type: measure, window_s: 1.5}\n"
        "  - {type: hold, duration_s: 5}\n"
        "  - {type: set_point, torque_nm: 0, torque_ramp_nm_per_s: 5}\n"  # 2 s
        "  - {type: measure}\n"  # a second point, 1 s
    )
    p = preview(s, RATINGS)
    assert TYPICAL_TRANSIENT_S == 1.0
    assert p.estimated_s == pytest.approx(2 + 2 + 1.5 + 5 + 2 + 1)
    assert p.worst_case_s == pytest.approx(2 + 30 + 1.5 + 5 + 2 + 1)
    b = p.breakdown
    assert (b.ramp_s, b.settle_s, b.measure_s, b.hold_s) == pytest.approx((4, 2, 2.5, 5))
    assert [(x.index, x.start_s, x.estimated_s) for x in p.points] == [
        (0, 0.0, pytest.approx(10.5)),
        (1, pytest.approx(10.5), pytest.approx(3.0)),
    ]
    assert p.n_measured == 2 and not p.estimate_is_lower_bound


def test_thermal_hold_estimate_is_a_lower_bound_unless_given() -> None:
    base = "name: t\nversion: 1\nsteps:\n  - {type: thermal_hold, speed_rpm: 1500, torque_nm: 25"
    p = preview(load_sequence(base + "}\n"), RATINGS)
    assert p.estimate_is_lower_bound and p.breakdown.thermal_s == 1800.0
    assert p.worst_case_s >= 4 * 3600
    p = preview(load_sequence(base + ", estimate_s: 5400}\n"), RATINGS)
    assert not p.estimate_is_lower_bound and p.breakdown.thermal_s == 5400.0
    assert "at least" in format_preview(preview(load_sequence(base + "}\n"), RATINGS))


def test_a_sequence_of_set_up_steps_only_has_no_points() -> None:
    s = load_sequence(
        "name: t\nversion: 1\nsteps:\n"
        "  - {type: set_decoupling, mode: full}\n  - {type: hold, duration_s: 5}\n"
    )
    p = preview(s, RATINGS)
    assert (p.n_points, p.points, p.estimated_s, p.breakdown.hold_s) == (0, [], 5.0, 5.0)


@pytest.mark.parametrize("name", sorted(library()))
def test_library_estimates_are_finite_and_positive(name: str) -> None:
    p = preview(library()[name], RATINGS)
    assert math.isfinite(p.estimated_s) and p.estimated_s > 0
    assert math.isfinite(p.worst_case_s) and p.worst_case_s >= p.estimated_s
    assert p.n_points == len(p.points) > 0
    assert all(x.estimated_s >= 0 for x in p.points)
    assert sum(x.estimated_s for x in p.points) == pytest.approx(p.estimated_s)
    # the preview is plain JSON
    p.model_dump_json()


def test_efficiency_map_estimate_is_minutes_not_hours() -> None:
    p = preview(library()["efficiency_map"], RATINGS)
    # 105 points x (2 s typical settling + 4 s measuring window) + ramps: about ten minutes
    assert 105 * 6.0 < p.estimated_s < 105 * 7.0
    text = format_preview(p)
    assert "105 points" in text and "estimated bench time" in text
    # the worst case says what it is: every wait at its maximum (105 waits of 30 s here)
    worst = next(line for line in text.splitlines() if "worst case" in line)
    assert f"worst case {format_duration(p.worst_case_s)}: if every wait" in worst
    assert "max_s" in worst and p.worst_case_s > p.estimated_s + 105 * 20.0
