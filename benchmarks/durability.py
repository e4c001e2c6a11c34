"""What ``synchronous=FULL`` costs a run on SQLite, measured against ``NORMAL`` side by side.

The points of the shipped efficiency map (``sequences/library/efficiency_map.yaml``, run once on
the simulated bench into memory) are committed one transaction per point, as the worker commits
them, into a fresh SQLite file per round; rounds alternate ``FULL`` (what drivebench uses) and
``NORMAL`` (what it used before issue 9) so both see the same machine load. Printed: ms per
point commit (median, p95) per mode, the ratio, and the fsync/fdatasync calls one round makes
in each mode (counted by ``strace -f -c`` on a child doing one round, if strace is installed).

    .venv/bin/python benchmarks/durability.py [--rounds 6]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sqlalchemy import event

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sequences import compile_sequence, load_sequence  # noqa: E402
from service.bench.simulated import SimulatedBench  # noqa: E402
from service.engine.records import MemorySink, PointRecord  # noqa: E402
from service.engine.runner import Runner  # noqa: E402
from service.store import Repository, connect  # noqa: E402
from service.store.migrations import migrate  # noqa: E402
from tests.store_helpers import queued_run  # noqa: E402

SEQUENCE = ROOT / "sequences" / "library" / "efficiency_map.yaml"


def map_points() -> list[PointRecord]:
    bench = SimulatedBench("sim-1", seed=0)
    try:
        steps = compile_sequence(load_sequence(SEQUENCE), bench.ratings).steps
        sink = MemorySink()
        Runner(bench, list(steps), sink).run()
    finally:
        bench.close()
    return sink.points


def one_round(directory: Path, mode: str, points: list[PointRecord]) -> list[float]:
    """Commit every point into a fresh database with ``synchronous=mode``; ms per commit."""
    url = f"sqlite:///{directory / f'{mode}.db'}"
    migrate(url)
    engine, sessions = connect(url)
    if mode != "FULL":  # runs after drivebench's own connect hook, so it has the last word

        @event.listens_for(engine, "connect")
        def _mode(dbapi_connection, _record):  # type: ignore[no-untyped-def]
            dbapi_connection.execute(f"PRAGMA synchronous={mode}")

        engine.dispose()
    repo = Repository(sessions)
    try:
        repo.upsert_bench("sim-1", "sim", {})
        run_id = queued_run(repo, points_total=len(points))
        with repo.reading() as s:
            got = s.connection().exec_driver_sql("PRAGMA synchronous").scalar()
        assert got == {"FULL": 2, "NORMAL": 1}[mode], (mode, got)
        times: list[float] = []
        for record in points:
            t0 = time.perf_counter()
            repo.add_point(run_id, record)
            times.append((time.perf_counter() - t0) * 1000)
        return times
    finally:
        engine.dispose()


def fsyncs(mode: str) -> str:
    if shutil.which("strace") is None:
        return "strace not installed"
    out = subprocess.run(
        [
            "strace",
            "-f",
            "-c",
            "-e",
            "trace=fsync,fdatasync",
            sys.executable,
            __file__,
            "--child",
            mode,
        ],
        capture_output=True,
        text=True,
        check=True,
    ).stderr
    calls = {
        line.split()[-1]: int(line.split()[3])
        for line in out.splitlines()
        if line.strip().endswith(("fsync", "fdatasync")) and len(line.split()) >= 5
    }
    return ", ".join(f"{k} {v}" for k, v in sorted(calls.items())) or "none"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--child", choices=["FULL", "NORMAL"], help=argparse.SUPPRESS)
    args = parser.parse_args()
    points = map_points()
    if args.child:
        with tempfile.TemporaryDirectory() as d:
            one_round(Path(d), args.child, points)
        return 0
    times: dict[str, list[float]] = {"FULL": [], "NORMAL": []}
    for i in range(args.rounds):
        for mode in ("FULL", "NORMAL") if i % 2 == 0 else ("NORMAL", "FULL"):
            with tempfile.TemporaryDirectory() as d:
                times[mode].extend(one_round(Path(d), mode, points))
    print(f"{len(points)} points per round, {args.rounds} rounds per mode, alternating")
    for mode, ms in times.items():
        p95 = statistics.quantiles(ms, n=20)[18]
        print(
            f"  synchronous={mode:6s} per point commit: median {statistics.median(ms):.2f} ms, "
            f"p95 {p95:.2f} ms; one round's syscalls: {fsyncs(mode)}"
        )
    ratio = statistics.median(times["FULL"]) / statistics.median(times["NORMAL"])
    print(f"  FULL / NORMAL median: {ratio:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
