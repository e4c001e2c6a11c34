"""Bench ownership: an exclusive lease that dies with its holder, taken before any bus I/O.

Used by the bench's worker (which takes and keeps a lease) and by the API's reconciler (which only
asks whether a lease is free, to find the runs whose owner is gone).

* PostgreSQL: a session advisory lock (``pg_try_advisory_lock``) on a connection of its own. The
  lock lives as long as that connection: if the process dies, or the server cuts the connection
  off, the lock is gone. The holder checks its connection every heartbeat (``check()``) and
  stops commanding (safe stop) when it is lost. A newcomer that gets the lock while the last
  holder's heartbeat is younger than ``takeover_s`` waits until it is that old: the old holder,
  cut off but alive, has stopped by then (it notices within one heartbeat, and a safe stop takes
  a few seconds), so there is no moment at which two processes command the bench.
* SQLite: an OS file lock (``flock``) on ``<database file>.lease-<bench>`` beside the database
  file. The kernel drops it when the process dies; a stopped (SIGSTOP) process keeps it. One
  machine only, as SQLite itself.

A lease that cannot be taken raises ``LeaseHeld`` naming the holder (host, pid, since, last
heartbeat) from its ``bench_leases`` row. ``probe_free`` tells another process (the API's
reconciler) whether anyone holds a bench's lease, without taking it.
"""

from __future__ import annotations

import fcntl
import logging
import os
import secrets
import socket
import time
import zlib
from abc import ABC, abstractmethod
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from pathlib import Path
from typing import Any

from sqlalchemy import Connection, Engine, text
from sqlalchemy.engine import make_url

from service.store import Repository
from service.store import leases as lease_rows
from service.store.leases import LeaseRow

log = logging.getLogger(__name__)

#: first key of every drivebench bench lock ("dbch"); the second is the bench id's CRC-32
_PG_CLASS = 0x64626368
#: the lease connection's queries never wait longer than this (a cut-off server is lost fast)
_PG_STATEMENT_TIMEOUT_MS = 2000
#: the longest the holder waits for its lease check to answer (a silent network: no reset, no
#: answer, the query would wait for TCP to give up, minutes): past it the lease counts as lost
LEASE_CHECK_DEADLINE_S = 2.0
#: the server's side of the lease connection: a client host that vanished without a word (power,
#: cable) is noticed after 5 s idle + 3 probes 2 s apart, and its lock freed (default: 2 hours)
_PG_SERVER_KEEPALIVES = (
    "SET tcp_keepalives_idle = 5",
    "SET tcp_keepalives_interval = 2",
    "SET tcp_keepalives_count = 3",
)


class LeaseError(Exception):
    """Base of the lease's errors."""


class LeaseHeld(LeaseError):
    """Another live process owns the bench."""

    def __init__(self, bench_id: str, holder: LeaseRow | None) -> None:
        who = holder.describe() if holder is not None else "another process (no details yet)"
        super().__init__(
            f"bench {bench_id!r} is owned by {who}; a bench has one owner: stop that process "
            "(or its drivebench serve) first, or give this one another bench"
        )
        self.bench_id = bench_id
        self.holder = holder


class LeaseLost(LeaseError):
    """The lease is no longer ours (the lock's connection is gone): stop commanding at once."""


def _pg_key(conn: Any, bench_id: str) -> tuple[int, int]:
    """The advisory lock of ``bench_id`` in the schema ``conn`` works in: advisory locks are
    per database, and two installations (or test databases) may share one in their schemas."""
    schema = conn.execute(text("SELECT current_schema()")).scalar() or ""
    return _PG_CLASS, zlib.crc32(f"{schema}/{bench_id}".encode()) & 0x7FFFFFFF


def _lock_path(url: str, bench_id: str) -> Path:
    database = make_url(url).database
    if not database:
        raise LeaseError(f"the SQLite URL {url!r} names no file to lock beside")
    return Path(database).resolve().with_name(f"{Path(database).name}.lease-{bench_id}")


