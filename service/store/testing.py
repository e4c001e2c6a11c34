"""Throw-away databases for tests (ours and the API's), on SQLite and PostgreSQL.

``fresh_database("postgresql", tmp_path)`` creates a schema of its own on the test server, puts it
first on the connection's ``search_path`` (so the tables and ``alembic_version`` live there),
migrates it and drops it afterwards; ``fresh_database("sqlite", tmp_path)`` migrates a new file.
An unreachable PostgreSQL raises ``DatabaseUnavailable``: the test errors, it is never skipped.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Literal

from sqlalchemy import text
from sqlalchemy.engine import make_url

from service.store.db import check_connection, make_engine
from service.store.migrations import migrate

#: the CI machine's server (trust auth); override with DRIVEBENCH_TEST_POSTGRES_URL
POSTGRES_TEST_URL = os.environ.get(
    "DRIVEBENCH_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)
BACKENDS: tuple[str, ...] = ("sqlite", "postgresql")

Backend = Literal["sqlite", "postgresql"]


def with_search_path(url: str, schema: str) -> str:
    """``url`` with the connection option that puts ``schema`` first on the search path."""
    return (
        make_url(url)
        .update_query_dict({"options": f"-csearch_path={schema}"})
        .render_as_string(hide_password=False)
    )


@contextmanager
def fresh_database(
    backend: str, directory: Path, *, migrated: bool = True, postgres_url: str | None = None
) -> Iterator[str]:
    """Yield the URL of an empty database (migrated to head unless ``migrated=False``)."""
    if backend == "sqlite":
        url = f"sqlite:///{directory / f'drivebench-{secrets.token_hex(4)}.sqlite3'}"
        if migrated:
            migrate(url)
        yield url
        return
    if backend != "postgresql":
        raise ValueError(f"backend {backend!r} is not one of {', '.join(BACKENDS)}")
    base = postgres_url or POSTGRES_TEST_URL
    admin = make_engine(base)
    schema = f"dbtest_{secrets.token_hex(6)}"
    try:
        check_connection(admin)
        with admin.begin() as conn:
            conn.execute(text(f'CREATE SCHEMA "{schema}"'))
        url = with_search_path(base, schema)
        try:
            if migrated:
                migrate(url)
            yield url
        finally:
            with admin.begin() as conn:
                conn.execute(text(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE'))
    finally:
        admin.dispose()
