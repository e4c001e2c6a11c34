"""The engine's Runner writing through DbSink into a real database, on both backends.

A "crash" here is an exception the runner does not catch (like the process dying): the points
committed before it are in the database, the run row still says ``running``. Start-up marks it
``interrupted``; resume runs the rest, skipping committed points, so every grid point is stored
exactly once.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from sqlalchemy import Engine, text

from sequences import compile_sequence, parse_sequence, plan_from_json, plan_to_json
from service.bench.simulated import SimulatedBench
from service.engine.control import RunControl
from service.engine.execute import execute
from service.runs import operations as ops
from service.runs.operations import Actor
from service.runs.states import RunState
from service.store import DbSink, Repository, connect
from service.store.exports import efficiency_map_csv
from service.store.testing import fresh_database

BACKENDS = [
    pytest.param("sqlite", id="sqlite"),
    pytest.param("postgresql", id="postgresql", marks=pytest.mark.postgres),
]

SMALL_MAP: dict[str, Any] = {
    "name": "small_map",
    "version": 1,
    "steps": [
        {"type": "set_decoupling", "mode": "p12"},
        {
            "type": "efficiency_map",
            "speeds_rpm": {"start": 500, "stop": 1500, "step": 500},
            "torques_nm": {"start": 10, "stop": 30, "step": 10},
            "quadrants": ["motoring", "generating"],
            "order": "low_torque_first",
            "speed_ramp_rpm_per_s": 500,
            "torque_ramp_nm_per_s": 50,
        },
    ],
}
N_POINTS = 3 * 3 * 2


class Crash(BaseException):
    """Stands in for the process dying: nothing in the runner catches it."""


class CrashAfter(RunControl):
    """Dies at the first block after ``n`` points have been committed."""

    def __init__(self, repo: Repository, run_id: int, n: int) -> None:
        super().__init__()
        self._repo, self._run_id, self._n = repo, run_id, n

    def poll(self) -> None:
        if len(self._repo.committed_point_indices(self._run_id)) >= self._n:
            raise Crash


@pytest.fixture(params=BACKENDS)
def store(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[tuple[Repository, Engine]]:
    with fresh_database(request.param, tmp_path) as url:
        engine, sessions = connect(url)
        repo = Repository(sessions)
        repo.upsert_bench(
            "sim-1", "sim", {"ratings": SimulatedBench(name="sim-1").ratings.model_dump()}
        )
        yield repo, engine
        engine.dispose()


ALICE = Actor("alice", "operator")


def queue_run(repo: Repository) -> int:
    """Queued as the API does: the document compiled once, its plan stored with the run."""
    plan = compile_sequence(parse_sequence(SMALL_MAP), SimulatedBench(name="sim-1").ratings)
    run = ops.start(
        repo,
        ALICE,
        bench_id="sim-1",
        document=SMALL_MAP,
        sequence_name="small_map",
        plan=plan_to_json(plan),
        points_total=plan.points_total,
    )
    return run.id


def run_once(repo: Repository, run_id: int, control: RunControl | None = None) -> Any:
    """The stored plan on a fresh bench, as the worker executes it."""
    plan = plan_from_json(repo.get_run_documents(run_id).plan or {})
    with SimulatedBench(name="sim-1", seed=0) as bench:
        return execute(
            bench,
            plan,
            DbSink(repo, run_id),
            control=control,
            skip_points=repo.committed_point_indices(run_id),
            label=f"run {run_id}",
        )


def test_a_run_through_dbsink_stores_every_point_once(store: tuple[Repository, Engine]) -> None:
    repo, _ = store
    run_id = queue_run(repo)
    claimed = ops.claim_next(repo, "sim-1")
    assert claimed is not None and claimed.id == run_id
    outcome = run_once(repo, run_id)
    assert outcome.state == "completed"
    final = ops.finish(repo, run_id, outcome.state, outcome.reason)
    points = [p.record for p in repo.list_points(run_id)]
    assert sorted(p.index for p in points) == list(range(N_POINTS))
    assert final.points_done == N_POINTS and final.points_total == N_POINTS
    assert final.bench_time_s == pytest.approx(outcome.bench_time_s, rel=0.1)
    assert all(p.steady and 0.5 < p.efficiency < 1 for p in points)
    df = pd.read_csv(io.StringIO(efficiency_map_csv(points)))
    assert len(df) == N_POINTS
    assert set(df["quadrant"]) == {"motoring", "generating"}
    gen = df[df["quadrant"] == "generating"]
    assert (gen["torque_nm"] < 0).all() and (gen["p_elec_w"] < 0).all()


def test_crash_then_resume_stores_each_point_exactly_once(
    store: tuple[Repository, Engine],
) -> None:
    repo, engine = store
    run_id = queue_run(repo)
    ops.claim_next(repo, "sim-1")
    with pytest.raises(Crash):
        run_once(repo, run_id, CrashAfter(repo, run_id, 7))
    committed = repo.committed_point_indices(run_id)
    assert committed == frozenset(range(7))
    assert repo.get_run(run_id).state == RunState.RUNNING  # nobody recorded an end

    # start-up after the crash
    (interrupted,) = ops.mark_interrupted(repo, "service restarted")
    assert interrupted.id == run_id and interrupted.state == RunState.INTERRUPTED
    first_results = {p.index: p.record.t_end_s for p in repo.list_points(run_id)}
    ops.resume(repo, ALICE, run_id)
    claimed = ops.claim_next(repo, "sim-1")
    assert claimed is not None and claimed.id == run_id
    outcome = run_once(repo, run_id)
    assert outcome.state == "completed" and outcome.points_done == N_POINTS
    ops.finish(repo, run_id, outcome.state, outcome.reason)

    with engine.connect() as conn:
        counts = conn.execute(
            text(
                "SELECT point_index, COUNT(*) FROM points WHERE run_id = :r "
                "GROUP BY point_index ORDER BY point_index"
            ),
            {"r": run_id},
        ).all()
    assert [tuple(c) for c in counts] == [(i, 1) for i in range(N_POINTS)]
    after = {p.index: p.record.t_end_s for p in repo.list_points(run_id)}
    assert all(after[i] == first_results[i] for i in first_results)  # the first 7 untouched
    states = [e.data["to"] for e in repo.list_events(run_id, kinds=["state"]) if e.data.get("to")]
    assert states[:6] == ["queued", "running", "interrupted", "queued", "running", "completed"]
