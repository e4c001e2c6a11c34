"""Per stored point through the service's sink: PostgreSQL against SQLite, side by side (issue 14).

The shipped efficiency map (``sequences/library/efficiency_map.yaml``) is run once on the
simulated bench; every record the engine hands its sink (points, events, progress, traces) is
kept in order. Each round replays that stream through the worker's sink (``RunSink``, as a run in
``drivebench serve`` stores it) into a fresh database per backend, a run queued in it as the API
queues one; the rounds alternate backends, and within a backend the two ways of storing:

* ``per point``: what the service does now: a point commits with the events and progress that
  came before it, in one transaction (``DbSink(hold=True)``);
* ``per record``: every record in a transaction of its own (``DbSink(hold=False)``), as before.

Printed per backend and mode: wall ms per stored point (median and best of the rounds; the time
spent in the sink's calls over the run, divided by its points), transactions per point (commits
counted on the engine), and the ratio PostgreSQL / SQLite per mode (the goal: <= 1.3 for the
service's way). PostgreSQL is the test server (``DRIVEBENCH_TEST_POSTGRES_URL``, a schema of its
own per round, dropped after); SQLite is a file in a temporary directory (``synchronous=FULL``,
as drivebench opens it).

    .venv/bin/python benchmarks/store_points.py [--rounds 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy import event

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sequences import compile_sequence, load_sequence  # noqa: E402
from service.bench.simulated import SimulatedBench  # noqa: E402
from service.engine.records import EventRecord, PointRecord, Progress, TraceRecord  # noqa: E402
from service.engine.runner import Runner  # noqa: E402
from service.store import Repository, connect  # noqa: E402
from service.store.sink import DbSink  # noqa: E402
from service.store.testing import fresh_database  # noqa: E402
from service.worker.sink import RunSink  # noqa: E402
from tests.store_helpers import queued_run  # noqa: E402

SEQUENCE = ROOT / "sequences" / "library" / "efficiency_map.yaml"
GOAL = 1.3

Record = tuple[str, Any]


class Recorder:
    """A sink that keeps every record in the order it came."""

    def __init__(self) -> None:
        self.records: list[Record] = []

    def point(self, record: PointRecord) -> None:
        self.records.append(("point", record))

    def trace(self, record: TraceRecord) -> None:
        self.records.append(("trace", record))

    def event(self, record: EventRecord) -> None:
        self.records.append(("event", record))

    def progress(self, progress: Progress) -> None:
        self.records.append(("progress", progress))


def map_records() -> tuple[list[Record], Any]:
    bench = SimulatedBench("sim-1", seed=0)
    try:
        steps = compile_sequence(load_sequence(SEQUENCE), bench.ratings).steps
        recorder = Recorder()
        Runner(bench, list(steps), recorder).run()
        return recorder.records, bench.ratings
    finally:
        bench.close()


def one_round(
    backend: str, mode: str, records: list[Record], ratings: Any, directory: Path
) -> tuple[float, float]:
    """(wall ms per stored point, commits per point) for one replay into a fresh database."""
    with fresh_database(backend, directory) as url:
        engine, sessions = connect(url)
        try:
            repo = Repository(sessions)
            repo.upsert_bench("sim-1", "sim", {"ratings": ratings.model_dump()})
            run_id = queued_run(repo, points_total=sum(k == "point" for k, _ in records))
            sink = RunSink(repo, run_id)
            if mode == "per record":
                sink._db = DbSink(repo, run_id, hold=False)  # the sink as it was before
            commits = [0]

            def count(_conn: object) -> None:
                commits[0] += 1

            event.listen(engine, "commit", count)
            calls: dict[str, Callable[[Any], None]] = {
                "point": sink.point,
                "trace": sink.trace,
                "event": sink.event,
                "progress": sink.progress,
            }
            t0 = time.perf_counter()
            for kind, record in records:
                calls[kind](record)
            sink.flush()
            wall_s = time.perf_counter() - t0
            event.remove(engine, "commit", count)
            n_points = len(repo.list_points(run_id))
            return 1e3 * wall_s / n_points, commits[0] / n_points
        finally:
            engine.dispose()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    records, ratings = map_records()
    kinds = {k: sum(1 for kk, _ in records if kk == k) for k in ("point", "event", "progress")}
    print(
        f"{SEQUENCE.relative_to(ROOT)}: {kinds['point']} points, {kinds['event']} events, "
        f"{kinds['progress']} progress updates"
    )
    modes = ("per point", "per record")
    backends = ("sqlite", "postgresql")
    ms: dict[tuple[str, str], list[float]] = {(b, m): [] for b in backends for m in modes}
    tx: dict[tuple[str, str], float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.rounds):
            for mode in modes:
                for backend in backends:
                    per_point_ms, commits = one_round(backend, mode, records, ratings, Path(tmp))
                    ms[backend, mode].append(per_point_ms)
                    tx[backend, mode] = commits
    print(f"\n{'backend':<11} {'mode':<11} {'median ms/pt':>12} {'best':>7} {'tx/pt':>6}")
    for mode in modes:
        for backend in backends:
            values = ms[backend, mode]
            print(
                f"{backend:<11} {mode:<11} {statistics.median(values):12.2f} "
                f"{min(values):7.2f} {tx[backend, mode]:6.2f}"
            )
    print()
    for mode in modes:
        ratio = statistics.median(ms["postgresql", mode]) / statistics.median(ms["sqlite", mode])
        best = min(ms["postgresql", mode]) / min(ms["sqlite", mode])
        verdict = "met" if ratio <= GOAL else "not met"
        print(
            f"{mode}: PostgreSQL / SQLite {ratio:.2f} (medians), {best:.2f} (best); "
            f"goal <= {GOAL}: {verdict}" + ("" if mode == "per point" else " (the old way)")
        )
    per_point = statistics.median(ms["postgresql", "per point"])
    per_record = statistics.median(ms["postgresql", "per record"])
    print(f"PostgreSQL per record / per point: {per_record / per_point:.2f}")


if __name__ == "__main__":
    main()
