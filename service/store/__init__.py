"""Storage: SQLAlchemy tables, the repository, the engine's database sink, exports, tokens.

``connect(url)`` gives an engine and session factory, ``migrate(url)`` brings the schema to the
latest Alembic revision, ``Repository(sessions)`` does every read and write.
"""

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
