"""``/benches``: the test beds, their ratings, parameters, live state and last sample."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Request, status
from starlette.concurrency import run_in_threadpool

from service.api import lenient, operations
from service.api.deps import Operator, ServicesDep, Viewer
from service.api.errors import StrictJSONRoute
from service.api.schemas import (
    BENCH_ID_PATTERN,
    BenchPublic,
    BenchStopPublic,
    OwnerPublic,
    RatingsPublic,
    StopPublic,
    StopRequestPublic,
    error_responses,
)
from service.api.services import Services
from service.ownership import probe_free
from service.store import bench_stops
from service.store import leases as lease_rows
from service.store.bench_stops import StopRequest
from service.store.leases import LeaseRow

router = APIRouter(prefix="/benches", tags=["benches"], route_class=StrictJSONRoute)

EXAMPLE_BENCH: dict[str, Any] = {
    "id": "sim-1",
    "kind": "sim",
    "ratings": {
        "max_torque_nm": 52.0,
        "max_speed_rpm": 2000.0,
        "max_power_w": 11000.0,
        "max_winding_temp_c": 155.0,
        "max_housing_temp_c": 100.0,
    },
    "parameters": {"kind": "sim", "params": {"j_m": 0.042, "j_d": 0.042, "j_n": 0.013}},
    "state": "running",
    "owner": {
        "host": "bench-pc-1",
        "pid": 4242,
        "since": "2026-01-05T08:00:00Z",
        "heartbeat_at": "2026-01-05T09:00:12.5Z",
        "heartbeat_age_s": 0.21,
        "released": False,
    },
    "current_run_id": 3,
    "last_sample": {"speed_rpm": 1000.2, "torque_nm": 20.1, "winding_temp_c": 41.3},
    "last_sample_t_s": 12.5,
}


#: a bench whose owner has not beaten for this long is offline (heartbeats come every 0.5 s)
OFFLINE_AFTER_S = 3.0


def _lease(services: Services, bench_id: str) -> LeaseRow | None:
    with services.repo.reading() as s:
        return lease_rows.get(s, bench_id)


def _stop_request(services: Services, bench_id: str) -> StopRequest | None:
    with services.repo.reading() as s:
        stop = bench_stops.get(s, bench_id)
    return stop if stop is not None and stop.number > 0 else None


def stop_request_public(stop: StopRequest) -> StopRequestPublic:
    return StopRequestPublic(
        number=stop.number, at=stop.at, by=stop.by, reason=stop.reason, pending=stop.pending
    )


def bench_state(services: Services, bench_id: str) -> tuple[str, LeaseRow | None]:
    """(idle | running | paused | stopped | offline, the owner's lease row): what the bench's
    owner says in its heartbeat; offline without a live owner."""
    lease = _lease(services, bench_id)
    if lease is None or lease.released_at is not None:
        return "offline", lease
    if lease.heartbeat_age_s() > OFFLINE_AFTER_S:
        return "offline", lease
    with services.repo.engine.connect() as conn:  # the row may outlive its holder by 3 s
        if probe_free(services.settings.database_url, bench_id, conn):
            return "offline", lease
    return lease.state, lease


def bench_public(services: Services, bench_id: str) -> BenchPublic:
    slot = services.benches.get(bench_id)
    # the request before the lease row: a stop it shows served is in the lease row read after
    stop = _stop_request(services, bench_id)
    state, lease = bench_state(services, bench_id)
    ratings: Any
    if slot is not None:
        kind, parameters, ratings = slot.kind, slot.snapshot, slot.ratings.model_dump()
    else:
        row = services.repo.get_bench(bench_id)  # registered by another process; else 404
        kind, parameters, ratings = row.kind, row.profile, row.profile.get("ratings")
    owner = None
    if lease is not None:
        owner = OwnerPublic(
            host=lease.holder_host,
            pid=lease.holder_pid,
            since=lease.since,
            heartbeat_at=lease.heartbeat_at,
            heartbeat_age_s=round(lease.heartbeat_age_s(), 3),
            released=lease.released_at is not None,
        )
    live = state != "offline"
    return BenchPublic(
        id=bench_id,
        kind=kind,
        ratings=RatingsPublic.model_validate(ratings) if isinstance(ratings, dict) else None,
        parameters=parameters,
        state=state,  # type: ignore[arg-type]
        owner=owner,
        current_run_id=lease.run_id if lease is not None and live else None,
        last_sample=lease.last_sample if lease is not None else None,
        last_sample_t_s=lease.last_sample_t_s if lease is not None else None,
        last_stop=StopPublic(
            at=lease.stopped_at,
            reason=lease.stop_reason,
            sample=lease.stop_sample,
            sample_t_s=lease.stop_sample_t_s,
        )
        if lease is not None and lease.stopped_at is not None
        else None,
        stop_request=stop_request_public(stop) if stop is not None else None,
    )


@router.get(
    "",
    summary="List the benches",
    response_model=list[BenchPublic],
    responses={
        200: {"content": {"application/json": {"example": [EXAMPLE_BENCH]}}},
        **error_responses(401, 403),
    },
)
def list_benches(services: ServicesDep, _caller: Viewer) -> list[BenchPublic]:
    ids = list(services.benches)
    ids += [r.id for r in services.repo.list_benches() if r.id not in services.benches]
    return [bench_public(services, i) for i in ids]


@router.get(
    "/{bench_id}",
    summary="One bench: ratings, parameters, live state, last sample",
    response_model=BenchPublic,
    responses={
        200: {"content": {"application/json": {"example": EXAMPLE_BENCH}}},
        **error_responses(401, 403, 404),
    },
)
def get_bench(
    bench_id: Annotated[str, Path(pattern=BENCH_ID_PATTERN, examples=["sim-1"])],
    services: ServicesDep,
    _caller: Viewer,
) -> BenchPublic:
    return bench_public(services, bench_id)


BenchIdPath = Annotated[str, Path(pattern=BENCH_ID_PATTERN, examples=["sim-1"])]

STOP_BODY: dict[str, Any] = {
    "requestBody": {
        "required": False,
        "description": "optional; a text 'reason' is recorded. Nothing in the body can refuse or "
        "delay the stop: it is recorded before the body is parsed, and a body that is not JSON, "
        "or a reason that is not text, is ignored.",
        "content": {
            "application/json": {"schema": {}, "example": {"reason": "smoke from the coupling"}}
        },
    }
}


@router.post(
    "/{bench_id}/stop",
    summary="Bring the bench to a safe stop, whatever runs (never refused to an operator)",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=BenchStopPublic,
    responses=error_responses(401, 403, 404, 422),
    openapi_extra=STOP_BODY,
)
async def stop_bench(
    bench_id: BenchIdPath, request: Request, services: ServicesDep, caller: Operator
) -> BenchStopPublic:
    reason = lenient.reason_in(await lenient.body_or_nothing(request))
    done = await run_in_threadpool(operations.stop_bench, services, caller, bench_id, reason)
    runs = [r.id for r in done.aborted]
    aborted = (
        f"aborts {', '.join(f'run {i}' for i in runs)} (within one sample block)"
        if runs
        else "no run was executing or queued"
    )
    return BenchStopPublic(
        bench_id=bench_id,
        request=stop_request_public(done.request),
        aborted_run_ids=runs,
        outcome=f"stop recorded for bench {bench_id}: {aborted}; its worker brings the bench to "
        f"a safe stop and records it with the sample after it (GET /benches/{bench_id}: last_stop)",
    )
