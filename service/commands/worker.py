"""``drivebench worker``: own one bench and execute its runs, in a process of its own.

On a bench host of a lab: ``drivebench worker --bench PROFILE --database-url postgresql+psycopg://...``
(the API runs elsewhere: ``drivebench serve --no-workers``). ``drivebench serve`` starts one of
these per configured bench itself. Exit status: 0 after SIGTERM/SIGINT (the run in progress
brought to a safe stop, interrupted), 3 database, 4 bench configuration, 5 the bench is owned by
another process (named in the message).
"""

from __future__ import annotations

import argparse
import logging
from typing import Any


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "worker",
        help="own one bench and execute its runs (serve starts these itself)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--bench", metavar="sim|sim:NAME|PROFILE", help="the bench (default: the one configured)"
    )
    p.add_argument("--database-url", help="SQLAlchemy URL (DRIVEBENCH_DATABASE_URL)")
    p.add_argument("--pace", type=float, help="a simulated bench runs at N x real time")
    p.add_argument(
        "--emulate", action="store_true", default=None, help="CAN: talk to the built-in emulator"
    )
    p.add_argument("--data-dir", help="where run artefacts go (DRIVEBENCH_DATA_DIR)")
    # serve's: the configured benches come from DRIVEBENCH_BENCHES, this picks one by its id
    p.add_argument("--only", help=argparse.SUPPRESS)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from service.settings import Settings
    from service.worker.process import EXIT_USAGE, run_worker

    logging.getLogger("alembic").setLevel(logging.WARNING)
    overrides: dict[str, Any] = {}
    for option, name in (
        ("database_url", "database_url"),
        ("pace", "pace"),
        ("emulate", "emulate"),
        ("data_dir", "data_dir"),
    ):
        value = getattr(args, option, None)
        if value is not None:
            overrides[name] = value
    if args.bench is not None:
        overrides["benches"] = [args.bench]
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        print(f"drivebench worker: invalid settings: {exc}")
        return EXIT_USAGE
    return run_worker(settings, args.only)
