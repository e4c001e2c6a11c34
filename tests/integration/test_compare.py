"""Comparing two runs of a trimmed shipped efficiency map on the simulator, stored in a real
database: one run on the paper's plant, one with a higher copper-loss coefficient ``k_cu``.

The difference map is checked against another path through the code (the efficiency-map CSV
export of each run, read with pandas) point by point, and against the plant: copper losses
``k_cu (1 + alpha_cu (T_w - 20)) T^2`` added to the electrical power make every motoring
efficiency lower, by ``1/eta_b - 1/eta_a = dk_cu (1 + alpha_cu (T_w - 20)) T^2 / (T omega)``.
Runs on another grid, another DC voltage or another decoupling mode are reported incomparable
with the reason.
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from sqlalchemy import Engine

from sequences import compile_sequence, parse_sequence, plan_from_json, plan_to_json
from service import sequencing
from service.bench.simulated import SimulatedBench
from service.engine.execute import execute
from service.runs import operations as ops
from service.runs.operations import Actor
from service.store import DbSink, Repository, connect
from service.store.compare import (
    NOT_STATED,
    GridTolerance,
    Side,
    compare,
    compare_runs,
    comparison_csv,
)
from service.store.exports import efficiency_map_csv
from service.store.testing import fresh_database
from sim.params import SimParams

BACKENDS = [
    pytest.param("sqlite", id="sqlite"),
    pytest.param("postgresql", id="postgresql", marks=pytest.mark.postgres),
]
K_CU = SimParams().k_cu
K_CU_HIGH = 1.5 * K_CU


def trimmed_map(torques_nm: list[float] | None = None, mode: str = "p12") -> dict[str, Any]:
    """The shipped efficiency map on a 3 x 3 grid (2 x 3 with ``torques_nm`` of two), 1 s
    windows, no reference point: everything else as shipped."""
    doc = sequencing.library_document("efficiency_map")
    steps = []
    for step in doc["steps"]:
        step = dict(step)
        if step["type"] == "set_decoupling":
            step["mode"] = mode
        if step["type"] == "efficiency_map":
            step["speeds_rpm"] = [600, 1200, 1800]
            step["torques_nm"] = torques_nm or [10, 20, 30]
            step["measure"] = {"window_s": 1}
            step.pop("reference", None)
        steps.append(step)
    return {**doc, "steps": steps}


@pytest.fixture(params=BACKENDS)
def repo(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Repository]:
    with fresh_database(request.param, tmp_path) as url:
        engine: Engine
        engine, sessions = connect(url)
        r = Repository(sessions)
        r.upsert_bench("sim-1", "sim", {"ratings": SimulatedBench(name="s").ratings.model_dump()})
        yield r
        engine.dispose()


def run_map(repo: Repository, doc: dict[str, Any], params: SimParams, seed: int = 0) -> int:
    """Queue, execute on a simulated bench with ``params``, finish: as the worker does."""
    plan = compile_sequence(parse_sequence(doc), SimulatedBench(name="sim-1").ratings)
    run = ops.start(
        repo,
        Actor("olga", "operator"),
        bench_id="sim-1",
        document=doc,
        sequence_name=doc["name"],
        plan=plan_to_json(plan),
        points_total=plan.points_total,
    )
    ops.claim_next(repo, "sim-1")
    with SimulatedBench(name="sim-1", params=params, seed=seed) as bench:
        outcome = execute(
            bench, plan_from_json(repo.get_run_documents(run.id).plan or {}), DbSink(repo, run.id)
        )
    assert outcome.state == "completed", outcome.reason
    ops.finish(repo, run.id, outcome.state, outcome.reason)
    return run.id


def exported(repo: Repository, run_id: int) -> pd.DataFrame:
    text = efficiency_map_csv([p.record for p in repo.list_points(run_id)])
    return pd.read_csv(io.StringIO(text)).set_index(["speed_target_rpm", "torque_target_nm"])


def test_the_difference_map_of_a_changed_plant(repo: Repository) -> None:
    a = run_map(repo, trimmed_map(), SimParams())
    b = run_map(repo, trimmed_map(), SimParams(k_cu=K_CU_HIGH), seed=1)
    with repo.reading() as s:
        c = compare_runs(s, a, b)
    assert c.comparable and c.reasons == [], c.reasons
    assert {x.name: x.ok for x in c.checks} == {
        "grid": True,
        "dc_voltage": True,
        "decoupling": True,
        "sensors": None,  # the simulated bench records no sensors (yet): not checked
    }
    assert len(c.points) == 9
    # another path: the CSV export of each run (percent), read back with pandas
    ea, eb = exported(repo, a), exported(repo, b)
    for p in c.points:
        key = (p.speed_rpm, p.torque_nm)
        expected = (eb.loc[key, "efficiency_pct"] - ea.loc[key, "efficiency_pct"]) / 100.0
        assert p.difference == pytest.approx(expected, abs=1e-9)
        # the plant: 1/eta_b - 1/eta_a from the added copper loss, at the measured winding temp
        point_b = next(q.record for q in repo.list_points(b) if q.record.index == p.index_b)
        t_w = point_b.mean("winding_temp_c")
        omega = p.speed_rpm * 2 * math.pi / 60
        params = SimParams()
        added = (K_CU_HIGH - K_CU) * (1 + params.alpha_cu * (t_w - 20.0)) * p.torque_nm / omega
        assert p.efficiency_a is not None and p.efficiency_b is not None
        measured = 1 / p.efficiency_b - 1 / p.efficiency_a
        assert measured == pytest.approx(added, rel=0.10), key  # measured: <= 4.6 %
        assert p.difference < 0
        # the simulated bench states each point's u95 (service.engine.uncertainty): the
        # significance against the combined uncertainty, recomputed from the CSV exports
        ua = ea.loc[key, "efficiency_u95_pct"] / 100.0
        ub = eb.loc[key, "efficiency_u95_pct"] / 100.0
        assert p.u95_combined == pytest.approx(math.hypot(ua, ub), rel=1e-9)
        assert p.significant == (abs(expected) > math.hypot(ua, ub))
    csv = pd.read_csv(io.StringIO(comparison_csv(c)))
    assert len(csv) == 9
    assert csv["difference_pct"].to_numpy() == pytest.approx(
        [100 * p.difference for p in c.points if p.difference is not None]
    )


def test_incomparable_runs_say_why(repo: Repository) -> None:
    a = run_map(repo, trimmed_map(), SimParams())
    other_grid = run_map(repo, trimmed_map([10, 20]), SimParams())
    other_mode = run_map(repo, trimmed_map(mode="none"), SimParams())
    other_dc = run_map(repo, trimmed_map(), SimParams(v_dc_v=350.0))
    with repo.reading() as s:
        grid = compare_runs(s, a, other_grid)
        mode = compare_runs(s, a, other_mode)
        dc = compare_runs(s, a, other_dc)
    assert not grid.comparable and grid.points == []
    assert grid.reasons == [
        f"the grids differ: 3 points of run {a} have no counterpart in run {other_grid} "
        "(e.g. 600 rpm 30 N m motoring)"
    ]
    assert not mode.comparable
    assert mode.reasons == [f"the decoupling modes differ: run {a} p12, run {other_mode} none"]
    assert not dc.comparable and len(dc.reasons) == 1
    assert dc.reasons[0].startswith(f"the DC voltages differ: run {a} 400.0 V, run {other_dc} 350")


def side(run_id: int, points: list[dict[str, Any]], **kw: Any) -> Side:
    return Side(
        run_id=run_id,
        points=points,
        decoupling=kw.get("decoupling", ("p12",)),
        sensors=kw.get("sensors"),
        run_date=kw.get("run_date"),
    )


def grid_point(index: int, efficiency: float, **extra: Any) -> dict[str, Any]:
    return {
        "index": index,
        "kind": "map",
        "quadrant": "motoring",
        "speed_target_rpm": 1000.0,
        "torque_target_nm": 10.0 * (index + 1),
        "efficiency": efficiency,
        "stats": {"dc_voltage_v": {"mean": 400.0}},
        "evidence": {},
        **extra,
    }


def test_significance_uses_the_stated_uncertainties_only() -> None:
    from datetime import date

    a = side(
        1,
        [
            grid_point(0, 0.900, efficiency_u95=0.003),
            grid_point(1, 0.900, evidence={"uncertainty": {"efficiency": {"u95": 0.003}}}),
            grid_point(2, 0.900),
        ],
    )
    b = side(
        2,
        [
            grid_point(0, 0.890, efficiency_u95=0.004),  # |d| 0.010 > 0.005: significant
            grid_point(1, 0.896, efficiency_u95=0.004),  # |d| 0.004 < 0.005: not
            grid_point(2, 0.800, efficiency_u95=0.004),  # a's uncertainty is not stated
        ],
    )
    c = compare(a, b)
    assert [p.u95_combined for p in c.points[:2]] == pytest.approx([0.005, 0.005])
    assert [p.significant for p in c.points] == [True, False, None]
    assert c.points[2].note == NOT_STATED and c.points[2].u95_a is None
    assert c.summary()["significant"] == 1 and c.summary()["uncertainty_not_stated"] == 1
    # sensors, when recorded: one past due on the run's date makes the runs incomparable
    sensors_a = [{"id": "torque-1", "due_date": "2027-01-01"}]
    sensors_b = [{"id": "torque-2", "due_date": "2026-06-30"}]
    dated = compare(
        side(1, a.points, sensors=sensors_a, run_date=date(2026, 12, 1)),
        side(2, b.points, sensors=sensors_b, run_date=date(2026, 12, 1)),
    )
    assert not dated.comparable
    assert dated.reasons == [
        "sensor torque-2 of run 2 was past its calibration due date 2026-06-30 on 2026-12-01"
    ]
    # a grid within tolerance is the same grid
    shifted = [{**p, "speed_target_rpm": p["speed_target_rpm"] + 0.5} for p in b.points]
    assert compare(a, side(2, shifted), GridTolerance(speed_rpm=1.0)).comparable
    assert not compare(a, side(2, shifted), GridTolerance(speed_rpm=0.1)).comparable
