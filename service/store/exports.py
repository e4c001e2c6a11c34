"""Exports of a run's results: efficiency-map CSV and PNG, trace CSV.

The point CSV's columns are derived from the point definition (``PointRecord``): a new measured
quantity appears here without an edit.

The CSVs open with ``pandas.read_csv`` unmodified: one header row whose names carry their units,
one row per point (or trace sample), numbers as plain decimals (never ``1e-05``), an empty cell
where a value is undefined. The PNG is drawn with matplotlib's Agg backend on a ``Figure`` of its
own (no pyplot state), so it is safe to call from request handlers in threads.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from service.bench.port import CHANNELS
from service.engine.records import PointRecord
from service.store.rows import TraceRow

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: channels whose window mean is a CSV column, in this order ...
CSV_CHANNELS: tuple[str, ...] = tuple(
    c for c in CHANNELS if c not in ("drive_torque_cmd_nm", "speed_cmd_rpm")
)
#: ... and those whose standard deviation follows it (the shaft's: how steady the point was)
CSV_STD_CHANNELS: tuple[str, ...] = ("speed_rpm", "torque_nm")


def _std_name(channel: str) -> str:
    """``speed_rpm`` -> ``speed_std_rpm``: the unit stays last."""
    base, _, unit = channel.rpartition("_")
    return f"{base}_std_{unit}"


Getter = Callable[[PointRecord], Any]


def _field(name: str, scale: float = 1.0) -> Getter:
    if scale == 1.0:
        return lambda p: getattr(p, name)

    def scaled(p: PointRecord) -> float | None:
        value = getattr(p, name)
        return None if value is None else scale * float(value)

    return scaled


def _stat(channel: str, key: str) -> Getter:
    def get(p: PointRecord) -> float | None:
        s = p.stats.get(channel)
        return None if s is None else float(getattr(s, key))

    return get


def _record_columns() -> list[tuple[str, Getter]]:
    """The CSV columns, derived from the point definition (``PointRecord`` and its metadata):
    every field with a CSV name in order, the window statistics (the mean of every channel, the
    standard deviation of ``CSV_STD_CHANNELS``) in place of ``stats``."""
    columns: list[tuple[str, Getter]] = []
    for f in dataclasses.fields(PointRecord):
        if f.name == "stats":
            for ch in CSV_CHANNELS:
                columns.append((ch, _stat(ch, "mean")))
                if ch in CSV_STD_CHANNELS:
                    columns.append((_std_name(ch), _stat(ch, "std")))
            continue
        name = f.metadata.get("csv", "")
        if name is not None:
            columns.append((name or f.name, _field(f.name, float(f.metadata.get("csv_scale", 1)))))
    return columns


_COLUMNS = _record_columns()
EFFICIENCY_MAP_COLUMNS: tuple[str, ...] = tuple(name for name, _ in _COLUMNS)


def plain(value: Any) -> str:
    """One CSV cell: plain decimal for numbers, empty for None/NaN, True/False for booleans."""
    if value is None:
        return ""
    if isinstance(value, bool | np.bool_):
        return "True" if value else "False"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        if not math.isfinite(value):
            return ""
        return np.format_float_positional(float(value), trim="0")
    return str(value)


def efficiency_map_csv(points: Sequence[PointRecord]) -> str:
    """The efficiency map as CSV text: ``EFFICIENCY_MAP_COLUMNS``, one row per point, in index
    order. Efficiency is in percent (motoring p_mech/p_elec, generating p_elec/p_mech)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(EFFICIENCY_MAP_COLUMNS)
    for point in sorted(points, key=lambda p: p.index):
        writer.writerow([plain(get(point)) for _, get in _COLUMNS])
    return out.getvalue()


def trace_csv(trace: TraceRow) -> str:
    """A trace as CSV text: its columns (names with units, time first), one row per sample."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    names = list(trace.columns)
    writer.writerow(names)
    n = max((len(v) for v in trace.columns.values()), default=0)
    for i in range(n):
        writer.writerow(
            [plain(trace.columns[c][i]) if i < len(trace.columns[c]) else "" for c in names]
        )
    return out.getvalue()


def _axis_values(points: Sequence[PointRecord]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Measured speed (rpm), torque (N m) and efficiency (%) of the points, targets where the
    measurement is missing; efficiency NaN where undefined."""
    speed, torque, eff = [], [], []
    for p in points:
        s = p.mean("speed_rpm")
        t = p.mean("torque_nm")
        speed.append(s if math.isfinite(s) else (p.speed_target_rpm or math.nan))
        torque.append(t if math.isfinite(t) else (p.torque_target_nm or math.nan))
        eff.append(100.0 * p.efficiency)
    return np.asarray(speed, float), np.asarray(torque, float), np.asarray(eff, float)


