"""Expansion into the frozen steps: determinism, point structure, ordering, clipping, cooldown and
reference placement, and that a resumed run commands the bench exactly like an uninterrupted one."""

from __future__ import annotations

import math
from dataclasses import dataclass

from sequences import Sequence, expand, library_sequence, load_sequence, preview
from sequences.steps import (
    BeginPoint,
    Cooldown,
    Hold,
    Measure,
    SetDecoupling,
    SetPoint,
    Step,
    StepResponse,
    ThermalHold,
    WaitSteady,
)
from service.bench.port import Ratings

RATINGS = Ratings()
OMEGA = 2 * math.pi / 60


def seq(steps: str, head: str = "") -> Sequence:
    return load_sequence(f"name: t\nversion: 1\n{head}steps:\n{steps}")


def points(steps: list[Step]) -> list[list[Step]]:
    """The steps of each point, each list starting with its BeginPoint."""
    out: list[list[Step]] = []
    for s in steps:
        if isinstance(s, BeginPoint):
            out.append([s])
        elif out:
            out[-1].append(s)
    return out


def setup(steps: list[Step]) -> list[Step]:
    first = next(i for i, s in enumerate(steps) if isinstance(s, BeginPoint))
    return steps[:first]


def map_seq(
    extra: str = "", speeds: str = "[1000, 2000]", torques: str = "[10, 20, 30]"
) -> Sequence:
    return seq(
        f"  - {{type: set_decoupling, mode: p12}}\n"
        f"  - type: efficiency_map\n    speeds_rpm: {speeds}\n    torques_nm: {torques}\n{extra}"
    )


def test_expansion_is_deterministic_and_repeatable() -> None:
    for name in ("efficiency_map", "efficiency_map_4q", "step_torque", "temperature_rise"):
        s = library_sequence(name)
        first = list(expand(s, RATINGS))
        assert first == list(expand(s, RATINGS))
        assert first == list(expand(library_sequence(name), Ratings()))
        # indices are the running position of the points, 0..n-1
        begins = [x for x in first if isinstance(x, BeginPoint)]
        assert [b.index for b in begins] == list(range(len(begins)))


def test_map_point_structure_and_setup_before_the_first_point() -> None:
    steps = list(expand(map_seq("    cooldown: {above_c: 120, below_c: 90}\n"), RATINGS))
    assert setup(steps) == [SetDecoupling("p12")]
    pts = points(steps)
    assert len(pts) == 6
    for p in pts:
        begin, cool, setpoint, wait, meas = p
        assert isinstance(begin, BeginPoint) and begin.kind == "map"
        assert cool == Cooldown("winding_temp_c", 120.0, 90.0, 3600.0)
        assert isinstance(setpoint, SetPoint)
        assert (setpoint.speed_rpm, setpoint.torque_nm) == (begin.speed_rpm, begin.torque_nm)
        assert (setpoint.speed_ramp_rpm_per_s, setpoint.torque_ramp_nm_per_s) == (500.0, 50.0)
        assert isinstance(wait, WaitSteady) and isinstance(meas, Measure)


def test_default_map_criteria_are_combined_on_speed_torque_current() -> None:
    wait = next(s for s in expand(map_seq(), RATINGS) if isinstance(s, WaitSteady))
    c = wait.criteria
    assert c.method == "combined"
    assert [(x.channel, x.max_slope_per_s, x.band) for x in c.channels] == [
        ("speed_rpm", 1.0, 1.5),
        ("torque_nm", 0.05, 0.15),
        ("dc_current_a", 0.01, 0.03),
    ]
    assert (wait.min_s, wait.max_s, wait.on_timeout, c.window_s) == (0.5, 30.0, "record", 1.0)


