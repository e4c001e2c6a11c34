"""A run's traces and points as ASAM MDF 4.10 (asammdf), the automotive exchange format.

One channel group per stored trace (its time column is the group's master: the bench's sample
times as stored, thermal holds in bench time, step responses in time from the step; every other
column a channel), and one group ``points`` for the points table (master: the bench time at the
end of each point's measuring window; the channels are the numeric columns of the point CSV,
derived from the point definition, and ``<quantity>_u95`` where uncertainties were declared).
Every channel has its unit (from its name) and a comment. asammdf is imported only here.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from service.engine.records import PointRecord
from service.store.exports import _COLUMNS
from service.store.report.collect import UNCERTAIN_QUANTITIES, loss_w
from service.store.report.units import unit_of
from service.store.rows import RunRow, TraceRow

if TYPE_CHECKING:
    from service.store.repository import Repository

POINTS_GROUP = "points"
MDF_VERSION = "4.10"

#: comments of the point columns that are not fields of PointRecord (window statistics)
_FIELD_DOCS = {f.name: str(f.metadata.get("doc", "")) for f in dataclasses.fields(PointRecord)}
_CSV_TO_FIELD = {
    str(f.metadata.get("csv") or f.name): f.name
    for f in dataclasses.fields(PointRecord)
    if f.metadata.get("csv", "") is not None
}


def _column_comment(name: str) -> str:
    field = _CSV_TO_FIELD.get(name)
    if field is not None:
        return _FIELD_DOCS[field]
    if "_std_" in name:
        return f"standard deviation of {name.replace('_std_', '_')} over the measuring window"
    return f"mean of {name} over the measuring window"


def _floats(values: Sequence[Any]) -> np.ndarray:
    return np.asarray([math.nan if v is None else float(v) for v in values], dtype=np.float64)


def point_channels(points: Sequence[PointRecord]) -> list[tuple[str, str, str, np.ndarray]]:
    """(name, unit, comment, values) of the points group: the numeric point-CSV columns, the
    loss, and the declared expanded uncertainties."""
    out = []
    for name, get in _COLUMNS:
        values = [get(p) for p in points]
        if any(isinstance(v, str) for v in values):
            continue  # label, kind, quadrant: text, in the report and the CSV
        if all(isinstance(v, bool) for v in values) and values:
            out.append((name, "", _column_comment(name), np.asarray(values, dtype=np.uint8)))
            continue
        out.append((name, unit_of(name), _column_comment(name), _floats(values)))
    derived = [
        (
            "loss_w",
            "W",
            "p_elec_w - p_mech_w: the power lost in the drive",
            _floats([loss_w(p) for p in points]),
        )
    ]
    for q in UNCERTAIN_QUANTITIES:
        u = [_u95(p, q) for p in points]
        if any(v is not None for v in u):
            scale, name = (100.0, "efficiency_u95_pct") if q == "efficiency" else (1.0, f"{q}_u95")
            values = [None if v is None else scale * v for v in u]
            unit = "%" if q == "efficiency" else unit_of(q)
            derived.append((name, unit, f"expanded uncertainty of {q} (k = 2)", _floats(values)))
    # a point field of the same name (PointRecord.loss_w, *_u95) is the same quantity: one
    # channel, the field's values where it has any, else the ones derived from the evidence
    index = {name: i for i, (name, *_rest) in enumerate(out)}
    for channel in derived:
        i = index.get(channel[0])
        if i is None:
            out.append(channel)
        elif not np.isfinite(out[i][3]).any():
            out[i] = channel
    return out


def _u95(point: PointRecord, quantity: str) -> float | None:
    entry = (point.evidence.get("uncertainty") or {}).get(quantity)
    if isinstance(entry, dict) and entry.get("u95") is not None:
        return float(entry["u95"])
    return None


def _trace_comment(trace: TraceRow, time_name: str) -> str:
    timebase = (
        "bench time" if trace.name.startswith("thermal_") else "time from the step (bench time)"
    )
    return json.dumps(
        {
            "trace": trace.name,
            "point_index": trace.point_index,
            "time": f"{time_name}: {timebase}",
            "metrics": trace.metrics,
        },
        default=str,
    )


def run_mdf4(run: RunRow, points: Sequence[PointRecord], traces: Sequence[TraceRow]) -> bytes:
    """The MDF4 file's bytes: one group per trace, then the points group."""
    from asammdf import MDF, Signal

    mdf = MDF(version=MDF_VERSION)
    mdf.header.comment = (
        f"drivebench run {run.id} on bench {run.bench_id}: sequence {run.sequence_name}, "
        f"{run.state.value}"
    )
    if run.started_at is not None:
        mdf.header.start_time = run.started_at
    for trace in traces:
        names = list(trace.columns)
        if not names:
            continue
        time_name = names[0]  # the first column is time
        t = _floats(trace.columns[time_name])
        signals = [
            Signal(
                samples=_floats(trace.columns[name]),
                timestamps=t,
                name=name,
                unit=unit_of(name),
                comment=f"{name} of trace {trace.name}",
            )
            for name in names[1:]
        ]
        if signals:
            mdf.append(
                signals,
                acq_name=trace.name,
                comment=_trace_comment(trace, time_name),
                common_timebase=True,
            )
    ordered = list(points)
    if ordered:
        t_end = _floats([p.t_end_s for p in ordered])
        mdf.append(
            [
                Signal(samples=v, timestamps=t_end, name=name, unit=unit, comment=comment)
                for name, unit, comment, v in point_channels(ordered)
            ],
            acq_name=POINTS_GROUP,
            comment="one sample per measured point, at the bench time its measuring window ended",
            common_timebase=True,
        )
    buf = io.BytesIO()
    mdf.save(buf, add_history_block=True)
    mdf.close()
    return buf.getvalue()


def stored_run_mdf4(repo: Repository, run_id: int) -> bytes:
    """``run_mdf4`` of the run as stored (``NotFound`` for no such run)."""
    from service.store.report.collect import latest_traces

    run = repo.get_run(run_id)
    points = [p.record for p in repo.list_points(run_id)]  # in the order they were committed
    return run_mdf4(run, points, latest_traces(repo, run_id))
