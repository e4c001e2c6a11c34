"""The shipped efficiency map over CAN against the simulated bench: same efficiencies?

Expands ``sequences/library/efficiency_map.yaml`` for the bench ratings, keeps every
``--stride``-th operating point (all 100 with ``--stride 1``; the CAN bench runs in real time,
about 6 s per point), runs the same steps through the engine's ``Runner`` on the simulated bench
and on the CAN backend with the in-process emulator (profile ``--profile``), and prints the
efficiency of each point on both, the difference, and its spread.

    .venv/bin/python benchmarks/can_map.py [--profile drivebench-default] [--stride 11]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sequences import expand, library_sequence
from sequences.steps import BeginPoint, Step
from service.bench.canbus import open_can_bench
from service.bench.port import Bench
from service.bench.simulated import SimulatedBench
from service.engine.records import MemorySink
from service.engine.runner import Runner


def subset(steps: list[Step], stride: int) -> list[Step]:
    """The steps before the first point, and every ``stride``-th point's steps."""
    out: list[Step] = []
    keep = True
    n = -1
    for step in steps:
        if isinstance(step, BeginPoint):
            n += 1
            keep = n % stride == 0
        if keep or n < 0:
            out.append(step)
    return out


def run(bench: Bench, steps: list[Step]) -> tuple[dict[int, float], float, str]:
    sink = MemorySink()
    t0 = time.monotonic()
    outcome = Runner(bench, steps, sink, block_s=0.1).run()
    wall = time.monotonic() - t0
    state = outcome.state + ("" if outcome.state == "completed" else f" ({outcome.reason})")
    return {p.index: p.efficiency for p in sink.points}, wall, state


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="drivebench-default")
    ap.add_argument("--stride", type=int, default=11)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()

    with SimulatedBench("sim", seed=args.seed) as sim_bench:
        steps = subset(
            list(expand(library_sequence("efficiency_map"), sim_bench.ratings)), args.stride
        )
        labels = {s.index: s.label for s in steps if isinstance(s, BeginPoint)}
        sim_eta, sim_wall, sim_state = run(sim_bench, steps)
    with open_can_bench(args.profile, seed=args.seed) as can_bench:
        can_eta, can_wall, can_state = run(can_bench, steps)

    print(
        f"efficiency map (every {args.stride}th point of the shipped map): simulator "
        f"{sim_state} in {sim_wall:.1f} s, CAN ({args.profile}) {can_state} in {can_wall:.1f} s"
    )
    print(f"{'point':>5}  {'label':<24} {'eta sim %':>10} {'eta CAN %':>10} {'diff pp':>8}")
    diffs = []
    for idx in sorted(labels):
        a, b = sim_eta.get(idx, float("nan")), can_eta.get(idx, float("nan"))
        d = (b - a) * 100
        diffs.append(d)
        print(f"{idx:>5}  {labels[idx]:<24} {a * 100:>10.3f} {b * 100:>10.3f} {d:>8.3f}")
    arr = np.asarray(diffs)
    ok = arr[np.isfinite(arr)]
    if ok.size:
        print(
            f"difference CAN - simulator over {ok.size} points: mean {ok.mean():+.3f} pp, "
            f"std {ok.std(ddof=1) if ok.size > 1 else 0.0:.3f} pp, max |diff| "
            f"{np.abs(ok).max():.3f} pp"
        )


if __name__ == "__main__":
    main()
