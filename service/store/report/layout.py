"""The report's content as a list of blocks (headings, key-value lists, tables, figures, text),
built once from ``ReportData`` and rendered by both ``html`` and ``pdf``: the two formats show
the same items in the same order.

Section 1 holds the items of ISO/IEC 17025 7.8.2.1 (title, laboratory, unique id, customer,
method, item, dates of test and of issue, results with units, deviations, who authorised it);
the sections after it give each in full.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Literal

import yaml

from service.store.report.collect import (
    SENSOR_FIELDS,
    ReportData,
    declared,
    parse_date,
    sensor_field,
)
from service.store.report.figures import FigureSpec, report_figures
from service.store.report.units import unit_of

NOT_DECLARED = "not declared"
NOT_APPROVED = "not approved"
STATEMENT = (
    "The results relate only to the item tested, under the conditions stated in this report. "
    "This report shall not be reproduced except in full without the laboratory's approval."
)


@dataclass(frozen=True)
class Heading:
    text: str
    level: int = 1


@dataclass(frozen=True)
class Paragraph:
    text: str
    tone: Literal["normal", "warning", "ok"] = "normal"


@dataclass(frozen=True)
class KeyValues:
    rows: tuple[tuple[str, str], ...]


@dataclass(frozen=True)
class Table:
    columns: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    note: str | None = None
    small: bool = False  # many columns: a smaller font


@dataclass(frozen=True)
class FigureBlock:
    spec: FigureSpec


@dataclass(frozen=True)
class Preformatted:
    text: str


Block = Heading | Paragraph | KeyValues | Table | FigureBlock | Preformatted


@dataclass
class Document:
    title: str
    report_id: str
    draft: bool
    blocks: list[Block] = field(default_factory=list)
    end_text: str = ""


def num(value: float | None, digits: int = 2) -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    return f"{value:.{digits}f}"


def when(value: datetime | None) -> str:
    return value.strftime("%Y-%m-%d %H:%M:%S UTC") if value is not None else "n/a"


def _plain(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}" if math.isfinite(value) else "n/a"
    if isinstance(value, Mapping | list | tuple):
        return yaml.safe_dump(value, default_flow_style=True, sort_keys=False, width=200).strip()
    return "n/a" if value is None else str(value)


def build(data: ReportData) -> Document:
    doc = Document(data.title, data.report_id, not data.released)
    b = doc.blocks
    b.append(Heading(data.title))
    if data.released:
        b.append(Paragraph(f"Released report {data.report_id}.", "ok"))
    else:
        b.append(
            Paragraph(
                f"DRAFT, {NOT_APPROVED}: report {data.report_id} has not been authorised for "
                "release; its results may still change.",
                "warning",
            )
        )
    b += identification(data)
    b += method(data)
    b += bench_and_sensors(data)
    b += results(data)
    b += points_table(data)
    b += events(data)
    b += deviations(data)
    b += approval(data)
    b.append(Paragraph(STATEMENT))
    doc.end_text = f"End of report {data.report_id}"
    return doc


def item_tested(data: ReportData) -> str:
    snap = data.documents.bench_snapshot
    item = declared("item", data.run, data.documents)
    if isinstance(item, Mapping) and item:
        return ", ".join(f"{k}: {v}" for k, v in item.items())
    kind = snap.get("kind", "")
    if kind == "simulated":
        return (
            f"simulated drive on bench {data.run.bench_id} (the paper's plant model, seed "
            f"{snap.get('seed')}, noise {'on' if snap.get('noise') else 'off'}); serial number "
            f"{NOT_DECLARED}"
        )
    name = snap.get("name")
    return (
        f"drive on bench {data.run.bench_id} ({kind or 'kind unknown'}"
        + (f", profile {name}" if name else "")
        + f"); serial number {NOT_DECLARED}"
    )


def approver(data: ReportData) -> str:
    r = data.release
    if r is None:
        return f"{NOT_APPROVED} (draft)"
    role = r.get("role")
    return (
        f"{r.get('approver') or r.get('by') or '?'}"
        + (f" ({role})" if role else "")
        + (f", {when(data.issued_at)}")
    )


def identification(data: ReportData) -> list[Block]:
    run, docs = data.run, data.documents
    seq = docs.sequence_snapshot
    uncertainty = (
        "expanded uncertainty U95 (k = 2) per point"
        if data.uncertainty_declared
        else f"uncertainty {NOT_DECLARED} (the bench declares no sensor terms)"
    )
    return [
        Heading("1 Report identification (ISO/IEC 17025 7.8.2.1)"),
        KeyValues(
            (
                ("Title", data.title),
                ("Laboratory", data.lab.name or NOT_DECLARED),
                ("Laboratory address", data.lab.address or NOT_DECLARED),
                ("Report id", f"{data.report_id} (on every page of the PDF, with page n of N)"),
                (
                    "Place of test",
                    f"bench {run.bench_id}"
                    + (f", {data.lab.address}" if data.lab.address else ", address not declared"),
                ),
                ("Customer", NOT_DECLARED),
                (
                    "Method",
                    f"sequence {seq.get('name', run.sequence_name)} version "
                    f"{seq.get('version', 'n/a')}, as run: its compiled plan (section 2)",
                ),
                ("Item tested", item_tested(data)),
                ("Test started", when(run.started_at)),
                ("Test ended", when(run.ended_at)),
                ("Date of issue", when(data.issued_at)),
                (
                    "Run",
                    f"{run.id}: {run.state.value}" + (f" ({run.reason})" if run.reason else ""),
                ),
                (
                    "Results",
                    f"{len(data.points)} points with units (sections 4, 5); {uncertainty}",
                ),
                ("Deviations from the method", f"{len(data.deviations)} (section 7)"),
                ("Authorised by", approver(data)),
                ("Results SHA-256", data.results_sha256),
            )
        ),
    ]


def method(data: ReportData) -> list[Block]:
    docs = data.documents
    seq, plan = docs.sequence_snapshot, docs.plan or {}
    steps = plan.get("steps") or []
    counts = Counter(str(s.get("type")) for s in steps if isinstance(s, Mapping))
    modes = sorted({str(s.get("mode")) for s in steps if s.get("type") == "set_decoupling"})
    rows = [
        ("Sequence", f"{seq.get('name', 'n/a')} version {seq.get('version', 'n/a')}"),
        ("Description", str(seq.get("description", "")).strip() or "none"),
        (
            "Stored sequence",
            f"id {data.run.sequence_id}, sha256 {data.sequence_hash}"
            if data.sequence_hash
            else "submitted inline (not stored as a sequence)",
        ),
        ("Decoupling", ", ".join(modes) or "none set"),
        ("Points planned", str(plan.get("points_total", data.run.points_total))),
        ("Points measured", str(len(data.points))),
        ("Grid points outside the envelope", str(len(plan.get("clipped") or []))),
        ("Ratings checked against", _plain(plan.get("ratings", {}))),
        ("Limits", _plain(plan.get("limits") or {}) if plan.get("limits") else "the ratings"),
    ]
    out: list[Block] = [
        Heading("2 Method: the sequence and its plan as run"),
        KeyValues(tuple(rows)),
    ]
    if plan:
        out.append(Table(("plan step", "count"), tuple((k, str(v)) for k, v in counts.items())))
    else:
        out.append(
            Paragraph("The run stored no compiled plan (it predates stored plans).", "warning")
        )
    out.append(Heading("Sequence document as submitted", 2))
    out.append(Preformatted(yaml.safe_dump(seq, sort_keys=False, width=96, allow_unicode=True)))
    return out


def bench_and_sensors(data: ReportData) -> list[Block]:
    snap = data.documents.bench_snapshot
    rows = [("Bench", data.run.bench_id), ("Kind", str(snap.get("kind", "n/a")))]
    for key in ("name", "seed", "noise", "dt_s", "pace", "interface", "channel"):
        if key in snap:
            rows.append((key, _plain(snap[key])))
    rows.append(("Ratings", _plain(snap.get("ratings", {}))))
    out: list[Block] = [Heading("3 Bench, item and sensors"), KeyValues(tuple(rows))]
    params = snap.get("params")
    if isinstance(params, Mapping) and params:
        out.append(Heading("Plant parameters of the simulated bench", 2))
        cells = [(k, _plain(v)) for k, v in params.items()]
        half = (len(cells) + 1) // 2  # two pairs of columns: half the length
        rows_p = tuple(
            (*cells[i], *(cells[i + half] if i + half < len(cells) else ("", "")))
            for i in range(half)
        )
        out.append(Table(("parameter", "value", "parameter", "value"), rows_p))
    out.append(Heading("Sensors and calibration certificates", 2))
    if data.sensors is None:
        out.append(
            Paragraph(
                f"Sensors: {NOT_DECLARED}. The run records no sensor identification and "
                "no calibration certificate.",
                "warning",
            )
        )
    else:
        test_day = (data.run.started_at or data.run.created_at).date()
        rows_s = []
        for s in data.sensors:
            due = parse_date(sensor_field(s, "due"))
            status = NOT_DECLARED if due is None else ("in date" if due >= test_day else "PAST DUE")
            rows_s.append((*(sensor_field(s, k) or NOT_DECLARED for k in SENSOR_FIELDS), status))
        out.append(Table((*SENSOR_FIELDS, "on the test date"), tuple(rows_s)))
    out.append(Heading("Identified parameters", 2))
    if data.identified is None:
        out.append(Paragraph(f"Identified parameters: {NOT_DECLARED}."))
    else:
        out.append(Table(("parameter", "value"), tuple(_identified_rows(data.identified))))
    return out


def _identified_rows(identified: Mapping[str, Any]) -> list[tuple[str, str]]:
    rows = []
    for name, value in identified.items():
        if isinstance(value, Mapping) and "value" in value:
            text = _plain(value["value"])
            if value.get("u95") is not None:
                text += f" ± {_plain(value['u95'])}"
            unit = value.get("unit") or unit_of(name)
            rows.append((name, f"{text} {unit}".strip()))
        else:
            rows.append((name, f"{_plain(value)} {unit_of(name)}".strip()))
    return rows


def results(data: ReportData) -> list[Block]:
    out: list[Block] = [Heading("4 Results: maps, envelope, temperature rise")]
    specs = report_figures(data)
    if not specs:
        out.append(Paragraph("No map point and no thermal hold: no figure to draw."))
    for spec in specs:
        out.append(FigureBlock(spec))
    for curve in data.thermal:
        ev = curve.evidence
        pred = ev.get("prediction") or {}
        se = ev.get("gradient_se_k_per_h") or [None, None]
        out.append(Heading(f"Thermal equilibrium evidence: {curve.name}", 2))
        out.append(
            KeyValues(
                (
                    (
                        "Criterion",
                        f"{ev.get('criterion')}: |gradient| <= "
                        f"{ev.get('max_gradient_k_per_h')} K/h over two successive intervals of "
                        f"{ev.get('interval_s')} s, on {ev.get('channel')}",
                    ),
                    (
                        "Gradient, interval 1",
                        f"{num(ev.get('gradient_1_k_per_h'), 3)} K/h "
                        f"(standard error {num(se[0], 3)} K/h)",
                    ),
                    (
                        "Gradient, interval 2",
                        f"{num(ev.get('gradient_2_k_per_h'), 3)} K/h "
                        f"(standard error {num(se[1], 3)} K/h)",
                    ),
                    (
                        "Equilibrium",
                        f"{'reached' if ev.get('equilibrium') else 'NOT reached'}"
                        f" (stopped by: {ev.get('reason') or 'none'})",
                    ),
                    ("Decision at bench time", f"{num(ev.get('t_decision_s'), 1)} s"),
                    ("Temperature at the end", f"{num(ev.get('temp_c'), 2)} °C"),
                    (
                        "Predicted final temperature",
                        f"{num(pred.get('final_c'), 2)} °C ± "
                        f"{num(pred.get('uncertainty_k'), 2)} K ({pred.get('model') or 'no fit'}, "
                        f"tau {num(pred.get('tau_s'), 0)} s, valid: {pred.get('valid')})",
                    ),
                    (
                        "Samples in the curve",
                        f"{len(curve.t_s)}"
                        + (f"; partial, ended by: {ev.get('ended_by')}" if curve.partial else ""),
                    ),
                )
            )
        )
    return out


#: the points table: heading, unit and how a cell is made from a point line
def _u(line: Any, q: str, scale: float, digits: int) -> str:
    u95 = line.quantities[q].u95
    return "n.d." if u95 is None else num(scale * u95, digits)


POINT_COLUMNS: tuple[tuple[str, Any], ...] = (
    ("#", lambda p: str(p.record.index)),
    ("kind", lambda p: p.record.kind),
    ("n set (rpm)", lambda p: num(p.record.speed_target_rpm, 0)),
    ("T set (N m)", lambda p: num(p.record.torque_target_nm, 1)),
    ("n (rpm)", lambda p: num(p.record.mean("speed_rpm"), 1)),
    ("T (N m)", lambda p: num(p.record.mean("torque_nm"), 2)),
    ("U dc (V)", lambda p: num(p.record.mean("dc_voltage_v"), 1)),
    ("I dc (A)", lambda p: num(p.record.mean("dc_current_a"), 3)),
    ("θ wind. (°C)", lambda p: num(p.record.mean("winding_temp_c"), 1)),
    ("P mech (W)", lambda p: num(p.quantities["p_mech_w"].value, 1)),
    ("U95 (W)", lambda p: _u(p, "p_mech_w", 1.0, 1)),
    ("P elec (W)", lambda p: num(p.quantities["p_elec_w"].value, 1)),
    ("U95 (W) ", lambda p: _u(p, "p_elec_w", 1.0, 1)),
    ("loss (W)", lambda p: num(p.quantities["loss_w"].value, 1)),
    ("U95 (W)  ", lambda p: _u(p, "loss_w", 1.0, 1)),
    ("η (%)", lambda p: num(100.0 * p.quantities["efficiency"].value, 2)),
    ("U95 (%)", lambda p: _u(p, "efficiency", 100.0, 2)),
    ("steady", lambda p: "yes" if p.record.steady else "NO"),
    ("settle (s)", lambda p: num(p.record.settle_s, 1)),
)


def points_table(data: ReportData) -> list[Block]:
    note = (
        "U95: expanded uncertainty, coverage factor k = 2 (GUM); n.d.: not declared"
        if data.uncertainty_declared
        else "U95 n.d.: uncertainty not declared (the bench declares no sensor terms)"
    )
    rows = tuple(tuple(get(p) for _, get in POINT_COLUMNS) for p in data.points)
    out: list[Block] = [Heading("5 Results: every point")]
    if not rows:
        out.append(Paragraph("No point was measured.", "warning"))
        return out
    out.append(Table(tuple(c.strip() for c, _ in POINT_COLUMNS), rows, note=note, small=True))
    return out


def events(data: ReportData) -> list[Block]:
    out: list[Block] = [Heading("6 Events and alarms")]
    alarms = data.alarms
    out.append(
        Paragraph(
            f"{len(alarms)} alarm(s) or fault(s)." if alarms else "No alarm and no fault.",
            "warning" if alarms else "ok",
        )
    )
    rows = tuple((num(e.t_s, 1), when(e.wall_at), e.kind, e.message) for e in data.events)
    if rows:
        out.append(Table(("bench t (s)", "time", "kind", "message"), rows))
    for kind, n in data.summarised_events.items():
        out.append(Paragraph(f"{n} {kind} decisions, one per point (the 'steady' column)."))
    return out


def deviations(data: ReportData) -> list[Block]:
    out: list[Block] = [Heading("7 Deviations from the method")]
    if not data.deviations:
        out.append(Paragraph("None: the run completed every planned point in steady state.", "ok"))
        return out
    out.append(Table(("deviation", "detail"), tuple((d.what, d.detail) for d in data.deviations)))
    return out


def approval(data: ReportData) -> list[Block]:
    out: list[Block] = [Heading("8 Approval")]
    r = data.release
    if r is None:
        out.append(
            Paragraph(
                f"{NOT_APPROVED.capitalize()}: no engineer has approved this report. It is "
                "a draft and may not be issued to a customer.",
                "warning",
            )
        )
        return out
    rows: Sequence[tuple[str, str]] = (
        ("Approved by", str(r.get("approver") or r.get("by") or "?")),
        ("Role", str(r.get("role") or "n/a")),
        ("Approved at", when(data.issued_at)),
        ("Released content hash", str(r.get("record_sha256") or r.get("hash") or "n/a")),
        *((("Note", str(r["note"])),) if r.get("note") else ()),
    )
    out.append(KeyValues(tuple(rows)))
    return out
