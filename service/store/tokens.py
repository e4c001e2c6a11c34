"""API tokens: a random secret shown once, only its SHA-256 stored; a role per token; an optional
expiry.

The secret carries 256 bits from ``secrets`` (so a plain SHA-256, not a slow password hash, is
the right tool: there is nothing to brute-force). Lookups go by the hash, never by the secret.

Roles are separate duties, not a ladder (``DUTIES``): a ``viewer`` reads; an ``operator`` reads
and runs benches (starts, pauses, resumes, aborts and stops runs, stores and submits sequences);
an ``admin`` reads, manages tokens and sets a bench's approval policy, and cannot move a bench; an
``engineer`` reads and approves (reviews sequence versions, releases run reports), and cannot
move a bench either.
"""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Literal

from sqlalchemy import ColumnElement, func, select
from sqlalchemy.orm import Session

from service.store import audit
from service.store.convert import token_row
from service.store.errors import NotFound, TokenNameTaken
from service.store.rows import TokenRow
from service.store.tables import ApiTokenTable, utcnow

Role = Literal["viewer", "operator", "admin", "engineer"]
Duty = Literal["read", "run", "tokens", "policy", "approve"]

#: what each role may do: reading, running benches, managing tokens, setting a bench's policy,
#: approving sequences and reports
DUTIES: dict[str, frozenset[Duty]] = {
    "viewer": frozenset({"read"}),
    "operator": frozenset({"read", "run"}),
    "admin": frozenset({"read", "tokens", "policy"}),
    "engineer": frozenset({"read", "approve"}),
}
TOKEN_PREFIX = "dbt_"
#: the longest lifetime a token may be given (a later expiry is a typo, and past year 9999 a
#: date overflows); without one a token never expires
MAX_LIFETIME = timedelta(days=3653)


def check_role(role: str) -> Role:
    if role not in DUTIES:
        raise ValueError(f"role {role!r} is not one of {', '.join(DUTIES)}")
    return role  # type: ignore[return-value]


def role_allows(role: str, duty: Duty) -> bool:
    """True if a token with ``role`` may do what needs ``duty``."""
    return duty in DUTIES.get(role, frozenset())


def roles_for(duty: Duty) -> list[str]:
    """The roles that have ``duty`` (for messages)."""
    return [role for role, duties in DUTIES.items() if duty in duties]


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


def expiry(lifetime: timedelta | None, now: datetime | None = None) -> datetime | None:
    """When a token given ``lifetime`` from ``now`` expires (None: never); ``ValueError`` for a
    lifetime that is not positive or longer than ``MAX_LIFETIME``."""
    if lifetime is None:
        return None
    if lifetime <= timedelta(0) or lifetime > MAX_LIFETIME:
        raise ValueError(
            f"expires in {lifetime.total_seconds():g} s: give more than 0 s and at most "
            f"{MAX_LIFETIME.days} days"
        )
    return (now or utcnow()) + lifetime


def create_token(
    s: Session, role: str, name: str | None = None, *, expires_at: datetime | None = None
) -> tuple[str, TokenRow]:
    """A new token: (secret, row). Only the secret's SHA-256 is stored. ``expires_at``: when it
    stops working (None: never)."""
    check_role(role)
    name = name or default_name(role)
    if s.scalars(select(ApiTokenTable.id).where(ApiTokenTable.name == name)).first():
        raise TokenNameTaken(name)
    secret = new_secret()
    row = ApiTokenTable(name=name, role=role, token_hash=hash_secret(secret), expires_at=expires_at)
    s.add(row)
    s.flush()  # IntegrityError if another process took the name meanwhile
    return secret, token_row(row)


@dataclass(frozen=True)
class TokenCheck:
    """What a presented secret is: an active token (and when it expires), or why it is not."""

    token: TokenRow | None
    expires_at: datetime | None = None
    refusal: str | None = None


