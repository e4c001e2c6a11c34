"""In-process speed of the shipped sequences, side by side with another source tree (issue 14).

``map``: ``sequences/library/efficiency_map.yaml`` run by the shipped ``Runner`` on a fresh
``SimulatedBench`` (seed 0) into a ``MemorySink``; printed as bench time over wall time (x real
time; the goal is >= 2,000x) and over the process's CPU time (steadier on a shared machine).
``hold``: ``sequences/library/temperature_rise.yaml`` the same way (the 2.5 h hold).

Each measurement runs in a child process of its own (imports done before the clock starts),
rounds alternating between this tree and ``--compare-tree DIR`` (for example the base commit,
``git worktree add --detach /tmp/perf-base main``), so both see the same machine load. The
points of both trees are compared too: same count, and the largest difference of any point's
efficiency and mean speed (equal trees give 0).

    .venv/bin/python benchmarks/in_process.py [--what map hold] [--repeat 3] [--compare-tree DIR]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAP_GOAL_X = 2000.0
SEQUENCES = {
    "map": "sequences/library/efficiency_map.yaml",
    "hold": "sequences/library/temperature_rise.yaml",
}

CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
from pathlib import Path
from sequences import compile_sequence, load_sequence
from service.bench.simulated import SimulatedBench
from service.engine.records import MemorySink
from service.engine.runner import Runner

bench = SimulatedBench("sim-1", seed=0)
steps = compile_sequence(load_sequence(Path(sys.argv[1]) / sys.argv[2]), bench.ratings).steps
sink = MemorySink()
w0, c0 = time.perf_counter(), time.process_time()
outcome = Runner(bench, list(steps), sink).run()
wall, cpu = time.perf_counter() - w0, time.process_time() - c0
print(json.dumps({
    "state": outcome.state, "bench_s": outcome.bench_time_s, "wall_s": wall, "cpu_s": cpu,
    "points": [[p.index, p.efficiency, p.mean("speed_rpm"), p.t_end_s] for p in sink.points],
}))
"""


def run_child(tree: Path, sequence: str) -> dict:
    python = tree / ".venv" / "bin" / "python"
    exe = str(python) if python.exists() else sys.executable
    out = subprocess.run(
        [exe, "-c", CHILD, str(tree), sequence], capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--what", nargs="+", choices=sorted(SEQUENCES), default=["map"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--compare-tree", type=Path, default=None)
    args = ap.parse_args()
    trees = [("this tree", ROOT)]
    if args.compare_tree is not None:
        trees.append((f"[{args.compare_tree.name}]", args.compare_tree.resolve()))
    for what in args.what:
        results: dict[str, list[dict]] = {label: [] for label, _ in trees}
        for _ in range(args.repeat):
            for label, tree in trees:
                results[label].append(run_child(tree, SEQUENCES[what]))
        print(f"{what}: {SEQUENCES[what]}, best and median of {args.repeat}")
        print(
            f"  {'tree':<22} {'bench s':>9} {'wall s':>8} {'x real':>8} {'cpu s':>8} {'x cpu':>8}"
        )
        best: dict[str, float] = {}
        for label, runs in results.items():
            bench_s = runs[0]["bench_s"]
            wall = min(r["wall_s"] for r in runs)
            cpu = min(r["cpu_s"] for r in runs)
            med = statistics.median(r["wall_s"] for r in runs)
            best[label] = wall
            print(
                f"  {label:<22} {bench_s:9.1f} {wall:8.3f} {bench_s / wall:8.0f} {cpu:8.3f} "
                f"{bench_s / cpu:8.0f}   (median wall {med:.3f} s, {runs[0]['state']})"
            )
        if len(trees) == 2:
            a, b = (results[label][0] for label, _ in trees)
            pa = {p[0]: p for p in a["points"]}
            pb = {p[0]: p for p in b["points"]}
            common = sorted(set(pa) & set(pb))
            d_eta = max((abs(pa[i][1] - pb[i][1]) for i in common), default=0.0)
            d_n = max((abs(pa[i][2] - pb[i][2]) for i in common), default=0.0)
            print(
                f"  points: {len(pa)} and {len(pb)}; largest difference: efficiency "
                f"{100 * d_eta:.4f} pp, mean speed {d_n:.4f} rpm; "
                f"wall {best[trees[1][0]] / best[trees[0][0]]:.2f}x faster than {trees[1][0]}"
            )
        if what == "map":
            x = results["this tree"][0]["bench_s"] / best["this tree"]
            verdict = "met" if x >= MAP_GOAL_X else "not met"
            print(f"  map: {x:.0f}x real time (best wall), goal >= {MAP_GOAL_X:.0f}x: {verdict}")


if __name__ == "__main__":
    main()
