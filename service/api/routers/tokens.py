"""``/tokens``: API tokens, for the admin role (``drivebench token`` does the same from a shell).

The secret is in the answer to ``POST /tokens`` only; the service stores its SHA-256. A token
change and its audit row commit in one transaction; a revoked token is refused from the very
next request on (this process forgets it at once; other processes within a second).
"""

from __future__ import annotations

from datetime import datetime, timedelta
from typing import Annotated

from fastapi import APIRouter, Body, HTTPException, Path, status
from sqlalchemy.exc import IntegrityError

from service.api.auth import Principal
from service.api.deps import Admin, ServicesDep
from service.api.errors import StrictJSONRoute
from service.api.schemas import (
    TokenCreate,
    TokenCreated,
    TokenPublic,
    error_responses,
    example_response,
)
from service.store import TokenNameTaken, tokens
from service.store.errors import is_unique_violation
from service.store.rows import TokenRow

router = APIRouter(prefix="/tokens", tags=["tokens"], route_class=StrictJSONRoute)

EXAMPLE_TOKEN = {
    "name": "alice",
    "role": "operator",
    "created_at": "2026-01-05T09:00:00Z",
    "last_used_at": None,
    "revoked_at": None,
    "expires_at": None,
}
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.@\-]{0,199}$"


def _admin(caller: Principal) -> tokens.TokenAdmin:
    return tokens.TokenAdmin(caller.name, caller.role.value, caller.request_id)


def token_public(row: TokenRow, expires_at: datetime | None) -> TokenPublic:
    return TokenPublic.model_validate(row).model_copy(update={"expires_at": expires_at})


@router.get(
    "",
    summary="List API tokens (names, roles and expiry, never secrets)",
    response_model=list[TokenPublic],
    responses={200: example_response([EXAMPLE_TOKEN]), **error_responses(401, 403)},
)
def list_tokens(services: ServicesDep, _caller: Admin) -> list[TokenPublic]:
    with services.repo.reading() as s:
        rows, until = tokens.list_tokens(s), tokens.expiries(s)
    return [token_public(t, until.get(t.name)) for t in rows]


@router.post(
    "",
    summary="Create an API token; the secret is shown in this answer only",
    status_code=status.HTTP_201_CREATED,
    response_model=TokenCreated,
    responses={
        201: example_response({**EXAMPLE_TOKEN, "token": "dbt_3q2-Zr...the secret"}),
        **error_responses(401, 403, 409, 413, 422),
    },
)
def create_token(
    services: ServicesDep,
    caller: Admin,
    body: Annotated[
        TokenCreate,
        Body(
            examples=[
                {"role": "operator", "name": "alice"},
                {"role": "viewer", "expires_in_s": 86400},
            ]
        ),
    ],
) -> TokenCreated:
    lifetime = timedelta(seconds=body.expires_in_s) if body.expires_in_s is not None else None
    expires_at = tokens.expiry(lifetime)
    by = _admin(caller)
    try:
        with services.repo.transaction() as s:
            secret, row = tokens.issue_token(s, by, body.role, body.name, expires_at=expires_at)
    except (TokenNameTaken, IntegrityError) as exc:
        if isinstance(exc, IntegrityError) and not is_unique_violation(exc):
            raise  # not a name taken at the same moment: the database refused something else
        taken = str(TokenNameTaken(body.name or body.role))
        with services.repo.transaction() as s:  # nothing happened: the refusal on its own
            tokens.refuse_change(s, by, "create_token", body.name, taken)
        raise HTTPException(status_code=409, detail=taken) from exc
    return TokenCreated(**token_public(row, expires_at).model_dump(), token=secret)


@router.post(
    "/{name}/revoke",
    summary="Revoke an API token (refused from the next request on)",
    response_model=TokenPublic,
    responses={200: example_response(EXAMPLE_TOKEN), **error_responses(401, 403, 404, 422)},
)
def revoke_token(
    name: Annotated[str, Path(pattern=NAME_PATTERN, examples=["alice"])],
    services: ServicesDep,
    caller: Admin,
) -> TokenPublic:
    with services.repo.transaction() as s:
        row = tokens.withdraw_token(s, _admin(caller), name)
        until = tokens.expiries(s).get(row.name)
    services.tokens.forget(row.id)  # committed: no request after this one is let through
    return token_public(row, until)
