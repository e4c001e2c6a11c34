"""``drivebench calibration list|show|apply``: a bench's calibrations (``identify`` results).

``apply`` makes a calibration the one in force: the bench's worker sets its decoupler estimates
(P21, eq. 12) before every run from then on. Audited like the API's
``POST /benches/{id}/calibrations/{version}/apply``, in the same transaction: the actor is
``cli:<user>@<host>`` with role ``cli``, the request id ``cli-<random>``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import uuid
from typing import Any

EXIT_DATABASE = 3


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "calibration",
        help="list, show or apply a bench's calibrations (identified J and B)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--database-url",
        help="SQLAlchemy URL (default: DRIVEBENCH_DATABASE_URL or sqlite:///drivebench.db)",
    )
    actions = p.add_subparsers(dest="calibration_action", metavar="ACTION", required=True)
    listing = actions.add_parser("list", help="the bench's calibrations, oldest first")
    show = actions.add_parser("show", help="one calibration as JSON")
    apply = actions.add_parser("apply", help="apply one to the decoupler (audited)")
    for sub in (listing, show, apply):
        sub.add_argument("--bench", required=True, help="the bench id, e.g. sim-1")
        sub.add_argument("--database-url", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    for sub in (show, apply):
        sub.add_argument("version", type=int)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    logging.getLogger("alembic").setLevel(logging.WARNING)
    from service.commands.token import _cli_actor
    from service.settings import Settings
    from service.store import DatabaseUnavailable, MigrationsNotFound, NotFound, connect
    from service.store import calibrations as cal
    from service.store.migrations import migrate

    url = args.database_url or Settings().database_url
    try:
        migrate(url)
        _engine, sessions = connect(url)
    except (DatabaseUnavailable, MigrationsNotFound) as exc:
        print(f"drivebench calibration: {exc}", file=sys.stderr)
        return EXIT_DATABASE
    try:
        with sessions.begin() as s:
            if args.calibration_action == "list":
                force = cal.in_force(s, args.bench)
                for c in cal.list_for(s, args.bench):
                    est = ", ".join(f"{k} {v:.5g}" for k, v in c.estimates.items())
                    mark = (
                        "  (in force)" if force is not None and force.version == c.version else ""
                    )
                    print(
                        f"v{c.version}\trun {c.run_id}\t{c.created_at:%Y-%m-%d %H:%M}\t{est}{mark}"
                    )
                return 0
            if args.calibration_action == "show":
                c = cal.get(s, args.bench, args.version)
                print(json.dumps(c.identified, indent=1, sort_keys=True))
                return 0
            c = cal.apply(
                s,
                args.bench,
                args.version,
                actor_name=_cli_actor(),
                actor_role="cli",
                request_id=f"cli-{uuid.uuid4().hex}",
            )
    except NotFound as exc:
        print(f"drivebench calibration: {exc}", file=sys.stderr)
        return 2
    print(
        f"calibration v{c.version} of bench {c.bench_id} applied: its worker sets "
        + ", ".join(f"{k} = {v:.5g}" for k, v in c.estimates.items())
        + " before every run",
        file=sys.stderr,
    )
    return 0
