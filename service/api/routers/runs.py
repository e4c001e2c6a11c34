"""``/runs``: start runs, list and follow them, pause/resume/abort/stop, fetch results.

Routes validate, call one method (``service.api.operations`` or the repository) and map domain
errors to status codes (``service.api.errors``).
"""

from __future__ import annotations

import asyncio
import logging
from typing import Annotated, Any

from fastapi import APIRouter, Body, HTTPException, Path, Query, Request, status
from fastapi.responses import FileResponse, JSONResponse, Response, StreamingResponse
from pydantic import BaseModel
from starlette.concurrency import run_in_threadpool

from service.api import lenient, operations
from service.api.auth import Principal
from service.api.deps import Operator, ServicesDep, Viewer
from service.api.errors import StrictJSONRoute
from service.api.examples import (
    EXAMPLE_CSV,
    EXAMPLE_EVENT,
    EXAMPLE_POINT,
    EXAMPLE_RUN,
    RUN_CREATE_EXAMPLES,
    RUN_EXAMPLE_RESPONSE,
)
from service.api.schemas import (
    BENCH_ID_PATTERN,
    MAX_ID,
    ActionRequest,
    EventPublic,
    Page,
    PointPublic,
    ProgressPublic,
    RunCreate,
    RunPublic,
    TracePublic,
    error_responses,
    example_response,
)
from service.api.services import Services
from service.api.sse import run_stream
from service.engine.records import EventKind
from service.runs.actions import default_reason, outcome
from service.runs.states import RunState
from service.store import exports
from service.store.artifacts import can_logs
from service.store.rows import RunRow

log = logging.getLogger(__name__)


router = APIRouter(prefix="/runs", tags=["runs"], route_class=StrictJSONRoute)

RunId = Annotated[int, Path(ge=1, le=MAX_ID, description="run id", examples=[1])]


def json_response(model: BaseModel, status_code: int = 200) -> Response:
    """``model`` as JSON, serialised once (the route's ``response_model`` documents it)."""
    return Response(model.model_dump_json(), status_code=status_code, media_type="application/json")


def run_public(row: RunRow, action: str | None = None) -> RunPublic:
    """The run as the API shows it; after an ``action``, with what it did (``outcome``)."""
    return RunPublic(
        id=row.id,
        bench_id=row.bench_id,
        sequence_id=row.sequence_id,
        sequence_name=row.sequence_name,
        state=row.state,
        requested_action=row.requested_action,
        requested_by=row.requested_by,
        created_by=row.created_by,
        created_at=row.created_at,
        queued_at=row.queued_at,
        started_at=row.started_at,
        ended_at=row.ended_at,
        reason=row.reason,
        progress=ProgressPublic(
            points_done=row.points_done,
            points_total=row.points_total,
            bench_time_s=row.bench_time_s,
            eta_bench_s=row.eta_bench_s,
            current_label=row.current_label,
            thermal=row.progress_thermal,
        ),
        outcome=None
        if action is None
        else outcome(action, row.state, row.requested_action, row.id),
    )


@router.post(
    "",
    summary="Start a run: validate the sequence against the bench and queue it",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=RunPublic,
    responses={202: RUN_EXAMPLE_RESPONSE, **error_responses(401, 403, 404, 409, 413, 422)},
)
def create_run(
    services: ServicesDep,
    caller: Operator,
    body: Annotated[RunCreate, Body(openapi_examples=RUN_CREATE_EXAMPLES)],
) -> RunPublic:
    return run_public(operations.start_run(services, caller, body))


@router.get(
    "",
    summary="List runs, newest first (filter by state and bench)",
    response_model=Page[RunPublic],
    responses={
        200: example_response({"items": [EXAMPLE_RUN], "total": 1, "offset": 0, "limit": 50}),
        **error_responses(401, 403, 422),
    },
)
def list_runs(
    services: ServicesDep,
    _caller: Viewer,
    state: Annotated[RunState | None, Query(description="only runs in this state")] = None,
    bench: Annotated[
        str | None, Query(pattern=BENCH_ID_PATTERN, description="only this bench")
    ] = None,
    offset: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
) -> Page[RunPublic]:
    page = services.repo.list_runs(state=state, bench_id=bench, offset=offset, limit=limit)
    return Page[RunPublic](
        items=[run_public(r) for r in page.items],
        total=page.total,
        offset=page.offset,
        limit=page.limit,
    )


@router.get(
    "/{run_id}",
    summary="One run: state, reason, progress",
    response_model=RunPublic,
    responses={200: RUN_EXAMPLE_RESPONSE, **error_responses(401, 403, 404, 422)},
)
async def get_run(run_id: RunId, services: ServicesDep, _caller: Viewer) -> Response:
    # polled by every dashboard: one thread-pool hop for the read (a Core select), then the
    # model serialised once on the event loop (a sync route would hop again to validate it)
    return json_response(run_public(await run_in_threadpool(services.repo.get_run, run_id)))


