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
from sqlalchemy import Engine, event, text

from sequences import compile_sequence, parse_sequence, plan_from_json, plan_to_json
from service.bench.simulated import SimulatedBench
from service.engine.control import RunControl
from service.engine.execute import execute
from service.engine.records import EventRecord, Progress
from service.runs import operations as ops
from service.runs.operations import Actor
from service.runs.states import RunState
from service.store import DbSink, Repository, connect
from service.store.exports import efficiency_map_csv
from service.store.testing import fresh_database
from service.worker.sink import RunSink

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


# --- one transaction per point (issue 14) ----------------------------------------------------


class CrashAtSteady(RunSink):
    """The service's sink, dying (as the process would) right after point ``index``'s steady
    event was handed to it: between the event and the point it belongs to."""

    def __init__(self, repo: Repository, run_id: int, index: int) -> None:
        super().__init__(repo, run_id)
        self._index = index

    def event(self, record: EventRecord) -> None:
        super().event(record)
        if record.kind == "steady" and record.data.get("point") == self._index:
            raise Crash


def run_through_service_sink(repo: Repository, run_id: int, sink: RunSink) -> Any:
    plan = plan_from_json(repo.get_run_documents(run_id).plan or {})
    with SimulatedBench(name="sim-1", seed=0) as bench:
        return execute(
            bench,
            plan,
            sink,
            skip_points=repo.committed_point_indices(run_id),
            label=f"run {run_id}",
        )


def test_through_the_service_sink_each_point_is_one_transaction(
    store: tuple[Repository, Engine],
) -> None:
    """A point, its steady event and its progress (at its start and with it done) commit
    together: one transaction per point, not four."""
    repo, engine = store
    run_id = queue_run(repo)
    ops.claim_next(repo, "sim-1")
    commits: list[object] = []

    def count(conn: object) -> None:
        commits.append(conn)

    event.listen(engine, "commit", count)
    try:
        outcome = run_through_service_sink(repo, run_id, RunSink(repo, run_id))
    finally:
        event.remove(engine, "commit", count)
    n_commits = len(commits)
    assert outcome.state == "completed"
    assert n_commits == N_POINTS  # nothing was held after the last point: no flush needed
    run = repo.get_run(run_id)
    assert (run.points_done, run.points_total, run.current_label) == (N_POINTS, N_POINTS, None)
    steady = repo.list_events(run_id, kinds=["steady"])
    assert sorted(e.data["point"] for e in steady) == list(range(N_POINTS))


def test_a_crash_between_a_steady_event_and_its_point_stores_neither(
    store: tuple[Repository, Engine],
) -> None:
    """Before, the steady event was committed on its own: a crash before the point left the
    event of a point without a result, and the resumed run stored a second one."""
    repo, _ = store
    run_id = queue_run(repo)
    ops.claim_next(repo, "sim-1")
    with pytest.raises(Crash):
        run_through_service_sink(repo, run_id, CrashAtSteady(repo, run_id, 7))
    assert repo.committed_point_indices(run_id) == frozenset(range(7))
    steady = sorted(e.data["point"] for e in repo.list_events(run_id, kinds=["steady"]))
    assert steady == list(range(7))
    assert repo.get_run(run_id).points_done == 7  # the progress of the points stored, no more

    ops.mark_interrupted(repo, "service restarted")
    ops.resume(repo, ALICE, run_id)
    ops.claim_next(repo, "sim-1")
    sink = RunSink(repo, run_id)
    outcome = run_through_service_sink(repo, run_id, sink)
    sink.flush()  # the resuming event came before any point: it is held until here
    assert outcome.state == "completed"
    steady = sorted(e.data["point"] for e in repo.list_events(run_id, kinds=["steady"]))
    assert steady == list(range(N_POINTS))  # each point's event once
    assert repo.get_run(run_id).points_done == N_POINTS


def test_records_that_come_late_in_wall_time_are_written_at_once(
    store: tuple[Repository, Engine],
) -> None:
    """On a bench in real time a record that comes ``hold_max_s`` after the last write is
    stored with it (an operator sees a point's progress while it is measured)."""
    repo, _ = store
    run_id = queue_run(repo)
    now = [0.0]
    sink = RunSink(repo, run_id, hold_max_s=1.0, clock=lambda: now[0])
    sink.progress(Progress(0, N_POINTS, 0.0, None, "first"))
    assert repo.get_run(run_id).current_label is None  # held: 0 s since the sink started
    now[0] = 1.0
    sink.event(EventRecord(1.0, "info", "one second later"))
    assert repo.get_run(run_id).current_label == "first"
    assert [e.message for e in repo.list_events(run_id, kinds=["info"])] == ["one second later"]
    sink.progress(Progress(0, N_POINTS, 1.5, None, "second"))
    assert repo.get_run(run_id).current_label == "first"
    sink.flush()
    assert repo.get_run(run_id).current_label == "second"
