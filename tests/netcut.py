"""A TCP proxy to the PostgreSQL test server that a test can cut: a real network outage between
the service and its database (connections reset, new ones refused), then healed."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from contextlib import suppress


class NetCut:
    """Listens on 127.0.0.1:``port`` and forwards to ``target``; ``cut()`` resets every open
    connection and refuses new ones until ``heal()``; ``freeze()`` forwards nothing more, in
    either direction, and says nothing (a silent network: no reset, no answer) until
    ``thaw()``."""

    def __init__(self, target: tuple[str, int] = ("127.0.0.1", 5432)) -> None:
        self.target = target
        self._server = socket.create_server(("127.0.0.1", 0))
        self.port = int(self._server.getsockname()[1])
        self._lock = threading.Lock()
        self._open: list[socket.socket] = []
        self._cut = False
        self._closed = False
        self._flowing = threading.Event()
        self._flowing.set()
        threading.Thread(target=self._accept, daemon=True, name="netcut").start()

    def url(self, base: str = "postgresql+psycopg://postgres@127.0.0.1:5432/test") -> str:
        return base.replace("127.0.0.1:5432", f"127.0.0.1:{self.port}")

    def cut(self) -> None:
        with self._lock:
            self._cut = True
            victims, self._open = self._open, []
        for s in victims:
            with suppress(OSError):
                s.setsockopt(
                    socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00"
                )
                # shutdown first: close() alone does not end a socket another thread is blocked
                # reading, and the server would go on seeing its client (and holding its locks)
                s.shutdown(socket.SHUT_RDWR)
            with suppress(OSError):
                s.close()

    def freeze(self) -> None:
        self._flowing.clear()

    def thaw(self) -> None:
        self._flowing.set()

    def heal(self) -> None:
        with self._lock:
            self._cut = False

    def close(self) -> None:
        self._closed = True
        self.cut()
        with suppress(OSError):
            self._server.close()

    def _accept(self) -> None:
        while not self._closed:
            try:
                client, _ = self._server.accept()
            except OSError:
                return
            with self._lock:
                refused = self._cut
            if refused:
                client.close()
                continue
            try:
                upstream = socket.create_connection(self.target, timeout=5)
            except OSError:
                client.close()
                continue
            upstream.settimeout(None)  # the 5 s were for connecting: an idle connection lives
            with self._lock:
                self._open += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()

    def _pipe(self, src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                self._flowing.wait()
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                with suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)  # ends it even while the other pipe reads it
                with suppress(OSError):
                    s.close()


def wait_for(condition: Callable[[], bool], timeout_s: float, every_s: float = 0.05) -> bool:
    """Look at ``condition`` until it holds: what it looks at is changed by another process or
    thread that has no event to wait on (a database row, a process's exit)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(every_s)
    return bool(condition())
