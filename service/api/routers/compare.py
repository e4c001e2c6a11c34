"""``/runs/compare``: the difference map of two runs' efficiency maps (``service.store.compare``).

Included before the ``/runs`` router, so that ``compare`` is not taken for a run id.
"""

from __future__ import annotations

import dataclasses
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query
from fastapi.responses import Response
from pydantic import BaseModel, Field

from service.api.deps import ServicesDep, Viewer
from service.api.errors import StrictJSONRoute
from service.api.schemas import MAX_ID, error_responses, example_response
from service.store.compare import Comparison, compare_runs, comparison_csv

router = APIRouter(prefix="/runs", tags=["runs"], route_class=StrictJSONRoute)

RunA = Annotated[int, Query(ge=1, le=MAX_ID, description="the reference run", examples=[1])]
RunB = Annotated[int, Query(ge=1, le=MAX_ID, description="the run compared with it", examples=[2])]


class CheckPublic(BaseModel):
    name: str = Field(description="grid, dc_voltage, decoupling or sensors")
    ok: bool | None = Field(description="null: could not be checked (the detail says why)")
    detail: str


class PointDiffPublic(BaseModel):
    quadrant: str | None
    speed_rpm: float
    torque_nm: float
    index_a: int
    index_b: int
    efficiency_a: float | None = Field(description="fraction, not percent")
    efficiency_b: float | None
    difference: float | None = Field(description="efficiency_b - efficiency_a")
    u95_a: float | None = Field(description="the point's stated expanded uncertainty (k = 2)")
    u95_b: float | None
    u95_combined: float | None = Field(description="sqrt(u95_a^2 + u95_b^2)")
    significant: bool | None = Field(
        description="|difference| > u95_combined; null when an uncertainty is not stated"
    )
    note: str | None = Field(description="'uncertainty not stated', or why there is no difference")


class ComparisonPublic(BaseModel):
    a: int
    b: int
    comparable: bool
    reasons: list[str] = Field(description="why the runs are not comparable (empty if they are)")
    checks: list[CheckPublic]
    points: list[PointDiffPublic]
    summary: dict[str, Any]


EXAMPLE: dict[str, Any] = {
    "a": 1,
    "b": 2,
    "comparable": True,
    "reasons": [],
    "checks": [
        {"name": "grid", "ok": True, "detail": "the same 4 grid points"},
        {"name": "dc_voltage", "ok": True, "detail": "run 1 400.0 V, run 2 400.0 V"},
        {"name": "decoupling", "ok": True, "detail": "both p12"},
        {"name": "sensors", "ok": None, "detail": "neither run recorded its sensors"},
    ],
    "points": [
        {
            "quadrant": "motoring",
            "speed_rpm": 1000.0,
            "torque_nm": 20.0,
            "index_a": 2,
            "index_b": 2,
            "efficiency_a": 0.871,
            "efficiency_b": 0.853,
            "difference": -0.018,
            "u95_a": 0.004,
            "u95_b": 0.004,
            "u95_combined": 0.00566,
            "significant": True,
            "note": None,
        }
    ],
    "summary": {"points": 1, "significant": 1, "not_significant": 0},
}


def _public(c: Comparison) -> ComparisonPublic:
    return ComparisonPublic(
        a=c.a,
        b=c.b,
        comparable=c.comparable,
        reasons=c.reasons,
        checks=[CheckPublic(**dataclasses.asdict(x)) for x in c.checks],
        points=[PointDiffPublic(**dataclasses.asdict(p)) for p in c.points],
        summary=c.summary(),
    )


def _compare(services: Any, a: int, b: int) -> Comparison:
    with services.repo.reading() as s:
        return compare_runs(s, a, b)


@router.get(
    "/compare",
    summary="Compare two runs' efficiency maps: comparability checks and the difference map, "
    "each difference against the combined uncertainty",
    response_model=ComparisonPublic,
    responses={200: example_response(EXAMPLE), **error_responses(401, 403, 404, 422)},
)
def compare(a: RunA, b: RunB, services: ServicesDep, _caller: Viewer) -> ComparisonPublic:
    return _public(_compare(services, a, b))


@router.get(
    "/compare.csv",
    summary="The difference map as CSV (percent; 409 with the reasons if not comparable)",
    response_class=Response,
    responses={
        200: {
            "content": {"text/csv": {"schema": {"type": "string"}}},
            "description": "one row per grid point; opens with pandas.read_csv",
        },
        **error_responses(401, 403, 404, 409, 422),
    },
)
def compare_csv(a: RunA, b: RunB, services: ServicesDep, _caller: Viewer) -> Response:
    c = _compare(services, a, b)
    if not c.comparable:
        raise HTTPException(
            status_code=409,
            detail=f"runs {a} and {b} are not comparable: " + "; ".join(c.reasons),
        )
    return Response(
        comparison_csv(c),
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="compare-{a}-{b}.csv"'},
    )
