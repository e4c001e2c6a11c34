"""A temperature-rise hold tells an operator where it is (bench time, the current gradient, the
predicted final temperature, an ETA to equilibrium) while it runs, and keeps its heat-up curve
when it is aborted: compared with the hold run to its end on the same simulated bench."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from service import sequencing
from service.bench.simulated import SimulatedBench
from service.engine.execute import execute
from service.engine.records import MemorySink
from tests.engine_helpers import ScriptedControl


def temperature_rise(control_at: float | None = None) -> tuple[MemorySink, str]:
    """The shipped temperature rise on the simulated bench (seed 0), aborted at ``control_at``
    seconds of bench time if given."""
    bench = SimulatedBench()
    plan = sequencing.compile_document(
        sequencing.library_document("temperature_rise"), bench.ratings
    ).plan
    sink = MemorySink()
    actions = [] if control_at is None else [(control_at, lambda c: c.abort("smoke"))]
    with bench:
        outcome = execute(bench, plan, sink, control=ScriptedControl(bench, actions))
    return sink, outcome.state


@cache
def full_run() -> MemorySink:
    sink, state = temperature_rise()
    assert state == "completed"
    return sink


def test_a_thermal_hold_reports_bench_time_gradient_prediction_and_eta() -> None:
    sink = full_run()
    (curve,) = [t for t in sink.traces if t.name == "thermal_0"]
    t, temp = np.asarray(curve.columns["t_s"]), np.asarray(curve.columns["temp_c"])
    t_end = t[-1]  # the hold ended here: equilibrium by the IEC criterion
    during = [p for p in sink.progress_updates if p.thermal is not None]
    assert len(during) > 100  # one a minute of bench time over ~2.5 h
    times = [p.bench_time_s for p in during]
    assert times == sorted(times) and times[0] > 0 and times[-1] > 9000
    checked = 0
    for p in during:
        th = p.thermal
        assert th is not None
        elapsed = p.bench_time_s - t[0]
        if th["gradient_k_per_h"] is not None:
            # the current gradient: a straight line over the last 900 s of the curve itself
            last = (t > p.bench_time_s - 900.0) & (t <= p.bench_time_s)
            slope = np.polyfit(t[last], temp[last], 1)[0] * 3600.0
            assert th["gradient_k_per_h"] == pytest.approx(slope, abs=0.3)
        if th["prediction_valid"] and elapsed > 1800.0:
            # the ETA: where the hold actually ended, within 6 %
            assert p.eta_bench_s == pytest.approx(th["eta_equilibrium_s"])
            assert p.bench_time_s + th["eta_equilibrium_s"] == pytest.approx(t_end, rel=0.06)
            assert th["predicted_final_c"] == pytest.approx(temp[-1], abs=1.5)
            checked += 1
    assert checked > 80
    assert sink.progress_updates[-1].thermal is None  # after the hold: none


def test_an_aborted_hold_keeps_its_heat_up_curve() -> None:
    sink, state = temperature_rise(control_at=3700.0)
    assert state == "aborted"
    assert [t.name for t in sink.traces] == ["thermal_0_partial"]
    (partial,) = sink.traces
    assert partial.metrics["partial"] is True and partial.metrics["ended_by"] == "smoke"
    t = np.asarray(partial.columns["t_s"])
    assert 3600.0 < t[-1] <= 3710.0  # the abort is taken at the next block (a few seconds)
    # the same curve as the hold run to its end, up to the abort
    (whole,) = [c for c in full_run().traces if c.name == "thermal_0"]
    n = len(t)
    assert partial.columns["temp_c"] == whole.columns["temp_c"][:n]
    assert partial.columns["temp_c"][-1] - partial.columns["temp_c"][0] > 20.0


def test_an_aborted_step_response_keeps_its_capture_so_far() -> None:
    """Aborted 0.7 s into the first torque step's 1.5 s capture: the samples up to the abort,
    the same as the whole capture's, time from the step."""

    def step_torque(abort_at: float | None) -> MemorySink:
        bench = SimulatedBench()
        plan = sequencing.compile_document(
            sequencing.library_document("step_torque"), bench.ratings
        ).plan
        sink = MemorySink()
        actions = [] if abort_at is None else [(abort_at, lambda c: c.abort("coupling noise"))]
        with bench:
            execute(bench, plan, sink, control=ScriptedControl(bench, actions))
        return sink

    whole = step_torque(None)
    first = whole.traces[0]
    t_step = whole.points[0].t_end_s - 1.5  # the capture ends 1.5 s after the step
    sink = step_torque(t_step + 0.7)
    (partial,) = sink.traces
    assert partial.name == f"{first.name}_partial"
    assert partial.metrics == {"partial": True, "ended_by": "coupling noise", "stepped": True}
    n = len(partial.columns["t_s"])
    assert partial.columns["t_s"][0] == pytest.approx(-0.2, abs=0.002)  # pre_s before the step
    assert 0.6 < partial.columns["t_s"][-1] < 0.9
    assert partial.columns["speed_rpm"] == first.columns["speed_rpm"][:n]
