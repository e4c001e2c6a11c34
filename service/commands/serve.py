"""``drivebench serve``: the HTTP service with one worker per bench, in one process.

Migrates the database on start (creating a SQLite file on first start), marks runs left
``running``/``paused`` by a previous process as ``interrupted``, then serves with uvicorn. One
process owns its benches, so ``--reload`` and ``--workers`` > 1 are refused.
"""

from __future__ import annotations

import argparse
import gc
import logging
import sys
from typing import Any

EXIT_USAGE = 2
EXIT_DATABASE = 3
EXIT_BENCH = 4
SWITCH_INTERVAL_S = 0.0005


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "serve",
        help="run the HTTP service (API, docs UI at /docs, one worker per bench)",
        description="Run the drivebench HTTP service. Options override DRIVEBENCH_* variables.",
    )
    p.add_argument("--host", help="listen address (default 127.0.0.1; DRIVEBENCH_HOST)")
    p.add_argument("--port", type=int, help="TCP port (default 8000; DRIVEBENCH_PORT)")
    p.add_argument(
        "--database-url",
        help="SQLAlchemy URL (default sqlite:///drivebench.db in the working directory; "
        "postgresql+psycopg://user@host:5432/db; DRIVEBENCH_DATABASE_URL)",
    )
    p.add_argument(
        "--bench",
        action="append",
        metavar="sim|PROFILE",
        help="a bench: 'sim' (simulated, Table 1 parameters) or a CAN profile; repeat for "
        "several benches, one worker each (default: one 'sim', named sim-1)",
    )
    p.add_argument(
        "--pace",
        type=float,
        help="simulated benches run at N x real time (default: as fast as possible)",
    )
    p.add_argument(
        "--emulate",
        action="store_true",
        default=None,
        help="CAN benches talk to the built-in emulator on a virtual bus (no hardware)",
    )
    p.add_argument("--log-level", default="info", help="uvicorn log level (default info)")
    # accepted only to be refused with a clear message: one process owns its benches
    p.add_argument("--reload", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--workers", type=int, help=argparse.SUPPRESS)
    p.set_defaults(func=run)
    return p


def settings_from_args(args: argparse.Namespace) -> Any:
    from service.settings import Settings

    overrides: dict[str, Any] = {}
    for option, name in (
        ("host", "host"),
        ("port", "port"),
        ("database_url", "database_url"),
        ("bench", "benches"),
        ("pace", "pace"),
        ("emulate", "emulate"),
    ):
        value = getattr(args, option, None)
        if value is not None:
            overrides[name] = value
    return Settings(**overrides)


def _fail(message: str, code: int) -> int:
    print(f"drivebench serve: {message}", file=sys.stderr)
    return code


def run(args: argparse.Namespace) -> int:
    # Alembic logs its plugin set-up and each step at INFO: not news to an operator
    logging.getLogger("alembic").setLevel(logging.WARNING)
    if args.reload:
        return _fail(
            "--reload is not supported: the process that serves the API also drives the "
            "benches, and a reloader would run a second copy of them. Restart the command "
            "instead.",
            EXIT_USAGE,
        )
    if args.workers is not None and args.workers != 1:
        return _fail(
            f"--workers {args.workers} is not supported: one process owns its benches. Run "
            "one 'drivebench serve' per set of benches (sharing a PostgreSQL database) instead.",
            EXIT_USAGE,
        )

    from pydantic import ValidationError
    from pydantic_settings import SettingsError

    try:
        settings = settings_from_args(args)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc'])} = {e.get('input')!r}: {e['msg']}"
            for e in exc.errors()
        )
        return _fail(
            f"invalid settings (options or DRIVEBENCH_* variables): {problems}", EXIT_USAGE
        )
    except SettingsError as exc:
        return _fail(
            f"invalid settings: {exc} (list settings such as DRIVEBENCH_BENCHES are JSON, "
            'for example \'["sim", "sim"]\')',
            EXIT_USAGE,
        )

    import uvicorn

    from service.api.app import create_app
    from service.composition import CompositionError
    from service.runs.operations import mark_interrupted
    from service.store import DatabaseUnavailable, MigrationsNotFound, Repository, connect
    from service.store.db import safe_url
    from service.store.migrations import migrate

    try:
        revision = migrate(settings.database_url)
        _engine, sessions = connect(settings.database_url)
    except DatabaseUnavailable as exc:
        return _fail(str(exc), EXIT_DATABASE)
    except MigrationsNotFound as exc:
        return _fail(str(exc), EXIT_DATABASE)
    repo = Repository(sessions)
    try:
        app = create_app(settings, repo=repo)
    except CompositionError as exc:
        return _fail(str(exc), EXIT_BENCH)
    except DatabaseUnavailable as exc:
        return _fail(str(exc), EXIT_DATABASE)

    bench_ids = list(app.state.services.benches)
    interrupted = []
    for bench_id in bench_ids:
        interrupted += mark_interrupted(
            repo,
            "the service stopped while the run was executing (found at start-up); "
            "POST /runs/{id}/resume continues at the first point without a result",
            bench_id=bench_id,
        )
    for row in interrupted:
        print(
            f"run {row.id} on {row.bench_id} was interrupted; resume it with "
            f"POST /runs/{row.id}/resume",
            file=sys.stderr,
        )

    url_db = safe_url(settings.database_url)
    print(f"drivebench: database {url_db} (revision {revision})", file=sys.stderr)
    print(
        f"drivebench: benches {', '.join(bench_ids)}"
        + (f", pace {settings.pace:g} x real time" if settings.pace else ""),
        file=sys.stderr,
    )
    print(f"drivebench: API docs at http://{settings.host}:{settings.port}/docs", file=sys.stderr)
    if repo.count_tokens() == 0:
        print("drivebench: no API token yet; create the first one with", file=sys.stderr)
    else:
        print("drivebench: create an API token with", file=sys.stderr)
    db_opt = "" if args.database_url is None else f" --database-url '{url_db}'"
    print(f"    drivebench token create --role operator --name you{db_opt}", file=sys.stderr)

    # the worker threads compute (simulator, steady-state tests) while the event loop serves:
    # hand the GIL over every 0.5 ms instead of 5 ms so requests do not queue behind a block
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    # everything built so far lives as long as the process: keep it out of the collector's scans
    gc.collect()
    gc.freeze()
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        workers=1,
        log_level=args.log_level,
        lifespan="on",
        timeout_graceful_shutdown=10,
    )
    server = uvicorn.Server(config)
    server.run()
    return 0 if server.started else 1
