"""Bearer tokens and roles.

``viewer`` reads, ``operator`` also starts, pauses, resumes, aborts and stops runs, ``admin``
also manages tokens. A missing or unknown token is 401 (with ``WWW-Authenticate: Bearer``), a
known token with too small a role is 403. Only the token's hash is stored; the repository
verifies it, and a verified token is remembered for a few seconds (``TokenCache``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.concurrency import run_in_threadpool

from service.store.tokens import hash_secret

log = logging.getLogger(__name__)


class Role(IntEnum):
    """Ordered: a role may do everything the roles below it may."""

    viewer = 1
    operator = 2
    admin = 3


@dataclass(frozen=True)
class Principal:
    """Who is calling: the token's name and role."""

    token_id: int
    name: str
    role: Role


#: shows the "Authorize" button in /docs; auto_error=False so that we answer 401 ourselves
bearer_scheme = HTTPBearer(
    auto_error=False,
    description="API token from `drivebench token create --role viewer|operator|admin`",
)


def _unauthorized(message: str) -> HTTPException:
    return HTTPException(
        status_code=status.HTTP_401_UNAUTHORIZED,
        detail=message,
        headers={"WWW-Authenticate": "Bearer"},
    )


class TokenCache:
    """Recently verified tokens, by the SHA-256 of the secret, for ``ttl_s`` seconds.

    Saves a database lookup per request for a client that polls. A revoked token stops working
    within ``ttl_s``; an unknown token is never cached (each attempt is looked up).
    """

    def __init__(self, ttl_s: float = 5.0, clock: Callable[[], float] = time.monotonic) -> None:
        self._ttl_s = ttl_s
        self._clock = clock
        self._lock = threading.Lock()
        self._known: dict[str, tuple[Principal, float]] = {}

    def get(self, secret: str) -> Principal | None:
        key = hash_secret(secret)
        with self._lock:
            hit = self._known.get(key)
            if hit is None:
                return None
            if hit[1] <= self._clock():
                del self._known[key]
                return None
            return hit[0]

    def put(self, secret: str, principal: Principal) -> None:
        with self._lock:
            if len(self._known) > 10_000:  # bounded: drop everything rather than grow
                self._known.clear()
            self._known[hash_secret(secret)] = (principal, self._clock() + self._ttl_s)


async def authenticate(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)],
) -> Principal:
    """The caller, from ``Authorization: Bearer <token>``; 401 if missing or unknown."""
    if credentials is None or not credentials.credentials:
        raise _unauthorized(
            "missing bearer token: send 'Authorization: Bearer <token>' (create one with "
            "'drivebench token create --role viewer')"
        )
    services = request.app.state.services
    secret = credentials.credentials
    cached = services.tokens.get(secret)
    if cached is not None:
        return cached
    found = await run_in_threadpool(services.repo.verify_token, secret)
    if found is None:
        raise _unauthorized("unknown or revoked API token")
    principal = Principal(token_id=found.id, name=found.name, role=Role[found.role])
    services.tokens.put(secret, principal)
    return principal


def _audit_refusal(request: Request, principal: Principal, role: Role) -> None:
    action = f"{request.method} {request.url.path}"
    run_id = request.path_params.get("run_id")
    try:
        request.app.state.services.repo.audit(
            action,
            "refused",
            actor_name=principal.name,
            actor_role=principal.role.name,
            run_id=int(run_id) if isinstance(run_id, str) and run_id.isdigit() else None,
            detail=f"needs role {role.name}",
        )
    except Exception:
        log.exception("could not audit a refused %s", action)


def require(role: Role) -> Any:
    """A dependency that lets through callers with at least ``role`` (403 otherwise)."""

    async def check(
        request: Request, principal: Annotated[Principal, Depends(authenticate)]
    ) -> Principal:
        if principal.role < role:
            if role >= Role.operator:  # refused attempts to act are audited
                await run_in_threadpool(_audit_refusal, request, principal, role)
            raise HTTPException(
                status_code=status.HTTP_403_FORBIDDEN,
                detail=f"token {principal.name!r} has role {principal.role.name}; this needs "
                f"role {role.name} or higher",
            )
        return principal

    return check


Caller = Annotated[Principal, Depends(authenticate)]
Viewer = Annotated[Principal, Depends(require(Role.viewer))]
Operator = Annotated[Principal, Depends(require(Role.operator))]
Admin = Annotated[Principal, Depends(require(Role.admin))]
