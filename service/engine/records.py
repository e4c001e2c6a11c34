"""What leaves the engine: points, traces, events and progress, through a ``Sink``.

The engine knows the store only as a sink. ``MemorySink`` keeps everything in lists (tests, the
``drivebench run`` command); ``service.store`` implements the same protocol over the database,
committing every point when it is measured.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

from service.jsonsafe import json_safe

#: how a run can end, as far as the engine knows (the run lifecycle, ``service.runs``, maps it to
#: a run state: a service shutdown, for example, makes an aborted run ``interrupted``);
#: ``interrupted``: the bench was stopped because the results could no longer be recorded
#: (``RecordingLost``): nothing measured is lost, and the run can continue where it stopped
Ending = Literal["completed", "failed", "aborted", "interrupted"]


class RecordingLost(Exception):
    """A sink could not record what the engine measured (the database is gone past its retry
    bound): the run must stop the bench and end ``interrupted``, resumable once it is back."""


EventKind = Literal[
    "state",  # run state changed
    "limit_warning",
    "limit_alarm",
    "fault",  # the bench raised a BenchFault
    "steady",  # a wait_steady decision, with its evidence
    "thermal",  # a thermal-hold decision or prediction
    "cooldown",
    "plausibility",  # a warning: the bench drifted from its calibration (engine.plausibility)
    "deviation",  # a deviation from the method, for the report (a sensor past due, allowed)
    "info",
]


@dataclass(frozen=True)
class ChannelStats:
    """Statistics of one channel over a point's measuring window."""

    mean: float
    std: float
    min: float
    max: float
    n: int

    @staticmethod
    def from_json(data: Mapping[str, Any]) -> ChannelStats:
        return ChannelStats(
            mean=_num(data.get("mean")),
            std=_num(data.get("std")),
            min=_num(data.get("min")),
            max=_num(data.get("max")),
            n=int(data.get("n") or 0),
        )


def quantity(
    doc: str,
    *,
    unit: str = "",
    csv: str | None = "",
    csv_scale: float = 1.0,
    default: Any = dataclasses.MISSING,
    default_factory: Any = dataclasses.MISSING,
    kw_only: bool = False,
) -> Any:
    """A field of :class:`PointRecord` with what every output derives from it: ``doc`` (API
    schema description), ``unit``, and its CSV column (``""``: the field's own name, ``None``:
    not in the CSV) with a scale (``efficiency`` -> ``efficiency_pct``, x 100). ``kw_only``: a
    field with a default placed among fields without one (beside the value it belongs to:
    the order of the fields is the order of the CSV columns)."""
    meta = {"doc": doc, "unit": unit, "csv": csv, "csv_scale": csv_scale}
    if default_factory is not dataclasses.MISSING:
        return field(default_factory=default_factory, metadata=meta, kw_only=kw_only)
    return field(default=default, metadata=meta, kw_only=kw_only)


def u95(of: str, *, unit: str = "", csv: str | None = "", csv_scale: float = 1.0) -> Any:
    """The expanded uncertainty (k = 2) of the field ``of``, beside it (NaN in points stored
    before uncertainties were computed); its budget is in ``evidence["uncertainty"]``."""
    return quantity(
        f"expanded uncertainty (k = 2, about 95 %) of {of}; the budget (each contribution) is "
        f"in evidence.uncertainty.{of}",
        unit=unit,
        csv=csv,
        csv_scale=csv_scale,
        default=math.nan,
        kw_only=True,
    )


