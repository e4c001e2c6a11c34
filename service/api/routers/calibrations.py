"""``/benches/{bench_id}/calibrations``: the bench's identified mechanics, versioned, and applying
one to the decoupler (``docs/identification.md``)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Path
from pydantic import BaseModel, Field
from starlette.concurrency import run_in_threadpool

from service.api.deps import Operator, ServicesDep, Viewer
from service.api.errors import StrictJSONRoute, UnknownBench
from service.api.schemas import BENCH_ID_PATTERN, MAX_ID, error_responses
from service.api.services import Services
from service.store import calibrations
from service.store.calibrations import CalibrationRow

router = APIRouter(prefix="/benches", tags=["benches"], route_class=StrictJSONRoute)

BenchIdPath = Annotated[str, Path(pattern=BENCH_ID_PATTERN, examples=["sim-1"])]
VersionPath = Annotated[int, Path(ge=1, le=MAX_ID, description="calibration version", examples=[1])]


class CalibrationPublic(BaseModel):
    bench_id: str
    version: int = Field(description="1, 2, ... per bench, in the order identified")
    run_id: int | None = Field(description="the run whose identify step produced it")
    point_index: int | None
    identified: dict[str, Any] = Field(
        description="j_m, j_dn, b_m, b_d (kg m^2, N m s/rad) with <key>_ci95 = [lo, hi], "
        "coulomb_*_nm, residual_nm; resonance_hz and the shaft's stiffness where it rings"
    )
    created_at: datetime
    applied_at: datetime | None = Field(description="last applied to the decoupler")
    applied_by: str | None
    in_force: bool = Field(description="the bench's worker sets these estimates before each run")


def _public(row: CalibrationRow, in_force: CalibrationRow | None) -> CalibrationPublic:
    return CalibrationPublic(
        bench_id=row.bench_id,
        version=row.version,
        run_id=row.run_id,
        point_index=row.point_index,
        identified=row.identified,
        created_at=row.created_at,
        applied_at=row.applied_at,
        applied_by=row.applied_by,
        in_force=in_force is not None and in_force.version == row.version,
    )


def _known(services: Services, bench_id: str) -> None:
    known = {*services.benches, *(b.id for b in services.repo.list_benches())}
    if bench_id not in known:
        raise UnknownBench(bench_id, sorted(known))


def _list(services: Services, bench_id: str) -> list[CalibrationPublic]:
    _known(services, bench_id)
    with services.repo.reading() as s:
        rows = calibrations.list_for(s, bench_id)
        force = calibrations.in_force(s, bench_id)
    return [_public(r, force) for r in rows]


def _get(services: Services, bench_id: str, version: int) -> CalibrationPublic:
    _known(services, bench_id)
    with services.repo.reading() as s:
        return _public(calibrations.get(s, bench_id, version), calibrations.in_force(s, bench_id))


def _apply(services: Services, caller: Operator, bench_id: str, version: int) -> CalibrationPublic:
    _known(services, bench_id)
    with services.repo.transaction() as s:
        row = calibrations.apply(
            s,
            bench_id,
            version,
            actor_name=caller.name,
            actor_role=caller.role.value,
            request_id=caller.request_id,
        )
    return _public(row, row)


@router.get(
    "/{bench_id}/calibrations",
    summary="The bench's calibrations (identified mechanics), oldest first",
    response_model=list[CalibrationPublic],
    responses=error_responses(401, 403, 404),
)
async def list_calibrations(
    bench_id: BenchIdPath, services: ServicesDep, _caller: Viewer
) -> list[CalibrationPublic]:
    return await run_in_threadpool(_list, services, bench_id)


@router.get(
    "/{bench_id}/calibrations/{version}",
    summary="One calibration of the bench",
    response_model=CalibrationPublic,
    responses=error_responses(401, 403, 404),
)
async def get_calibration(
    bench_id: BenchIdPath, version: VersionPath, services: ServicesDep, _caller: Viewer
) -> CalibrationPublic:
    return await run_in_threadpool(_get, services, bench_id, version)


@router.post(
    "/{bench_id}/calibrations/{version}/apply",
    summary="Apply a calibration to the decoupler: P21's estimates (eq. 12) from it, set by the "
    "bench's worker before every run from now on (audited)",
    response_model=CalibrationPublic,
    responses=error_responses(401, 403, 404),
)
async def apply_calibration(
    bench_id: BenchIdPath, version: VersionPath, services: ServicesDep, caller: Operator
) -> CalibrationPublic:
    return await run_in_threadpool(_apply, services, caller, bench_id, version)
