"""``/tokens``: API tokens, for the admin role (``drivebench token`` does the same from a shell).

The secret is in the answer to ``POST /tokens`` only; the service stores its SHA-256.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, HTTPException, Path, status

from service.api.deps import Admin, ServicesDep
from service.api.errors import StrictJSONRoute
from service.api.schemas import (
    TokenCreate,
    TokenCreated,
    TokenPublic,
    error_responses,
    example_response,
)
from service.store import TokenNameTaken

router = APIRouter(prefix="/tokens", tags=["tokens"], route_class=StrictJSONRoute)

EXAMPLE_TOKEN = {
    "name": "alice",
    "role": "operator",
    "created_at": "2026-01-05T09:00:00Z",
    "last_used_at": None,
    "revoked_at": None,
}
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.@\-]{0,199}$"


@router.get(
    "",
    summary="List API tokens (names and roles, never secrets)",
    response_model=list[TokenPublic],
    responses={200: example_response([EXAMPLE_TOKEN]), **error_responses(401, 403)},
)
def list_tokens(services: ServicesDep, _caller: Admin) -> list[TokenPublic]:
    return [TokenPublic.model_validate(t) for t in services.repo.list_tokens()]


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
    body: Annotated[TokenCreate, Body(examples=[{"role": "operator", "name": "alice"}])],
) -> TokenCreated:
    try:
        secret, row = services.repo.create_token(body.role, body.name)
    except TokenNameTaken as exc:
        raise HTTPException(status_code=409, detail=str(exc)) from exc
    services.repo.audit(
        "create_token",
        "allowed",
        actor_name=caller.name,
        actor_role=caller.role.name,
        detail=f"{row.name} ({row.role})",
    )
    return TokenCreated(**TokenPublic.model_validate(row).model_dump(), token=secret)


@router.post(
    "/{name}/revoke",
    summary="Revoke an API token (it stops working within DRIVEBENCH_TOKEN_CACHE_S)",
    response_model=TokenPublic,
    responses={200: example_response(EXAMPLE_TOKEN), **error_responses(401, 403, 404, 422)},
)
def revoke_token(
    name: Annotated[str, Path(pattern=NAME_PATTERN, examples=["alice"])],
    services: ServicesDep,
    caller: Admin,
) -> TokenPublic:
    row = services.repo.revoke_token(name)
    services.repo.audit(
        "revoke_token",
        "allowed",
        actor_name=caller.name,
        actor_role=caller.role.name,
        detail=name,
    )
    return TokenPublic.model_validate(row)
