"""``drivebench run SEQUENCE``: run a sequence on a bench with no server and no database.

The bench is the simulated one (``--bench sim``, the default) or a CAN bench from a profile
(``--bench PROFILE``), on hardware (``--interface``/``--channel``, default the
``DRIVEBENCH_CAN_*`` settings, as ``drivebench serve``) or with ``--emulate`` against the
built-in emulator on a virtual bus.

``SEQUENCE`` is a sequence file or the name of a shipped one (``drivebench run efficiency_map``,
as ``drivebench preview`` takes it; a file of that name wins). Shows a progress bar on a terminal
(points done / total, bench time, ETA) and a summary; with ``--csv``, writes one row per measured
point (the same columns as ``GET /runs/{id}/efficiency-map.csv``) and, with ``--json``,
everything the run produced: the compiled plan, the points, traces, events and the outcome.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, TextIO

from service.engine.records import EventRecord, MemorySink, Progress
from service.jsonsafe import json_safe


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


def _fail(message: str) -> int:
    print(f"drivebench run: {message}", file=sys.stderr)
    return 2


def _hms(seconds: float) -> str:
    s = int(max(seconds, 0))
    return f"{s // 3600:d}:{s // 60 % 60:02d}:{s % 60:02d}"


def add_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "run",
        help="run a sequence file on a bench, without server or database",
        description=__doc__,
    )
    p.add_argument("sequence", help="sequence file (YAML or JSON) or library sequence name")
    p.add_argument(
        "--bench",
        default="sim",
        help="'sim' (the simulated bench; default), or a CAN bench profile (a file, or the name "
        "of a shipped one), resolved as drivebench serve --bench resolves it",
    )
    p.add_argument(
        "--emulate",
        action="store_true",
        help="a CAN bench talks to the built-in emulator on a virtual bus (no hardware)",
    )
    p.add_argument(
        "--interface",
        default=None,
        help="python-can interface of a CAN bench without --emulate (default "
        "DRIVEBENCH_CAN_INTERFACE, else socketcan)",
    )
    p.add_argument(
        "--channel",
        default=None,
        help="its CAN channel (default DRIVEBENCH_CAN_CHANNEL, else can0)",
    )
    p.add_argument(
        "--params",
        type=Path,
        help="simulator parameters (JSON/YAML, any subset): of the simulated bench, or of the "
        "emulated bed behind a profile",
    )
    p.add_argument("--seed", type=int, default=0, help="noise seed of the simulated bench")
    p.add_argument("--no-noise", action="store_true", help="exact (noise-free) simulated sensors")
    p.add_argument("--csv", type=Path, help="write one row per measured point")
    p.add_argument("--json", type=Path, help="write points, traces, events and the outcome")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=main)
    return p


def main(args: argparse.Namespace) -> int:
    from sequences import (
        SequenceError,
        compile_sequence,
        library_names,
        library_sequence,
        load_sequence,
        plan_to_json,
    )
    from service.bench.port import Bench, BenchError
    from service.bench.simulated import SimulatedBench
    from service.engine.execute import PlanMismatch, execute
    from service.settings import Settings
    from service.store.exports import efficiency_map_csv
    from sim import ParamError, SimParams

    if args.bench != "sim" and (args.interface or args.channel) and args.emulate:
        return _fail("--interface/--channel: an emulated bench talks on a virtual bus of its own")
    if args.bench == "sim" and (args.emulate or args.interface or args.channel):
        return _fail("--emulate/--interface/--channel: for a CAN bench (--bench PROFILE)")
    try:
        params = SimParams.load(args.params) if args.params else SimParams()
    except (ParamError, OSError) as exc:
        return _fail(f"--params {args.params}: {exc}")
    if args.bench == "sim":
        bench: Bench = SimulatedBench("sim-1", params, seed=args.seed, noise=not args.no_noise)
        ratings = bench.ratings
    else:  # the CAN stack (python-can, cantools) only for a CAN bench
        from service.bench.canbus import ProfileError, load_profile, open_can_bench

        try:
            profile = load_profile(args.bench)
        except ProfileError as exc:
            return _fail(f"--bench {args.bench}: {exc}")
        ratings = profile.ratings
    source = Path(args.sequence)
    if not source.exists() and args.sequence not in library_names():
        return _fail(
            f"{args.sequence}: no such file, nor a library sequence (shipped: "
            f"{', '.join(library_names())})"
        )
    try:
        sequence = load_sequence(source) if source.exists() else library_sequence(args.sequence)
        plan = compile_sequence(sequence, ratings)
    except SequenceError as exc:
        return _fail(f"{args.sequence}: {exc}")
    except OSError as exc:
        return _fail(f"cannot read {args.sequence}: {exc}")
    if args.bench != "sim":
        settings = Settings()
        bus: dict[str, Any] = (
            {"interface": "virtual", "emulate": True}
            if args.emulate
            else {
                "interface": args.interface or settings.can_interface,
                "channel": args.channel or settings.can_channel,
                "emulate": False,
            }
        )
        try:
            bench = open_can_bench(
                profile, sim_params=params, seed=args.seed, noise=not args.no_noise, **bus
            )
        except (BenchError, OSError, ValueError, ImportError) as exc:
            return _fail(f"--bench {args.bench}: cannot open the bench: {exc}")
    sink = ProgressSink(sys.stderr, enabled=sys.stderr.isatty() and not args.no_progress)
    wall0 = time.monotonic()
    try:
        with bench:
            outcome = execute(bench, plan, sink, label=str(args.sequence))
    except PlanMismatch as exc:
        return _fail(f"{args.sequence}: {exc}")
    wall_s = time.monotonic() - wall0
    if args.csv:
        args.csv.write_text(efficiency_map_csv(sink.points))
    if args.json:
        report = {
            "outcome": {**asdict(outcome), "wall_s": wall_s},
            "plan": plan_to_json(plan),
            "points": [p.to_json() for p in sink.points],
            "traces": [json_safe(t) for t in sink.traces],
            "events": [json_safe(e) for e in sink.events],
            # the last identify point's result (docs/identification.md)
            "identified": next(
                (p.identified for p in reversed(sink.points) if p.identified is not None), None
            ),
        }
        args.json.write_text(json.dumps(json_safe(report), indent=1, allow_nan=False) + "\n")
    if sink.progress_updates and sink._enabled:
        sys.stderr.write("\n")
    print(
        f"{outcome.state}: {outcome.points_done}/{outcome.points_total} points, "
        f"bench time {_hms(outcome.bench_time_s)} in {wall_s:.2f} s wall"
        + (f" ({outcome.reason})" if outcome.reason else "")
    )
    written = [str(path) for path in (args.csv, args.json) if path]
    if written:
        print(f"wrote {len(sink.points)} points to {' and '.join(written)}")
    return 0 if outcome.state == "completed" else 1
