"""The engine on the real simulator: operator requests in every state, limit alarms and stale
data end in a safe stop, resume skips committed points, every ending passes safe_stop once."""

from __future__ import annotations

import pytest

from sequences.steps import BeginPoint, Hold, SetDecoupling, SetPoint, Step
from service.bench.port import KEEP, BenchError, CommandUpdate, SampleBlock
from service.bench.simulated import SimulatedBench
from service.engine.control import RunControl
from service.engine.records import MemorySink
from service.engine.runner import Runner
from tests.engine_helpers import ScriptedControl, point_steps, small_map


class CountingBench(SimulatedBench):
    """The simulated bench, counting safe stops and recording when each read started (a fake
    with counters, not a mock); ``fail_reads`` makes reads raise as a broken link would."""

    safe_stops = 0
    fail_reads = False

    def __init__(self, *args: object, **kw: object) -> None:
        super().__init__(*args, **kw)  # type: ignore[arg-type]
        self.read_starts: list[float] = []
        self.decouplings: list[tuple[float, str]] = []  # (bench time, mode) commanded

    def command(self, update: CommandUpdate) -> None:
        if update.decoupling is not KEEP:
            self.decouplings.append((self.time_s, update.decoupling))
        super().command(update)

    def read(self, duration_s: float) -> SampleBlock:
        if self.fail_reads:
            raise BenchError("link to the bench lost")
        self.read_starts.append(self.time_s)
        return super().read(duration_s)

    def safe_stop(self) -> None:
        self.safe_stops += 1
        super().safe_stop()


@pytest.fixture
def bench() -> CountingBench:
    return CountingBench("sim-test", seed=3)


def run(bench: CountingBench, control: RunControl | None = None, **kw: object):
    sink = MemorySink()
    outcome = Runner(bench, small_map(), sink, control=control, **kw).run()  # type: ignore[arg-type]
    return outcome, sink


def reported(control: ScriptedControl) -> list[str]:
    return [what for what, _t in control.reported]


def test_completes_with_every_point_once(bench: CountingBench) -> None:
    outcome, sink = run(bench)
    assert outcome.state == "completed" and outcome.reason == "all 4 points done"
    assert [p.index for p in sink.points] == [0, 1, 2, 3]
    assert all(p.steady for p in sink.points)
    assert bench.safe_stops == 1 and not bench.commands.enabled
    assert sink.progress_updates[-1].points_done == 4


def test_pause_takes_effect_at_the_next_point_and_resume_continues(bench: CountingBench) -> None:
    control = ScriptedControl(bench, [(0.5, lambda c: c.pause()), (30.0, lambda c: c.resume())])
    outcome, sink = run(bench, control)
    assert outcome.state == "completed"
    assert reported(control) == ["paused", "resumed"]
    # the pause waited for point 0 to finish: it was requested during point 0's settling
    pause_t = control.reported[0][1]
    assert pause_t >= sink.points[0].t_end_s
    assert [p.index for p in sink.points] == [0, 1, 2, 3]
    assert bench.safe_stops == 1


def test_abort_while_running_takes_effect_within_one_block(bench: CountingBench) -> None:
    control = ScriptedControl(bench, [(1.0, lambda c: c.abort("operator saw smoke"))])
    outcome, sink = run(bench, control, block_s=0.1)
    assert outcome.state == "aborted" and outcome.reason == "operator saw smoke"
    fired = control.fired[0]
    # abort is checked before every read: no block was read after it fired
    assert not [t for t in bench.read_starts if t >= fired]
    assert max(bench.read_starts) > fired - 0.1 - 1e-9  # it fired within the last block read
    assert len(sink.points) < 4
    assert bench.safe_stops == 1 and not bench.commands.enabled


def test_abort_while_paused(bench: CountingBench) -> None:
    control = ScriptedControl(bench, [(0.5, lambda c: c.pause()), (30.0, lambda c: c.abort())])
    outcome, sink = run(bench, control)
    assert outcome.state == "aborted"
    assert reported(control) == ["paused"]  # never resumed: aborted while paused
    assert len(sink.points) == 1
    assert bench.safe_stops == 1


def test_stop_finishes_the_current_point_then_completes(bench: CountingBench) -> None:
    control = ScriptedControl(bench, [(0.5, lambda c: c.stop())])
    outcome, sink = run(bench, control)
    assert outcome.state == "completed"
    assert outcome.reason is not None and "stopped by operator after 1 of 4" in outcome.reason
    assert [p.index for p in sink.points] == [0]
    assert bench.safe_stops == 1


def test_stop_while_paused(bench: CountingBench) -> None:
    control = ScriptedControl(bench, [(0.5, lambda c: c.pause()), (30.0, lambda c: c.stop())])
    outcome, sink = run(bench, control)
    assert outcome.state == "completed" and "stopped" in (outcome.reason or "")
    assert len(sink.points) == 1


