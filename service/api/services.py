"""``Services``: what the routes need, on ``app.state.services`` (``service.api.deps``).

In its own module so that routers, operations and the app factory all import it without the
routers importing the module that imports them.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

from service.api.auth import TokenCache
from service.api.cache import PointsCache
from service.composition import BenchSlot
from service.live import Broker
from service.settings import Settings
from service.store import Repository
from service.wakeup import Wakeup


@dataclass
class Services:
    """The benches are known from their configuration (ratings, snapshot; nothing is opened:
    each bench's worker, in a process of its own, owns it); the API reaches the workers through
    the database and ``wakeup`` only."""

    settings: Settings
    repo: Repository
    broker: Broker
    benches: dict[str, BenchSlot]
    points: PointsCache
    tokens: TokenCache
    wakeup: Wakeup
    version: str = "unknown"
    #: set when the service shuts down: open streams end
    shutting_down: threading.Event = field(default_factory=threading.Event)
