"""``GET /health``: is the service up, does the database answer, what are the benches doing."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from service.api.deps import ServicesDep
from service.api.errors import StrictJSONRoute
from service.api.routers.benches import bench_state
from service.api.schemas import HealthPublic

router = APIRouter(tags=["health"], route_class=StrictJSONRoute)


@router.get(
    "/health",
    summary="Service and database health (no token needed)",
    response_model=HealthPublic,
    responses={
        200: {
            "content": {
                "application/json": {
                    "example": {
                        "status": "ok",
                        "database": "ok",
                        "benches": {"sim-1": "idle"},
                        "version": "0.1.0",
                    }
                }
            }
        },
        503: {"model": HealthPublic, "description": "the database does not answer"},
    },
)
def health(services: ServicesDep) -> JSONResponse | HealthPublic:
    version = services.version
    try:
        services.repo.list_benches()
        database = "ok"
    except Exception:
        database = "unavailable"
    try:
        benches = {bench_id: bench_state(services, bench_id)[0] for bench_id in services.benches}
    except Exception:
        benches = dict.fromkeys(services.benches, "offline")
    body = HealthPublic(
        status="ok" if database == "ok" else "degraded",
        database=database,  # type: ignore[arg-type]
        benches=benches,
        version=version,
    )
    if database != "ok":
        return JSONResponse(status_code=503, content=body.model_dump(mode="json"))
    return body
