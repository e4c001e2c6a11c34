"""The 2.5 h temperature-rise hold in process against its floor model, side by side (issue 14).

``engine``: ``sequences/library/temperature_rise.yaml`` run by the shipped ``Runner`` on a fresh
``SimulatedBench`` into a ``MemorySink`` (the hold through the bench's window means,
``features.WindowMeans``, when nothing observes the blocks), timed around ``run()`` (wall and
CPU); ``engine, samples``: the same with a block observer (``on_block``), so every sample of the
hold is simulated (the path before issue 14).

``floor``: the issue's floor model, timed the same way: the mechanics at their analytic steady
state (``sim.steady_state``), the thermal network as an exact ZOH update per 1 s
(``sim.thermal.run_thermal``), 1 s sensor means with the noise a mean of 1,000 samples has
(sigma / sqrt(1000)), and the IEC 2 K/h check (``|gradient| + 2 standard errors <= 2 K/h`` in
both of the two last 900 s intervals, as ``ThermalEquilibrium`` judges it) from running sums,
every 10 s. It computes nothing else: no exponential prediction, no evidence, no records.

Printed: wall and CPU time of each (best of ``--repeat``, in child processes of their own,
rounds interleaved), the ratio engine / floor (goal <= 3) and the equilibrium second of each,
in bench time from the moment the load is applied (the engine's run ramps for 4.5 s before its
hold; the floor has the load from 0 s): goal within 10 s of the floor's.

    .venv/bin/python benchmarks/thermal_floor.py [--repeat 3] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GOAL_RATIO = 3.0
GOAL_SECOND_S = 10.0

ENGINE = r"""
import json, sys, time
from pathlib import Path
from sequences import compile_sequence, load_sequence
from service.bench.simulated import SimulatedBench
from service.engine.records import MemorySink
from service.engine.runner import Runner

seed, observe = int(sys.argv[1]), sys.argv[2] == "1"
bench = SimulatedBench("sim-1", seed=seed)
path = Path("sequences/library/temperature_rise.yaml")
steps = compile_sequence(load_sequence(path), bench.ratings).steps
sink = MemorySink()
runner = Runner(bench, list(steps), sink, on_block=(lambda block: None) if observe else None)
w0, c0 = time.perf_counter(), time.process_time()
outcome = runner.run()
wall, cpu = time.perf_counter() - w0, time.process_time() - c0
thermal = sink.points[0].evidence["thermal"]
print(json.dumps({"wall_s": wall, "cpu_s": cpu, "state": outcome.state,
                  "equilibrium_s": thermal["t_decision_s"]}))
"""

FLOOR = r"""
import json, math, sys, time
import numpy as np
from sim import SimParams, steady_state
from sim.noise import channel_noise
from sim.thermal import run_thermal

seed = int(sys.argv[1])
w0, c0 = time.perf_counter(), time.process_time()
p = SimParams()
ss = steady_state(p, 1500.0, 25.0, "p12")  # the mechanics at their analytic steady state
steps = 21600  # max_s of the hold
tw, _ = run_thermal(p, p.t_amb_c, p.t_amb_c, np.full(steps, ss.t_m_nm ** 2),
                    np.full(steps, ss.p_fe_w + p.p_0_w), np.full(steps, 1.0))
m = 1000  # samples per 1 s mean at 1 kHz
w = (m + 1) / (2 * m)
truth = tw[:-1] + (tw[1:] - tw[:-1]) * w
sigma = channel_noise(p)["winding_temp_c"][0] / math.sqrt(m)
y = truth + np.random.default_rng(seed).standard_normal(steps) * sigma
t = np.arange(steps) + 0.5005
# running sums: the least-squares line of any interval from five prefix sums
c = lambda a: np.concatenate(([0.0], np.cumsum(a)))
S1, St, Sy, Stt, Sty, Syy = c(np.ones(steps)), c(t), c(y), c(t * t), c(t * y), c(y * y)

def line(i0, i1):
    n = S1[i1] - S1[i0]
    st, sy = St[i1] - St[i0], Sy[i1] - Sy[i0]
    stt = Stt[i1] - Stt[i0] - st * st / n
    sty = Sty[i1] - Sty[i0] - st * sy / n
    syy = Syy[i1] - Syy[i0] - sy * sy / n
    g = sty / stt
    rss = max(syy - g * sty, 0.0)
    return g * 3600.0, math.sqrt(rss / (n - 2) / stt) * 3600.0

interval, limit, found = 900, 2.0, None
for end in range(1800, steps + 1, 10):  # the engine judges at the end of each 10 s block
    ok = True
    for i0, i1 in ((end - 2 * interval, end - interval), (end - interval, end)):
        g, se = line(i0, i1)
        ok = ok and abs(g) + 2.0 * se <= limit
    if ok:
        found = end
        break
wall, cpu = time.perf_counter() - w0, time.process_time() - c0
print(json.dumps({"wall_s": wall, "cpu_s": cpu, "state": "floor", "equilibrium_s": found}))
"""


def child(code: str, *args: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, check=True, cwd=ROOT
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    seed = str(args.seed)
    runs: dict[str, list[dict]] = {"engine": [], "engine, samples": [], "floor": []}
    for _ in range(args.repeat):
        runs["engine"].append(child(ENGINE, seed, "0"))
        runs["engine, samples"].append(child(ENGINE, seed, "1"))
        runs["floor"].append(child(FLOOR, seed))
    best = {k: (min(r["wall_s"] for r in v), min(r["cpu_s"] for r in v)) for k, v in runs.items()}
    print(f"temperature rise, seed {seed}, best of {args.repeat}")
    print(f"  {'what':<16} {'wall s':>8} {'cpu s':>8} {'/ floor':>8} {'equilibrium s':>14}")
    for k, v in runs.items():
        print(
            f"  {k:<16} {best[k][0]:8.3f} {best[k][1]:8.3f} {best[k][0] / best['floor'][0]:8.1f} "
            f"{v[0]['equilibrium_s']:14.1f}"
        )
    ratio = best["engine"][0] / best["floor"][0]
    second = abs(runs["engine"][0]["equilibrium_s"] - runs["floor"][0]["equilibrium_s"])
    print(
        f"  engine / floor {ratio:.1f}x (goal <= {GOAL_RATIO:g}: "
        f"{'met' if ratio <= GOAL_RATIO else 'not met'}); equilibrium {second:.1f} s apart "
        f"(goal <= {GOAL_SECOND_S:g}: {'met' if second <= GOAL_SECOND_S else 'not met'})"
    )


if __name__ == "__main__":
    main()
