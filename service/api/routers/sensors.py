"""``/benches/{bench_id}/sensors``: a bench's calibration records (``service.store.sensors``),
and ``/runs/{run_id}/calibration``: the sensors and certificates a run was queued with.

Reading them is a viewer's; registering a sensor (a new certificate) is an admin's, audited in
the same transaction. ``drivebench sensor add|list`` does the same from a shell.
"""

from __future__ import annotations

from datetime import date, datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Path, Query, status
from pydantic import BaseModel, ConfigDict, Field

from service.api.deps import Admin, ServicesDep, Viewer
from service.api.errors import StrictJSONRoute
from service.api.schemas import (
    BENCH_ID_PATTERN,
    MAX_ID,
    Public,
    error_responses,
    example_response,
)
from service.bench.sensors import SensorSpec
from service.store import audit
from service.store import sensors as store
from service.store.sensors import SensorRow
from service.store.tables import utcnow

router = APIRouter(tags=["benches"], route_class=StrictJSONRoute)

Channel = Literal["torque_nm", "speed_rpm", "dc_voltage_v", "dc_current_a"]
Text = Annotated[
    str, Field(min_length=1, max_length=200, pattern=r"^[^\x00-\x1f]*\S[^\x00-\x1f]*$")
]

EXAMPLE_SENSOR = {
    "channel": "torque_nm",
    "model": "T40B 100 N m",
    "serial": "123456",
    "certificate": "DAkkS D-K-15183-01-00 2026-0042",
    "calibrated_on": "2026-03-01",
    "due_on": "2027-03-01",
    "terms": {"offset": 0.02, "gain_error": 0.0005, "drift_per_h": 0.01},
}


class SensorCreate(BaseModel):
    """A sensor for one channel of the bench, with its calibration certificate and the error
    bounds the certificate states; it replaces (retires) the channel's sensor before it."""

    model_config = ConfigDict(extra="forbid")

    channel: Channel
    model: Annotated[str, Field(max_length=200)] = ""
    serial: Text
    certificate: Text
    calibrated_on: date
    due_on: date = Field(description="the date the next calibration is due (still in date on it)")
    terms: SensorSpec = Field(default_factory=SensorSpec, description="the certificate's bounds")


class SensorPublic(Public):
    id: int
    bench_id: str
    channel: str
    model: str
    serial: str
    certificate: str
    calibrated_on: date
    due_on: date
    terms: SensorSpec
    created_at: datetime
    created_by: str | None
    retired_at: datetime | None
    past_due: bool = Field(description="the due date is before today (UTC)")


def sensor_public(row: SensorRow, today: date) -> SensorPublic:
    return SensorPublic.model_validate(
        {**{k: getattr(row, k) for k in SensorRow.__slots__}, "past_due": row.past_due(today)}
    )


BenchId = Annotated[str, Path(pattern=BENCH_ID_PATTERN, examples=["sim-1"])]


@router.get(
    "/benches/{bench_id}/sensors",
    summary="List a bench's sensors and their calibration certificates",
    response_model=list[SensorPublic],
    responses={
        200: example_response([{**EXAMPLE_SENSOR, "id": 1, "bench_id": "sim-1"}]),
        **error_responses(401, 403, 404, 422),
    },
)
def list_sensors(
    bench_id: BenchId,
    services: ServicesDep,
    _caller: Viewer,
    include_retired: Annotated[bool, Query(description="also the replaced records")] = False,
) -> list[SensorPublic]:
    with services.repo.reading() as s:
        services.repo.get_bench(bench_id)  # NotFound: 404
        rows = store.list_sensors(s, bench_id, include_retired=include_retired)
    today = utcnow().date()
    return [sensor_public(r, today) for r in rows]


@router.post(
    "/benches/{bench_id}/sensors",
    summary="Register a sensor (a calibration certificate) for a channel of the bench",
    status_code=status.HTTP_201_CREATED,
    response_model=SensorPublic,
    responses={
        201: example_response({**EXAMPLE_SENSOR, "id": 1, "bench_id": "sim-1"}),
        **error_responses(401, 403, 404, 413, 422),
    },
)
def register_sensor(
    bench_id: BenchId,
    services: ServicesDep,
    caller: Admin,
    body: Annotated[SensorCreate, Body(examples=[EXAMPLE_SENSOR])],
) -> SensorPublic:
    with services.repo.transaction() as s:  # the record and its audit row, together
        row = store.register_sensor(
            s,
            bench_id,
            channel=body.channel,
            serial=body.serial,
            certificate=body.certificate,
            calibrated_on=body.calibrated_on,
            due_on=body.due_on,
            terms=body.terms,
            model=body.model,
            by=caller.name,
        )
        audit.add_audit(
            s,
            "register_sensor",
            "allowed",
            actor_name=caller.name,
            actor_role=caller.role.value,
            target=f"bench {bench_id}",
            detail=f"sensor {row.id}: {row.channel} serial {row.serial}, due {row.due_on}",
            request_id=caller.request_id,
        )
    return sensor_public(row, utcnow().date())


class RunCalibrationPublic(BaseModel):
    """What a run recorded of its bench's sensors when it was queued."""

    checked_on: date | None = Field(description="the date the due dates were checked against")
    policy: str | None = Field(description="the bench's calibration_policy: refuse or deviation")
    sensors: list[dict[str, Any]] = Field(
        description="each registered sensor: id, channel, model, serial, certificate, "
        "calibrated_on, due_on, terms"
    )
    past_due: list[int] = Field(description="ids of the sensors past due (policy deviation)")
    unregistered: list[str] = Field(description="measured channels without a registered sensor")


@router.get(
    "/runs/{run_id}/calibration",
    tags=["runs"],
    summary="The sensors and calibration certificates a run was queued with",
    response_model=RunCalibrationPublic,
    responses={**error_responses(401, 403, 404, 422)},
)
def run_calibration(
    run_id: Annotated[int, Path(ge=1, le=MAX_ID, description="run id", examples=[1])],
    services: ServicesDep,
    _caller: Viewer,
) -> RunCalibrationPublic:
    found = services.repo.get_run_documents(run_id).bench_snapshot.get("calibration")
    recorded: dict[str, Any] = found if isinstance(found, dict) else {}
    return RunCalibrationPublic(
        checked_on=recorded.get("checked_on"),
        policy=recorded.get("policy"),
        sensors=list(recorded.get("sensors") or []),
        past_due=list(recorded.get("past_due") or []),
        unregistered=list(recorded.get("unregistered") or []),
    )
