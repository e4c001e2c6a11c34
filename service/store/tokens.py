"""API tokens: a random secret shown once, only its SHA-256 stored; roles viewer < operator < admin.

The secret carries 256 bits from ``secrets`` (so a plain SHA-256, not a slow password hash, is
the right tool: there is nothing to brute-force). Lookups go by the hash, never by the secret.
"""

from __future__ import annotations

import hashlib
import secrets
from typing import Literal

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
