"""The test report's content as plain data, read from the stored run.

``collect_report(repo, run_id)`` reads the run through the repository (the run, its documents,
points, traces, events) and returns a ``ReportData``: nothing here draws or formats. The renderers
(``html``, ``pdf``) take it through ``layout``, so both show the same content.

What other parts of the service may add later is one optional field each, shown as "not
declared" (or "not approved") when absent and never made up:

- per point, ``evidence["uncertainty"][q] = {"value", "u95", "k", "budget"}`` for ``q`` in
  ``UNCERTAIN_QUANTITIES`` -> ``PointLine.quantities[q].u95``;
- the sensors that measured the run, with their certificates -> ``ReportData.sensors``;
- identified plant parameters -> ``ReportData.identified``;
- the release of the report (approver, time, role, hash) -> ``ReportData.release``.

The run's sensors and identified parameters are looked up by name (``declared``) on the run's
row, its documents and its bench snapshot, in that order: wherever the run keeps them.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, date, datetime
from typing import TYPE_CHECKING, Any

from service.engine.records import PointRecord
from service.jsonsafe import json_safe
from service.store.rows import EventRow, RunDocuments, RunRow, TraceRow
from service.store.sensors import recorded_sensors

if TYPE_CHECKING:
    from service.store.repository import Repository

#: the point quantities that carry an expanded uncertainty (GUM, k = 2) when the bench declares
#: its sensors; ``loss_w`` is derived here (``loss_w``)
UNCERTAIN_QUANTITIES: tuple[str, ...] = ("efficiency", "p_mech_w", "p_elec_w", "loss_w")
#: event kinds that are not listed one by one (each point's steady decision is in its row)
SUMMARISED_EVENT_KINDS: frozenset[str] = frozenset({"steady"})
#: event kinds that are alarms or faults (shown apart, and each one a deviation)
ALARM_KINDS: frozenset[str] = frozenset({"limit_alarm", "fault"})

REPORT_TITLE = "Test report: electric drive on a test bed"


@dataclass(frozen=True)
class Lab:
    name: str | None = None
    address: str | None = None


@dataclass(frozen=True)
class Quantity:
    """A result with its expanded uncertainty (``u95``, coverage factor ``k``), or ``None``
    for both where none was declared."""

    value: float
    u95: float | None = None
    k: float | None = None
    budget: Mapping[str, Any] | None = None


@dataclass(frozen=True)
class PointLine:
    record: PointRecord
    quantities: Mapping[str, Quantity]

    @property
    def loss_w(self) -> float:
        return self.quantities["loss_w"].value


@dataclass(frozen=True)
class ThermalCurve:
    """A thermal hold's stored curve and the evidence of its decision (``metrics``)."""

    name: str
    point_index: int | None
    t_s: tuple[float, ...]
    temp_c: tuple[float, ...]
    evidence: Mapping[str, Any]

    @property
    def partial(self) -> bool:
        return bool(self.evidence.get("partial"))


@dataclass(frozen=True)
class Deviation:
    """A departure from the method as planned (ISO/IEC 17025 7.8.2.1 k)."""

    what: str
    detail: str


@dataclass(frozen=True)
class ReportData:
    report_id: str
    title: str
    lab: Lab
    issued_at: datetime  # the release's time once released; else when the draft was made
    run: RunRow
    documents: RunDocuments
    sequence_hash: str | None
    points: tuple[PointLine, ...]
    thermal: tuple[ThermalCurve, ...]
    trace_names: tuple[str, ...]
    events: tuple[EventRow, ...]  # all but SUMMARISED_EVENT_KINDS
    summarised_events: Mapping[str, int]  # kind -> how many were not listed
    deviations: tuple[Deviation, ...]
    results_sha256: str
    sensors: tuple[Mapping[str, Any], ...] | None = None
    identified: Mapping[str, Any] | None = None
    release: Mapping[str, Any] | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def released(self) -> bool:
        return self.release is not None

    @property
    def alarms(self) -> tuple[EventRow, ...]:
        return tuple(e for e in self.events if e.kind in ALARM_KINDS)

    @property
    def uncertainty_declared(self) -> bool:
        return any(q.u95 is not None for p in self.points for q in p.quantities.values())


def loss_w(record: PointRecord) -> float:
    """Power lost in the drive: ``p_elec_w - p_mech_w`` in both quadrants (motoring: drawn less
    delivered; generating, both negative: |shaft power in| less |electrical power out|)."""
    return record.p_elec_w - record.p_mech_w


def point_line(record: PointRecord) -> PointLine:
    declared = record.evidence.get("uncertainty")
    declared = declared if isinstance(declared, Mapping) else {}
    values = {
        "efficiency": record.efficiency,
        "p_mech_w": record.p_mech_w,
        "p_elec_w": record.p_elec_w,
        "loss_w": loss_w(record),
    }
    quantities: dict[str, Quantity] = {}
    for name, value in values.items():
        entry = declared.get(name)
        if not isinstance(entry, Mapping):
            quantities[name] = Quantity(value)
            continue
        quantities[name] = Quantity(
            value=_float(entry.get("value"), value),
            u95=_opt_float(entry.get("u95")),
            k=_opt_float(entry.get("k")),
            budget=entry.get("budget") if isinstance(entry.get("budget"), Mapping) else None,
        )
    return PointLine(record, quantities)


