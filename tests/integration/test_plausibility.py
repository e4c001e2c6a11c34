"""Online plausibility: measured points against the bench's calibration. An unchanged bench
raises no warning; after the drive's friction rose by 40 % the first point warns, naming the
friction and about the rise it implies (B_M' = B_M - r / omega, eq. (1) at steady state)."""

from __future__ import annotations

import re
from typing import Any

import pytest

from sequences import compile_sequence, load_sequence
from service.bench.simulated import SimulatedBench
from service.engine.execute import execute
from service.engine.plausibility import Plausibility
from service.engine.records import EventRecord, MemorySink
from sim import SimParams

IDENTIFY = "name: identify\nversion: 1\nsteps:\n  - {type: identify, cycles: 2}\n"
MAP = """
name: small-map
version: 1
steps:
  - {type: set_decoupling, mode: p12}
  - {type: efficiency_map, speeds_rpm: [600, 1200, 1800], torques_nm: [10, 40],
     quadrants: [motoring, generating]}
"""


@pytest.fixture(scope="module")
def calibration() -> dict[str, Any]:
    bench = SimulatedBench("sim-1", SimParams(), seed=50)
    sink = MemorySink()
    with bench:
        execute(bench, compile_sequence(load_sequence(IDENTIFY), bench.ratings), sink)
    ident = sink.points[-1].identified
    assert ident is not None
    return ident


def _warnings(params: SimParams, seed: int, ident: dict[str, Any]) -> list[EventRecord]:
    bench = SimulatedBench("sim-1", params, seed=seed)
    sink = MemorySink()
    with bench:
        plan = compile_sequence(load_sequence(MAP), bench.ratings)
        outcome = execute(bench, plan, sink, plausibility=Plausibility(ident, 1))
    assert outcome.state == "completed", outcome.reason
    assert len(sink.points) == 12
    return [e for e in sink.events if "plausibility" in e.data]


@pytest.mark.parametrize("seed", [0, 1])
def test_an_unchanged_bench_raises_no_warning(calibration: dict[str, Any], seed: int) -> None:
    assert _warnings(SimParams(), seed, calibration) == []


def test_a_friction_rise_of_40_percent_warns_at_the_first_point(
    calibration: dict[str, Any],
) -> None:
    worn = SimParams.from_mapping({"b_m": 1.4 * SimParams().b_m})
    warnings = _warnings(worn, 0, calibration)
    first = warnings[0]
    assert first.data["point"] == 0
    assert first.kind == "plausibility" and first.message.startswith("plausibility warning:")
    found = re.search(r"friction up (\d+) %", first.message)
    assert found is not None, first.message
    assert 30 <= int(found.group(1)) <= 50
    # the residual is the viscous torque the extra friction takes: -0.4 B_M omega
    speed = 600.0 * 2 * 3.141592653589793 / 60
    assert first.data["plausibility"]["residual_nm"] == pytest.approx(
        -0.4 * 0.003 * speed, rel=0.25
    )