def test_settings_are_inherited_sequence_then_step() -> None:
    s = seq(
        "  - type: efficiency_map\n    speeds_rpm: [1000]\n    torques_nm: [10]\n"
        "    steady: {max_s: 12, channels: [speed_rpm]}\n    measure: {window_s: 3}\n",
        head="steady: {max_s: 20, window_s: 2, on_timeout: fail}\nmeasure: {window_s: 2}\n",
    )
    steps = list(expand(s, RATINGS))
    wait = next(x for x in steps if isinstance(x, WaitSteady))
    meas = next(x for x in steps if isinstance(x, Measure))
    assert (wait.max_s, wait.criteria.window_s, wait.on_timeout) == (12.0, 2.0, "fail")
    assert [c.channel for c in wait.criteria.channels] == ["speed_rpm"]
    assert meas.window_s == 3.0 and meas.channels == Measure().channels


def targets(s: Sequence) -> list[tuple[float | None, float | None, str | None]]:
    return [
        (b.speed_rpm, b.torque_nm, b.quadrant)
        for b in expand(s, RATINGS)
        if isinstance(b, BeginPoint)
    ]


def test_low_torque_first_within_each_speed() -> None:
    assert targets(map_seq()) == [
        (1000.0, 10.0, "motoring"),
        (1000.0, 20.0, "motoring"),
        (1000.0, 30.0, "motoring"),
        (2000.0, 10.0, "motoring"),
        (2000.0, 20.0, "motoring"),
        (2000.0, 30.0, "motoring"),
    ]


def test_other_orders() -> None:
    tq = lambda order: [t for _, t, _ in targets(map_seq(f"    order: {order}\n"))]  # noqa: E731
    sp = lambda order: [n for n, _, _ in targets(map_seq(f"    order: {order}\n"))]  # noqa: E731
    assert tq("high_torque_first") == [30.0, 20.0, 10.0, 30.0, 20.0, 10.0]
    assert tq("serpentine") == [10.0, 20.0, 30.0, 30.0, 20.0, 10.0]
    assert tq("low_speed_first") == [10.0, 10.0, 20.0, 20.0, 30.0, 30.0]
    assert sp("low_speed_first") == [1000.0, 2000.0] * 3


def test_lists_are_sorted_and_grids_are_inclusive() -> None:
    s = map_seq(speeds="{start: 200, stop: 1000, step: 200}", torques="[30, 10]")
    got = targets(s)
    assert sorted({n or 0.0 for n, _, _ in got}) == [200.0, 400.0, 600.0, 800.0, 1000.0]
    assert [t for _, t, _ in got[:2]] == [10.0, 30.0]


def test_generating_is_negative_torque_at_positive_speed_and_reverse_flips_speed() -> None:
    s = map_seq(
        "    quadrants: [motoring, generating]\n    directions: [forward, reverse]\n",
        speeds="[1000]",
        torques="[10]",
    )
    assert targets(s) == [
        (1000.0, 10.0, "motoring"),
        (1000.0, -10.0, "generating"),
        (-1000.0, -10.0, "motoring"),
        (-1000.0, 10.0, "generating"),
    ]


def count_over_power(speeds: list[float], torques: list[float], p_max_w: float) -> int:
    return sum(1 for n in speeds for t in torques if t * n * OMEGA > p_max_w)


def test_clipping_to_11_kw_counts_the_points() -> None:
    # torques up to 60 N m on a bench rated 100 N m: only the power limit clips.
    # by hand: 11 kW allows 58.4 N m at 1800 rpm and 52.5 N m at 2000 rpm, so
    # (1800, 60), (2000, 55), (2000, 60) are clipped and the other 117 points remain
    s = map_seq(
        speeds="{start: 200, stop: 2000, step: 200}", torques="{start: 5, stop: 60, step: 5}"
    )
    p = preview(s, Ratings(max_torque_nm=100.0))
    assert p.n_points == 117
    assert [(c.speed_rpm, c.torque_nm) for c in p.clipped] == [
        (1800.0, 60.0),
        (2000.0, 55.0),
        (2000.0, 60.0),
    ]
    speeds = [200.0 * k for k in range(1, 11)]
    torques = [5.0 * k for k in range(1, 13)]
    assert count_over_power(speeds, torques, 11000.0) == 3
    for c in p.clipped:
        (r,) = c.reasons
        assert r.limit_name == "ratings.max_power_w" and r.limit == 11000.0
        assert math.isclose(r.value, c.speed_rpm * c.torque_nm * OMEGA)
    # every point kept is inside
    assert all(abs(x.torque_nm or 0) * abs(x.speed_rpm or 0) * OMEGA <= 11000.0 for x in p.points)


