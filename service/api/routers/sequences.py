"""``/sequences``: store, list, fetch, validate and preview test sequences.

Storing a sequence is an operator's action: the row and its audit row commit together.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Any

from fastapi import APIRouter, Body, Path, Query, status
from sqlalchemy.exc import IntegrityError

from service import sequencing
from service.api.auth import Principal
from service.api.deps import Operator, ServicesDep, Viewer
from service.api.errors import StrictJSONRoute
from service.api.operations import (
    decoupling_missing_for,
    document_loc,
    ratings_for,
    resolve_document,
    unavailable_for,
)
from service.api.schemas import (
    EXAMPLE_DOCUMENT,
    MAX_ID,
    Page,
    PreviewPublic,
    SequenceCheck,
    SequenceDocument,
    SequencePublic,
    ValidationReport,
    error_responses,
    example_response,
)
from service.store import Repository, audit, catalog
from service.store.errors import is_unique_violation
from service.store.repository import CONFLICT_RETRIES
from service.store.rows import SequenceRow

router = APIRouter(prefix="/sequences", tags=["sequences"], route_class=StrictJSONRoute)

EXAMPLE_CHECK: dict[str, Any] = {"bench": "sim-1", "library": "efficiency_map"}
EXAMPLE_STORED: dict[str, Any] = {
    "id": 1,
    "name": "small-map",
    "version": 1,
    "content_hash": "5f1c0e3a9b7d4c2e8f6a1b3c5d7e9f0a2b4c6d8e0f1a3b5c7d9e1f3a5b7c9d1e",
    "body": EXAMPLE_DOCUMENT,
    "created_at": "2026-01-05T09:00:00Z",
}


@router.post(
    "",
    summary="Store a sequence (content-hashed: the same body is the same sequence)",
    status_code=status.HTTP_201_CREATED,
    response_model=SequencePublic,
    responses={201: example_response(EXAMPLE_STORED), **error_responses(401, 403, 413, 422)},
)
def create_sequence(
    services: ServicesDep,
    caller: Operator,
    document: Annotated[
        SequenceDocument,
        Body(
            description="a sequence document (GET /library shows complete ones)",
            examples=[EXAMPLE_DOCUMENT],
        ),
    ],
) -> SequencePublic:
    seq = sequencing.parse(document)
    return SequencePublic.model_validate(_store(services.repo, caller, seq.name, document))


def _store(
    repo: Repository, caller: Principal, name: str, document: Mapping[str, Any]
) -> SequenceRow:
    """The sequence stored (or found: content-hashed) with its audit row, in one transaction;
    again from the start if another process stored the same body or version meanwhile."""
    for _ in range(CONFLICT_RETRIES):
        try:
            with repo.transaction() as s:
                row = catalog.put_sequence(s, name, document)
                audit.add_audit(
                    s,
                    "store_sequence",
                    "allowed",
                    actor_name=caller.name,
                    actor_role=caller.role.value,
                    target=f"sequence {row.id}",
                    detail=f"{row.name} version {row.version} ({row.content_hash[:12]})",
                    request_id=caller.request_id,
                )
                return row
        except IntegrityError as exc:
            if not is_unique_violation(exc):
                raise
    raise RuntimeError(f"could not store sequence {name!r}")  # pragma: no cover


@router.get(
    "",
    summary="List stored sequences",
    response_model=Page[SequencePublic],
    responses={
        200: example_response({"items": [EXAMPLE_STORED], "total": 1, "offset": 0, "limit": 50}),
        **error_responses(401, 403, 422),
    },
)
def list_sequences(
    services: ServicesDep,
    _caller: Viewer,
    name: Annotated[str | None, Query(max_length=200, description="only this name")] = None,
    offset: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
) -> Page[SequencePublic]:
    page = services.repo.list_sequences(name=name, offset=offset, limit=limit)
    return Page[SequencePublic](
        items=[SequencePublic.model_validate(r) for r in page.items],
        total=page.total,
        offset=page.offset,
        limit=page.limit,
    )


@router.post(
    "/validate",
    summary="Check a sequence against a bench's ratings (422 lists every problem)",
    response_model=ValidationReport,
    responses={
        200: example_response(
            {"valid": True, "name": "efficiency_map", "bench": "sim-1", "points": 105, "steps": 890}
        ),
        **error_responses(401, 403, 404, 413, 422),
    },
)
def validate_sequence(
    services: ServicesDep,
    _caller: Viewer,
    check: Annotated[SequenceCheck, Body(examples=[EXAMPLE_CHECK])],
) -> ValidationReport:
    bench_id, ratings = ratings_for(services, check.bench)
    document, _ = resolve_document(services, check)
    compiled = sequencing.compile_document(
        document,
        ratings,
        loc=document_loc(check),
        unavailable=unavailable_for(services, bench_id),
        decoupling_missing=decoupling_missing_for(services, bench_id),
        bench=bench_id,
    )
    return ValidationReport(
        name=compiled.sequence.name,
        bench=bench_id,
        points=compiled.points_total,
        steps=len(compiled.plan.steps),
    )


@router.post(
    "/preview",
    summary="What a sequence will do on a bench: points and estimated bench time",
    response_model=PreviewPublic,
    responses=error_responses(401, 403, 404, 413, 422),
)
def preview_sequence(
    services: ServicesDep,
    _caller: Viewer,
    check: Annotated[SequenceCheck, Body(examples=[EXAMPLE_CHECK])],
) -> PreviewPublic:
    bench_id, ratings = ratings_for(services, check.bench)
    document, _ = resolve_document(services, check)
    slot = services.benches.get(bench_id)
    result = sequencing.preview(
        document,
        ratings,
        loc=document_loc(check),
        unavailable=unavailable_for(services, bench_id),
        decoupling_missing=decoupling_missing_for(services, bench_id),
        bench=bench_id,
        resolution=slot.resolution if slot is not None else None,
    )
    return PreviewPublic(name=str(document.get("name", "")), bench=bench_id, preview=result)


@router.get(
    "/{sequence_id:int}",
    summary="One stored sequence",
    response_model=SequencePublic,
    responses={200: example_response(EXAMPLE_STORED), **error_responses(401, 403, 404, 422)},
)
def get_sequence(
    sequence_id: Annotated[int, Path(ge=1, le=MAX_ID, examples=[1])],
    services: ServicesDep,
    _caller: Viewer,
) -> SequencePublic:
    return SequencePublic.model_validate(services.repo.get_sequence(sequence_id))
