"""Online plausibility on the simulated bench (issue 11): the shipped efficiency map judged point
by point against a calibration (``service.engine.plausibility``).

A calibration is made once (one ``identify`` run, seed 100). Then a campaign: the shipped
``efficiency_map`` on the unchanged bench for ``--seeds`` seeds (goal: no warning at all), then the
same map after the drive's friction B_M rose by 40 % between two runs of the campaign (goal: a
warning at the run's first operating point, naming friction). Printed: warnings per run, the
largest |residual| / threshold of the unchanged runs (the margin), and the first warning.

    .venv/bin/python benchmarks/plausibility.py [--seeds 10]
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from sequences import compile_sequence, library_sequence, load_sequence
from service.bench.simulated import SimulatedBench
from service.engine.execute import execute
from service.engine.plausibility import Plausibility
from service.engine.records import MemorySink
from sim import SimParams

IDENTIFY = "name: identify\nversion: 1\nsteps:\n  - {type: identify}\n"
FRICTION_RISE = 1.4


def calibrate(params: SimParams) -> dict[str, Any]:
    bench = SimulatedBench("sim-1", params, seed=100)
    sink = MemorySink()
    with bench:
        execute(bench, compile_sequence(load_sequence(IDENTIFY), bench.ratings), sink)
    ident = sink.points[-1].identified
    assert ident is not None
    return ident


class Margins(Plausibility):
    """Also keeps |residual| / threshold of every judged point."""

    def __init__(self, identified: dict[str, Any]) -> None:
        super().__init__(identified, 1)
        self.ratios: list[float] = []

    def judge(self, point: Any, decoupling: str) -> Any:
        v = super().judge(point, decoupling)
        if v is not None:
            self.ratios.append(abs(v.residual_nm) / v.threshold_nm)
        return v


def campaign_run(params: SimParams, seed: int, judge: Margins) -> tuple[list[Any], int]:
    bench = SimulatedBench("sim-1", params, seed=seed)
    sink = MemorySink()
    with bench:
        plan = compile_sequence(library_sequence("efficiency_map"), bench.ratings)
        outcome = execute(bench, plan, sink, plausibility=judge)
    if outcome.state != "completed":
        raise SystemExit(f"seed {seed}: {outcome.state}: {outcome.reason}")
    return [e for e in sink.events if "plausibility" in e.data], len(sink.points)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args(argv)
    plant = SimParams()
    t0 = time.monotonic()
    ident = calibrate(plant)
    print(
        f"calibration: B_M {ident['b_m']:.5g} (true {plant.b_m}), residual "
        f"{ident['residual_m_nm']:.4f} N m per {ident['block_s']:g} s row"
    )
    false_alarms = 0
    worst = 0.0
    judged = 0
    for seed in range(args.seeds):
        judge = Margins(ident)
        warnings, points = campaign_run(plant, seed, judge)
        false_alarms += len(warnings)
        judged += len(judge.ratios)
        worst = max(worst, max(judge.ratios))
        print(
            f"unchanged bench, seed {seed}: {points} points, {len(judge.ratios)} judged, "
            f"{len(warnings)} warnings, largest |residual|/threshold {max(judge.ratios):.2f}"
        )
    worn = SimParams.from_mapping({"b_m": FRICTION_RISE * plant.b_m})
    judge = Margins(ident)
    warnings, points = campaign_run(worn, args.seeds, judge)
    first = warnings[0] if warnings else None
    print(
        f"friction +{100 * (FRICTION_RISE - 1):.0f} %: {len(warnings)} of {len(judge.ratios)} "
        f"judged points warned; first at point "
        f"{first.data['point'] if first else None}: {first.message if first else '-'}"
    )
    print(f"{time.monotonic() - t0:.1f} s wall")
    ok = false_alarms == 0 and first is not None and first.data["point"] == 0
    print(
        f"false alarms: {false_alarms} over {judged} judged points of {args.seeds} maps (goal 0, "
        f"margin: largest ratio {worst:.2f} < 1); friction detected at the first point: "
        f"{'yes' if first is not None and first.data['point'] == 0 else 'NO'}: "
        f"{'ok' if ok else 'MISSED'}"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
