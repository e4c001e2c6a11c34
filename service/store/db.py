"""Engine and session factory from a database URL.

SQLite (the default: a file, nothing to install) gets WAL journaling, foreign keys, a busy
timeout and synchronous=FULL on every connection, once, when the connection is opened (the
pool keeps connections, so a checkout runs no PRAGMA); PostgreSQL is reached through psycopg 3
(``postgresql+psycopg://user@host:5432/db``). ``connect()`` proves the database answers and turns
every failure to reach it into one ``DatabaseUnavailable`` with a message a user can act on.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.engine import ExceptionContext, make_url
from sqlalchemy.exc import ArgumentError, OperationalError
from sqlalchemy.orm import Session, sessionmaker

from service.store.errors import DatabaseUnavailable

log = logging.getLogger(__name__)

#: how long a SQLite connection waits for another writer before giving up
SQLITE_BUSY_TIMEOUT_MS = 10_000
DEFAULT_SQLITE_URL = "sqlite:///drivebench.db"  # the same file `drivebench serve` uses
#: connections a process keeps open (a bench worker: its runner, its control poll, its
#: heartbeat); the API sizes its pool to its thread pool (``service.api.app.API_POOL_SIZE``)
POOL_SIZE = 10
#: connections opened beyond the pool in a burst, closed when returned (a SQLite one re-runs
#: its PRAGMAs when opened again): a safety margin, not a working set
POOL_MAX_OVERFLOW = 10


def _json_serializer(value: Any) -> str:
    # NaN/Infinity are not JSON (PostgreSQL refuses them); the repository maps them to null
    # before they get here, so one reaching this point is a bug that must not be stored silently.
    return json.dumps(value, allow_nan=False, separators=(",", ":"))


def safe_url(url: str) -> str:
    """The URL with any password hidden, for messages and logs."""
    try:
        return make_url(url).render_as_string(hide_password=True)
    except ArgumentError:
        return "<unparseable database URL>"


def is_sqlite(url_or_engine: str | Engine) -> bool:
    if isinstance(url_or_engine, Engine):
        return url_or_engine.dialect.name == "sqlite"
    return make_url(url_or_engine).get_backend_name() == "sqlite"


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    try:
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
        # FULL: a commit is on disk when it is reported (NORMAL under WAL can lose the last
        # commits in a power cut: points reported as committed)
        cursor.execute("PRAGMA synchronous=FULL")
    finally:
        cursor.close()


#: file systems a SQLite file must not live on: their locking is unreliable or absent, so WAL
#: and the bench leases (file locks) do not hold (SQLite's own documentation warns of NFS)
NETWORK_FILESYSTEMS = frozenset(
    {
        "nfs",
        "nfs4",
        "cifs",
        "smb3",
        "smbfs",
        "9p",
        "afs",
        "ceph",
        "glusterfs",
        "lustre",
        "fuse.sshfs",
        "fuse.glusterfs",
        "davfs",
        "fuse.rclone",
    }
)


def filesystem_of(path: Path, mountinfo: str | None = None) -> str | None:
    """The type of the file system ``path`` lives on, from ``/proc/self/mountinfo`` (None where
    there is none: not Linux)."""
    if mountinfo is None:
        try:
            mountinfo = Path("/proc/self/mountinfo").read_text()
        except OSError:
            return None
    target = str(path.resolve())
    best, kind = "", None
    for line in mountinfo.splitlines():
        left, _, right = line.partition(" - ")
        fields = left.split()
        if len(fields) < 5 or not right:
            continue
        mount = fields[4].replace("\\040", " ")
        inside = target == mount or target.startswith(mount.rstrip("/") + "/") or mount == "/"
        if inside and len(mount) >= len(best):
            best, kind = mount, right.split()[0]
    return kind


def check_durable_location(url: str, mountinfo: str | None = None) -> None:
    """Refuse a SQLite file on a network file system (``DatabaseUnavailable``, naming it)."""
    parsed = make_url(url)
    if parsed.get_backend_name() != "sqlite" or not parsed.database:
        return
    folder = Path(parsed.database).resolve().parent
    kind = filesystem_of(folder, mountinfo)
    if kind in NETWORK_FILESYSTEMS:
        raise DatabaseUnavailable(
            safe_url(url),
            f"the SQLite file is on a network file system ({kind} at {folder}): its locks do "
            "not hold there, so commits may be lost and two processes may both think they own "
            "a bench; put the file on a local disk, or use PostgreSQL for a lab",
        )


def _unavailable(context: ExceptionContext) -> None:
    """Turn "cannot reach the database" into ``DatabaseUnavailable`` wherever it happens (the API
    answers 503); every other database error stays what it is."""
    if context.is_pre_ping:  # the pool's liveness check: it reconnects by itself
        return
    exc = context.sqlalchemy_exception
    if not isinstance(exc, OperationalError):
        return
    cause = str(exc.orig).strip().splitlines()[0] if exc.orig is not None else str(exc)
    connecting = context.connection is None  # the pool was opening a new connection
    locked = "database is locked" in cause  # SQLite: another writer held it past busy_timeout
    if connecting or context.is_disconnect or locked:
        url = context.engine.url.render_as_string(hide_password=True) if context.engine else "?"
        raise DatabaseUnavailable(url, cause) from exc


def make_engine(url: str, *, echo: bool = False, pool_size: int = POOL_SIZE) -> Engine:
    """An Engine for ``url`` with the per-connection settings this project relies on, keeping
    up to ``pool_size`` connections open (size it to the threads that use the engine at once:
    a connection returned to a full pool is closed, and a new SQLite one runs its PRAGMAs).

    Does not connect; ``connect()`` does (and checks).
    """
    try:
        parsed = make_url(url)
    except ArgumentError as exc:
        raise DatabaseUnavailable(
            "<unparseable database URL>", f"not a database URL ({exc})"
        ) from exc
    kwargs: dict[str, Any] = {
        "echo": echo,
        "json_serializer": _json_serializer,
        # every thread that reads at once keeps its connection (none is opened and closed per
        # request), few enough for PostgreSQL's default 100 with a few workers
        "pool_size": pool_size,
        "max_overflow": POOL_MAX_OVERFLOW,
    }
    backend = parsed.get_backend_name()
    if backend == "sqlite":
        if parsed.database in (None, "", ":memory:"):
            raise DatabaseUnavailable(
                safe_url(url),
                "an in-memory SQLite database cannot be shared by the API and the worker; "
                "give a file, for example sqlite:///drivebench.db",
            )
        kwargs["connect_args"] = {
            "check_same_thread": False,
            "timeout": SQLITE_BUSY_TIMEOUT_MS / 1000,
        }
    elif backend == "postgresql":
        if parsed.get_driver_name() != "psycopg":
            raise DatabaseUnavailable(
                safe_url(url),
                f"PostgreSQL driver {parsed.get_driver_name()!r} is not supported; "
                "use postgresql+psycopg://user@host:5432/dbname",
            )
        kwargs["pool_pre_ping"] = True
        kwargs["connect_args"] = {
            "connect_timeout": 5,
            # a network that falls silent (no reset: a cable, a switch, a host gone) is noticed
            # in seconds, not after TCP's minutes: idle connections are probed (5 s, then 3
            # probes 2 s apart), and a request the server never acknowledges fails after 10 s
            "keepalives": 1,
            "keepalives_idle": 5,
            "keepalives_interval": 2,
            "keepalives_count": 3,
            "tcp_user_timeout": 10_000,
        }
    else:
        raise DatabaseUnavailable(
            safe_url(url),
            f"database backend {backend!r} is not supported; use sqlite:///FILE or "
            "postgresql+psycopg://user@host:5432/dbname",
        )
    engine = create_engine(parsed, **kwargs)
    if backend == "sqlite":
        event.listen(engine, "connect", _sqlite_pragmas)
    event.listen(engine, "handle_error", _unavailable)
    return engine


def check_connection(engine: Engine) -> None:
    """Run ``SELECT 1``; raise ``DatabaseUnavailable`` if the database does not answer."""
    url = engine.url.render_as_string(hide_password=True)
    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    except OperationalError as exc:  # only if make_engine's handler did not convert it
        cause = str(exc.orig).strip().splitlines()[0] if exc.orig is not None else str(exc)
        raise DatabaseUnavailable(url, cause) from exc


def connect(
    url: str, *, echo: bool = False, pool_size: int = POOL_SIZE
) -> tuple[Engine, sessionmaker[Session]]:
    """Engine and session factory for ``url``, after checking that the database answers."""
    check_durable_location(url)
    engine = make_engine(url, echo=echo, pool_size=pool_size)
    check_connection(engine)
    log.info("database: %s", safe_url(url))
    return engine, make_sessionmaker(engine)


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    # expire_on_commit=False: the repository returns plain values built inside the session,
    # but nothing should lazily reload after a commit either.
    return sessionmaker(engine, expire_on_commit=False)
