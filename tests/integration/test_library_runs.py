"""The shipped sequences, end to end on the simulated bench: what a lab would check first."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from sequences import compile_sequence, library_sequence, library_text
from service.bench.simulated import SimulatedBench
from service.cli import main
from service.engine.execute import execute
from service.engine.records import MemorySink
from sim import SimParams, steady_state, true_efficiency


def run_library(name: str, **bench_kw: object) -> tuple[SimulatedBench, MemorySink]:
    bench = SimulatedBench("sim-lib", seed=11, **bench_kw)  # type: ignore[arg-type]
    plan = compile_sequence(library_sequence(name), bench.ratings)
    sink = MemorySink()
    with bench:
        outcome = execute(bench, plan, sink)
    assert outcome.state == "completed", outcome.reason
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


def _sim_step(tmp_path: Path, decoupling: str, start: float, end: float) -> dict[str, np.ndarray]:
    """``drivebench sim step`` for the same step: another path through the code (the simulator
    from its analytic steady state, no engine, no bench adapter)."""
    out = tmp_path / f"sim-{decoupling}-{start:g}-{end:g}.csv"
    args = ["sim", "step", "--kind", "torque", "--from", str(start), "--to", str(end)]
    args += ["--at", "0.2", "--duration", "1.7", "--speed-rpm", "1000"]
    assert main([*args, "--decoupling", decoupling, "--csv", str(out)]) == 0
    with out.open() as f:
        rows = list(csv.DictReader(f))
    cols = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
    cols["t_s"] = cols["t_s"] - 0.2  # time since the step, like the run's trace
    return cols


def test_the_shipped_torque_step_is_the_simulators_step(tmp_path: Path) -> None:
    """The shipped step_torque, as a new user runs it (``drivebench run ... --no-noise
    --json``), against ``drivebench sim step`` for the same steps. Before, the 50 N m/s approach
    ramp carried into the step: 0.3 N m 5 ms after a step to 30 N m, and 16 rpm peak-to-peak
    where the simulator's step gives 98.6 rpm."""
    seq = tmp_path / "step_torque.yaml"
    seq.write_text(library_text("step_torque"))
    report_path = tmp_path / "out.json"
    args = ["run", str(seq), "--no-noise", "--csv", str(tmp_path / "p.csv")]
    code = main([*args, "--json", str(report_path)])
    assert code == 0
    traces = json.loads(report_path.read_text())["traces"]
    assert len(traces) == 6
    for trace in traces:
        m, c = trace["metrics"], trace["columns"]
        start, end = m["from_nm"], m["to_nm"]
        t = np.asarray(c["t_s"])
        cmd = np.asarray(c["drive_torque_cmd_nm"])
        speed = np.asarray(c["speed_rpm"])
        # the command is the step 5 ms after it (within 10 % of the step)
        at_5ms = float(cmd[np.searchsorted(t, 0.005 - 1e-9)])
        assert abs(at_5ms - end) <= 0.1 * abs(end - start), (trace["name"], at_5ms)
        ref = _sim_step(tmp_path, m["decoupling"], start, end)
        after, ref_after = t >= 0, ref["t_s"] >= 0
        p2p = float(np.ptp(speed[after]))
        ref_p2p = float(np.ptp(ref["speed_rpm"][ref_after]))
        assert p2p == pytest.approx(ref_p2p, rel=0.05), trace["name"]
        assert m["peak_to_peak_rpm"] == pytest.approx(p2p)
        # the traces, sample by sample: the speed's deviation from its value before the step
        dev = speed[after] - speed[~after][-1]
        ref_dev = np.interp(t[after], ref["t_s"][ref_after], ref["speed_rpm"][ref_after])
        ref_dev = ref_dev - ref["speed_rpm"][~ref_after][-1]
        assert np.max(np.abs(dev - ref_dev)) <= 0.02 * max(ref_p2p, 1.0), trace["name"]
    by_mode = {t["metrics"]["decoupling"]: t["metrics"]["peak_to_peak_rpm"] for t in traces}
    assert by_mode["none"] > 90.0  # the paper's coupling, not a ramp's 16 rpm
