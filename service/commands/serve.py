"""``drivebench serve``: the HTTP service, and one worker process per configured bench.

Migrates the database on start (creating a SQLite file on first start), starts a ``drivebench
worker`` per bench (each takes its bench's lease first and finds the runs a previous owner left
executing), then serves with uvicorn. The API process does only HTTP: the benches are driven
from the workers' processes, never under the API's interpreter lock. SIGTERM/SIGINT stop the
workers first (safe stop, runs interrupted), then close the streams and HTTP; exit status 0.
``--no-workers`` serves the API alone (the workers run on the bench hosts). ``--reload`` and
``--workers`` > 1 are refused.
"""

from __future__ import annotations

import argparse
import gc
import logging
import signal
import sys
import threading
from typing import Any

EXIT_USAGE = 2
EXIT_DATABASE = 3
EXIT_BENCH = 4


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
    p.add_argument(
        "--no-workers",
        dest="start_workers",
        action="store_false",
        default=None,
        help="serve the API only; each bench's worker runs elsewhere (drivebench worker)",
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
        ("start_workers", "start_workers"),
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

    from service.api.app import API_POOL_SIZE, create_app
    from service.commands.workers import start_workers, stop_workers
    from service.composition import CompositionError
    from service.store import DatabaseUnavailable, MigrationsNotFound, Repository, connect
    from service.store.db import safe_url
    from service.store.migrations import migrate

    try:
        revision = migrate(settings.database_url)
        _engine, sessions = connect(settings.database_url, pool_size=API_POOL_SIZE)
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
    services = app.state.services
    bench_ids = list(services.benches)

    workers = start_workers(settings, bench_ids) if settings.start_workers else []
    refused = [w for w in workers if not w.ready.is_set()]
    for w in refused:
        why = "; ".join(w.refusal) or f"exit status {w.proc.poll()}"
        print(f"drivebench serve: bench {w.bench_id} refused: {why}", file=sys.stderr)
    if workers and len(refused) == len(workers):
        stop_workers(workers)
        return _fail("no bench could be owned by this service; nothing to serve", EXIT_BENCH)

    url_db = safe_url(settings.database_url)
    print(f"drivebench: database {url_db} (revision {revision})", file=sys.stderr)
    owned = [w.bench_id for w in workers if w.ready.is_set()]
    print(
        f"drivebench: benches {', '.join(owned) if workers else '(workers run elsewhere)'}"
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
    server = _Server(config, on_exit=lambda: _shut_down(services, workers))
    # uvicorn re-raises the signal it caught once it has shut down; with the default handler
    # that kills the process (exit -15) after an orderly shutdown: an orderly stop is exit 0
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: None)
    try:
        server.run()
    finally:
        stop_workers(workers)
    return 0 if server.started else 1


def _shut_down(services: Any, workers: list[Any]) -> None:
    """The shutdown order: the benches stop first (each worker brings its bench to a safe stop,
    its run ends interrupted), then the streams end, then HTTP closes."""
    from service.commands.workers import stop_workers

    stop_workers(workers)
    services.shutting_down.set()


class _Server:
    """uvicorn's server, with the benches stopped before it starts to shut down.

    uvicorn handles SIGTERM/SIGINT by closing HTTP at once; here the first signal starts the
    ordered shutdown in a thread (the event loop keeps serving: an abort still lands), which
    then lets uvicorn exit."""

    def __init__(self, config: Any, on_exit: Any) -> None:
        import uvicorn

        outer = self

        class Server(uvicorn.Server):
            def handle_exit(self, sig: int, frame: Any) -> None:
                if outer._stopping.is_set():
                    super().handle_exit(sig, frame)  # a second signal: now
                    return
                outer._stopping.set()

                def ordered() -> None:
                    try:
                        on_exit()
                    finally:
                        uvicorn.Server.handle_exit(self, sig, frame)

                threading.Thread(target=ordered, name="shutdown", daemon=True).start()

        self._stopping = threading.Event()
        self._server = Server(config)

    @property
    def started(self) -> bool:
        return bool(self._server.started)

    def run(self) -> None:
        self._server.run()
