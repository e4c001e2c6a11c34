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

from sequences import expand, parse_sequence
from service.bench.simulated import SimulatedBench
from service.engine.control import RunControl
from service.engine.runner import Runner
from service.engine.states import RunState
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


def run_once(repo: Repository, run_id: int, control: RunControl | None = None) -> Any:
    bench = SimulatedBench(name="sim-1", seed=0)
    steps = list(expand(parse_sequence(SMALL_MAP), bench.ratings))
    with bench:
        return Runner(
            bench,
            steps,
            DbSink(repo, run_id),
            control=control,
            skip_points=repo.committed_point_indices(run_id),
            run_label=f"run {run_id}",
        ).run()


def test_a_run_through_dbsink_stores_every_point_once(store: tuple[Repository, Engine]) -> None:
    repo, _ = store
    seq = repo.put_sequence("small_map", SMALL_MAP)
    run = repo.create_run(bench_id="sim-1", sequence_id=seq.id, sequence_snapshot=SMALL_MAP)
    claimed = repo.claim_next_run("sim-1")
    assert claimed is not None and claimed.id == run.id
    outcome = run_once(repo, run.id)
    assert outcome.state == RunState.COMPLETED
    final = repo.transition_run(run.id, outcome.state, reason=outcome.reason, record_event=False)
    points = repo.list_points(run.id)
    assert sorted(p.index for p in points) == list(range(N_POINTS))
    assert final.points_done == N_POINTS and final.points_total == N_POINTS
    assert final.bench_time_s == pytest.approx(outcome.bench_time_s, rel=0.1)
    assert all(p.steady and p.efficiency is not None and 0.5 < p.efficiency < 1 for p in points)
    df = pd.read_csv(io.StringIO(efficiency_map_csv(points)))
    assert len(df) == N_POINTS
    assert set(df["quadrant"]) == {"motoring", "generating"}
    gen = df[df["quadrant"] == "generating"]
    assert (gen["torque_nm"] < 0).all() and (gen["p_elec_w"] < 0).all()


def test_crash_then_resume_stores_each_point_exactly_once(
    store: tuple[Repository, Engine],
) -> None:
    repo, engine = store
    run_id = repo.create_run(bench_id="sim-1", sequence_snapshot=SMALL_MAP).id
    repo.claim_next_run("sim-1")
    with pytest.raises(Crash):
        run_once(repo, run_id, CrashAfter(repo, run_id, 7))
    committed = repo.committed_point_indices(run_id)
    assert committed == frozenset(range(7))
    assert repo.get_run(run_id).state == RunState.RUNNING  # nobody recorded an end

    # start-up after the crash
    (interrupted,) = repo.mark_interrupted("service restarted")
    assert interrupted.id == run_id and interrupted.state == RunState.INTERRUPTED
    first_results = {p.index: p.t_end_s for p in repo.list_points(run_id)}
    repo.resume_run(run_id)
    claimed = repo.claim_next_run("sim-1")
    assert claimed is not None and claimed.id == run_id
    outcome = run_once(repo, run_id)
    assert outcome.state == RunState.COMPLETED and outcome.points_done == N_POINTS
    repo.transition_run(run_id, outcome.state, reason=outcome.reason)

    with engine.connect() as conn:
        counts = conn.execute(
            text(
                "SELECT point_index, COUNT(*) FROM points WHERE run_id = :r "
                "GROUP BY point_index ORDER BY point_index"
            ),
            {"r": run_id},
        ).all()
    assert [tuple(c) for c in counts] == [(i, 1) for i in range(N_POINTS)]
    after = {p.index: p.t_end_s for p in repo.list_points(run_id)}
    assert all(after[i] == first_results[i] for i in first_results)  # the first 7 untouched
    states = [e.data["to"] for e in repo.list_events(run_id, kinds=["state"]) if e.data.get("to")]
    assert states[:6] == ["queued", "running", "interrupted", "queued", "running", "completed"]
