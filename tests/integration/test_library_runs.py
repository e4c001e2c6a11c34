"""The shipped sequences, end to end on the simulated bench: what a lab would check first."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sequences import expand, library_sequence
from service.bench.simulated import SimulatedBench
from service.engine.records import MemorySink
from service.engine.runner import Runner
from service.engine.states import RunState
from sim import SimParams, steady_state, true_efficiency


def run_library(name: str, **bench_kw: object) -> tuple[SimulatedBench, MemorySink]:
    bench = SimulatedBench("sim-lib", seed=11, **bench_kw)  # type: ignore[arg-type]
    steps = list(expand(library_sequence(name), bench.ratings))
    sink = MemorySink()
    with bench:
        outcome = Runner(bench, steps, sink).run()
    assert outcome.state is RunState.COMPLETED, outcome.reason
    return bench, sink


def test_four_quadrant_map_generating_points_have_sensible_efficiencies() -> None:
    bench, sink = run_library("efficiency_map_4q")
    params = bench.params
    gen = [p for p in sink.points if p.quadrant == "generating"]
    mot = [p for p in sink.points if p.quadrant == "motoring" and p.kind == "map"]
    assert len(gen) == len(mot) == 100
    for p in gen:
        # the dynamometer drives: shaft power flows into the drive, electrical power comes out
        assert p.p_mech_w < 0 and p.torque_target_nm is not None and p.torque_target_nm < 0
        truth = true_efficiency(
            params, p.speed_target_rpm, p.torque_target_nm, p.mean("winding_temp_c")
        )
        if p.p_elec_w < 0:  # net generation: efficiency defined, below one, close to the truth
            assert 0.0 < p.efficiency < 1.0
            assert p.efficiency == pytest.approx(float(truth), abs=0.002)
        else:  # at low power the losses exceed the shaft power: nothing comes back
            assert math.isnan(p.efficiency)
    # generating efficiency at a given point is below the motoring one (losses count twice)
    by_key = {(p.speed_target_rpm, abs(p.torque_target_nm or 0)): p for p in mot}
    high = [p for p in gen if p.speed_target_rpm == 1000 and p.torque_target_nm == -25]
    assert high and high[0].efficiency < by_key[(1000, 25)].efficiency


def test_step_torque_decoupling_cuts_the_speed_deviation() -> None:
    _, sink = run_library("step_torque")
    p2p: dict[str, list[float]] = {}
    for tr in sink.traces:
        p2p.setdefault(tr.metrics["decoupling"], []).append(tr.metrics["peak_to_peak_rpm"])
    assert set(p2p) == {"none", "p12", "full"}
    assert max(p2p["p12"]) * 3 < min(p2p["none"])
    assert max(p2p["full"]) * 3 < min(p2p["none"])
    for tr in sink.traces:  # the trace is stored with time relative to the step
        t = np.asarray(tr.columns["t_s"])
        assert t[0] < 0 < t[-1] and len(tr.columns["speed_rpm"]) == len(t)


def test_temperature_rise_reaches_the_analytic_equilibrium() -> None:
    _, sink = run_library("temperature_rise")
    (point,) = sink.points
    assert point.kind == "thermal" and point.steady
    final = steady_state(SimParams(), 1500.0, 25.0)
    # IEC 60034-1 stops at <= 2 K/h: a little below the final value, never above it
    measured = point.mean("winding_temp_c")
    assert final.winding_temp_c - 2.0 < measured < final.winding_temp_c + 0.3
    thermal = point.evidence["thermal"]
    assert thermal["reason"] == "iec60034"
    assert thermal["gradient_1_k_per_h"] <= 2.0 and thermal["gradient_2_k_per_h"] <= 2.0
    (trace,) = [t for t in sink.traces if t.name.startswith("thermal_")]
    assert len(trace.columns["t_s"]) > 1000
