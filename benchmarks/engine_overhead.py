"""Engine overhead: ``sequences/library/efficiency_map.yaml`` end to end on the simulated bench.

Wall time of the whole map (load, expand, run with the shipped ``Runner`` into a ``MemorySink``),
and where it goes, measured three ways in one run:

1. timers: the bench is wrapped in ``TimedBench``, which times every call into the simulated
   bench (``read``, ``command``, ``safe_stop``); the engine is the rest of the run's wall
   time. Best and median of ``--repeat`` runs.
2. replay: the blocks the engine saw are recorded once, then fed again, with the same criteria,
   to fresh ``SteadyDetector``s (the blocks of each ``wait_steady``) and a fresh ``Supervisor``
   (every block), timed: the detector's and the supervisor's shares of the engine time; the
   runner (handlers, measuring, records) is what remains.
3. ``cProfile`` over one run: cumulative time of the same parts (the profiler's per-call cost
   inflates Python-heavy code; a cross-check, not the headline).

Also ``drivebench run ... --csv --json`` as a subprocess (interpreter start, imports, files).

    .venv/bin/python benchmarks/engine_overhead.py [--repeat 3] [--seed 0]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sequences import compile_sequence, load_sequence
from sequences.steps import SteadyCriteria, Step, WaitSteady
from service.bench.port import Commands, CommandUpdate, Ratings, SampleBlock
from service.bench.simulated import SimulatedBench
from service.engine.records import MemorySink
from service.engine.runner import Runner
from service.engine.steady import SteadyDetector
from service.engine.supervisor import Limits, Supervisor

ROOT = Path(__file__).resolve().parents[1]
SEQUENCE = ROOT / "sequences" / "library" / "efficiency_map.yaml"
GOAL_WALL_S = 5.0


class TimedBench:
    """The simulated bench, with the time spent inside it summed up (``sim_s``)."""

    def __init__(self, bench: SimulatedBench) -> None:
        self._bench = bench
        self.sim_s = 0.0
        self.reads = 0

    @property
    def ratings(self) -> Ratings:
        return self._bench.ratings

    @property
    def time_s(self) -> float:
        return self._bench.time_s

    @property
    def commands(self) -> Commands:
        return self._bench.commands

    @property
    def command_period_s(self) -> float:
        return self._bench.command_period_s

    def read(self, duration_s: float) -> SampleBlock:
        t0 = time.perf_counter()
        try:
            return self._bench.read(duration_s)
        finally:
            self.sim_s += time.perf_counter() - t0
            self.reads += 1

    def command(self, update: CommandUpdate) -> None:
        t0 = time.perf_counter()
        try:
            self._bench.command(update)
        finally:
            self.sim_s += time.perf_counter() - t0

    def safe_stop(self) -> None:
        t0 = time.perf_counter()
        try:
            self._bench.safe_stop()
        finally:
            self.sim_s += time.perf_counter() - t0

    def close(self) -> None:
        self._bench.close()


class RecordingRunner(Runner):
    """The shipped runner, keeping every block it read and, per ``wait_steady``, its blocks."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.blocks: list[SampleBlock] = []
        self.waits: list[tuple[SteadyCriteria, list[SampleBlock]]] = []
        self._wait: list[SampleBlock] | None = None

    def _read(self, duration_s: float) -> SampleBlock:
        block = super()._read(duration_s)
        self.blocks.append(block)
        if self._wait is not None:
            self._wait.append(block)
        return block

    def _wait_steady(self, step: WaitSteady) -> None:
        self._wait = []
        try:
            super()._wait_steady(step)
        finally:
            self.waits.append((step.criteria, self._wait))
            self._wait = None


def load_steps() -> list[Step]:
    return list(compile_sequence(load_sequence(SEQUENCE), SimulatedBench("ratings").ratings).steps)


def timed_run(seed: int) -> tuple[float, float, int, float, float]:
    """(wall s including load and expand, time in the simulated bench s, reads, bench time s,
    load and expand s)."""
    t0 = time.perf_counter()
    steps = load_steps()
    t_load = time.perf_counter() - t0
    sim = SimulatedBench("sim-overhead", seed=seed)
    bench = TimedBench(sim)
    try:
        outcome = Runner(bench, steps, MemorySink()).run()  # type: ignore[arg-type]
    finally:
        bench.close()
    wall = time.perf_counter() - t0
    if outcome.points_done != outcome.points_total:
        raise SystemExit(f"run ended {outcome.state.value}: {outcome.reason}")
    return wall, bench.sim_s, bench.reads, outcome.bench_time_s, t_load