class Lease(ABC):
    """One bench's lease for this process. ``acquire`` before any bus I/O; ``check`` every
    heartbeat (``LeaseLost`` when it is gone); ``release`` when done."""

    def __init__(self, repo: Repository, bench_id: str) -> None:
        self.repo = repo
        self.bench_id = bench_id
        self.token = secrets.token_hex(16)
        self.host = socket.gethostname()
        self.pid = os.getpid()
        self.held = False

    def acquire(self) -> LeaseRow:
        """Take the lease (``LeaseHeld`` if another process has it) and write our row."""
        if not self._try_lock():
            raise LeaseHeld(self.bench_id, self._holder())
        try:
            previous = self._holder()
            self._wait_for(previous)
            with self.repo.transaction() as s:
                row = lease_rows.take(s, self.bench_id, self.token, self.host, self.pid)
        except BaseException:
            self._unlock()
            raise
        self.held = True
        log.info("bench %s: lease taken (%s pid %d)", self.bench_id, self.host, self.pid)
        return row

    def release(self) -> None:
        if not self.held:
            return
        self.held = False
        try:
            with self.repo.transaction() as s:
                lease_rows.release(s, self.bench_id, self.token)
        except Exception:  # the lock goes anyway; the row then says only the heartbeat stopped
            log.warning("bench %s: could not record the release", self.bench_id, exc_info=True)
        self._unlock()

    def drop(self) -> None:
        """The lease is lost: let go of what is left of the lock (not the row: it may be the
        next holder's already)."""
        self.held = False
        try:
            self._unlock()
        except Exception:
            log.debug("bench %s: dropping the lost lease", self.bench_id, exc_info=True)

    @abstractmethod
    def check(self) -> None:
        """Raise ``LeaseLost`` if the lease is no longer ours."""

    @abstractmethod
    def _try_lock(self) -> bool: ...

    @abstractmethod
    def _unlock(self) -> None: ...

    def _wait_for(self, previous: LeaseRow | None) -> None:  # noqa: B027 (optional)
        """Before the first command: let a previous holder that may still be stopping finish."""

    def _holder(self) -> LeaseRow | None:
        try:
            with self.repo.reading() as s:
                return lease_rows.get(s, self.bench_id)
        except Exception:
            return None


