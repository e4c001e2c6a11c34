"""Bearer tokens, roles, the limit on failed authentications, request ids and the audit of every
action.

Roles are separate duties (``service.store.tokens.DUTIES``): a ``viewer`` reads; an ``operator``
reads and runs benches (starts, pauses, resumes, aborts, stops runs; stores sequences); an
``admin`` reads and manages tokens, and cannot move a bench. A missing, unknown, revoked or
expired token is 401 (with ``WWW-Authenticate: Bearer``), a token whose role lacks the duty 403.

A client (its address) with ``auth_failures_per_minute`` 401s within a minute is answered 429
(``Retry-After``) without its token being looked at, until the oldest failure is a minute old.
An abort is never refused that way: its token is always checked, and an operator's abort goes
through; only a bad token on it gets 429 then.

A verified token is remembered for at most ``token_cache_s`` (<= 1 s, ``TokenCache``); a
revocation through this process forgets it at once.

Every request gets an id (the client's ``X-Request-ID`` if it is usable, else a new one), echoed
in the ``X-Request-ID`` response header. Each attempt at an action (``AUDITED``), allowed or
refused, and every 401 and 403 on any route, is one audit row with that id: the use case writes
it in the transaction of the action (``service.runs.operations``, the token changes); what no
use case recorded (a refusal before it ran: 401, 403, 422, 404...) ``RequestAudit`` writes
before the answer leaves. A lockout (429) is one row when it begins, not one per request.
"""

from __future__ import annotations

import asyncio
import logging
import math
import re
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from datetime import datetime
from enum import StrEnum
from typing import Annotated, Any

from fastapi import Depends, FastAPI, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.concurrency import run_in_threadpool
from starlette.routing import get_route_path
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.store import Repository
from service.store import audit as audit_log
from service.store.tables import utcnow
from service.store.tokens import Duty, TokenCheck, check_token, hash_secret, role_allows, roles_for

log = logging.getLogger(__name__)


class Role(StrEnum):
    viewer = "viewer"
    operator = "operator"
    admin = "admin"
    engineer = "engineer"


@dataclass(frozen=True)
class Principal:
    """Who is calling: the token's name and role, and the request they are making."""

    token_id: int
    name: str
    role: Role
    request_id: str | None = None


#: shows the "Authorize" button in /docs; auto_error=False so that we answer 401 ourselves
bearer_scheme = HTTPBearer(
    auto_error=False,
    description="API token from `drivebench token create --role viewer|operator|admin|engineer`",
)

#: the actions every attempt at which is audited: (method, route) -> the audit log's name
AUDITED: dict[tuple[str, str], str] = {
    ("POST", "/runs"): "start",
    ("POST", "/runs/{run_id}/pause"): "pause",
    ("POST", "/runs/{run_id}/resume"): "resume",
    ("POST", "/runs/{run_id}/abort"): "abort",
    ("POST", "/runs/{run_id}/stop"): "stop",
    ("POST", "/benches/{bench_id}/stop"): "bench_stop",
    ("POST", "/benches/{bench_id}/sensors"): "register_sensor",
    ("POST", "/sequences"): "store_sequence",
    ("POST", "/tokens"): "create_token",
    ("POST", "/tokens/{name}/revoke"): "revoke_token",
    ("POST", "/sequences/{sequence_id}/submit"): "submit_sequence",
    ("POST", "/sequences/{sequence_id}/approve"): "approve_sequence",
    ("POST", "/sequences/{sequence_id}/reject"): "reject_sequence",
    ("POST", "/runs/{run_id}/release"): "release_report",
    ("PUT", "/benches/{bench_id}/policy"): "set_policy",
}
#: the actions no failed-authentication limit may refuse to an operator: a run's abort and a
#: bench's stop (both bring a bench to rest)
UNREFUSABLE_ACTIONS = frozenset({"abort", "bench_stop"})

