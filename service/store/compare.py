"""The comparison of two runs' efficiency maps: are they comparable, and what changed where.

Two maps are comparable when they measured the same grid (each map point of one has a point of
the other in the same quadrant with speed and torque set points within ``GridTolerance``), at the
same DC voltage (the median of the points' mean DC voltage, within ``dc_voltage_rel``), with the
same decoupling mode (the plan's ``set_decoupling`` steps), and, where the runs recorded their
sensors (``service.store.sensors.recorded_sensors``: ``id`` and ``due_on``), with every sensor
in date on the day the run started. Each check says what it found; an incomparable pair gets no
differences, only the reasons.

For each matched point the difference is ``d = eta_b - eta_a`` and it is *significant* when
``|d| > sqrt(U_a^2 + U_b^2)``, ``U`` being each point's expanded uncertainty of efficiency (k = 2,
``efficiency_u95`` or ``evidence["uncertainty"]["efficiency"]["u95"]``; GUM: the uncertainty of a
difference of independent results combines in quadrature). A point whose run states no
uncertainty gets ``significant: null`` and the note "uncertainty not stated": none is invented.

Efficiencies and uncertainties are fractions (0.864, not 86.4 %) in JSON; the CSV gives percent.
"""

from __future__ import annotations

import csv
import io
import math
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import date, datetime
from typing import Any

from sqlalchemy.orm import Session

from service.store import results, run_store
from service.store.errors import NotFound
from service.store.sensors import recorded_sensors

NOT_STATED = "uncertainty not stated"


@dataclass(frozen=True)
class GridTolerance:
    """How far two set points may be apart and still be the same grid point."""

    speed_rpm: float = 1.0
    torque_nm: float = 0.05
    #: DC voltages agree within this fraction of the larger
    dc_voltage_rel: float = 0.01


@dataclass(frozen=True)
class Side:
    """One run, as the comparison sees it."""

    run_id: int
    points: Sequence[Mapping[str, Any]]  # PointRecord JSON
    decoupling: tuple[str, ...]
    sensors: Sequence[Mapping[str, Any]] | None
    run_date: date | None


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool | None  # None: could not be checked (the detail says why)
    detail: str


@dataclass(frozen=True)
class PointDiff:
    quadrant: str | None
    speed_rpm: float
    torque_nm: float
    index_a: int
    index_b: int
    efficiency_a: float | None
    efficiency_b: float | None
    difference: float | None
    u95_a: float | None
    u95_b: float | None
    u95_combined: float | None
    significant: bool | None
    note: str | None


@dataclass(frozen=True)
class Comparison:
    a: int
    b: int
    comparable: bool
    reasons: list[str]
    checks: list[Check]
    points: list[PointDiff] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        diffs = [p.difference for p in self.points if p.difference is not None]
        return {
            "points": len(self.points),
            "significant": sum(1 for p in self.points if p.significant),
            "not_significant": sum(1 for p in self.points if p.significant is False),
            "uncertainty_not_stated": sum(1 for p in self.points if p.note == NOT_STATED),
            "mean_difference": statistics.fmean(diffs) if diffs else None,
            "max_abs_difference": max((abs(d) for d in diffs), default=None),
        }


# --- what a point says ------------------------------------------------------------------------


