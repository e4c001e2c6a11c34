"""``drivebench mdf RUN_ID -o FILE``: a stored run's traces and points in ASAM MDF4, as
``GET /runs/{id}/traces.mf4`` gives them, from the local database (``--database-url``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from service.commands.report import add_database_option, open_repository


def add_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "mdf",
        help="write a stored run's traces and points as ASAM MDF4 (.mf4)",
        description=__doc__,
    )
    p.add_argument("run_id", type=int, metavar="RUN_ID")
    p.add_argument("-o", "--output", type=Path, help="file to write (default: run-<id>-traces.mf4)")
    add_database_option(p)
    p.set_defaults(func=main)
    return p


def main(args: argparse.Namespace) -> int:
    opened = open_repository(args, "drivebench mdf")
    if isinstance(opened, int):
        return opened
    repo, _settings = opened
    from service.store import NotFound
    from service.store.mdf4 import stored_run_mdf4

    try:
        data = stored_run_mdf4(repo, args.run_id)
    except NotFound as exc:
        print(f"drivebench mdf: {exc}", file=sys.stderr)
        return 2
    out: Path = args.output or Path(f"run-{args.run_id}-traces.mf4")
    out.write_bytes(data)
    print(f"wrote the traces and points of run {args.run_id} to {out} ({len(data)} bytes)")
    return 0