@dataclass(frozen=True)
class PointRecord:
    """One measured operating point: **the** definition of a point.

    The database row (``points.record``, JSON), the API model (``PointPublic``), the live
    stream's point message, the CSV export and ``drivebench run --json`` are all derived from
    these fields and their metadata (``quantity``): to add a measured quantity, add a field here
    (with a default, so points stored before it still load) and set it where the point is made.
    Undefined numbers are NaN here and ``null`` in every JSON form.
    """

    index: int = quantity("the point's index in the expansion", csv="point_index")
    label: str = quantity("shown in records and plots")
    kind: str = quantity("map, reference, setpoint, thermal, step or identify")
    quadrant: str | None = quantity("motoring or generating (none at zero power)")
    speed_target_rpm: float | None = quantity("commanded speed", unit="rpm")
    torque_target_nm: float | None = quantity("commanded drive torque", unit="N m")
    stats: dict[str, ChannelStats] = quantity(
        "channel -> window statistics {mean, std, min, max, n} over the samples that arrived "
        "(n: a CAN channel's frames, not its copies held onto the 1 ms grid)",
        csv=None,
    )
    p_mech_w: float = quantity("mean shaft power torque_nm x omega", unit="W")
    p_mech_w_u95: float = u95("p_mech_w", unit="W")
    p_elec_w: float = quantity("mean DC power dc_voltage_v x dc_current_a", unit="W")
    p_elec_w_u95: float = u95("p_elec_w", unit="W")
    loss_w: float = quantity(
        "losses of motor and inverter, p_elec_w - p_mech_w (both quadrants)",
        unit="W",
        default=math.nan,
        kw_only=True,
    )
    loss_w_u95: float = u95("loss_w", unit="W")
    efficiency: float = quantity(
        "motoring p_mech/p_elec, generating p_elec/p_mech; null where undefined "
        "(below the power floor or when the losses exceed the converted power)",
        csv="efficiency_pct",
        csv_scale=100.0,
    )
    efficiency_u95: float = u95("efficiency", csv="efficiency_u95_pct", csv_scale=100.0)
    steady: bool = quantity("steady state was detected before measuring")
    settle_s: float = quantity("bench time from the point's start to the steady decision", unit="s")
    measure_s: float = quantity("length of the measuring window", unit="s")
    t_start_s: float = quantity("bench time at the point's start", unit="s")
    t_end_s: float = quantity("bench time at the end of the measuring window", unit="s")
    evidence: dict[str, Any] = quantity(
        "which steady criterion passed, window statistics; resolution: each channel's step and "
        "period with the bounds on the bias of the means (half a step); uncertainty: per "
        "quantity {value, u95, k, budget} and the window statistics behind it",
        csv=None,
        default_factory=dict,
    )
    identified: dict[str, Any] | None = quantity(
        "an identify point's result: j_m, j_dn, b_m, b_d, coulomb_m_nm, coulomb_d_nm (each with "
        "its 95 % interval as <key>_ci95 = [lo, hi]), residual_nm and, where the shaft rings, "
        "resonance_hz, shaft_stiffness_nm_per_rad, shaft_damping_nm_s_per_rad (SI units)",
        csv=None,
        default=None,
    )

    def mean(self, channel: str) -> float:
        s = self.stats.get(channel)
        return s.mean if s is not None else math.nan

    def to_json(self) -> dict[str, Any]:
        """Plain JSON (NaN -> null): what the database stores and the API sends."""
        out: dict[str, Any] = json_safe(self)
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> PointRecord:
        """The record back from :meth:`to_json` (null -> NaN for numbers; a field missing from
        older data gets its default, or NaN / None)."""
        values: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            hint = _HINTS[f.name]
            if f.name not in data:
                if (
                    f.default is not dataclasses.MISSING
                    or f.default_factory is not dataclasses.MISSING
                ):
                    continue
                values[f.name] = math.nan if hint is float else None
                continue
            raw = data[f.name]
            if f.name == "stats":
                values[f.name] = {k: ChannelStats.from_json(v) for k, v in (raw or {}).items()}
            elif hint is float:
                values[f.name] = _num(raw)
            elif hint is bool:
                values[f.name] = bool(raw)
            else:
                values[f.name] = raw
        return cls(**values)


def _num(value: Any) -> float:
    return math.nan if value is None else float(value)


@dataclass(frozen=True)
class TraceRecord:
    """A named curve: step-response capture or thermal-hold temperatures (decimated)."""

    name: str
    point_index: int | None
    columns: dict[str, list[float]]  # column name (with unit) -> values; first column is time
    metrics: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class EventRecord:
    t_s: float  # bench time
    kind: EventKind
    message: str
    data: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Progress:
    points_done: int
    points_total: int
    bench_time_s: float
    eta_bench_s: float | None  # estimated bench time still to go
    current_label: str | None = None
    #: during a thermal hold: ``ThermalProgress.of`` (temperature, gradient, prediction, ETA)
    thermal: dict[str, Any] | None = None


class Sink(Protocol):
    def point(self, record: PointRecord) -> None: ...

    def trace(self, record: TraceRecord) -> None: ...

    def event(self, record: EventRecord) -> None: ...

    def progress(self, progress: Progress) -> None: ...


@dataclass
class MemorySink:
    """Keeps everything in memory; a fake that is also what ``drivebench run`` writes files from."""

    points: list[PointRecord] = field(default_factory=list)
    traces: list[TraceRecord] = field(default_factory=list)
    events: list[EventRecord] = field(default_factory=list)
    progress_updates: list[Progress] = field(default_factory=list)

    def point(self, record: PointRecord) -> None:
        self.points.append(record)

    def trace(self, record: TraceRecord) -> None:
        self.traces.append(record)

    def event(self, record: EventRecord) -> None:
        self.events.append(record)

    def progress(self, progress: Progress) -> None:
        self.progress_updates.append(progress)


class FanoutSink:
    """Sends every record to several sinks (for example the database and a live stream)."""

    def __init__(self, *sinks: Sink) -> None:
        self._sinks = sinks

    def point(self, record: PointRecord) -> None:
        for s in self._sinks:
            s.point(record)

    def trace(self, record: TraceRecord) -> None:
        for s in self._sinks:
            s.trace(record)

    def event(self, record: EventRecord) -> None:
        for s in self._sinks:
            s.event(record)

    def progress(self, progress: Progress) -> None:
        for s in self._sinks:
            s.progress(progress)


#: field name -> resolved annotation of PointRecord (``from __future__`` makes them strings)
_HINTS: dict[str, Any] = typing.get_type_hints(PointRecord)
