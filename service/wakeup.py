"""The wake-up channel between the API and the bench workers (they meet otherwise only in the
database): "bench X has something to do" (a run was queued, an operator asked something of its
run), so the worker looks now instead of at its next poll.

A wake-up carries no data: the database holds what to do, and a lost wake-up only costs the
poll interval. PostgreSQL: ``NOTIFY drivebench_wake, '<bench>'`` and ``LISTEN`` on a connection of
the worker's own. SQLite (one machine): a Unix datagram socket per bench worker,
``<data_dir>/wake/<bench>.sock``.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import select
import socket
import threading
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, text
from sqlalchemy.engine import make_url

log = logging.getLogger(__name__)

PG_CHANNEL = "drivebench_wake"
#: the longest path a Unix socket may have (sun_path) with room to spare
_MAX_SOCKET_PATH = 100


class Wakeup(ABC):
    """The API's side: wake a bench's worker."""

    @abstractmethod
    def wake(self, bench_id: str) -> None:
        """Never raises (a wake-up is a hint, the database is the record)."""


class Listener(ABC):
    """A worker's side: wait for a wake-up for its bench."""

    @abstractmethod
    def wait(self, timeout_s: float) -> bool:
        """True if woken within ``timeout_s`` (every pending wake-up is consumed)."""

    @abstractmethod
    def close(self) -> None: ...


def socket_path(data_dir: Path, bench_id: str) -> Path:
    path = data_dir.resolve() / "wake" / f"{bench_id}.sock"
    if len(str(path)) > _MAX_SOCKET_PATH:  # sun_path is short: a hashed name in the same place
        digest = hashlib.sha256(str(path).encode()).hexdigest()[:16]
        path = Path("/tmp") / f"drivebench-wake-{digest}.sock"
    return path


class SocketWakeup(Wakeup):
    def __init__(self, data_dir: Path) -> None:
        self._data_dir = data_dir
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.setblocking(False)

    def wake(self, bench_id: str) -> None:
        with contextlib.suppress(OSError):  # no worker listening (yet): it polls the database
            self._sock.sendto(b"wake", str(socket_path(self._data_dir, bench_id)))


class SocketListener(Listener):
    def __init__(self, data_dir: Path, bench_id: str) -> None:
        path = socket_path(data_dir, bench_id)
        path.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileNotFoundError):  # left by a process that died (the lease
            path.unlink()  # is ours now)
        self._path = path
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(str(path))
        self._sock.setblocking(False)

    def wait(self, timeout_s: float) -> bool:
        ready, _, _ = select.select([self._sock], [], [], max(timeout_s, 0.0))
        if not ready:
            return False
        while True:
            try:
                self._sock.recv(64)
            except BlockingIOError:
                return True

    def close(self) -> None:
        self._sock.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self._path)


class PgWakeup(Wakeup):
    def __init__(self, engine: Engine) -> None:
        self._engine = engine

    def wake(self, bench_id: str) -> None:
        try:
            with self._engine.begin() as conn:
                conn.execute(text("SELECT pg_notify(:c, :b)"), {"c": PG_CHANNEL, "b": bench_id})
        except Exception:
            log.debug("wake-up for %s not sent", bench_id, exc_info=True)


class PgListener(Listener):
    """``LISTEN`` on a connection of its own; reconnects after the database was lost (until
    then ``wait`` just waits: the worker polls)."""

    def __init__(self, engine: Engine, bench_id: str) -> None:
        self._engine = engine
        self._bench_id = bench_id
        self._closed = threading.Event()
        self._conn: Any = None
        self._driver: Any = None
        self._connect()

    def _connect(self) -> None:
        conn = self._engine.raw_connection()
        try:
            driver = conn.driver_connection
            assert driver is not None
            driver.autocommit = True
            driver.execute(f"LISTEN {PG_CHANNEL}")
        except Exception:
            with contextlib.suppress(Exception):
                conn.close()
            raise
        self._conn, self._driver = conn, driver

    def _drop(self) -> None:
        conn, self._conn, self._driver = self._conn, None, None
        if conn is not None:
            with contextlib.suppress(Exception):
                conn.invalidate()

    def wait(self, timeout_s: float) -> bool:
        if self._driver is None:
            try:
                self._connect()
            except Exception:
                self._closed.wait(max(timeout_s, 0.0))
                return False
        woken = False
        try:
            for note in self._driver.notifies(timeout=max(timeout_s, 0.0)):
                if note.payload == self._bench_id:
                    woken = True
                    break
        except Exception:  # the connection is gone: listen again once the database is back
            log.debug("wake-up listener for %s failed", self._bench_id, exc_info=True)
            self._drop()
            return False
        return woken

    def close(self) -> None:
        self._closed.set()
        conn, self._conn, self._driver = self._conn, None, None
        if conn is not None:
            with contextlib.suppress(Exception):
                conn.close()


def wakeup_for(url: str, engine: Engine, data_dir: Path) -> Wakeup:
    if make_url(url).get_backend_name() == "sqlite":
        return SocketWakeup(data_dir)
    return PgWakeup(engine)


def listener_for(url: str, engine: Engine, data_dir: Path, bench_id: str) -> Listener:
    if make_url(url).get_backend_name() == "sqlite":
        return SocketListener(data_dir, bench_id)
    return PgListener(engine, bench_id)
