"""The bench worker: takes a bench's queued runs and executes them (``loop.Worker``), reading
operator requests from the database (``control``) and storing everything as it comes
(``sink``)."""

from service.worker.loop import INTERRUPTED_BY_SHUTDOWN, SHUTDOWN_REASON, LiveState, Worker

__all__ = ["INTERRUPTED_BY_SHUTDOWN", "SHUTDOWN_REASON", "LiveState", "Worker"]