REQUEST_ID_HEADER = "X-Request-ID"
_REQUEST_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._:@/+=\-]{0,127}$")


# --- the token cache ---------------------------------------------------------------------------


class TokenCache:
    """Recently verified tokens, by the SHA-256 of the secret, for ``ttl_s`` seconds (and never
    past the token's expiry).

    Saves a database lookup per request for a client that polls. ``forget(token_id)`` (a
    revocation in this process) drops the token at once, and a lookup that was under way while
    a token was forgotten is not cached; a token revoked elsewhere stops working within
    ``ttl_s``. An unknown token is never cached (each attempt is looked up).
    """

    def __init__(self, ttl_s: float = 1.0, clock: Callable[[], float] = time.monotonic) -> None:
        self._ttl_s = ttl_s
        self._clock = clock
        self._lock = threading.Lock()
        self._known: dict[str, tuple[Principal, float]] = {}
        self._epoch = 0
        #: lookups under way on the event loop, by (hash of the secret, epoch): shared by the
        #: requests that miss together (never a cache: an unknown token is looked up again)
        self.lookups: dict[tuple[str, int], asyncio.Future[TokenCheck]] = {}

    def epoch(self) -> int:
        """Take before a lookup, give to ``put``: a ``forget`` in between voids the put."""
        with self._lock:
            return self._epoch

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

    def put(
        self,
        secret: str,
        principal: Principal,
        *,
        expires_in_s: float | None = None,
        epoch: int | None = None,
    ) -> None:
        ttl = self._ttl_s if expires_in_s is None else min(self._ttl_s, expires_in_s)
        if ttl <= 0:
            return
        with self._lock:
            if epoch is not None and epoch != self._epoch:
                return  # a token was forgotten while this one was looked up: do not cache
            if len(self._known) > 10_000:  # bounded: drop everything rather than grow
                self._known.clear()
            self._known[hash_secret(secret)] = (
                replace(principal, request_id=None),
                self._clock() + ttl,
            )

    def forget(self, token_id: int) -> None:
        """Drop the token now (it was revoked)."""
        with self._lock:
            self._epoch += 1
            for key in [k for k, (p, _) in self._known.items() if p.token_id == token_id]:
                del self._known[key]


# --- failed authentications ----------------------------------------------------------------


