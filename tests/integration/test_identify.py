"""``identify`` on the simulated bench: the excitation runs through the engine, the fit finds
the simulator's own parameters (other than the defaults), and ``tune_decoupler`` hands them to
the bench's decoupler."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest

from sequences import compile_sequence, load_sequence
from sequences.steps import Identify
from service.bench.features import DecouplerTuning
from service.bench.port import CommandUpdate, SampleBlock
from service.bench.simulated import SimulatedBench
from service.cli import main
from service.engine import identification
from service.engine.execute import execute
from service.engine.records import MemorySink
from sim import SimParams

#: not the defaults (0.042 / 0.042 + 0.013 / 0.003 / 0.005)
PARAMS = {"j_m": 0.031, "j_d": 0.06, "j_n": 0.01, "b_m": 0.0045, "b_d": 0.0032}
SEQ = """
name: identify-and-tune
version: 1
steps:
  - {type: identify, speeds_rpm: [600, 1200], cycles: 2}
  - {type: tune_decoupler}
"""


def _run(params: SimParams, seed: int) -> tuple[SimulatedBench, MemorySink]:
    bench = SimulatedBench("sim-1", params, seed=seed)
    sink = MemorySink()
    with bench:
        outcome = execute(bench, compile_sequence(load_sequence(SEQ), bench.ratings), sink)
    assert outcome.state == "completed", outcome.reason
    return bench, sink


def test_identify_finds_the_simulators_parameters_and_tunes_its_decoupler() -> None:
    params = SimParams.from_mapping(PARAMS)
    bench, sink = _run(params, seed=4)
    (point,) = sink.points
    assert point.kind == "identify"
    r = point.identified
    assert r is not None
    truth = {"j_m": params.j_m, "j_dn": params.j_dn, "b_m": params.b_m, "b_d": params.b_d}
    for key, true in truth.items():
        assert r[key] == pytest.approx(true, rel=0.03), key
        lo, hi = r[f"{key}_ci95"]
        assert lo < r[key] < hi
    assert r["residual_nm"] < 0.2  # the sensors' noise is 0.05 N m per sample
    assert "resonance_hz" not in r  # a rigid shaft does not ring
    # the decoupler now holds the identified values, not the plant's (no exact match)
    assert isinstance(bench, DecouplerTuning)
    j_m, b_m, j_dn, b_d = bench.decoupler_estimates
    assert (j_m, b_m, j_dn, b_d) == (r["j_m"], max(r["b_m"], 0.0), r["j_dn"], r["b_d"])
    assert any("decoupler tuned" in e.message for e in sink.events)
    # the excitation went in both directions, within the ratings
    (trace,) = sink.traces
    speeds = trace.columns["speed_cmd_rpm"]  # means over 10 samples
    assert max(speeds) == pytest.approx(1400.0, abs=10) and min(speeds) == pytest.approx(
        -1400.0, abs=10
    )


def test_drivebench_run_json_shows_the_identified_values(tmp_path: Path) -> None:
    seq = tmp_path / "id.yaml"
    seq.write_text(SEQ)
    params = tmp_path / "params.json"
    params.write_text(json.dumps(PARAMS))
    js = tmp_path / "run.json"
    assert main(["run", str(seq), "--params", str(params), "--json", str(js), "--no-progress"]) == 0
    report = json.loads(js.read_text())
    ident = report["identified"]
    assert ident == report["points"][0]["identified"]
    assert ident["j_m"] == pytest.approx(PARAMS["j_m"], rel=0.03)
    assert len(ident["j_dn_ci95"]) == 2


def test_a_transducer_offset_goes_into_the_constants_not_into_j_and_b() -> None:
    """The same recorded excitation with 0.7 N m added to the shaft torque: J and B unchanged,
    the drive side's constant -0.7 N m and the dynamometer side's +0.7 N m (T_sh enters eq. (1)
    with a minus sign and eq. (2) with a plus)."""
    bench = SimulatedBench("sim-1", SimParams.from_mapping(PARAMS), seed=2)
    plan = compile_sequence(load_sequence(SEQ), bench.ratings)
    step = next(s for s in plan.steps if isinstance(s, Identify))
    bench.command(CommandUpdate(enabled=True, decoupling="none"))

    def blocks(total_s: float, block_s: float) -> Iterator[SampleBlock]:
        end = bench.time_s + total_s
        while end - bench.time_s > 1e-9:
            yield bench.read(min(block_s, end - bench.time_s))

    with bench:
        run = identification.run_excitation(step, bench, blocks, 0.1)
    plain = identification.fit(step, run)
    shifted_block = replace(
        run.block, channels={**run.block.channels, "torque_nm": run.block["torque_nm"] + 0.7}
    )
    shifted = identification.fit(step, replace(run, block=shifted_block))
    for key in ("j_m", "j_dn", "b_m", "b_d"):
        assert shifted[key] == pytest.approx(plain[key], rel=1e-6), key
    assert shifted["offset_m_nm"] - plain["offset_m_nm"] == pytest.approx(-0.7, abs=1e-6)
    assert shifted["offset_d_nm"] - plain["offset_d_nm"] == pytest.approx(0.7, abs=1e-6)