def _num(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def efficiency_u95(point: Mapping[str, Any]) -> float | None:
    """The point's stated expanded uncertainty of efficiency, or None if it states none."""
    direct = _num(point.get("efficiency_u95"))
    if direct is not None:
        return direct
    node: Any = point.get("evidence")
    for key in ("uncertainty", "efficiency", "u95"):
        node = node.get(key) if isinstance(node, Mapping) else None
    return _num(node)


def _map_points(points: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The grid points (a map's reference points repeat one point: not part of the grid)."""
    return [
        p
        for p in points
        if p.get("kind") == "map"
        and _num(p.get("speed_target_rpm")) is not None
        and _num(p.get("torque_target_nm")) is not None
    ]


def _where(p: Mapping[str, Any]) -> str:
    return f"{p['speed_target_rpm']:g} rpm {p['torque_target_nm']:g} N m {p.get('quadrant')}"


def _dc_voltage(points: Sequence[Mapping[str, Any]]) -> float | None:
    means = []
    for p in points:
        stats = p.get("stats") or {}
        v = _num((stats.get("dc_voltage_v") or {}).get("mean"))
        if v is not None:
            means.append(v)
    return statistics.median(means) if means else None


# --- the checks ---------------------------------------------------------------------------------


def _match(
    a: list[Mapping[str, Any]], b: list[Mapping[str, Any]], tol: GridTolerance
) -> tuple[list[tuple[Mapping[str, Any], Mapping[str, Any]]], list[Any], list[Any]]:
    """Pairs (a point, its counterpart in b), and the points of each left without one."""
    left = list(b)
    pairs = []
    alone_a = []
    for p in a:
        found = None
        for q in left:
            if (
                p.get("quadrant") == q.get("quadrant")
                and abs(p["speed_target_rpm"] - q["speed_target_rpm"]) <= tol.speed_rpm
                and abs(p["torque_target_nm"] - q["torque_target_nm"]) <= tol.torque_nm
            ):
                found = q
                break
        if found is None:
            alone_a.append(p)
        else:
            left.remove(found)
            pairs.append((p, found))
    return pairs, alone_a, left


def _grid_check(a: Side, b: Side, alone_a: list[Any], alone_b: list[Any], n: int) -> Check:
    if not alone_a and not alone_b:
        if n == 0:
            return Check("grid", False, "neither run has efficiency-map points to compare")
        return Check("grid", True, f"the same {n} grid points")
    parts = []
    for side, alone in ((a, alone_a), (b, alone_b)):
        if alone:
            other = b.run_id if side is a else a.run_id
            parts.append(
                f"{len(alone)} points of run {side.run_id} have no counterpart in run {other} "
                f"(e.g. {_where(alone[0])})"
            )
    return Check("grid", False, "the grids differ: " + "; ".join(parts))


def _dc_check(a: Side, b: Side, tol: GridTolerance) -> Check:
    va, vb = _dc_voltage(_map_points(a.points)), _dc_voltage(_map_points(b.points))
    if va is None or vb is None:
        missing = ", ".join(str(s.run_id) for s, v in ((a, va), (b, vb)) if v is None)
        return Check("dc_voltage", None, f"DC voltage not measured in run {missing}: not checked")
    limit = tol.dc_voltage_rel * max(abs(va), abs(vb))
    text = (
        f"run {a.run_id} {va:.1f} V, run {b.run_id} {vb:.1f} V (median of the points' means; "
        f"tolerance {tol.dc_voltage_rel:.0%})"
    )
    if abs(va - vb) <= limit:
        return Check("dc_voltage", True, text)
    return Check("dc_voltage", False, f"the DC voltages differ: {text}")


def _decoupling_check(a: Side, b: Side) -> Check:
    ma, mb = ", ".join(a.decoupling) or "bench default", ", ".join(b.decoupling) or "bench default"
    if a.decoupling == b.decoupling:
        return Check("decoupling", True, f"both {ma}")
    return Check(
        "decoupling",
        False,
        f"the decoupling modes differ: run {a.run_id} {ma}, run {b.run_id} {mb}",
    )


def _due(sensor: Mapping[str, Any]) -> date | None:
    raw = sensor.get("due_on", sensor.get("due_date", sensor.get("due")))
    try:
        return date.fromisoformat(str(raw)[:10]) if raw is not None else None
    except ValueError:
        return None


def _sensor_check(a: Side, b: Side) -> Check:
    if a.sensors is None and b.sensors is None:
        return Check("sensors", None, "neither run recorded its sensors: not checked")
    problems: list[str] = []
    for side in (a, b):
        if side.sensors is None:
            problems.append(f"run {side.run_id} recorded no sensors")
            continue
        for sensor in side.sensors:
            due = _due(sensor)
            name = sensor.get("id", "?")
            if due is None:
                problems.append(f"sensor {name} of run {side.run_id} has no due date")
            elif side.run_date is not None and due < side.run_date:
                problems.append(
                    f"sensor {name} of run {side.run_id} was past its calibration due date "
                    f"{due} on {side.run_date}"
                )
    if problems:
        return Check("sensors", False, "; ".join(problems))
    return Check("sensors", True, "every recorded sensor was in date when its run started")


# --- the comparison -------------------------------------------------------------------------------


def _diff(p: Mapping[str, Any], q: Mapping[str, Any]) -> PointDiff:
    ea, eb = _num(p.get("efficiency")), _num(q.get("efficiency"))
    ua, ub = efficiency_u95(p), efficiency_u95(q)
    d = eb - ea if ea is not None and eb is not None else None
    combined = math.hypot(ua, ub) if ua is not None and ub is not None else None
    note = None
    significant: bool | None = None
    if d is None:
        note = "efficiency undefined in " + " and ".join(
            name for name, e in (("a", ea), ("b", eb)) if e is None
        )
    elif combined is None:
        note = NOT_STATED
    else:
        significant = abs(d) > combined  # |d| > sqrt(U_a^2 + U_b^2)
    return PointDiff(
        quadrant=p.get("quadrant"),
        speed_rpm=float(p["speed_target_rpm"]),
        torque_nm=float(p["torque_target_nm"]),
        index_a=int(p["index"]),
        index_b=int(q["index"]),
        efficiency_a=ea,
        efficiency_b=eb,
        difference=d,
        u95_a=ua,
        u95_b=ub,
        u95_combined=combined,
        significant=significant,
        note=note,
    )


def compare(a: Side, b: Side, tol: GridTolerance | None = None) -> Comparison:
    """The comparability checks of ``a`` and ``b`` and, if they pass, each point's difference."""
    tol = tol or GridTolerance()
    pairs, alone_a, alone_b = _match(_map_points(a.points), _map_points(b.points), tol)
    checks = [
        _grid_check(a, b, alone_a, alone_b, len(pairs)),
        _dc_check(a, b, tol),
        _decoupling_check(a, b),
        _sensor_check(a, b),
    ]
    reasons = [c.detail for c in checks if c.ok is False]
    if reasons:
        return Comparison(a.run_id, b.run_id, False, reasons, checks)
    pairs.sort(
        key=lambda pq: (
            str(pq[0].get("quadrant")),
            pq[0]["speed_target_rpm"],
            pq[0]["torque_target_nm"],
        )
    )
    return Comparison(a.run_id, b.run_id, True, [], checks, [_diff(p, q) for p, q in pairs])


# --- from the store ---------------------------------------------------------------------------


def _decoupling(plan: Mapping[str, Any] | None) -> tuple[str, ...]:
    modes: list[str] = []
    for step in (plan or {}).get("steps") or []:
        if isinstance(step, Mapping) and step.get("type") == "set_decoupling":
            mode = str(step.get("mode"))
            if mode not in modes:
                modes.append(mode)
    return tuple(modes)


def side_of(s: Session, run_id: int) -> Side:
    """What the comparison needs of a stored run (``NotFound`` if there is none)."""
    run = run_store.get_run(s, run_id)
    docs = run_store.get_documents(s, run_id)
    sensors = recorded_sensors(docs.bench_snapshot)
    started: datetime | None = run.started_at or run.created_at
    return Side(
        run_id=run_id,
        points=[p.record.to_json() for p in results.list_points(s, run_id)],
        decoupling=_decoupling(docs.plan),
        sensors=sensors,
        run_date=started.date() if started is not None else None,
    )


def compare_runs(s: Session, a: int, b: int, tol: GridTolerance | None = None) -> Comparison:
    sides = []
    for run_id in (a, b):
        try:
            sides.append(side_of(s, run_id))
        except NotFound:
            raise NotFound("run", run_id) from None
    return compare(sides[0], sides[1], tol)


# --- the CSV form ---------------------------------------------------------------------------------

CSV_COLUMNS = (
    "quadrant",
    "speed_rpm",
    "torque_nm",
    "point_index_a",
    "point_index_b",
    "efficiency_a_pct",
    "efficiency_b_pct",
    "difference_pct",
    "u95_a_pct",
    "u95_b_pct",
    "u95_combined_pct",
    "significant",
    "note",
)


def _pct(value: float | None) -> str:
    return "" if value is None else f"{100.0 * value:.12g}"


def comparison_csv(c: Comparison) -> str:
    """One row per compared point, in percent (difference = b - a); only the header for an
    incomparable pair (``Comparison.reasons`` say why)."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for p in c.points:
        w.writerow(
            [
                p.quadrant or "",
                f"{p.speed_rpm:g}",
                f"{p.torque_nm:g}",
                p.index_a,
                p.index_b,
                _pct(p.efficiency_a),
                _pct(p.efficiency_b),
                _pct(p.difference),
                _pct(p.u95_a),
                _pct(p.u95_b),
                _pct(p.u95_combined),
                "" if p.significant is None else str(p.significant).lower(),
                p.note or "",
            ]
        )
    return out.getvalue()