class FailureLimiter:
    """At most ``limit`` failed authentications per client within ``window_s``.

    A client at the limit is locked out until its oldest failure in the window is
    ``window_s`` old. In memory, per process; bounded (clients with no recent failure are
    dropped first).
    """

    MAX_CLIENTS = 10_000

    def __init__(
        self, limit: int, window_s: float = 60.0, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.limit = limit
        self.window_s = window_s
        self._clock = clock
        self._lock = threading.Lock()
        self._failures: dict[str, deque[float]] = {}
        self._reported: dict[str, float] = {}  # client -> end of the lockout already audited

    def _recent(self, client: str, now: float) -> deque[float] | None:
        times = self._failures.get(client)
        if times is None:
            return None
        while times and times[0] <= now - self.window_s:
            times.popleft()
        if not times:
            del self._failures[client]
            self._reported.pop(client, None)
            return None
        return times

    def locked_out(self, client: str) -> tuple[float, bool] | None:
        """None if ``client`` may try; else (seconds until it may, whether this is the first
        refusal of this lockout)."""
        now = self._clock()
        with self._lock:
            times = self._recent(client, now)
            if times is None or len(times) < self.limit:
                return None
            until = times[0] + self.window_s
            first = self._reported.get(client) != until
            self._reported[client] = until
            return until - now, first

    def failed(self, client: str) -> None:
        now = self._clock()
        with self._lock:
            times = self._recent(client, now)
            if times is None:
                if len(self._failures) >= self.MAX_CLIENTS:
                    self._prune(now)
                times = self._failures[client] = deque(maxlen=self.limit)
            times.append(now)

    def _prune(self, now: float) -> None:
        for client in list(self._failures):
            self._recent(client, now)
        if len(self._failures) >= self.MAX_CLIENTS:  # all recent: forget the lot, stay bounded
            self._failures.clear()
            self._reported.clear()


def failure_limiter(app: FastAPI) -> FailureLimiter:
    """The app's ``FailureLimiter`` (made from its settings on first use)."""
    limiter: FailureLimiter | None = getattr(app.state, "auth_failures", None)
    if limiter is None:
        limiter = FailureLimiter(app.state.services.settings.auth_failures_per_minute)
        app.state.auth_failures = limiter
    return limiter


# --- the request: its id, its client, what it tries to do ------------------------------------


def request_id_of(request: Request) -> str | None:
    rid: str | None = getattr(request.state, "request_id", None)
    return rid


def client_of(scope: Scope) -> str:
    client = scope.get("client")
    return str(client[0]) if client else "unknown"


def action_of(scope: Scope) -> str | None:
    """The audited action the request attempts (``AUDITED``), or None."""
    route = scope.get("route")
    path = getattr(route, "path_format", None)
    return AUDITED.get((scope.get("method", ""), path)) if path else None


def target_of(scope: Scope) -> str:
    """What the request is about, for its audit row: ``run 3``, ``token alice``, or the path."""
    params = scope.get("path_params") or {}
    for key, noun in (("run_id", "run"), ("name", "token"), ("sequence_id", "sequence")):
        if key in params:
            return f"{noun} {params[key]}"
    if "bench_id" in params:
        return f"bench {params['bench_id']}"
    return str(scope.get("path", ""))


def note_refusal(request: Request, why: str) -> None:
    """What the audit row of this request says if it is refused (the answer's message)."""
    request.state.audit_detail = why


# --- the dependencies ------------------------------------------------------------------------


def _unauthorized(request: Request, message: str) -> HTTPException:
    note_refusal(request, message)
    return HTTPException(
        status_code=status.HTTP_401_UNAUTHORIZED,
        detail=message,
        headers={"WWW-Authenticate": "Bearer"},
    )


def _refuse_if_locked_out(request: Request, limiter: FailureLimiter, client: str) -> None:
    locked = limiter.locked_out(client)
    if locked is None:
        return
    wait_s, first = locked
    retry = max(1, math.ceil(wait_s))
    message = (
        f"too many failed authentications from {client}: {limiter.limit} within "
        f"{limiter.window_s:g} s; try again in {retry} s"
    )
    note_refusal(request, f"{message} (the lockout's first refusal; later ones are not recorded)")
    if not first:
        request.state.audit_skip = True  # the lockout is one audit row, not one per request
    raise HTTPException(
        status_code=status.HTTP_429_TOO_MANY_REQUESTS,
        detail=message,
        headers={"Retry-After": str(retry)},
    )


def _look_up(repo: Repository, secret: str) -> TokenCheck:
    with repo.transaction() as s:  # a transaction: it may refresh last_used_at
        return check_token(s, secret)


async def _principal(
    request: Request, credentials: HTTPAuthorizationCredentials | None
) -> Principal:
    if credentials is None or not credentials.credentials:
        raise _unauthorized(
            request,
            "missing bearer token: send 'Authorization: Bearer <token>' (create one with "
            "'drivebench token create --role viewer')",
        )
    services = request.app.state.services
    secret = credentials.credentials
    cached = services.tokens.get(secret)
    if cached is not None:
        principal: Principal = cached
        return principal
    epoch = services.tokens.epoch()
    # the clients that miss at once (a polled token's cache entry just expired) wait for one
    # lookup, not one thread-pool lookup each; one started before a revocation is not joined
    key = (hash_secret(secret), epoch)
    lookups = services.tokens.lookups
    lookup = lookups.get(key)
    if lookup is None:
        lookup = lookups[key] = asyncio.ensure_future(
            run_in_threadpool(_look_up, services.repo, secret)
        )
        lookup.add_done_callback(lambda _done: lookups.pop(key, None))
    found = await asyncio.shield(lookup)  # a client that goes away does not cancel it
    if found.token is None:
        raise _unauthorized(request, found.refusal or "unknown API token")
    principal = Principal(
        token_id=found.token.id, name=found.token.name, role=Role(found.token.role)
    )
    remaining = None
    if found.expires_at is not None:
        remaining = (found.expires_at - utcnow()).total_seconds()
    services.tokens.put(secret, principal, expires_in_s=remaining, epoch=epoch)
    return principal


async def authenticate(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)],
) -> Principal:
    """The caller, from ``Authorization: Bearer <token>``: 401 if missing, unknown, revoked or
    expired; 429 if the client has had too many 401s (an operator's abort excepted)."""
    limiter = failure_limiter(request.app)
    client = client_of(request.scope)
    unrefusable = action_of(request.scope) in UNREFUSABLE_ACTIONS
    if not unrefusable:
        _refuse_if_locked_out(request, limiter, client)
    try:
        principal = await _principal(request, credentials)
    except HTTPException:
        if unrefusable:  # a bad token on an abort or stop: limited like any other once locked out
            _refuse_if_locked_out(request, limiter, client)
        limiter.failed(client)
        raise
    principal = replace(principal, request_id=request_id_of(request))
    request.state.principal = principal
    return principal