def replay(seed: int) -> tuple[float, float, int, int]:
    """(detector s, supervisor s, blocks judged by detectors, blocks supervised)."""
    sim = SimulatedBench("sim-overhead", seed=seed)
    with sim:
        runner = RecordingRunner(sim, load_steps(), MemorySink())
        runner.run()
    t0 = time.perf_counter()
    n_det = 0
    for criteria, blocks in runner.waits:
        det = SteadyDetector(criteria)
        for b in blocks:
            det.update(b)
        n_det += len(blocks)
    t_det = time.perf_counter() - t0
    sup = Supervisor(Limits.from_ratings(sim.ratings))
    t0 = time.perf_counter()
    for b in runner.blocks:
        sup.check(b)
    t_sup = time.perf_counter() - t0
    return t_det, t_sup, n_det, len(runner.blocks)


PROFILED = {
    "simulated bench (read, command, safe_stop)": (
        "simulated.py",
        # BenchBase.read/command call these; safe_stop = command + _advance_until
        ("_read", "_applied", "_advance_until"),
    ),
    "steady detector (SteadyDetector.update)": ("steady.py", ("update",)),
    "supervisor (Supervisor.check)": ("supervisor.py", ("check",)),
}


def profiled(seed: int) -> tuple[float, dict[str, float]]:
    steps = load_steps()
    sim = SimulatedBench("sim-overhead", seed=seed)
    prof = cProfile.Profile()
    with sim:
        runner = Runner(sim, steps, MemorySink())
        prof.enable()
        runner.run()
        prof.disable()
    stats = pstats.Stats(prof, stream=io.StringIO())
    raw: dict[tuple[str, int, str], Any] = stats.stats  # type: ignore[attr-defined]
    total = max(v[3] for k, v in raw.items() if k[2] == "run" and k[0].endswith("runner.py"))
    parts = {}
    for label, (file, names) in PROFILED.items():
        parts[label] = sum(v[3] for k, v in raw.items() if k[0].endswith(file) and k[2] in names)
    return total, parts


def cli_run() -> float:
    exe = Path(sys.executable).with_name("drivebench")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        proc = subprocess.run(
            [str(exe), "run", str(SEQUENCE), "--csv", f"{tmp}/map.csv", "--json", f"{tmp}/m.json"],
            capture_output=True,
            text=True,
            check=False,
        )
        wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"drivebench run failed: {proc.stderr}")
    return wall


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    runs = [timed_run(args.seed) for _ in range(args.repeat)]
    walls = [r[0] for r in runs]
    best = min(runs, key=lambda r: r[0])
    wall, sim_s, reads, bench_s, load_s = best
    engine_s = wall - sim_s
    print(
        f"{SEQUENCE.relative_to(ROOT)} on the simulated bench (seed {args.seed}): "
        f"{bench_s:.0f} s of bench time, {reads} blocks read"
    )
    print(
        f"1. wall time (load + expand + run), {args.repeat} runs: best {min(walls):.2f} s, "
        f"median {statistics.median(walls):.2f} s, worst {max(walls):.2f} s "
        f"(goal < {GOAL_WALL_S:g} s: {'met' if min(walls) < GOAL_WALL_S else 'NOT MET'}); "
        f"{bench_s / wall:.0f} x real time"
    )
    print(
        f"   in the simulated bench {sim_s:.2f} s ({100 * sim_s / wall:.0f} %), "
        f"engine and the rest {engine_s:.2f} s ({100 * engine_s / wall:.0f} %), "
        f"{1e6 * engine_s / reads:.0f} us of engine per block"
    )
    t_det, t_sup, n_det, n_sup = replay(args.seed)
    runner_s = engine_s - t_det - t_sup - load_s
    print(
        f"2. replay of the same blocks: steady detector {t_det:.3f} s "
        f"({100 * t_det / wall:.1f} % of the wall time; {1e6 * t_det / n_det:.0f} us per block, "
        f"{n_det} blocks), supervisor {t_sup:.3f} s ({100 * t_sup / wall:.1f} %; "
        f"{1e6 * t_sup / n_sup:.0f} us per block, {n_sup} blocks); load and expand "
        f"{load_s:.3f} s ({100 * load_s / wall:.1f} %); runner, measuring and records (the rest) "
        f"{runner_s:.3f} s ({100 * runner_s / wall:.1f} %)"
    )
    total, parts = profiled(args.seed)
    print(f"3. cProfile of one run ({total:.2f} s under the profiler), cumulative share of run():")
    for label, t in parts.items():
        print(f"   {label:<50} {t:6.2f} s  {100 * t / total:5.1f} %")
    rest = total - sum(parts.values())
    print(f"   {'runner and the rest':<50} {rest:6.2f} s  {100 * rest / total:5.1f} %")
    cli = cli_run()
    print(f"4. drivebench run ... --csv --json as a subprocess: {cli:.2f} s wall")
    return 0 if min(walls) < GOAL_WALL_S else 1


if __name__ == "__main__":
    sys.exit(main())
