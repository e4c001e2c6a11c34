"""``identify_and_tune.yaml`` on a realistic simulated bench (issue 11): the decoupler starts
with J_M +30 % and J_DN -30 %; the sequence measures the full-decoupling torque steps, identifies
the mechanics, tunes P21 from them and measures the steps again. The reference is the same plant
with exact estimates. Printed per seed: the shaft-torque peak-to-peak of each step before, after
and exact, and the goal (after within 10 % of exact); ``--figure`` draws the 0 -> 30 N m step's
shaft torque (before, after, exact) to ``docs/figures/identify_and_tune.png``.

    .venv/bin/python benchmarks/identify_and_tune.py [--seeds 3] [--figure]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from sequences import compile_sequence, library_sequence
from service.bench.simulated import SimulatedBench
from service.engine.execute import execute
from service.engine.records import MemorySink, TraceRecord
from sim import SimParams

ROOT = Path(__file__).resolve().parents[1]
FIGURE = ROOT / "docs" / "figures" / "identify_and_tune.png"
REALISTIC: dict[str, float] = {
    "shaft_stiffness_nm_per_rad": 3600.0,
    "shaft_damping_nm_s_per_rad": 0.6,
    "delay_m_s": 0.001,
    "delay_d_s": 0.002,
    "loop_sample_s": 0.0005,
    "speed_meas_tau_s": 0.001,
}
EDGES = ("0 -> 30", "30 -> 0")
GOAL_REL = 0.10


def run(params: SimParams, seed: int) -> dict[str, TraceRecord]:
    bench = SimulatedBench("sim-1", params, seed=seed)
    sink = MemorySink()
    with bench:
        plan = compile_sequence(library_sequence("identify_and_tune"), bench.ratings)
        outcome = execute(bench, plan, sink)
    if outcome.state != "completed":
        raise SystemExit(f"seed {seed}: {outcome.state}: {outcome.reason}")
    return {t.name: t for t in sink.traces}


def figure(wrong: dict[str, TraceRecord], exact: dict[str, TraceRecord]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.6))
    name = "torque step 0 -> 30 N m"
    for label, trace, style in (
        ("before (J_M +30 %, J_DN -30 %)", wrong[f"before: {name}"], "r-"),
        ("after identify + tune_decoupler", wrong[f"after: {name}"], "b-"),
        ("exact estimates", exact[f"before: {name}"], "k:"),
    ):
        c: dict[str, Any] = trace.columns
        p2p = trace.metrics["shaft_torque_p2p_nm"]
        ax.plot(c["t_s"], c["torque_nm"], style, lw=1, label=f"{label}: p2p {p2p:.2f} N m")
    ax.set_xlim(-0.05, 0.4)
    ax.set_xlabel("time from the step, s")
    ax.set_ylabel("shaft torque, N m")
    ax.set_title("full decoupling, compliant shaft 3600 N m/rad, delays 1/2 ms")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(FIGURE, dpi=110)
    print(f"wrote {FIGURE.relative_to(ROOT)}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--figure", action="store_true")
    args = ap.parse_args(argv)
    plant = SimParams.from_mapping(REALISTIC)
    wrong = SimParams.from_mapping(
        {**REALISTIC, "dec_j_m": 1.3 * plant.j_m, "dec_j_dn": 0.7 * plant.j_dn}
    )
    ok = True
    for seed in range(args.seeds):
        w, e = run(wrong, seed), run(plant, seed)
        for edge in EDGES:
            name = f"torque step {edge} N m"
            before = w[f"before: {name}"].metrics["shaft_torque_p2p_nm"]
            after = w[f"after: {name}"].metrics["shaft_torque_p2p_nm"]
            ref = e[f"before: {name}"].metrics["shaft_torque_p2p_nm"]
            good = abs(after / ref - 1.0) <= GOAL_REL
            ok &= good
            print(
                f"seed {seed} {edge:8s} N m: shaft torque p2p before {before:6.2f}, after "
                f"{after:6.2f}, exact {ref:6.2f} N m (after {100 * (after / ref - 1):+.1f} %, "
                f"before {100 * (before / ref - 1):+.1f} %): {'ok' if good else 'MISSED'}"
            )
        if args.figure and seed == 0:
            figure(w, e)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
