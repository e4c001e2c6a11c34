"""Calibration records: the sensors a bench measures with, their certificates and due dates.

A sensor is registered for one channel of one bench (``torque_nm``, ``speed_rpm``,
``dc_voltage_v``, ``dc_current_a``) with its serial, its calibration certificate, the date it was
calibrated, the date it is due again, and the error bounds the certificate states
(``service.bench.sensors.SensorSpec``). Registering a sensor for a channel retires the one
registered before (a new certificate, or another sensor): a bench has one active sensor per
channel, and the retired records stay, for the runs that used them.

When a run is queued (``service.runs.operations.start``) ``admit_run`` checks the bench's active
sensors against today's date: a sensor past its due date (due before today; on the due date it
is still in date) refuses the run with a message naming the sensor, its due date and today,
unless the bench's policy (``calibration_policy: deviation``, in its profile or simulated-bench
settings) allows it, and then the run records a ``deviation`` event. Either way the run's bench
snapshot records the sensors and certificates it runs with (``calibration``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from datetime import date, datetime
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from service.bench.sensors import CALIBRATION_POLICIES, SENSOR_CHANNELS, SensorSpec
from service.store import results
from service.store.errors import NotFound, StoreError
from service.store.tables import BenchTable, RunTable, SensorTable, utcnow

__all__ = [
    "CalibrationExpired",
    "InvalidSensor",
    "SensorRow",
    "admit_run",
    "calibration_policy",
    "certified_terms",
    "list_sensors",
    "register_sensor",
]


class InvalidSensor(StoreError):
    """A sensor registration names a field with a value it cannot have (the message says)."""


class CalibrationExpired(StoreError):
    """A run on a bench whose sensor is past its calibration due date (policy ``refuse``)."""

    def __init__(self, bench_id: str, expired: list[SensorRow], today: date) -> None:
        shown = "; ".join(
            f"sensor {r.id} ({r.channel}, serial {r.serial}, certificate {r.certificate}) was "
            f"due for calibration on {r.due_on.isoformat()}"
            for r in expired
        )
        super().__init__(
            f"bench {bench_id!r}: {shown}; today is {today.isoformat()}: recalibrate it and "
            "register its new certificate (POST /benches/{id}/sensors), or set the bench's "
            "calibration_policy to 'deviation' to run with a recorded deviation"
        )
        self.bench_id = bench_id
        self.expired = expired
        self.today = today


@dataclass(frozen=True, slots=True)
class SensorRow:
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

    def past_due(self, today: date) -> bool:
        return self.due_on < today

    def to_dict(self) -> dict[str, Any]:
        """The record as a run's snapshot keeps it (JSON)."""
        return {
            "id": self.id,
            "channel": self.channel,
            "model": self.model,
            "serial": self.serial,
            "certificate": self.certificate,
            "calibrated_on": self.calibrated_on.isoformat(),
            "due_on": self.due_on.isoformat(),
            "terms": self.terms.model_dump(),
        }


def _row(t: SensorTable) -> SensorRow:
    return SensorRow(
        id=t.id,
        bench_id=t.bench_id,
        channel=t.channel,
        model=t.model,
        serial=t.serial,
        certificate=t.certificate,
        calibrated_on=t.calibrated_on,
        due_on=t.due_on,
        terms=SensorSpec.model_validate(t.terms),
        created_at=t.created_at,
        created_by=t.created_by,
        retired_at=t.retired_at,
    )


def register_sensor(
    s: Session,
    bench_id: str,
    *,
    channel: str,
    serial: str,
    certificate: str,
    calibrated_on: date,
    due_on: date,
    terms: SensorSpec | Mapping[str, Any] | None = None,
    model: str = "",
    by: str | None = None,
) -> SensorRow:
    """Register a sensor for ``channel`` of the bench; the one it replaces is retired."""
    if s.get(BenchTable, bench_id) is None:
        raise NotFound("bench", bench_id)
    if channel not in SENSOR_CHANNELS:
        raise InvalidSensor(f"channel = {channel!r}: must be one of {', '.join(SENSOR_CHANNELS)}")
    for name, value in (("serial", serial), ("certificate", certificate)):
        if not value.strip():
            raise InvalidSensor(f"{name} = {value!r}: must not be empty")
    if due_on <= calibrated_on:
        raise InvalidSensor(
            f"due_on = {due_on.isoformat()}: must be after calibrated_on = "
            f"{calibrated_on.isoformat()}"
        )
    spec = terms if isinstance(terms, SensorSpec) else SensorSpec.model_validate(dict(terms or {}))
    now = utcnow()
    s.execute(
        update(SensorTable)
        .where(
            SensorTable.bench_id == bench_id,
            SensorTable.channel == channel,
            SensorTable.retired_at.is_(None),
        )
        .values(retired_at=now)
        .execution_options(synchronize_session=False)
    )
    row = SensorTable(
        bench_id=bench_id,
        channel=channel,
        model=model,
        serial=serial,
        certificate=certificate,
        calibrated_on=calibrated_on,
        due_on=due_on,
        terms=spec.model_dump(),
        created_at=now,
        created_by=by,
    )
    s.add(row)
    s.flush()
    return _row(row)