def _spans_area(x: np.ndarray, y: np.ndarray) -> bool:
    """At least three points that are not all on one line (a triangulation exists)."""
    if len(x) < 3:
        return False
    pts = np.column_stack([x - x.mean(), y - y.mean()])
    scale = np.abs(pts).max(axis=0)
    if np.any(scale == 0):
        return False
    return bool(np.linalg.matrix_rank(pts / scale, tol=1e-9) == 2)


def efficiency_map_png(points: Sequence[PointRecord], *, title: str = "Efficiency map") -> bytes:
    """PNG: filled contours of efficiency (%) over speed x torque, motoring and generating
    regions contoured separately (efficiency is not interpolated across zero power), with the
    measured points marked. Fewer than three usable points: the points alone, and a note."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 6.0), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    draw_efficiency_map(fig, fig.add_subplot(), points, title=title)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def draw_efficiency_map(
    fig: Figure, ax: Axes, points: Sequence[PointRecord], *, title: str = "Efficiency map"
) -> None:
    """The efficiency map of ``efficiency_map_png`` drawn on ``ax`` of ``fig`` (the test report
    draws the same map): iso-efficiency lines labelled every 5 percentage points."""
    from matplotlib.tri import Triangulation

    speed, torque, eff = _axis_values(points)
    usable = np.isfinite(speed) & np.isfinite(torque) & np.isfinite(eff)
    power = speed * torque
    motoring = usable & (power > 0)
    generating = usable & (power < 0)
    levels = np.linspace(0.0, 100.0, 21)
    if usable.any():
        lo = max(0.0, math.floor(np.nanmin(eff[usable]) / 5.0) * 5.0)
        hi = min(100.0, math.ceil(np.nanmax(eff[usable]) / 5.0) * 5.0)
        if hi - lo >= 5.0:
            levels = np.linspace(lo, hi, round((hi - lo) / 2.5) + 1)
    contoured = None
    for region in (motoring, generating):
        x, y, z = speed[region], torque[region], eff[region]
        if _spans_area(x, y):
            tri = Triangulation(x, y)
            contoured = ax.tricontourf(
                tri, np.clip(z, levels[0], levels[-1]), levels=levels, cmap="viridis"
            )
            lines = ax.tricontour(tri, z, levels=levels[::2], colors="k", linewidths=0.4)
            ax.clabel(lines, fmt="%.0f", fontsize=7)
    if contoured is not None:
        fig.colorbar(contoured, ax=ax, label="efficiency (%)")
    ax.scatter(
        speed[motoring],
        torque[motoring],
        marker="o",
        s=18,
        c="w",
        edgecolors="k",
        label=f"motoring ({int(motoring.sum())})",
        zorder=3,
    )
    ax.scatter(
        speed[generating],
        torque[generating],
        marker="v",
        s=22,
        c="w",
        edgecolors="k",
        label=f"generating ({int(generating.sum())})",
        zorder=3,
    )
    undefined = ~usable & np.isfinite(speed) & np.isfinite(torque)
    if undefined.any():
        ax.scatter(
            speed[undefined],
            torque[undefined],
            marker="x",
            s=18,
            c="r",
            label=f"no efficiency ({int(undefined.sum())})",
            zorder=3,
        )
    if contoured is None:
        ax.text(
            0.5,
            0.5,
            "too few points for contours",
            transform=ax.transAxes,
            ha="center",
            va="center",
            color="0.4",
        )
    ax.axhline(0.0, color="0.5", linewidth=0.6)
    placed = np.isfinite(speed) & np.isfinite(torque)
    if placed.any():  # a margin so that markers on the edge of the grid are not cut in half
        for values, set_lim in ((speed[placed], ax.set_xlim), (torque[placed], ax.set_ylim)):
            lo_v, hi_v = float(values.min()), float(values.max())
            pad = 0.04 * (hi_v - lo_v) if hi_v > lo_v else max(1.0, 0.04 * abs(hi_v))
            set_lim(lo_v - pad, hi_v + pad)
    ax.set_xlabel("speed (rpm)")
    ax.set_ylabel("torque (N m)")
    ax.set_title(title)
    if len(points):
        ax.legend(loc="best", fontsize=8)
