"""``/benches``: the test beds, their ratings, parameters, live state and last sample."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path

from service.api.deps import ServicesDep, Viewer
from service.api.errors import StrictJSONRoute
from service.api.schemas import BENCH_ID_PATTERN, BenchPublic, RatingsPublic, error_responses
from service.api.services import Services
from service.runs.states import RunState
from service.store import NotFound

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
    "current_run_id": 3,
    "last_sample": {"speed_rpm": 1000.2, "torque_nm": 20.1, "winding_temp_c": 41.3},
    "last_sample_t_s": 12.5,
}


def bench_state(services: Services, bench_id: str) -> tuple[str, int | None]:
    """(idle | running | paused | offline, current run id)."""
    worker = services.workers.get(bench_id)
    if worker is None:
        return "offline", None
    run_id = worker.current_run_id
    if run_id is None:
        return "idle", None
    try:
        state = services.repo.get_run(run_id).state
    except NotFound:
        return "idle", None
    return ("paused" if state == RunState.PAUSED else "running"), run_id


def bench_public(services: Services, bench_id: str) -> BenchPublic:
    slot = services.benches.get(bench_id)
    state, run_id = bench_state(services, bench_id)
    if slot is not None:
        live = services.workers[bench_id].live()
        return BenchPublic(
            id=slot.id,
            kind=slot.kind,
            ratings=RatingsPublic.model_validate(slot.ratings.model_dump()),
            parameters=slot.snapshot,
            state=state,  # type: ignore[arg-type]
            current_run_id=run_id,
            last_sample=live.last_sample,
            last_sample_t_s=live.last_sample_t_s,
        )
    row = services.repo.get_bench(bench_id)  # registered by another process: NotFound -> 404
    ratings = row.profile.get("ratings")
    return BenchPublic(
        id=row.id,
        kind=row.kind,
        ratings=RatingsPublic.model_validate(ratings) if isinstance(ratings, dict) else None,
        parameters=row.profile,
        state="offline",
        last_sample=None,
        last_sample_t_s=None,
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