# --- operator actions ----------------------------------------------------------------------

ActionBody = Annotated[ActionRequest | None, Body(examples=[{"reason": "checking the coupling"}])]
ACTION_RESPONSES = {202: RUN_EXAMPLE_RESPONSE, **error_responses(401, 403, 404, 409, 413, 422)}


@router.post(
    "/{run_id}/pause",
    summary="Pause a running run at the next operating point",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=RunPublic,
    responses=ACTION_RESPONSES,
)
def pause_run(
    run_id: RunId, services: ServicesDep, caller: Operator, body: ActionBody = None
) -> RunPublic:
    reason = body.reason if body else None
    return run_public(operations.request_action(services, caller, run_id, "pause", reason), "pause")


@router.post(
    "/{run_id}/resume",
    summary="Resume a paused run, or re-queue an interrupted one (continues at the first "
    "point without a result)",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=RunPublic,
    responses=ACTION_RESPONSES,
)
def resume_run(
    run_id: RunId, services: ServicesDep, caller: Operator, body: ActionBody = None
) -> RunPublic:
    reason = body.reason if body else None
    return run_public(operations.resume_run(services, caller, run_id, reason), "resume")


ABORT_BODY: dict[str, Any] = {
    "requestBody": {
        "required": False,
        "description": "optional; a text 'reason' is recorded. Nothing in the body can refuse or "
        "delay an abort: the abort is delivered before the body is read, and a body that is not "
        "JSON, or a reason that is not text, is ignored.",
        "content": {
            "application/json": {
                "schema": {},
                "example": {"reason": "smoke from the coupling"},
            }
        },
    }
}


def _abort_reason(raw: bytes, caller: Principal) -> str:
    """The reason in an abort body (``lenient.reason_in``), or the default one."""
    return lenient.reason_in(raw) or default_reason("abort", caller.name)


@router.post(
    "/{run_id}/abort",
    summary="Abort a run now (within one sample block); never refused to an operator",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=RunPublic,
    responses={
        **ACTION_RESPONSES,
        200: {"model": RunPublic, "description": "the run had already ended"},
    },
    openapi_extra=ABORT_BODY,
)
async def abort_run(
    run_id: RunId, request: Request, services: ServicesDep, caller: Operator
) -> RunPublic | JSONResponse:
    # the body is read for at most 1 s and parsed by a function that cannot fail: whatever it
    # holds, the abort is recorded (and the bench's worker woken) in the next statement
    reason = _abort_reason(await lenient.body_or_nothing(request), caller)
    row, ended = await run_in_threadpool(operations.abort_run, services, caller, run_id, reason)
    if ended:  # nothing left to abort: 200 with the run as it is, and the answer says so
        content = run_public(row, "abort").model_dump(mode="json")
        content["outcome"] = f"nothing to abort: run {row.id} had already ended {row.state.value}"
        return JSONResponse(status_code=200, content=content)
    return run_public(row, "abort")


@router.post(
    "/{run_id}/stop",
    summary="Stop a run after the current operating point (ends completed)",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=RunPublic,
    responses=ACTION_RESPONSES,
)
def stop_run(
    run_id: RunId, services: ServicesDep, caller: Operator, body: ActionBody = None
) -> RunPublic:
    reason = body.reason if body else None
    return run_public(operations.request_action(services, caller, run_id, "stop", reason), "stop")


# --- results -------------------------------------------------------------------------------


@router.get(
    "/{run_id}/points",
    summary="The measured points of a run, in the order they were committed",
    response_model=list[PointPublic],
    responses={200: example_response([EXAMPLE_POINT]), **error_responses(401, 403, 404, 422)},
)
async def list_points(run_id: RunId, services: ServicesDep, _caller: Viewer) -> Response:
    # points never change once committed: serialised once, then only new ones are read; a
    # fresh cache entry is answered on the event loop, without the thread pool or the database
    body = services.points.fresh_json(run_id)
    if body is None:
        body = await run_in_threadpool(_points_json, services, run_id)
    return Response(body, media_type="application/json")


def _points_json(services: Services, run_id: int) -> bytes:
    services.repo.get_run(run_id)  # NotFound: 404
    return services.points.points_json(run_id)


@router.get(
    "/{run_id}/events",
    summary="Events of a run: state changes, limit warnings and alarms, steady decisions",
    response_model=list[EventPublic],
    responses={200: example_response([EXAMPLE_EVENT]), **error_responses(401, 403, 404, 422)},
)
def list_events(
    run_id: RunId,
    services: ServicesDep,
    _caller: Viewer,
    kind: Annotated[list[EventKind] | None, Query(description="only these kinds")] = None,
    after_id: Annotated[
        int | None, Query(ge=0, le=MAX_ID, description="only events after this id")
    ] = None,
) -> list[EventPublic]:
    services.repo.get_run(run_id)
    rows = services.repo.list_events(run_id, after_id=after_id, kinds=kind)
    return [EventPublic.model_validate(e) for e in rows]


