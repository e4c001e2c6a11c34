"""The bench worker: takes a bench's queued runs and executes them (``loop.Worker``), reading
operator requests from the database (``control``) and storing everything as it comes
(``sink``).

Names are imported on first use (PEP 562): ``service.worker.handshake``, which the API process
of ``drivebench serve`` reads, does not load the engine.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from service.worker.loop import INTERRUPTED_BY_SHUTDOWN, SHUTDOWN_REASON, LiveState, Worker

__all__ = ["INTERRUPTED_BY_SHUTDOWN", "SHUTDOWN_REASON", "LiveState", "Worker"]


def __getattr__(name: str) -> Any:
    if name not in __all__:
        raise AttributeError(f"module 'service.worker' has no attribute {name!r}")
    value = getattr(import_module("service.worker.loop"), name)
    globals()[name] = value
    return value
