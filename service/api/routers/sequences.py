"""``/sequences``: store, list, fetch, validate and preview test sequences."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Path, Query, status

from service import sequencing
from service.api.deps import Operator, ServicesDep, Viewer
from service.api.errors import StrictJSONRoute
from service.api.operations import document_loc, ratings_for, resolve_document
from service.api.schemas import (
    MAX_ID,
    Page,
    PreviewPublic,
    SequenceCheck,
    SequencePublic,
    ValidationReport,
    error_responses,
    example_response,
)

router = APIRouter(prefix="/sequences", tags=["sequences"], route_class=StrictJSONRoute)

#: a small efficiency map, valid on the simulated bench (the shipped one: GET /library)
EXAMPLE_SEQUENCE: dict[str, Any] = {
    "name": "small-map",
    "version": 1,
    "description": "3 x 2 efficiency map, motoring",
    "steps": [
        {
            "type": "efficiency_map",
            "speeds_rpm": [500, 1000, 1500],
            "torques_nm": [10, 20],
        }
    ],
}

EXAMPLE_CHECK: dict[str, Any] = {"bench": "sim-1", "library": "efficiency_map"}
EXAMPLE_STORED: dict[str, Any] = {
    "id": 1,
    "name": "small-map",
    "version": 1,
    "content_hash": "5f1c0e3a9b7d4c2e8f6a1b3c5d7e9f0a2b4c6d8e0f1a3b5c7d9e1f3a5b7c9d1e",
    "body": EXAMPLE_SEQUENCE,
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
        dict[str, Any],
        Body(
            description="a sequence document (GET /library shows complete ones)",
            examples=[EXAMPLE_SEQUENCE],
        ),
    ],
) -> SequencePublic:
    seq = sequencing.parse(document)
    row = services.repo.put_sequence(seq.name, document)
    return SequencePublic.model_validate(row)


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


@router.get(
    "/{sequence_id}",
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
    compiled = sequencing.compile_document(document, ratings, loc=document_loc(check))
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
    result = sequencing.preview(document, ratings, loc=document_loc(check))
    return PreviewPublic(name=str(document.get("name", "")), bench=bench_id, preview=result)