@router.get(
    "/{run_id}/traces",
    summary="The traces of a run (step responses, thermal curves), without their data",
    response_model=list[TracePublic],
    responses={
        200: example_response(
            [
                {
                    "name": "torque_step_1000rpm",
                    "point_index": 0,
                    "n_rows": 1200,
                    "column_names": ["t_s", "speed_rpm", "torque_nm"],
                    "metrics": {"speed_dip_pp_rpm": 3.1, "regulation_time_s": 0.12},
                }
            ]
        ),
        **error_responses(401, 403, 404, 422),
    },
)
def list_traces(run_id: RunId, services: ServicesDep, _caller: Viewer) -> list[TracePublic]:
    services.repo.get_run(run_id)
    return [TracePublic.model_validate(t) for t in services.repo.list_traces(run_id)]


CSV = {"content": {"text/csv": {"schema": {"type": "string"}, "example": EXAMPLE_CSV}}}


@router.get(
    "/{run_id}/efficiency-map.csv",
    summary="Efficiency map as CSV (one row per point, units in the column names)",
    response_class=Response,
    responses={
        200: {**CSV, "description": "opens with pandas.read_csv"},
        **error_responses(401, 403, 404, 422),
    },
)
def efficiency_map_csv(run_id: RunId, services: ServicesDep, _caller: Viewer) -> Response:
    services.repo.get_run(run_id)
    text = exports.efficiency_map_csv([p.record for p in services.repo.list_points(run_id)])
    return Response(
        text,
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="run-{run_id}-efficiency-map.csv"'},
    )


@router.get(
    "/{run_id}/efficiency-map.png",
    summary="Efficiency map plot: contours over speed x torque, measured points marked",
    response_class=Response,
    responses={
        200: {
            "content": {"image/png": {"schema": {"type": "string", "format": "binary"}}},
            "description": "PNG image",
        },
        **error_responses(401, 403, 404, 422),
    },
)
def efficiency_map_png(run_id: RunId, services: ServicesDep, _caller: Viewer) -> Response:
    run = services.repo.get_run(run_id)
    name = run.sequence_name or ""
    png = exports.efficiency_map_png(
        [p.record for p in services.repo.list_points(run_id)],
        title=f"Run {run_id} {name} on {run.bench_id}",
    )
    return Response(png, media_type="image/png")


@router.get(
    "/{run_id}/traces/{name}.csv",
    summary="One trace as CSV (first column: time)",
    response_class=Response,
    responses={
        200: {**CSV, "description": "opens with pandas.read_csv"},
        **error_responses(401, 403, 404, 422),
    },
)
def trace_csv(
    run_id: RunId,
    name: Annotated[
        str,
        # a trace is named after its step's label ("torque step 0 -> 30 N m at 1000 rpm
        # (decoupling none)"): any text but a slash or a control character
        Path(pattern=r"^[^/\x00-\x1f\x7f]{1,200}$", examples=["torque_step_1000rpm"]),
    ],
    services: ServicesDep,
    _caller: Viewer,
) -> Response:
    services.repo.get_run(run_id)
    text = exports.trace_csv(services.repo.get_trace(run_id, name))
    return Response(text, media_type="text/csv")


@router.get(
    "/{run_id}/can-log",
    summary="The raw CAN log of a run on a CAN bench (Vector BLF; the latest attempt)",
    response_class=FileResponse,
    responses={
        200: {
            "content": {
                "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}
            },
            "description": "every frame sent and received, readable with can.LogReader",
        },
        **error_responses(401, 403, 404, 422),
    },
)
def can_log(run_id: RunId, services: ServicesDep, _caller: Viewer) -> FileResponse:
    run = services.repo.get_run(run_id)
    logs = can_logs(services.settings.data_dir, run_id)
    if not logs:
        raise HTTPException(
            status_code=404,
            detail=f"run {run_id} has no raw CAN log: bench {run.bench_id} did not write one "
            "(only CAN benches do)",
        )
    return FileResponse(
        logs[-1], media_type="application/octet-stream", filename=f"run-{run_id}-{logs[-1].name}"
    )


# --- live stream ---------------------------------------------------------------------------


@router.get(
    "/{run_id}/stream",
    summary="Server-sent events: state, progress, points, events of a run until it ends",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {"text/event-stream": {"schema": {"type": "string"}}},
            "description": "event: state|progress|point|event, data: one JSON object; "
            "the points and events already stored come first",
        },
        **error_responses(401, 403, 404, 422),
    },
)
async def stream_run(
    run_id: RunId, request: Request, services: ServicesDep, _caller: Viewer
) -> StreamingResponse:
    run = await asyncio.to_thread(services.repo.get_run, run_id)  # NotFound: 404, not a stream
    return StreamingResponse(
        run_stream(services.repo, services.broker, run, request, services.shutting_down),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )
