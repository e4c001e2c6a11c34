"""What leaves the engine: points, traces, events and progress, through a ``Sink``.

The engine knows the store only as a sink. ``MemorySink`` keeps everything in lists (tests, the
``drivebench run`` command); ``service.store`` implements the same protocol over the database,
committing every point when it is measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

EventKind = Literal[
    "state",  # run state changed
    "limit_warning",
    "limit_alarm",
    "fault",  # the bench raised a BenchFault
    "steady",  # a wait_steady decision, with its evidence
    "thermal",  # a thermal-hold decision or prediction
    "cooldown",
    "info",
]


@dataclass(frozen=True)
class ChannelStats:
    mean: float
    std: float
    min: float
    max: float
    n: int


@dataclass(frozen=True)
class PointRecord:
    """One measured operating point. ``index`` is the point's index in the expansion."""

    index: int
    kind: str
    label: str
    speed_target_rpm: float | None
    torque_target_nm: float | None
    quadrant: str | None
    stats: dict[str, ChannelStats]
    p_mech_w: float
    p_elec_w: float
    efficiency: float  # NaN where undefined (no power flow)
    steady: bool
    settle_s: float  # bench time from the point's start to the steady decision (or timeout)
    measure_s: float  # length of the measuring window
    t_start_s: float  # bench time at the point's start
    t_end_s: float  # bench time at the end of the measuring window
    evidence: dict[str, Any] = field(default_factory=dict)

    def mean(self, channel: str) -> float:
        s = self.stats.get(channel)
        return s.mean if s is not None else math.nan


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