def test_resume_when_not_paused_changes_nothing(bench: CountingBench) -> None:
    control = ScriptedControl(bench, [(0.5, lambda c: c.resume())])
    outcome, sink = run(bench, control)
    assert outcome.state == "completed" and len(sink.points) == 4


def test_injected_over_temperature_aborts_with_safe_stop(bench: CountingBench) -> None:
    def overheat(_: RunControl) -> None:
        bench.sim.set_temperatures(winding_c=170.0, housing_c=60.0)

    control = ScriptedControl(bench, [(2.0, overheat)])
    outcome, sink = run(bench, control)
    assert outcome.state == "aborted"
    assert outcome.reason is not None and "over_temperature_winding" in outcome.reason
    (alarm,) = [e for e in sink.events if e.kind == "limit_alarm"]
    assert alarm.data["limit"] == "over_temperature_winding"
    assert alarm.data["value"] > 155.0 and alarm.data["threshold"] == 155.0
    assert alarm.data["t_s"] >= 2.0
    assert bench.safe_stops == 1 and not bench.commands.enabled


def test_stale_data_aborts(bench: CountingBench) -> None:
    bench.inject_stale_data(after_s=2.0)
    outcome, sink = run(bench)
    assert outcome.state == "aborted" and "stale_data" in (outcome.reason or "")
    (alarm,) = [e for e in sink.events if e.kind == "limit_alarm"]
    assert 2.4 <= alarm.data["t_s"] <= 2.7  # 0.5 s of silence, judged per 0.1 s block
    assert bench.safe_stops == 1


def test_resume_skips_points_with_committed_results(bench: CountingBench) -> None:
    outcome, sink = run(bench, skip_points=frozenset({0, 1}))
    assert outcome.state == "completed"
    assert [p.index for p in sink.points] == [2, 3]
    assert outcome.points_done == 4
    assert sink.points[0].mean("speed_rpm") == pytest.approx(1000.0, abs=2.0)


def test_resume_goes_straight_to_the_first_point_without_a_result() -> None:
    bench = CountingBench("sim-test", seed=3)
    steps: list[Step] = [SetDecoupling("none")]
    for i, (speed, torque) in enumerate([(500, 10), (1500, 40), (800, 20), (1200, 30)]):
        pts = point_steps(i, speed, torque)
        if i == 1:
            pts.insert(1, SetDecoupling("full"))
        steps += pts
    sink = MemorySink()
    outcome = Runner(bench, steps, sink, skip_points=frozenset({0, 1, 2})).run()
    assert outcome.state == "completed"
    assert [p.index for p in sink.points] == [3]
    # not driven through the skipped points: one ramp (0 -> 1200 rpm at 2000 rpm/s) and settling
    assert sink.points[0].t_start_s < 1.0 and sink.points[0].t_end_s < 10.0
    # the decoupling mode a skipped point left behind applies to the point that is measured
    measured_from = sink.points[0].t_start_s
    assert [m for t, m in bench.decouplings if t <= measured_from][-1] == "full"


def test_a_failure_while_paused_ends_failed_from_paused(bench: CountingBench) -> None:
    def break_link(_: RunControl) -> None:
        bench.fail_reads = True

    control = ScriptedControl(bench, [(0.5, lambda c: c.pause()), (20.0, break_link)])
    outcome, _ = run(bench, control)
    assert outcome.state == "failed" and "link to the bench lost" in (outcome.reason or "")
    assert reported(control) == ["paused"]
    assert bench.safe_stops == 1


def test_abort_during_a_hold_lands_within_one_hold_block(bench: CountingBench) -> None:
    steps: list[Step] = [
        BeginPoint(index=0, kind="setpoint", label="soak", speed_rpm=1000.0, torque_nm=20.0),
        SetPoint(speed_rpm=1000.0, torque_nm=20.0, speed_ramp_rpm_per_s=2000.0),
        Hold(duration_s=3600.0),
    ]
    control = ScriptedControl(bench, [(600.0, lambda c: c.abort("enough"))])
    sink = MemorySink()
    outcome = Runner(bench, steps, sink, control=control).run()
    assert outcome.state == "aborted" and outcome.reason == "enough"
    assert not [t for t in bench.read_starts if t >= control.fired[0]]
    assert control.fired[0] < 600.0 + bench.hold_block_s + 1e-6


def test_a_long_thermal_hold_reads_long_blocks_from_a_fast_simulator(bench: CountingBench) -> None:
    from sequences import compile_sequence, library_sequence
    from service.engine.execute import execute

    plan = compile_sequence(library_sequence("temperature_rise"), bench.ratings)
    outcome = execute(bench, plan, MemorySink())
    assert outcome.state == "completed" and outcome.bench_time_s > 7200.0
    # 10 s blocks during the hold: about a thousand reads for 2.5 hours, not 25 000
    assert len(bench.read_starts) < outcome.bench_time_s / bench.hold_block_s + 500
