"""The report's figures, each a matplotlib ``Figure`` of its own (no pyplot state: safe in
request threads): efficiency map, loss map, torque-speed envelope, temperature-rise curve.

The renderers turn a figure into what they embed (``png_bytes``): the HTML as a data URI, the
PDF as an image on its page. Every figure is drawn from the stored results only.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from service.bench.port import RPM_TO_RAD_S
from service.store.exports import _axis_values, _spans_area, draw_efficiency_map
from service.store.report.collect import PointLine, ReportData, ThermalCurve

if TYPE_CHECKING:
    from matplotlib.figure import Figure

FIGSIZE_IN = (8.0, 5.0)


@dataclass(frozen=True)
class FigureSpec:
    """A figure of the report: its name (an anchor, a file name), caption and how it is drawn."""

    name: str
    caption: str
    draw: Callable[[], Figure]


def new_figure() -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=FIGSIZE_IN, dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def png_bytes(fig: Figure, dpi: int = 110) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def efficiency_map(points: Sequence[PointLine], title: str) -> Figure:
    fig = new_figure()
    draw_efficiency_map(fig, fig.add_subplot(), [p.record for p in points], title=title)
    return fig


def loss_map(points: Sequence[PointLine], title: str) -> Figure:
    """Filled contours of the loss (W) over speed x torque, both quadrants together (the loss
    is continuous through zero torque, unlike efficiency), labelled lines, points marked."""
    from matplotlib.tri import Triangulation

    fig = new_figure()
    ax = fig.add_subplot()
    speed, torque, _ = _axis_values([p.record for p in points])
    loss = np.asarray([p.loss_w for p in points], float)
    usable = np.isfinite(speed) & np.isfinite(torque) & np.isfinite(loss)
    x, y, z = speed[usable], torque[usable], loss[usable]
    if _spans_area(x, y):
        tri = Triangulation(x, y)
        filled = ax.tricontourf(tri, z, levels=14, cmap="magma_r")
        levels = np.asarray(filled.levels, float)[::2]
        lines = ax.tricontour(tri, z, levels=levels, colors="k", linewidths=0.4)
        ax.clabel(lines, fmt="%.0f", fontsize=7)
        fig.colorbar(filled, ax=ax, label="loss (W)")
    else:
        ax.text(0.5, 0.5, "too few points for contours", transform=ax.transAxes, ha="center")
    ax.scatter(x, y, s=10, c="w", edgecolors="k", zorder=3, label=f"points ({int(usable.sum())})")
    ax.axhline(0.0, color="0.5", linewidth=0.6)
    ax.set_xlabel("speed (rpm)")
    ax.set_ylabel("torque (N m)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    return fig


def envelope(points: Sequence[PointLine], ratings: dict[str, Any], title: str) -> Figure:
    """The measured torque-speed envelope: at each commanded speed, the largest motoring and the
    most negative generating shaft torque measured, against the bench's ratings (peak torque,
    and the power limit T = P / omega)."""
    fig = new_figure()
    ax = fig.add_subplot()
    speed, torque, _ = _axis_values([p.record for p in points])
    targets = np.asarray(
        [
            p.record.speed_target_rpm if p.record.speed_target_rpm is not None else math.nan
            for p in points
        ],
        float,
    )
    ok = np.isfinite(speed) & np.isfinite(torque) & np.isfinite(targets)
    ax.scatter(speed[ok], torque[ok], s=8, c="0.6", label="measured points", zorder=2)
    for sign, label, style in ((1, "motoring envelope", "o-"), (-1, "generating envelope", "v-")):
        xs, ys = [], []
        for target in sorted(set(np.round(targets[ok], 3))):
            at = ok & (np.round(targets, 3) == target) & (sign * torque > 0)
            if at.any():
                i = np.flatnonzero(at)[np.argmax(sign * torque[at])]
                xs.append(float(speed[i]))
                ys.append(float(torque[i]))
        if xs:
            ax.plot(xs, ys, style, color="C0" if sign > 0 else "C1", label=label, zorder=3)
    max_t = ratings.get("max_torque_nm")
    max_n = ratings.get("max_speed_rpm")
    max_p = ratings.get("max_power_w")
    if max_t and max_n and max_p:
        n = np.linspace(1.0, float(max_n), 200)
        limit = np.minimum(float(max_t), float(max_p) / (n * RPM_TO_RAD_S))
        ax.plot(n, limit, "k--", linewidth=0.8, label="bench rating (torque, power)")
        ax.plot(n, -limit, "k--", linewidth=0.8)
    ax.axhline(0.0, color="0.5", linewidth=0.6)
    ax.set_xlabel("speed (rpm)")
    ax.set_ylabel("shaft torque (N m)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    return fig


def temperature_rise(curve: ThermalCurve, title: str) -> Figure:
    """The temperature against time since the hold began, the two successive intervals of the
    IEC 60034-1 criterion (shaded) with their straight-line gradients, and the predicted final
    temperature with its uncertainty band."""
    fig = new_figure()
    ax = fig.add_subplot()
    t = np.asarray(curve.t_s, float)
    y = np.asarray(curve.temp_c, float)
    ev = curve.evidence
    t0 = float(t[0]) if t.size else 0.0
    minutes = (t - t0) / 60.0
    ax.plot(minutes, y, color="C3", linewidth=1.0, label=f"{ev.get('channel', 'temperature')}")
    interval = ev.get("interval_s")
    end = ev.get("t_decision_s") or (float(t[-1]) if t.size else None)
    grads = (ev.get("gradient_1_k_per_h"), ev.get("gradient_2_k_per_h"))
    if interval and end is not None and t.size:
        for k, g in enumerate(grads):
            lo = end - (2 - k) * interval
            hi = lo + interval
            ax.axvspan((lo - t0) / 60.0, (hi - t0) / 60.0, color=f"C{k}", alpha=0.12)
            inside = (t >= lo) & (t <= hi) & np.isfinite(y)
            if g is not None and inside.sum() >= 2:
                tm, ym = float(t[inside].mean()), float(y[inside].mean())
                xs = np.array([lo, hi])
                ax.plot(
                    (xs - t0) / 60.0,
                    ym + g / 3600.0 * (xs - tm),
                    color="k",
                    linewidth=1.2,
                    label=f"interval {k + 1}: {g:+.2f} K/h",
                )
    prediction = ev.get("prediction") or {}
    final, unc = prediction.get("final_c"), prediction.get("uncertainty_k")
    if final is not None:
        ax.axhline(
            final,
            color="C2",
            linestyle="--",
            linewidth=1.0,
            label=f"predicted final {final:.1f} °C" + (f" ± {unc:.2f} K" if unc else ""),
        )
        if unc:
            ax.axhspan(final - unc, final + unc, color="C2", alpha=0.15)
    ax.set_xlabel("time since the hold began (min)")
    ax.set_ylabel("temperature (°C)")
    ax.set_title(title)
    ax.legend(loc="lower right", fontsize=8)
    return fig


def report_figures(data: ReportData) -> list[FigureSpec]:
    """The figures of the report, in order: the maps and the envelope when there are map points
    to draw, one temperature-rise curve per thermal hold."""
    run = data.run
    where = f"run {run.id} on {run.bench_id}"
    ratings = (data.documents.plan or {}).get("ratings") or data.documents.bench_snapshot.get(
        "ratings", {}
    )
    mapped = [p for p in data.points if p.record.kind in ("map", "reference")]
    specs: list[FigureSpec] = []
    if mapped:
        specs += [
            FigureSpec(
                "efficiency-map",
                "Efficiency map: filled contours with iso-efficiency lines (%), measured points "
                "marked (motoring o, generating v).",
                lambda: efficiency_map(mapped, f"Efficiency map, {where}"),
            ),
            FigureSpec(
                "loss-map",
                "Loss map: p_elec - p_mech (W) over speed and torque, lines labelled in W.",
                lambda: loss_map(mapped, f"Loss map, {where}"),
            ),
            FigureSpec(
                "torque-speed-envelope",
                "Measured torque-speed envelope: the largest torque measured at each speed, "
                "against the bench's torque and power ratings (dashed).",
                lambda: envelope(mapped, dict(ratings), f"Torque-speed envelope, {where}"),
            ),
        ]
    for curve in data.thermal:
        specs.append(
            FigureSpec(
                f"temperature-rise-{curve.name}",
                f"Temperature rise ({curve.name}"
                + (", partial: the hold did not end" if curve.partial else "")
                + "): the two successive intervals of the IEC 60034-1 criterion with their "
                "gradients, and the predicted final temperature.",
                lambda curve=curve: temperature_rise(curve, f"Temperature rise, {where}"),  # type: ignore[misc]
            )
        )
    return specs
