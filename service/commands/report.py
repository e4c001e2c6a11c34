"""``drivebench report RUN_ID``: a stored run's test report, as ``GET /runs/{id}/report.html``
and ``.pdf`` give it, from the local database (``--database-url``, default
``DRIVEBENCH_DATABASE_URL``), with no server.

``--format html`` (default) or ``pdf``; ``-o FILE`` (default ``<report id>.<format>`` in the
working directory). The laboratory named is ``DRIVEBENCH_LAB_NAME`` / ``DRIVEBENCH_LAB_ADDRESS``
(or ``--lab-name``, ``--lab-address``).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from service.settings import Settings
    from service.store import Repository

EXIT_DATABASE = 3


def add_database_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--database-url",
        help="SQLAlchemy URL (default: DRIVEBENCH_DATABASE_URL or sqlite:///drivebench.db)",
    )


def open_repository(args: argparse.Namespace, prog: str) -> tuple[Repository, Settings] | int:
    """The repository of ``--database-url`` (migrated, as ``drivebench token`` does) and the
    settings, or the exit code after saying what is wrong."""
    logging.getLogger("alembic").setLevel(logging.WARNING)
    from service.settings import Settings
    from service.store import DatabaseUnavailable, MigrationsNotFound, Repository, connect
    from service.store.migrations import migrate

    try:
        settings = Settings()
    except Exception as exc:  # pydantic's ValidationError / SettingsError: say it plainly
        print(f"{prog}: invalid DRIVEBENCH_* settings: {exc}", file=sys.stderr)
        return 2
    url = args.database_url or settings.database_url
    try:
        migrate(url)
        _engine, sessions = connect(url)
    except (DatabaseUnavailable, MigrationsNotFound) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return EXIT_DATABASE
    return Repository(sessions), settings


def add_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "report",
        help="write a stored run's test report (HTML or PDF) from the database",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("run_id", type=int, metavar="RUN_ID")
    p.add_argument("--format", choices=("html", "pdf"), default="html")
    p.add_argument(
        "-o", "--output", type=Path, help="file to write (default: <report id>.<format>)"
    )
    p.add_argument("--lab-name", help="the laboratory (default DRIVEBENCH_LAB_NAME)")
    p.add_argument("--lab-address", help="its address (default DRIVEBENCH_LAB_ADDRESS)")
    add_database_option(p)
    p.set_defaults(func=main)
    return p


def main(args: argparse.Namespace) -> int:
    opened = open_repository(args, "drivebench report")
    if isinstance(opened, int):
        return opened
    repo, settings = opened
    from service.store import NotFound
    from service.store.report import Lab, collect_report, report_html, report_pdf

    lab = Lab(args.lab_name or settings.lab_name, args.lab_address or settings.lab_address)
    try:
        data = collect_report(repo, args.run_id, lab=lab)
    except NotFound as exc:
        print(f"drivebench report: {exc}", file=sys.stderr)
        return 2
    out: Path = args.output or Path(f"{data.report_id}.{args.format}")
    if args.format == "html":
        out.write_text(report_html(data), encoding="utf-8")
    else:
        out.write_bytes(report_pdf(data))
    state = "released" if data.released else "draft, not approved"
    print(f"wrote report {data.report_id} ({state}) of run {args.run_id} to {out}")
    return 0