_DUTY_TEXT: dict[str, str] = {
    "read": "reading",
    "run": "running benches",
    "tokens": "managing tokens",
    "policy": "setting a bench's approval policy",
    "approve": "approving sequences and reports",
}


def require(duty: Duty) -> Any:
    """A dependency that lets through callers whose role has ``duty`` (403 otherwise)."""

    async def check(
        request: Request, principal: Annotated[Principal, Depends(authenticate)]
    ) -> Principal:
        if not role_allows(principal.role.value, duty):
            message = (
                f"token {principal.name!r} has role {principal.role.value}; this needs role "
                f"{' or '.join(roles_for(duty))} ({_DUTY_TEXT[duty]}: admin manages tokens and "
                "bench policy, operator runs benches, engineer approves sequences and reports)"
            )
            note_refusal(request, message)
            raise HTTPException(status_code=status.HTTP_403_FORBIDDEN, detail=message)
        return principal

    return check


Caller = Annotated[Principal, Depends(authenticate)]
Viewer = Annotated[Principal, Depends(require("read"))]
Operator = Annotated[Principal, Depends(require("run"))]
Admin = Annotated[Principal, Depends(require("tokens"))]
PolicyAdmin = Annotated[Principal, Depends(require("policy"))]
Engineer = Annotated[Principal, Depends(require("approve"))]


# --- request ids and the audit row of every attempt ------------------------------------------


@dataclass(frozen=True)
class _Attempt:
    request_id: str
    action: str
    target: str
    outcome: str
    actor_name: str | None
    actor_role: str | None
    detail: str
    run_id: int | None
    check_first: bool  # an action's use case may have written the row already
    began: datetime  # when the request arrived (rows before it are another request's)


def _record(repo: Repository, attempt: _Attempt) -> None:
    if attempt.check_first:
        with repo.reading() as s:
            if audit_log.has_request(s, attempt.request_id, attempt.began):
                return
        if attempt.outcome == "allowed":
            log.error(
                "%s on %s was allowed but its use case wrote no audit row; writing it now",
                attempt.action,
                attempt.target,
            )
    with repo.transaction() as s:
        audit_log.add_audit(
            s,
            attempt.action,
            attempt.outcome,
            actor_name=attempt.actor_name,
            actor_role=attempt.actor_role,
            run_id=attempt.run_id,
            target=attempt.target,
            detail=attempt.detail,
            request_id=attempt.request_id,
        )