def check_token(s: Session, secret: str, now: datetime | None = None) -> TokenCheck:
    """Look ``secret`` up by its hash: the token if it is neither revoked nor expired (its
    ``last_used_at`` refreshed at most once a ``TOKEN_TOUCH_INTERVAL``), else the refusal."""
    row = s.scalars(select(ApiTokenTable).where(ApiTokenTable.token_hash == hash_secret(secret)))
    found = row.first()
    if found is None:
        return TokenCheck(None, refusal="unknown API token")
    if found.revoked_at is not None:
        when = f"{found.revoked_at:%Y-%m-%d %H:%M:%S}"
        return TokenCheck(None, refusal=f"API token {found.name!r} was revoked at {when} UTC")
    now = now or utcnow()
    if found.expires_at is not None and found.expires_at <= now:
        when = f"{found.expires_at:%Y-%m-%d %H:%M:%S}"
        return TokenCheck(
            None,
            refusal=f"API token {found.name!r} expired at {when} UTC; ask an admin for a new one",
        )
    if found.last_used_at is None or now - found.last_used_at > TOKEN_TOUCH_INTERVAL:
        found.last_used_at = now
    return TokenCheck(token_row(found), found.expires_at)


def verify_token(s: Session, secret: str) -> TokenRow | None:
    """The active token whose hash matches ``secret``, or None (unknown, revoked or expired)."""
    return check_token(s, secret).token


def expiries(s: Session) -> dict[str, datetime | None]:
    """When each token expires, by name (None: never)."""
    rows = s.execute(select(ApiTokenTable.name, ApiTokenTable.expires_at))
    return {name: at for name, at in rows}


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


# --- the token changes with their audit row, in the caller's transaction ----------------------


@dataclass(frozen=True)
class TokenAdmin:
    """Who changes tokens, for the audit row: a token's name and role (API) or ``cli:user@host``
    with role ``cli``; the request id ties the row to the request."""

    name: str | None
    role: str | None
    request_id: str | None = None


def issue_token(
    s: Session,
    by: TokenAdmin,
    role: str,
    name: str | None = None,
    *,
    expires_at: datetime | None = None,
) -> tuple[str, TokenRow]:
    """``create_token`` and its audit row, in ``s``: they commit together."""
    secret, row = create_token(s, role, name, expires_at=expires_at)
    until = f"expires {expires_at:%Y-%m-%d %H:%M:%S} UTC" if expires_at else "never expires"
    audit.add_audit(
        s,
        "create_token",
        "allowed",
        actor_name=by.name,
        actor_role=by.role,
        target=f"token {row.name}",
        detail=f"role {row.role}, {until}",
        request_id=by.request_id,
    )
    return secret, row


def withdraw_token(s: Session, by: TokenAdmin, name: str) -> TokenRow:
    """``revoke_token`` and its audit row, in ``s``: they commit together."""
    before = s.scalars(select(ApiTokenTable.revoked_at).where(ApiTokenTable.name == name)).first()
    row = revoke_token(s, name)
    audit.add_audit(
        s,
        "revoke_token",
        "allowed",
        actor_name=by.name,
        actor_role=by.role,
        target=f"token {row.name}",
        detail="revoked" if before is None else "was revoked already",
        request_id=by.request_id,
    )
    return row


def refuse_change(s: Session, by: TokenAdmin, action: str, name: str | None, why: str) -> None:
    """The audit row of a token change that did not happen (its own transaction: ``s``)."""
    audit.add_audit(
        s,
        action,
        "refused",
        actor_name=by.name,
        actor_role=by.role,
        target=f"token {name}" if name else None,
        detail=why,
        request_id=by.request_id,
    )


def count_tokens(s: Session, *, role: str | None = None, active_only: bool = True) -> int:
    where: list[ColumnElement[bool]] = []
    if role is not None:
        where.append(ApiTokenTable.role == role)
    if active_only:
        where.append(ApiTokenTable.revoked_at.is_(None))
    return s.scalar(select(func.count()).select_from(ApiTokenTable).where(*where)) or 0
