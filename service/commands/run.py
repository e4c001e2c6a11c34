"""``drivebench run SEQUENCE_FILE``: run a sequence on a bench with no server and no database.

Shows a progress bar on a terminal (points done / total, bench time, ETA), writes one CSV row per
measured point and, with ``--json``, everything the run produced (points, traces, events, outcome).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from collections.abc import Iterable
from dataclasses import asdict
from pathlib import Path
from typing import Any, TextIO

from service.engine.records import (
    EventRecord,
    MemorySink,
    PointRecord,
    Progress,
    TraceRecord,
)

#: CSV columns: means over the measuring window, units in the names
CSV_COLUMNS: tuple[str, ...] = (
    "point",
    "label",
    "kind",
    "quadrant",
    "speed_target_rpm",
    "torque_target_nm",
    "speed_rpm",
    "torque_nm",
    "dc_voltage_v",
    "dc_current_a",
    "p_mech_w",
    "p_elec_w",
    "efficiency",
    "winding_temp_c",
    "housing_temp_c",
    "steady",
    "settle_s",
    "measure_s",
    "t_end_s",
)


def point_row(p: PointRecord) -> dict[str, Any]:
    """One CSV row: plain numbers (empty where undefined)."""

    def num(x: float | None) -> str:
        return "" if x is None or not math.isfinite(x) else repr(float(x))

    return {
        "point": p.index,
        "label": p.label,
        "kind": p.kind,
        "quadrant": p.quadrant or "",
        "speed_target_rpm": num(p.speed_target_rpm),
        "torque_target_nm": num(p.torque_target_nm),
        "speed_rpm": num(p.mean("speed_rpm")),
        "torque_nm": num(p.mean("torque_nm")),
        "dc_voltage_v": num(p.mean("dc_voltage_v")),
        "dc_current_a": num(p.mean("dc_current_a")),
        "p_mech_w": num(p.p_mech_w),
        "p_elec_w": num(p.p_elec_w),
        "efficiency": num(p.efficiency),
        "winding_temp_c": num(p.mean("winding_temp_c")),
        "housing_temp_c": num(p.mean("housing_temp_c")),
        "steady": int(p.steady),
        "settle_s": num(p.settle_s),
        "measure_s": num(p.measure_s),
        "t_end_s": num(p.t_end_s),
    }


def write_points_csv(points: Iterable[PointRecord], out: TextIO) -> None:
    writer = csv.DictWriter(out, fieldnames=list(CSV_COLUMNS), lineterminator="\n")
    writer.writeheader()
    for p in points:
        writer.writerow(point_row(p))


class ProgressSink(MemorySink):
    """Keeps everything (MemorySink) and draws a one-line progress bar on a terminal."""

    def __init__(self, stream: TextIO, enabled: bool) -> None:
        super().__init__()
        self._stream = stream
        self._enabled = enabled
        self._last_draw = 0.0

    def progress(self, progress: Progress) -> None:
        super().progress(progress)
        now = time.monotonic()  # redraw at most 10 times a second of wall time
        if not self._enabled or (
            now - self._last_draw < 0.1 and progress.points_done < progress.points_total
        ):
            return
        self._last_draw = now
        total = max(progress.points_total, 1)
        filled = int(30 * progress.points_done / total)
        eta = "--" if progress.eta_bench_s is None else _hms(progress.eta_bench_s)
        self._stream.write(
            f"\r[{'#' * filled}{'.' * (30 - filled)}] {progress.points_done}/"
            f"{progress.points_total} points  bench {_hms(progress.bench_time_s)}  ETA {eta}  "
            f"{(progress.current_label or '')[:30]:30s}"
        )
        self._stream.flush()

    def event(self, record: EventRecord) -> None:
        super().event(record)
        if record.kind in ("limit_alarm", "limit_warning", "fault") and self._enabled:
            self._stream.write(f"\n{record.kind}: {record.message}\n")


def _hms(seconds: float) -> str:
    s = int(max(seconds, 0))
    return f"{s // 3600:d}:{s // 60 % 60:02d}:{s % 60:02d}"


def add_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "run",
        help="run a sequence file on a bench, without server or database",
        description=__doc__,
    )
    p.add_argument("sequence", type=Path, help="sequence file (YAML or JSON)")
    p.add_argument("--bench", default="sim", help="'sim' (the simulated bench; default)")
    p.add_argument("--params", type=Path, help="simulator parameters (JSON/YAML, any subset)")
    p.add_argument("--seed", type=int, default=0, help="noise seed of the simulated bench")
    p.add_argument("--no-noise", action="store_true", help="exact (noise-free) simulated sensors")
    p.add_argument("--csv", type=Path, required=True, help="write one row per measured point")
    p.add_argument("--json", type=Path, help="write points, traces, events and the outcome")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=main)
    return p


def main(args: argparse.Namespace) -> int:
    from sequences import SequenceError, expand, load_sequence
    from service.bench.simulated import SimulatedBench
    from service.engine.runner import Runner
    from service.engine.supervisor import Limits
    from sim import ParamError, SimParams

    if args.bench != "sim":
        print(
            f"drivebench run: --bench {args.bench!r}: only 'sim' runs without a server "
            "(CAN benches: drivebench serve --bench PROFILE)",
            file=sys.stderr,
        )
        return 2
    try:
        params = SimParams.load(args.params) if args.params else SimParams()
    except (ParamError, OSError) as exc:
        print(f"drivebench run: --params {args.params}: {exc}", file=sys.stderr)
        return 2
    bench = SimulatedBench("sim-1", params, seed=args.seed, noise=not args.no_noise)
    try:
        sequence = load_sequence(args.sequence)
        steps = list(expand(sequence, bench.ratings))
    except SequenceError as exc:
        print(f"drivebench run: {args.sequence}: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"drivebench run: cannot read {args.sequence}: {exc}", file=sys.stderr)
        return 2
    sink = ProgressSink(sys.stderr, enabled=sys.stderr.isatty() and not args.no_progress)
    limits = Limits.from_ratings(
        bench.ratings, sequence.limits.as_dict() if sequence.limits else None
    )
    wall0 = time.monotonic()
    with bench:
        outcome = Runner(bench, steps, sink, limits=limits, run_label=str(args.sequence)).run()
    wall_s = time.monotonic() - wall0
    with args.csv.open("w", newline="") as f:
        write_points_csv(sink.points, f)
    if args.json:
        report = _clean(_report(outcome, sink, wall_s))
        args.json.write_text(json.dumps(report, indent=1, allow_nan=False) + "\n")
    if sink.progress_updates and sink._enabled:
        sys.stderr.write("\n")
    print(
        f"{outcome.state.value}: {outcome.points_done}/{outcome.points_total} points, "
        f"bench time {_hms(outcome.bench_time_s)} in {wall_s:.2f} s wall"
        + (f" ({outcome.reason})" if outcome.reason else "")
    )
    print(
        f"wrote {len(sink.points)} points to {args.csv}"
        + (f" and the full record to {args.json}" if args.json else "")
    )
    return 0 if outcome.state.value == "completed" else 1


def _report(outcome: Any, sink: MemorySink, wall_s: float) -> dict[str, Any]:
    return {
        "outcome": {
            "state": outcome.state.value,
            "reason": outcome.reason,
            "points_done": outcome.points_done,
            "points_total": outcome.points_total,
            "bench_time_s": outcome.bench_time_s,
            "wall_s": wall_s,
        },
        "points": [asdict(p) for p in sink.points],
        "traces": [asdict(t) for t in sink.traces if isinstance(t, TraceRecord)],
        "events": [asdict(e) for e in sink.events],
    }


def _clean(x: Any) -> Any:
    """JSON has no NaN: undefined numbers become null."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if hasattr(x, "tolist"):
        return _clean(x.tolist())
    return x