def test_clipping_names_every_reason() -> None:
    # on the paper's bench (52 N m) torques of 55 and 60 N m are clipped at every speed,
    # and at 2000 rpm they break the power limit as well
    s = map_seq(
        speeds="{start: 200, stop: 2000, step: 200}", torques="{start: 5, stop: 60, step: 5}"
    )
    p = preview(s, RATINGS)
    assert p.n_points == 100 and len(p.clipped) == 20
    reasons = {(c.speed_rpm, c.torque_nm): [r.limit_name for r in c.reasons] for c in p.clipped}
    assert reasons[(1000.0, 55.0)] == ["ratings.max_torque_nm"]
    assert reasons[(2000.0, 60.0)] == ["ratings.max_torque_nm", "ratings.max_power_w"]


def test_library_map_fits_11_kw_and_a_smaller_bench_clips_it() -> None:
    s = library_sequence("efficiency_map")
    full = preview(s, RATINGS)
    assert sum(1 for x in full.points if x.kind == "map") == 100 and full.clipped == []
    small = preview(s, Ratings(max_power_w=5500.0))
    speeds = [200.0 * k for k in range(1, 11)]
    torques = [5.0 * k for k in range(1, 11)]
    assert count_over_power(speeds, torques, 5500.0) == 19  # 2+3+4+5+5 from 1200 rpm up
    assert len(small.clipped) == 19
    assert sum(1 for x in small.points if x.kind == "map") == 81


def test_reference_points_at_start_every_n_and_at_end() -> None:
    s = map_seq(
        "    reference: {speed_rpm: 1500, torque_nm: 15, every_n_points: 4}\n",
        speeds="[500, 1000, 1500]",
        torques="[10, 20, 30]",
    )
    kinds = [b.kind for b in expand(s, RATINGS) if isinstance(b, BeginPoint)]
    r, m = "reference", "map"
    assert kinds == [r, m, m, m, m, r, m, m, m, m, r, m, r]
    refs = [b for b in expand(s, RATINGS) if isinstance(b, BeginPoint) and b.kind == r]
    assert {(b.speed_rpm, b.torque_nm) for b in refs} == {(1500.0, 15.0)}
    assert [b.label for b in refs] == [f"reference {k}: 1500 rpm 15 N m" for k in (1, 2, 3, 4)]


def test_reference_not_repeated_when_the_map_ends_on_one() -> None:
    s = map_seq(
        "    reference: {speed_rpm: 1500, torque_nm: 15, every_n_points: 3, at_start: false}\n"
    )
    kinds = [b.kind for b in expand(s, RATINGS) if isinstance(b, BeginPoint)]
    assert kinds == ["map"] * 3 + ["reference"] + ["map"] * 3 + ["reference"]


def test_plain_steps_group_into_points() -> None:
    s = seq(
        "  - {type: hold, duration_s: 5}\n"
        "  - {type: set_point, speed_rpm: 1000, torque_nm: 10, torque_ramp_nm_per_s: 20}\n"
        "  - {type: wait_steady}\n"
        "  - {type: measure}\n"
        "  - {type: measure, label: again}\n"
        "  - {type: set_point, speed_rpm: 1500, speed_ramp_rpm_per_s: 100}\n"
        "  - {type: thermal_hold, interval_s: 60, max_s: 600}\n"
        "  - {type: measure}\n"
    )
    steps = list(expand(s, RATINGS))
    assert setup(steps) == [SetDecoupling("none"), Hold(5.0)]
    p0, p1, p2 = points(steps)
    assert [type(x) for x in p0] == [BeginPoint, SetPoint, WaitSteady, Measure]
    # a second measure is a second point at the same commands (one record per point)
    assert [type(x) for x in p1] == [BeginPoint, SetPoint, Measure]
    assert p1[0] == BeginPoint(1, "setpoint", "again", 1000.0, 10.0, "motoring")
    assert p1[1] == SetPoint(1000.0, 10.0, None, 20.0)
    # the thermal hold makes its point a thermal one; the kept torque keeps its ramp
    assert [type(x) for x in p2] == [BeginPoint, SetPoint, ThermalHold, Measure]
    assert p2[0].kind == "thermal"  # type: ignore[union-attr]
    assert p2[1] == SetPoint(1500.0, 10.0, 100.0, 20.0)