def _routes(routes: list[Any]) -> Iterator[Any]:
    """The app's routes, those of included routers too (FastAPI keeps them as contexts)."""
    for route in routes:
        contexts = getattr(route, "effective_route_contexts", None)
        if callable(contexts):
            yield from contexts()
        else:
            yield route


def _allowed_methods(scope: Scope) -> list[str]:
    """Every method some route of the app serves at this path (for a 405's ``Allow``)."""
    path = get_route_path(scope)
    methods: set[str] = set()
    for route in _routes(scope["app"].router.routes):
        regex, route_methods = getattr(route, "path_regex", None), getattr(route, "methods", None)
        if regex is not None and route_methods and regex.match(path):
            methods |= set(route_methods)
    return sorted(methods)


class RequestAudit:
    """Gives every request its id (``X-Request-ID``, echoed) and makes sure each attempt at an
    action, and each 401/403 anywhere, has its audit row before the answer leaves.

    Also answers a 405 with every method the path serves in ``Allow`` (the router names only
    the first route it tried).
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        rid = _incoming_request_id(scope) or uuid.uuid4().hex
        state = scope.setdefault("state", {})
        state["request_id"], state["request_began"] = rid, utcnow()
        started = False

        async def send_with_id(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
                await self._audit(scope, int(message["status"]), rid)
                headers = [
                    (k, v) for k, v in message.get("headers", []) if k.lower() != b"x-request-id"
                ]
                headers.append((b"x-request-id", rid.encode("ascii")))
                if message["status"] == 405:
                    allow = ", ".join(_allowed_methods(scope)).encode("ascii")
                    headers = [(k, v) for k, v in headers if k.lower() != b"allow"]
                    headers.append((b"allow", allow))
                message = {**message, "headers": headers}
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        except Exception:
            if not started:
                await self._audit(scope, 500, rid)
            raise

    async def _audit(self, scope: Scope, status_code: int, rid: str) -> None:
        state: dict[str, Any] = scope.get("state", {})
        action = action_of(scope)
        if status_code == 429 and state.get("audit_skip"):
            return
        if action is None and status_code not in (401, 403, 429):
            return  # a read (or an answer without authentication involved)
        principal: Principal | None = state.get("principal")
        run_id = (scope.get("path_params") or {}).get("run_id")
        detail = state.get("audit_detail") or f"answered {status_code}"
        attempt = _Attempt(
            request_id=rid,
            action=action or f"{scope.get('method')} {_route_path(scope)}",
            target=target_of(scope),
            outcome="allowed" if status_code < 400 else "refused",
            actor_name=principal.name if principal else None,
            actor_role=principal.role.value if principal else None,
            detail=f"{detail} (HTTP {status_code}, client {client_of(scope)})",
            run_id=_int_or_none(run_id),
            check_first=action is not None,
            began=state.get("request_began") or utcnow(),
        )
        try:
            await run_in_threadpool(_record, scope["app"].state.services.repo, attempt)
        except Exception:  # the answer must still leave; the log says what is missing
            log.exception("could not write the audit row of request %s (%s)", rid, attempt)


def _route_path(scope: Scope) -> str:
    route = scope.get("route")
    return str(getattr(route, "path_format", None) or scope.get("path", ""))


def _int_or_none(value: Any) -> int | None:
    try:
        number = int(value)
    except (TypeError, ValueError):
        return None
    return number if -(2**31) <= number < 2**31 else None


def _incoming_request_id(scope: Scope) -> str | None:
    for name, value in scope.get("headers", ()):
        if name == b"x-request-id":
            text = value.decode("latin-1").strip()
            return text if _REQUEST_ID.match(text) else None
    return None


def install_request_audit(app: FastAPI) -> None:
    """Request ids and the audit of every attempt (``RequestAudit``, the outermost of the app's
    own middleware), and the failed-authentication limiter from the app's settings."""
    app.add_middleware(RequestAudit)
    app.state.auth_failures = FailureLimiter(app.state.services.settings.auth_failures_per_minute)
