"""What ``drivebench serve`` and its worker processes agree on, and nothing else.

Kept apart from ``service.worker.process`` so the API process, which only starts and watches the
workers, does not load the engine, the simulator and scipy that a worker needs.
"""

from __future__ import annotations

#: the line a worker prints on its standard output once it owns its bench (serve waits for it)
READY = "drivebench worker: ready"

#: set by serve for its workers: the worker stops (safely) when that process is gone
PARENT_ENV = "DRIVEBENCH_PARENT_PID"
