"""``drivebench preview SEQUENCE_FILE``: the operating points and the estimated bench time.

Validates the sequence against the bench ratings (those of the simulated bench built from
``--params``, or the default ratings), then prints one line per operating point, the points an
efficiency map leaves out (and why) and the estimated bench time with its worst case; with
``--bench PROFILE``, against that CAN profile's ratings, and with a warning for each signal whose
resolution is coarse for the sequence (``sequences.resolution``). ``--json``
prints the same as JSON. An invalid sequence exits with status 1 and the validation messages.
``SEQUENCE_FILE`` may also be the name of a library sequence (``drivebench preview
efficiency_map``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def add_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "preview",
        help="print the points and the estimated bench time of a sequence",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("sequence", help="sequence file (YAML or JSON) or library sequence name")
    p.add_argument(
        "--params",
        type=Path,
        help="simulator parameters (JSON/YAML, any subset): validate against that bench's ratings",
    )
    p.add_argument(
        "--bench",
        metavar="PROFILE",
        help="a CAN bench profile (file or shipped name): validate against its ratings and warn "
        "where its signal resolution is coarse for the sequence",
    )
    p.add_argument(
        "--dc-voltage-v",
        type=float,
        help="the bench's DC voltage: with --bench, also warn where a coarse DC current or "
        "voltage can bias a map point's efficiency by more than 1 percentage point",
    )
    p.add_argument("--json", action="store_true", help="print the preview as JSON")
    p.set_defaults(func=main)
    return p


def main(args: argparse.Namespace) -> int:
    from sequences import (
        SequenceError,
        format_preview,
        library_names,
        library_sequence,
        load_sequence,
        preview,
    )

    resolution = None
    try:
        ratings = _ratings(args.params)
    except Exception as exc:  # a bad parameter file: say which and why
        print(f"drivebench preview: --params {args.params}: {exc}", file=sys.stderr)
        return 2
    if args.bench is not None:
        from service.bench.canbus.profile import builtin_profile, load_profile
        from service.bench.canbus.resolution import profile_resolution
        from service.bench.port import BenchError

        try:
            path = Path(args.bench) if Path(args.bench).exists() else builtin_profile(args.bench)
            profile = load_profile(path)
        except BenchError as exc:
            print(f"drivebench preview: --bench {args.bench}: {exc}", file=sys.stderr)
            return 2
        ratings, resolution = profile.ratings, profile_resolution(profile)
    try:
        if not Path(args.sequence).exists() and args.sequence in library_names():
            sequence = library_sequence(args.sequence)
        else:
            sequence = load_sequence(Path(args.sequence))
        result = preview(sequence, ratings, resolution=resolution, dc_voltage_v=args.dc_voltage_v)
    except SequenceError as exc:
        print(f"drivebench preview: {exc}", file=sys.stderr)
        if args.json:
            from service.jsonsafe import json_safe

            print(json.dumps(json_safe(exc.to_dict()), indent=1))
        return 1
    if args.json:
        print(json.dumps(result.model_dump(mode="json"), indent=1))
    else:
        print(format_preview(result))
    return 0


def _ratings(params_path: Path | None) -> Any:
    from service.bench.port import Ratings

    if params_path is None:
        return Ratings.model_validate({})  # the defaults (Table 1 of the paper)
    from service.bench.simulated import SimulatedBench
    from sim import SimParams

    bench = SimulatedBench("preview", SimParams.load(params_path))
    try:
        return bench.ratings
    finally:
        bench.close()
