"""API tokens: a random secret shown once, only its SHA-256 stored; roles viewer < operator < admin.

The secret carries 256 bits from ``secrets`` (so a plain SHA-256, not a slow password hash, is
the right tool: there is nothing to brute-force). Lookups go by the hash, never by the secret.
"""

from __future__ import annotations

import hashlib
import secrets
from datetime import timedelta
from typing import Literal

from sqlalchemy import ColumnElement, func, select
from sqlalchemy.orm import Session

from service.store.convert import token_row
from service.store.errors import NotFound, TokenNameTaken
from service.store.rows import TokenRow
from service.store.tables import ApiTokenTable, utcnow

Role = Literal["viewer", "operator", "admin"]

#: what each role may do includes everything the roles below it may do
ROLE_RANK: dict[str, int] = {"viewer": 0, "operator": 1, "admin": 2}
TOKEN_PREFIX = "dbt_"


def check_role(role: str) -> Role:
    if role not in ROLE_RANK:
        raise ValueError(f"role {role!r} is not one of {', '.join(ROLE_RANK)}")
    return role  # type: ignore[return-value]


def role_allows(actual: str, required: str) -> bool:
    """True if a token with role ``actual`` may do what needs ``required``."""
    return ROLE_RANK.get(actual, -1) >= ROLE_RANK[check_role(required)]


def new_secret() -> str:
    """A fresh bearer token: ``dbt_`` and 43 URL-safe characters (32 random bytes)."""
    return TOKEN_PREFIX + secrets.token_urlsafe(32)


def hash_secret(secret: str) -> str:
    """The hex SHA-256 of the token as the client sends it; the only form that is stored."""
    return hashlib.sha256(secret.encode("utf-8")).hexdigest()


def default_name(role: str) -> str:
    return f"{check_role(role)}-{secrets.token_hex(3)}"


# --- the api_tokens table, on a session the caller holds ------------------------------------

#: ``verify_token`` refreshes ``last_used_at`` at most this often (a write per request would
#: serialise readers on SQLite)
TOKEN_TOUCH_INTERVAL = timedelta(seconds=60)


def create_token(s: Session, role: str, name: str | None = None) -> tuple[str, TokenRow]:
    """A new token: (secret, row). Only the secret's SHA-256 is stored."""
    check_role(role)
    name = name or default_name(role)
    if s.scalars(select(ApiTokenTable.id).where(ApiTokenTable.name == name)).first():
        raise TokenNameTaken(name)
    secret = new_secret()
    row = ApiTokenTable(name=name, role=role, token_hash=hash_secret(secret))
    s.add(row)
    s.flush()  # IntegrityError if another process took the name meanwhile
    return secret, token_row(row)


def verify_token(s: Session, secret: str) -> TokenRow | None:
    """The active token whose hash matches ``secret``, or None (unknown or revoked)."""
    row = s.scalars(
        select(ApiTokenTable).where(
            ApiTokenTable.token_hash == hash_secret(secret), ApiTokenTable.revoked_at.is_(None)
        )
    ).first()
    if row is None:
        return None
    now = utcnow()
    if row.last_used_at is None or now - row.last_used_at > TOKEN_TOUCH_INTERVAL:
        row.last_used_at = now
    return token_row(row)


def list_tokens(s: Session) -> list[TokenRow]:
    return [token_row(r) for r in s.scalars(select(ApiTokenTable).order_by(ApiTokenTable.id))]


def revoke_token(s: Session, name: str) -> TokenRow:
    row = s.scalars(select(ApiTokenTable).where(ApiTokenTable.name == name)).first()
    if row is None:
        raise NotFound("token", name)
    if row.revoked_at is None:
        row.revoked_at = utcnow()
    s.flush()
    return token_row(row)


def count_tokens(s: Session, *, role: str | None = None, active_only: bool = True) -> int:
    where: list[ColumnElement[bool]] = []
    if role is not None:
        where.append(ApiTokenTable.role == role)
    if active_only:
        where.append(ApiTokenTable.revoked_at.is_(None))
    return s.scalar(select(func.count()).select_from(ApiTokenTable).where(*where)) or 0