class PgLease(Lease):
    def __init__(
        self,
        repo: Repository,
        bench_id: str,
        engine: Engine,
        *,
        takeover_s: float,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        super().__init__(repo, bench_id)
        self._engine = engine
        self._takeover_s = takeover_s
        self._sleep = sleep
        self._conn: Connection | None = None
        #: runs the lease connection's queries, so that a silent one can be given up on
        self._runner: ThreadPoolExecutor | None = None
        self._key = (0, 0)

    def _try_lock(self) -> bool:
        conn = self._engine.connect().execution_options(isolation_level="AUTOCOMMIT")
        try:
            conn.execute(text(f"SET statement_timeout = {_PG_STATEMENT_TIMEOUT_MS}"))
            for statement in _PG_SERVER_KEEPALIVES:
                conn.execute(text(statement))
            c, o = self._key = _pg_key(conn, self.bench_id)
            got = bool(
                conn.execute(text("SELECT pg_try_advisory_lock(:c, :o)"), {"c": c, "o": o}).scalar()
            )
        except BaseException:
            conn.invalidate()  # never back to the pool: it may hold the lock
            conn.close()
            raise
        if not got:
            conn.close()
            return False
        self._conn = conn
        self._runner = ThreadPoolExecutor(1, thread_name_prefix=f"lease-{self.bench_id}")
        return True

    def _wait_for(self, previous: LeaseRow | None) -> None:
        if previous is None or previous.released_at is not None:
            return
        if previous.token == self.token:  # our own lease, lost and taken back between runs:
            return  # we know we stopped (a lost lease ends the run, with its safe stop, first)
        wait_s = self._takeover_s - previous.heartbeat_age_s()
        if wait_s > 0:
            log.warning(
                "bench %s: the last holder (%s) may still be stopping the bench: waiting "
                "%.1f s before the first command",
                self.bench_id,
                previous.describe(),
                wait_s,
            )
            self._sleep(wait_s)

    def check(self) -> None:
        conn, runner = self._conn, self._runner
        if conn is None or runner is None:
            raise LeaseLost(f"bench {self.bench_id}: the lease is not held")
        c, o = self._key

        def ask() -> Any:
            return conn.execute(
                text(
                    "SELECT count(*) FROM pg_locks WHERE locktype = 'advisory' AND classid = :c "
                    "AND objid = :o AND objsubid = 2 AND pid = pg_backend_pid() AND granted"
                ),
                {"c": c, "o": o},
            ).scalar()

        try:
            held = runner.submit(ask).result(timeout=LEASE_CHECK_DEADLINE_S)
        except FutureTimeout as exc:
            raise LeaseLost(
                f"bench {self.bench_id}: the database did not answer the lease check within "
                f"{LEASE_CHECK_DEADLINE_S:g} s"
            ) from exc
        except Exception as exc:
            raise LeaseLost(
                f"bench {self.bench_id}: the lease's database connection is gone ({exc})"
            ) from exc
        if not held:
            raise LeaseLost(f"bench {self.bench_id}: the advisory lock is no longer held")

    def _unlock(self) -> None:
        conn, self._conn = self._conn, None
        runner, self._runner = self._runner, None
        if conn is None:
            return
        c, o = self._key

        def let_go() -> None:
            try:
                conn.execute(text("SELECT pg_advisory_unlock(:c, :o)"), {"c": c, "o": o})
            except Exception:  # the connection is going: the lock goes with it
                conn.invalidate()
            finally:
                conn.close()

        if runner is None:
            let_go()
            return
        # after whatever the connection is still doing (a check stuck on a silent network):
        # nobody waits for it, and a new lease gets a connection and a runner of its own
        runner.submit(let_go)
        runner.shutdown(wait=False)


class FileLease(Lease):
    def __init__(self, repo: Repository, bench_id: str, path: Path) -> None:
        super().__init__(repo, bench_id)
        self.path = path
        self._fd: int | None = None

    def _try_lock(self) -> bool:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        for attempt in range(3):  # a reconciler's probe holds a shared lock for microseconds
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if attempt == 2:
                    os.close(fd)
                    return False
                time.sleep(0.05)
        os.ftruncate(fd, 0)
        os.write(fd, f"{self.host} {self.pid}\n".encode())
        self._fd = fd
        return True

    def check(self) -> None:
        if self._fd is None:
            raise LeaseLost(f"bench {self.bench_id}: the lease is not held")
        # the kernel keeps a flock for as long as the descriptor is open

    def _unlock(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)


def open_lease(
    repo: Repository, url: str, bench_id: str, *, engine: Engine, takeover_s: float
) -> Lease:
    """The lease kind for the database at ``url``."""
    if make_url(url).get_backend_name() == "sqlite":
        return FileLease(repo, bench_id, _lock_path(url, bench_id))
    return PgLease(repo, bench_id, engine, takeover_s=takeover_s)


def probe_free(url: str, bench_id: str, conn: Any) -> bool:
    """True if no process holds ``bench_id``'s lease now (``conn``: any connection to the
    database, used on PostgreSQL). Takes nothing: a shared file lock is let go at once."""
    if make_url(url).get_backend_name() == "sqlite":
        path = _lock_path(url, bench_id)
        if not path.exists():
            return True
        fd = os.open(path, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        else:
            fcntl.flock(fd, fcntl.LOCK_UN)
            return True
        finally:
            os.close(fd)
    c, o = _pg_key(conn, bench_id)
    held = conn.execute(
        text(
            "SELECT count(*) FROM pg_locks WHERE locktype = 'advisory' AND classid = :c "
            "AND objid = :o AND objsubid = 2 AND granted"
        ),
        {"c": c, "o": o},
    ).scalar()
    return not held
