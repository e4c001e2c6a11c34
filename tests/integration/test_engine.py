"""The engine on the real simulator: operator requests in every state, limit alarms and stale
data end in a safe stop, resume skips committed points, every ending passes safe_stop once."""

from __future__ import annotations

import pytest

from service.bench.simulated import SimulatedBench
from service.engine.control import RunControl
from service.engine.records import MemorySink
from service.engine.runner import Runner
from service.engine.states import RunState
from tests.engine_helpers import ScriptedControl, small_map


class CountingBench(SimulatedBench):
    """The simulated bench, counting safe stops (a fake with a counter, not a mock)."""

    safe_stops = 0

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


def states(sink: MemorySink) -> list[tuple[str, str]]:
    return [(e.data["from"], e.data["to"]) for e in sink.events if e.kind == "state"]


def test_completes_with_every_point_once(bench: CountingBench) -> None:
    outcome, sink = run(bench)
    assert outcome.state is RunState.COMPLETED and outcome.reason is None
    assert [p.index for p in sink.points] == [0, 1, 2, 3]
    assert all(p.steady for p in sink.points)
    assert bench.safe_stops == 1 and not bench.commands.enabled
    assert sink.progress_updates[-1].points_done == 4


def test_pause_takes_effect_at_the_next_point_and_resume_continues(bench: CountingBench) -> None:
    control = ScriptedControl(bench, [(0.5, lambda c: c.pause()), (30.0, lambda c: c.resume())])
    outcome, sink = run(bench, control)
    assert outcome.state is RunState.COMPLETED
    assert states(sink)[:2] == [("running", "paused"), ("paused", "running")]
    # the pause waited for point 0 to finish: it was requested during point 0's settling
    pause_t = next(e.t_s for e in sink.events if e.kind == "state")
    assert pause_t >= sink.points[0].t_end_s
    assert [p.index for p in sink.points] == [0, 1, 2, 3]
    assert bench.safe_stops == 1


def test_abort_while_running_takes_effect_within_one_block(bench: CountingBench) -> None:
    control = ScriptedControl(bench, [(1.0, lambda c: c.abort("operator saw smoke"))])
    outcome, sink = run(bench, control, block_s=0.1)
    assert outcome.state is RunState.ABORTED and outcome.reason == "operator saw smoke"
    fired = control.fired[0]
    # abort is checked before every read: no further block was read after it fired
    assert outcome.bench_time_s - fired < 10.0  # includes the safe-stop ramps
    assert len(sink.points) < 4
    assert bench.safe_stops == 1 and not bench.commands.enabled


def test_abort_while_paused(bench: CountingBench) -> None:
    control = ScriptedControl(bench, [(0.5, lambda c: c.pause()), (30.0, lambda c: c.abort())])
    outcome, sink = run(bench, control)
    assert outcome.state is RunState.ABORTED
    assert states(sink)[0] == ("running", "paused")
    assert len(sink.points) == 1
    assert bench.safe_stops == 1


def test_stop_finishes_the_current_point_then_completes(bench: CountingBench) -> None:
    control = ScriptedControl(bench, [(0.5, lambda c: c.stop())])
    outcome, sink = run(bench, control)
    assert outcome.state is RunState.COMPLETED
    assert outcome.reason is not None and "stopped by operator after 1 of 4" in outcome.reason
    assert [p.index for p in sink.points] == [0]
    assert bench.safe_stops == 1


def test_stop_while_paused(bench: CountingBench) -> None:
    control = ScriptedControl(bench, [(0.5, lambda c: c.pause()), (30.0, lambda c: c.stop())])
    outcome, sink = run(bench, control)
    assert outcome.state is RunState.COMPLETED and "stopped" in (outcome.reason or "")
    assert len(sink.points) == 1


def test_resume_when_not_paused_changes_nothing(bench: CountingBench) -> None:
    control = ScriptedControl(bench, [(0.5, lambda c: c.resume())])
    outcome, sink = run(bench, control)
    assert outcome.state is RunState.COMPLETED and len(sink.points) == 4


def test_injected_over_temperature_aborts_with_safe_stop(bench: CountingBench) -> None:
    def overheat(_: RunControl) -> None:
        bench.sim.set_temperatures(winding_c=170.0, housing_c=60.0)

    control = ScriptedControl(bench, [(2.0, overheat)])
    outcome, sink = run(bench, control)
    assert outcome.state is RunState.ABORTED
    assert outcome.reason is not None and "over_temperature_winding" in outcome.reason
    (alarm,) = [e for e in sink.events if e.kind == "limit_alarm"]
    assert alarm.data["limit"] == "over_temperature_winding"
    assert alarm.data["value"] > 155.0 and alarm.data["threshold"] == 155.0
    assert alarm.data["t_s"] >= 2.0
    assert bench.safe_stops == 1 and not bench.commands.enabled


def test_stale_data_aborts(bench: CountingBench) -> None:
    bench.inject_stale_data(after_s=2.0)
    outcome, sink = run(bench)
    assert outcome.state is RunState.ABORTED and "stale_data" in (outcome.reason or "")
    (alarm,) = [e for e in sink.events if e.kind == "limit_alarm"]
    assert 2.4 <= alarm.data["t_s"] <= 2.7  # 0.5 s of silence, judged per 0.1 s block
    assert bench.safe_stops == 1


def test_resume_skips_points_with_committed_results(bench: CountingBench) -> None:
    outcome, sink = run(bench, skip_points=frozenset({0, 1}))
    assert outcome.state is RunState.COMPLETED
    assert [p.index for p in sink.points] == [2, 3]
    assert outcome.points_done == 4
    # the skipped points' decoupling mode still applies
    assert sink.points[0].mean("speed_rpm") == pytest.approx(1000.0, abs=2.0)
