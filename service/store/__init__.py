"""Storage: SQLAlchemy tables, the repository, the engine's database sink, exports, tokens.

``connect(url)`` gives an engine and session factory, ``migrate(url)`` brings the schema to the
latest Alembic revision, ``Repository(sessions)`` does every read and write.

Names are imported on first use (PEP 562), so ``service.store.exports`` (the CSV of a run's
points, which ``drivebench run`` writes without a database) does not load SQLAlchemy.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from service.store.db import DatabaseUnavailable, connect, make_engine, make_sessionmaker
    from service.store.errors import (
        DuplicatePoint,
        InvalidActionRequest,
        MigrationsNotFound,
        NotFound,
        StoreError,
        TokenNameTaken,
    )
    from service.store.repository import Repository
    from service.store.sink import DbSink

_WHERE = {
    "DatabaseUnavailable": "service.store.db",
    "connect": "service.store.db",
    "make_engine": "service.store.db",
    "make_sessionmaker": "service.store.db",
    "DuplicatePoint": "service.store.errors",
    "InvalidActionRequest": "service.store.errors",
    "MigrationsNotFound": "service.store.errors",
    "NotFound": "service.store.errors",
    "StoreError": "service.store.errors",
    "TokenNameTaken": "service.store.errors",
    "Repository": "service.store.repository",
    "DbSink": "service.store.sink",
}

__all__ = [
    "DatabaseUnavailable",
    "DbSink",
    "DuplicatePoint",
    "InvalidActionRequest",
    "MigrationsNotFound",
    "NotFound",
    "Repository",
    "StoreError",
    "TokenNameTaken",
    "connect",
    "make_engine",
    "make_sessionmaker",
]


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'service.store' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value