def list_sensors(s: Session, bench_id: str, *, include_retired: bool = False) -> list[SensorRow]:
    """The bench's sensors, by channel (the active ones; with ``include_retired``, all, newest
    first within a channel)."""
    stmt = select(SensorTable).where(SensorTable.bench_id == bench_id)
    if not include_retired:
        stmt = stmt.where(SensorTable.retired_at.is_(None))
    rows = s.execute(stmt.order_by(SensorTable.channel, SensorTable.id.desc())).scalars()
    return [_row(r) for r in rows]


def calibration_policy(snapshot: Mapping[str, Any]) -> str:
    """A bench's ``calibration_policy`` from its snapshot: a simulated bench's own key, a CAN
    bench's profile's; ``refuse`` where it says none."""
    policy = snapshot.get("calibration_policy")
    profile = snapshot.get("profile")
    if policy is None and isinstance(profile, Mapping):
        model = profile.get("profile")
        if isinstance(model, Mapping):
            policy = model.get("calibration_policy")
    return str(policy) if policy in CALIBRATION_POLICIES else "refuse"


def certified_terms(snapshot: Mapping[str, Any]) -> dict[str, SensorSpec]:
    """Channel -> the bounds of the sensor a run recorded (``calibration.sensors`` of its bench
    snapshot), for the sensors whose certificate states any (a record without bounds leaves the
    bench's declared ones)."""
    calibration = snapshot.get("calibration")
    records = calibration.get("sensors") if isinstance(calibration, Mapping) else None
    out: dict[str, SensorSpec] = {}
    for record in records if isinstance(records, list) else []:
        spec = SensorSpec.model_validate(record.get("terms") or {})
        if spec != SensorSpec():
            out[str(record["channel"])] = spec
    return out


def admit_run(s: Session, run_id: int, *, today: date | None = None) -> list[SensorRow]:
    """Check the sensors of a run's bench (module doc): ``CalibrationExpired`` under policy
    ``refuse`` when one is past due, else a ``deviation`` event per such sensor; the run's bench
    snapshot records the sensors and certificates (``calibration``). Returns the past-due ones."""
    run = s.get(RunTable, run_id)
    if run is None:
        raise NotFound("run", run_id)
    day = today or utcnow().date()
    sensors = list_sensors(s, run.bench_id)
    snapshot = dict(run.bench_snapshot or {})
    policy = calibration_policy(snapshot)
    expired = [r for r in sensors if r.past_due(day)]
    if expired and policy == "refuse":
        raise CalibrationExpired(run.bench_id, expired, day)
    for r in expired:
        results.add_event(
            s,
            run_id,
            "deviation",
            (
                f"sensor {r.id} ({r.channel}, serial {r.serial}, certificate {r.certificate}) "
                f"was due for calibration on {r.due_on.isoformat()}, today is {day.isoformat()}: "
                "run with a recorded deviation (calibration_policy: deviation)"
            ),
            {"sensor": r.to_dict(), "today": day.isoformat(), "policy": policy},
        )
    snapshot["calibration"] = {
        "checked_on": day.isoformat(),
        "policy": policy,
        "sensors": [r.to_dict() for r in sensors],
        "past_due": [r.id for r in expired],
        "unregistered": [ch for ch in SENSOR_CHANNELS if ch not in {r.channel for r in sensors}],
    }
    run.bench_snapshot = snapshot
    s.flush()
    return expired


def recorded_sensors(snapshot: Mapping[str, Any] | None) -> list[dict[str, Any]] | None:
    """The sensors a run's bench snapshot records (``admit_run``: ``calibration.sensors``, each
    ``SensorRow.to_dict``), or ``None`` if it records none (no sensor registered for the bench,
    or a run queued before any check)."""
    calibration = (snapshot or {}).get("calibration")
    found = calibration.get("sensors") if isinstance(calibration, Mapping) else None
    if not isinstance(found, list):
        found = (snapshot or {}).get("sensors")  # a snapshot that lists them itself
    listed = [dict(x) for x in found if isinstance(x, Mapping)] if isinstance(found, list) else []
    return listed or None
