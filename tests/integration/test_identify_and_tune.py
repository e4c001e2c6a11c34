"""``identify_and_tune.yaml`` on a realistic simulated bench (compliant shaft, delays, in-loop
speed sensing) whose decoupler starts with wrong estimates (J_M +30 %, J_DN -30 %): after the
identification and tune_decoupler, the full-decoupling shaft-torque peak-to-peak of the torque
steps is that of a bench with exact estimates (within 10 %), on the identified estimates."""

from __future__ import annotations

import pytest

from sequences import compile_sequence, library_sequence
from service.bench.simulated import SimulatedBench
from service.engine.execute import execute
from service.engine.records import MemorySink
from sim import SimParams

REALISTIC = {
    "shaft_stiffness_nm_per_rad": 3600.0,
    "shaft_damping_nm_s_per_rad": 0.6,
    "delay_m_s": 0.001,
    "delay_d_s": 0.002,
    "loop_sample_s": 0.0005,
    "speed_meas_tau_s": 0.001,
}


def _p2p(params: SimParams, seed: int) -> tuple[dict[str, float], MemorySink, SimulatedBench]:
    bench = SimulatedBench("sim-1", params, seed=seed)
    sink = MemorySink()
    with bench:
        plan = compile_sequence(library_sequence("identify_and_tune"), bench.ratings)
        outcome = execute(bench, plan, sink)
    assert outcome.state == "completed", outcome.reason
    p2p = {t.name: t.metrics["shaft_torque_p2p_nm"] for t in sink.traces if "step" in t.name}
    return p2p, sink, bench


def test_tuning_from_the_identification_restores_the_exact_estimates_shaft_torque() -> None:
    plant = SimParams.from_mapping(REALISTIC)
    wrong = SimParams.from_mapping(
        {**REALISTIC, "dec_j_m": 1.3 * plant.j_m, "dec_j_dn": 0.7 * plant.j_dn}
    )
    exact, _, _ = _p2p(plant, seed=3)
    tuned, sink, bench = _p2p(wrong, seed=3)
    for edge in ("0 -> 30", "30 -> 0"):
        ref = exact[f"before: torque step {edge} N m"]
        before = tuned[f"before: torque step {edge} N m"]
        after = tuned[f"after: torque step {edge} N m"]
        assert after == pytest.approx(ref, rel=0.10), (edge, before, after, ref)
    (tune,) = [e for e in sink.events if "decoupler_estimates" in e.data]
    est = tune.data["decoupler_estimates"]
    assert est["j_m"] == pytest.approx(plant.j_m, rel=0.02)
    assert est["j_dn"] == pytest.approx(plant.j_dn, rel=0.02)
    # the "after" steps ran on them: the bench's P21 no longer has the wrong +-30 %
    j_m, _b_m, j_dn, _b_d = bench.decoupler_estimates
    assert (j_m, j_dn) == (est["j_m"], est["j_dn"])