def test_step_response_expansion() -> None:
    steps = list(expand(library_sequence("step_torque"), RATINGS))
    pts = points(steps)
    assert len(pts) == 6
    first = pts[0]
    assert [type(x) for x in first] == [BeginPoint, SetPoint, WaitSteady, StepResponse]
    sr = first[-1]
    assert isinstance(sr, StepResponse)
    assert (sr.kind, sr.from_value, sr.to_value, sr.pre_s, sr.capture_s, sr.band) == (
        "torque",
        0.0,
        30.0,
        0.2,
        1.5,
        2.0,
    )
    assert first[1] == SetPoint(1000.0, 0.0, 500.0, 50.0)
    assert all(isinstance(p[0], BeginPoint) and p[0].kind == "step" for p in pts)
    names = [p[-1].name for p in pts]  # type: ignore[union-attr]
    assert len(set(names)) == 6 and "decoupling full" in names[-1]


# --- resume: set-up, then points from k on, commands the bench like the whole run -------------


@dataclass
class Commanded:
    speed_rpm: float = 0.0
    torque_nm: float = 0.0
    mode: str = "none"


def command_trace(steps: list[Step]) -> list[tuple[int, str, float, float, str]]:
    """What the bench is commanded whenever something is waited for, measured or stepped."""
    c = Commanded()
    point = -1
    out: list[tuple[int, str, float, float, str]] = []
    for s in steps:
        if isinstance(s, BeginPoint):
            point = s.index
        elif isinstance(s, SetDecoupling):
            c.mode = s.mode
        elif isinstance(s, SetPoint):
            c.speed_rpm = c.speed_rpm if s.speed_rpm is None else s.speed_rpm
            c.torque_nm = c.torque_nm if s.torque_nm is None else s.torque_nm
        elif isinstance(s, StepResponse):
            out.append((point, "step", c.speed_rpm, c.torque_nm, c.mode))
            if s.kind == "torque":
                c.torque_nm = s.to_value
            else:
                c.speed_rpm = s.to_value
        elif isinstance(s, WaitSteady | Measure | Hold | ThermalHold):
            out.append((point, type(s).__name__, c.speed_rpm, c.torque_nm, c.mode))
    return out


def resumed(steps: list[Step], k: int) -> list[Step]:
    """The engine's resume rule: the set-up, then every point from index k on."""
    out = list(setup(steps))
    for p in points(steps):
        first = p[0]
        assert isinstance(first, BeginPoint)
        if first.index >= k:
            out += p
    return out


def test_a_resumed_run_commands_what_the_whole_run_commands() -> None:
    mixed = seq(
        "  - {type: set_decoupling, mode: p12}\n"
        "  - {type: set_point, speed_rpm: 800, torque_nm: 12}\n"
        "  - {type: set_decoupling, mode: full}\n"
        "  - {type: measure}\n"
        "  - {type: set_point, torque_nm: 20}\n"
        "  - {type: wait_steady}\n"
        "  - {type: measure}\n"
        "  - {type: set_decoupling, mode: p12}\n"
        "  - {type: set_point, speed_rpm: 1200}\n"
        "  - {type: measure}\n"
        "  - {type: step_response, kind: speed, torque_nm: 5, speed_from_rpm: 900, "
        "speed_to_rpm: 1000}\n"
        "  - {type: measure}\n"
    )
    for s in (mixed, library_sequence("step_torque"), library_sequence("step_speed")):
        steps = list(expand(s, RATINGS))
        whole = command_trace(steps)
        n = sum(isinstance(x, BeginPoint) for x in steps)
        for k in range(n):
            assert command_trace(resumed(steps, k)) == [w for w in whole if w[0] >= k]
