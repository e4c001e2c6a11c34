"""Run the Alembic migrations programmatically (``drivebench serve`` on first start).

The Alembic environment lives in the top-level ``migrations/`` directory (DESIGN.md). It is found,
in order: ``DRIVEBENCH_MIGRATIONS_DIR`` if set; ``migrations/`` in the source checkout this
package was imported from (``service/store/`` -> two levels up); ``<prefix>/share/drivebench/
migrations`` where a wheel installs it if the project ships it as data files. If none has it,
``MigrationsNotFound`` says where it looked and what to set.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine, text

from service.store.db import check_connection, check_durable_location, make_engine, safe_url
from service.store.errors import MigrationsNotFound

log = logging.getLogger(__name__)

MIGRATIONS_ENV = "DRIVEBENCH_MIGRATIONS_DIR"
#: any constant: PostgreSQL advisory lock taken while migrating, so two processes starting at
#: once do not both create the tables
_PG_MIGRATION_LOCK = 0x64726976  # "driv"


def migrations_dir() -> Path:
    """The Alembic script directory (holding ``env.py`` and ``versions/``)."""
    candidates: list[Path] = []
    configured = os.environ.get(MIGRATIONS_ENV)
    if configured:
        candidates.append(Path(configured))
    candidates.append(Path(__file__).resolve().parents[2] / "migrations")
    candidates.append(Path(sys.prefix) / "share" / "drivebench" / "migrations")
    for path in candidates:
        if (path / "env.py").is_file() and (path / "versions").is_dir():
            return path
    raise MigrationsNotFound(
        "the Alembic migrations directory was not found (looked in: "
        + ", ".join(str(p) for p in candidates)
        + f"); run from a source checkout or set {MIGRATIONS_ENV} to the migrations/ directory"
    )


def alembic_config(url: str | None = None) -> Config:
    """An Alembic ``Config`` pointing at our script directory (no ini file needed)."""
    cfg = Config()
    cfg.set_main_option("script_location", str(migrations_dir()))
    if url is not None:
        cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def head_revision() -> str | None:
    return ScriptDirectory.from_config(alembic_config()).get_current_head()


def current_revision(engine: Engine) -> str | None:
    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def migrate(url: str, revision: str = "head") -> str | None:
    """Bring the database at ``url`` to ``revision`` (default: the latest). Idempotent.

    Raises ``DatabaseUnavailable`` if the database cannot be reached and ``MigrationsNotFound``
    if the migrations cannot be located. Returns the revision the database is at afterwards.
    """
    check_durable_location(url)
    cfg = alembic_config(url)
    engine = make_engine(url)
    try:
        check_connection(engine)
        with engine.begin() as conn:
            if conn.dialect.name == "postgresql":
                conn.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": _PG_MIGRATION_LOCK})
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, revision)
        now = current_revision(engine)
        log.info("database %s at revision %s", safe_url(url), now)
        return now
    finally:
        engine.dispose()
