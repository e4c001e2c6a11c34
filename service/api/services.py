"""``Services``: what the routes need, on ``app.state.services`` (``service.api.deps``).

In its own module so that routers, operations and the app factory all import it without the
routers importing the module that imports them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from service.api.auth import TokenCache
from service.api.cache import PointsCache
from service.composition import BenchSlot
from service.live import Broker
from service.settings import Settings
from service.store import Repository
from service.worker import Worker


@dataclass
class Services:
    settings: Settings
    repo: Repository
    broker: Broker
    benches: dict[str, BenchSlot]
    points: PointsCache
    tokens: TokenCache
    workers: dict[str, Worker] = field(default_factory=dict)
    version: str = "unknown"