def _float(value: Any, default: float) -> float:
    return default if value is None else float(value)


def _opt_float(value: Any) -> float | None:
    if value is None:
        return None
    number = float(value)
    return number if math.isfinite(number) else None


def declared(name: str, run: RunRow, documents: RunDocuments) -> Any:
    """What the run keeps under ``name``: a field of its row or documents, else a key of its
    bench snapshot; ``None`` if none has it."""
    for holder in (run, documents):
        value = getattr(holder, name, None)
        if value is not None:
            return value
    return documents.bench_snapshot.get(name)


def results_digest(
    run: RunRow,
    documents: RunDocuments,
    points: Sequence[PointRecord],
    traces: Sequence[TraceRow],
    events: Sequence[EventRow],
) -> str:
    """SHA-256 of what the run measured and what it ran (canonical JSON): the same stored
    results give the same digest, any change to them another one."""
    content = {
        "run": run.id,
        "bench": run.bench_id,
        "sequence": documents.sequence_snapshot,
        "plan": documents.plan,
        "bench_snapshot": documents.bench_snapshot,
        "points": [p.to_json() for p in sorted(points, key=lambda p: p.index)],
        "traces": [{"name": t.name, "columns": t.columns, "metrics": t.metrics} for t in traces],
        "events": [{"t_s": e.t_s, "kind": e.kind, "message": e.message} for e in events],
    }
    text = json.dumps(json_safe(content), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def report_id(run_id: int, digest: str) -> str:
    """Unique per run and per state of its results: ``DB-R<run>-<first 8 of the digest>``."""
    return f"DB-R{run_id:06d}-{digest[:8].upper()}"


def deviations(
    run: RunRow,
    documents: RunDocuments,
    points: Sequence[PointRecord],
    events: Sequence[EventRow],
    sensors: Sequence[Mapping[str, Any]] | None,
) -> list[Deviation]:
    """Where the run departed from its method: it did not complete, planned points have no
    result, points were measured without steady state or with a note on how efficiency was
    found, limits were hit, sensors were past their calibration due date, and anything recorded
    as a deviation (an event of kind ``deviation`` or with ``deviation`` in its data)."""
    out: list[Deviation] = []
    if run.state.value != "completed":
        out.append(Deviation(f"run {run.state.value}", run.reason or "no reason recorded"))
    measured = {p.index for p in points}
    missing = max(0, run.points_total - len(measured))
    if missing:
        out.append(
            Deviation(
                "points without a result",
                f"{missing} of {run.points_total} planned points were not measured",
            )
        )
    clipped = (documents.plan or {}).get("clipped") or []
    if clipped:
        out.append(
            Deviation(
                "grid points left out",
                f"{len(clipped)} grid points lie outside the bench envelope and were not planned",
            )
        )
    unsteady = sorted(p.index for p in points if not p.steady)
    if unsteady:
        out.append(
            Deviation(
                "measured without steady state",
                f"{len(unsteady)} point(s): {', '.join(map(str, unsteady[:30]))}"
                + (" ..." if len(unsteady) > 30 else ""),
            )
        )
    notes = sorted({str(p.evidence["efficiency"]) for p in points if "efficiency" in p.evidence})
    for note in notes:
        out.append(Deviation("efficiency", note))
    for e in events:
        if e.kind in ALARM_KINDS or e.kind in ("limit_warning", "plausibility"):
            out.append(Deviation(e.kind.replace("_", " "), _event_text(e)))
        elif e.kind == "deviation" or "deviation" in e.data:
            out.append(Deviation("recorded deviation", _event_text(e)))
    test_day = (run.started_at or run.created_at).date()
    for sensor in sensors or ():
        due = parse_date(sensor_field(sensor, "due"))
        if due is not None and due < test_day:
            out.append(
                Deviation(
                    "calibration past due",
                    f"sensor {sensor_field(sensor, 'id') or '?'}: due {due.isoformat()}, "
                    f"tested {test_day.isoformat()}",
                )
            )
    return out


def _event_text(e: EventRow) -> str:
    when = f"t = {e.t_s:.1f} s: " if e.t_s is not None else ""
    return f"{when}{e.message}"


#: the names a sensor's fields may go by in its record, per field shown
SENSOR_FIELDS: dict[str, tuple[str, ...]] = {
    "id": ("id", "sensor_id", "name"),
    "channel": ("channel", "channels", "quantity"),
    "serial": ("serial", "serial_number"),
    "certificate": ("certificate", "certificate_ref", "certificate_reference", "cert"),
    "calibrated": ("calibrated_on", "calibration_date", "calibrated", "calibrated_at"),
    "due": ("due_on", "due_date", "due", "calibration_due"),
}


def _flat(sensor: Mapping[str, Any]) -> dict[str, Any]:
    """The sensor's fields with those of a nested mapping (``certificate: {ref, due_on}``,
    ``calibration: {...}``) one level up; its own fields win. A nested certificate stands for
    its reference."""
    flat: dict[str, Any] = {}
    for value in sensor.values():
        if isinstance(value, Mapping):
            flat.update({k: v for k, v in value.items() if not isinstance(v, Mapping)})
    flat.update({k: v for k, v in sensor.items() if not isinstance(v, Mapping)})
    cert = sensor.get("certificate")
    if isinstance(cert, Mapping):
        flat["certificate"] = next(
            (cert[k] for k in ("ref", "reference", "number", "id") if cert.get(k)), None
        )
    return flat


def sensor_field(sensor: Mapping[str, Any], what: str) -> str | None:
    flat = _flat(sensor)
    for key in SENSOR_FIELDS[what]:
        value = flat.get(key)
        if value not in (None, ""):
            if isinstance(value, list | tuple):
                return ", ".join(map(str, value))
            return str(value)
    return None


def parse_date(text: str | None) -> date | None:
    if not text:
        return None
    try:
        return datetime.fromisoformat(text).date()
    except ValueError:
        try:
            return date.fromisoformat(text[:10])
        except ValueError:
            return None


def thermal_curves(traces: Sequence[TraceRow]) -> list[ThermalCurve]:
    curves = []
    for t in traces:
        if not t.name.startswith("thermal_") or "t_s" not in t.columns:
            continue
        temps = next((v for k, v in t.columns.items() if k != "t_s"), [])
        curves.append(
            ThermalCurve(
                name=t.name,
                point_index=t.point_index,
                t_s=tuple(math.nan if v is None else float(v) for v in t.columns["t_s"]),
                temp_c=tuple(math.nan if v is None else float(v) for v in temps),
                evidence=dict(t.metrics),
            )
        )
    return curves


def latest_traces(repo: Repository, run_id: int) -> list[TraceRow]:
    """Every trace of the run once (a name stored twice, by a resumed run: the latest)."""
    names = list(dict.fromkeys(info.name for info in repo.list_traces(run_id)))
    return [repo.get_trace(run_id, name) for name in names]


def collect_report(
    repo: Repository,
    run_id: int,
    *,
    lab: Lab | None = None,
    issued_at: datetime | None = None,
    release: Mapping[str, Any] | None = None,
) -> ReportData:
    """The report of run ``run_id`` as stored now (``NotFound`` for no such run).

    ``issued_at``: when this draft is issued (default now, UTC); a ``release`` (approver, time,
    role, hash) makes its time the date of issue; by default the run's release as stored
    (``service.store.releases``: an engineer's approval of the report), if there is one."""
    run = repo.get_run(run_id)
    if release is None:
        from service.store.releases import release_of

        with repo.reading() as s:
            release = release_of(s, run_id)
    documents = repo.get_run_documents(run_id)
    records = [p.record for p in repo.list_points(run_id)]
    records.sort(key=lambda p: p.index)
    traces = latest_traces(repo, run_id)
    events = repo.list_events(run_id)
    sequence_hash = None
    if run.sequence_id is not None:
        sequence_hash = repo.get_sequence(run.sequence_id).content_hash
    # the certificates the run was admitted with (``service.store.sensors.admit_run``), else
    # what the bench declares of its sensors (error bounds per channel, no certificate)
    sensors = _sensors(
        recorded_sensors(documents.bench_snapshot) or declared("sensors", run, documents)
    )
    identified = declared("identified", run, documents)
    digest = results_digest(run, documents, records, traces, events)
    issued = _release_time(release) or issued_at or datetime.now(UTC)
    summarised: dict[str, int] = {}
    for e in events:
        if e.kind in SUMMARISED_EVENT_KINDS:
            summarised[e.kind] = summarised.get(e.kind, 0) + 1
    return ReportData(
        report_id=report_id(run.id, digest),
        title=REPORT_TITLE,
        lab=lab or Lab(),
        issued_at=issued,
        run=run,
        documents=documents,
        sequence_hash=sequence_hash,
        points=tuple(point_line(r) for r in records),
        thermal=tuple(thermal_curves(traces)),
        trace_names=tuple(t.name for t in traces),
        events=tuple(e for e in events if e.kind not in SUMMARISED_EVENT_KINDS),
        summarised_events=summarised,
        deviations=tuple(deviations(run, documents, records, events, sensors)),
        results_sha256=digest,
        sensors=sensors,
        identified=identified if isinstance(identified, Mapping) and identified else None,
        release=dict(release) if release is not None else None,
    )


def _sensors(value: Any) -> tuple[Mapping[str, Any], ...] | None:
    if isinstance(value, Mapping):  # {sensor id: record}
        return tuple(
            {"id": k, **v} if isinstance(v, Mapping) else {"id": k} for k, v in value.items()
        )
    if isinstance(value, list | tuple) and value:
        return tuple(v for v in value if isinstance(v, Mapping))
    return None


def _release_time(release: Mapping[str, Any] | None) -> datetime | None:
    if release is None:
        return None
    value = release.get("time") or release.get("at") or release.get("released_at")
    if isinstance(value, datetime):
        return value
    if isinstance(value, str):
        try:
            return datetime.fromisoformat(value)
        except ValueError:
            return None
    return None
