"""The store on a real SQLite file and the real PostgreSQL server (never skipped).

Each test gets a freshly migrated database: a new SQLite file in tmp_path, or a new schema on the
PostgreSQL test server (dropped afterwards).
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import Column, Engine, Integer, MetaData, Table, inspect, text

from service.engine.records import ChannelStats, EventRecord, PointRecord, Progress, TraceRecord
from service.engine.states import InvalidTransition, RunState
from service.store import (
    DatabaseUnavailable,
    DbSink,
    DuplicatePoint,
    NotFound,
    Repository,
    connect,
    make_engine,
    make_sessionmaker,
)
from service.store.migrations import alembic_config, current_revision, head_revision, migrate
from service.store.repository import MAX_TRACE_ROWS
from service.store.tables import Base
from service.store.testing import fresh_database

BACKENDS = [
    pytest.param("sqlite", id="sqlite"),
    pytest.param("postgresql", id="postgresql", marks=pytest.mark.postgres),
]


@pytest.fixture(params=BACKENDS)
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    with fresh_database(request.param, tmp_path) as url:
        yield url


@pytest.fixture
def engines(db_url: str) -> Iterator[list[Engine]]:
    """Engines opened by a test; disposed at its end (before the schema is dropped)."""
    opened: list[Engine] = []
    yield opened
    for engine in opened:
        engine.dispose()


def open_repo(db_url: str, engines: list[Engine]) -> Repository:
    engine, sessions = connect(db_url)
    engines.append(engine)
    return Repository(sessions)


@pytest.fixture
def repo(db_url: str, engines: list[Engine]) -> Repository:
    r = open_repo(db_url, engines)
    r.upsert_bench("sim-1", "sim", {"ratings": {"max_torque_nm": 52.0, "max_speed_rpm": 2000.0}})
    return r


def point(index: int, *, efficiency: float = 0.9) -> PointRecord:
    speed, torque = 500.0 + 100.0 * index, 10.0
    p_mech = torque * speed * 2 * 3.141592653589793 / 60
    return PointRecord(
        index=index,
        kind="map",
        label=f"n={speed:.0f} rpm, T={torque:.0f} N m",
        speed_target_rpm=speed,
        torque_target_nm=torque,
        quadrant="motoring",
        stats={
            "speed_rpm": ChannelStats(speed + 0.2, 0.5, speed - 1, speed + 1, 200),
            "torque_nm": ChannelStats(torque, 0.05, torque - 0.1, torque + 0.1, 200),
        },
        p_mech_w=p_mech,
        p_elec_w=p_mech / efficiency,
        efficiency=efficiency,
        steady=True,
        settle_s=0.4,
        measure_s=0.5,
        t_start_s=float(index),
        t_end_s=float(index) + 0.9,
        evidence={"criterion": "slope", "slope_rpm_per_s": 0.01, "window_s": 0.5},
    )


def new_run(repo: Repository, bench_id: str = "sim-1") -> int:
    return repo.create_run(
        bench_id=bench_id, sequence_snapshot={"name": "map", "points": 4}, points_total=4
    ).id


# --- schema ---------------------------------------------------------------------------------


def test_models_and_migrations_agree(db_url: str, engines: list[Engine]) -> None:
    engine = make_engine(db_url)
    engines.append(engine)
    assert current_revision(engine) == head_revision()
    with engine.connect() as conn:
        ctx = MigrationContext.configure(conn, opts={"compare_type": True})
        assert compare_metadata(ctx, Base.metadata) == []
        # the comparison can fail: a table the migrations do not create is reported
        extra = MetaData()
        for table in Base.metadata.tables.values():
            table.to_metadata(extra)
        Table("not_migrated", extra, Column("id", Integer, primary_key=True))
        diff = compare_metadata(ctx, extra)
        assert [d[0] for d in diff] == ["add_table"]


def test_migrate_is_idempotent(db_url: str) -> None:
    assert migrate(db_url) == head_revision()
    assert migrate(db_url) == head_revision()


def test_downgrade_to_base_and_up_again(db_url: str, engines: list[Engine]) -> None:
    cfg = alembic_config(db_url)
    command.downgrade(cfg, "base")
    engine = make_engine(db_url)
    engines.append(engine)
    assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
    assert migrate(db_url) == head_revision()
    assert set(Base.metadata.tables) <= set(inspect(engine).get_table_names())


def test_migrate_creates_a_new_sqlite_file_with_wal(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'new.sqlite3'}"
    assert migrate(url) == head_revision()
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
            assert conn.execute(text("PRAGMA foreign_keys")).scalar() == 1
            assert conn.execute(text("PRAGMA busy_timeout")).scalar() == 10_000
    finally:
        engine.dispose()


def test_unreachable_database_is_a_clear_error(tmp_path: Path) -> None:
    url = "postgresql+psycopg://postgres:secret@127.0.0.1:1/test"
    with pytest.raises(DatabaseUnavailable) as err:
        connect(url)
    message = str(err.value)
    assert "127.0.0.1:1" in message and "DRIVEBENCH_DATABASE_URL" in message
    assert "secret" not in message
    with pytest.raises(DatabaseUnavailable):
        migrate(url)
    # also while serving: the repository's queries raise it (the API answers 503)
    engine = make_engine(url)
    try:
        with pytest.raises(DatabaseUnavailable, match="Connection refused"):
            Repository(make_sessionmaker(engine)).get_run(1)
    finally:
        engine.dispose()
    with pytest.raises(DatabaseUnavailable, match="not supported"):
        connect("mysql://x@localhost/db")
    missing_dir = tmp_path / "no" / "such" / "dir" / "x.sqlite3"
    with pytest.raises(DatabaseUnavailable, match=r"unable to open.*directory exists"):
        connect(f"sqlite:///{missing_dir}")


# --- points ---------------------------------------------------------------------------------


def test_each_point_is_visible_from_another_connection_when_committed(
    repo: Repository, db_url: str, engines: list[Engine]
) -> None:
    run_id = new_run(repo)
    sink = DbSink(repo, run_id)
    observer = make_engine(db_url)
    engines.append(observer)
    for i in range(3):
        sink.point(point(i))
        with observer.connect() as conn:  # a different connection pool, as another process
            rows = conn.execute(
                text("SELECT point_index FROM points WHERE run_id = :r ORDER BY point_index"),
                {"r": run_id},
            ).scalars()
            assert list(rows) == list(range(i + 1))
    stored = repo.list_points(run_id)
    assert [p.index for p in stored] == [0, 1, 2]
    assert stored[1].mean("speed_rpm") == pytest.approx(600.2)
    assert stored[1].evidence["criterion"] == "slope"


def test_a_point_index_is_never_stored_twice(repo: Repository) -> None:
    run_id = new_run(repo)
    repo.add_point(run_id, point(0, efficiency=0.9))
    with pytest.raises(DuplicatePoint, match="point index 0"):
        repo.add_point(run_id, point(0, efficiency=0.5))
    stored = repo.list_points(run_id)
    assert len(stored) == 1 and stored[0].efficiency == pytest.approx(0.9)
    assert repo.committed_point_indices(run_id) == frozenset({0})
    other = new_run(repo)  # the same index in another run is a different point
    repo.add_point(other, point(0))


def test_nan_values_are_stored_as_null(repo: Repository) -> None:
    run_id = new_run(repo)
    rec = point(0)
    nan = float("nan")
    rec = PointRecord(
        **{
            **rec.__dict__,
            "efficiency": nan,
            "stats": {"speed_rpm": ChannelStats(nan, nan, nan, nan, 0)},
        }
    )
    row = repo.add_point(run_id, rec)
    assert row.efficiency is None and row.stats["speed_rpm"]["mean"] is None
    assert repo.list_points(run_id)[0].efficiency is None


def test_traces_events_and_progress(repo: Repository) -> None:
    run_id = new_run(repo)
    sink = DbSink(repo, run_id)
    n = 5 * MAX_TRACE_ROWS + 3
    sink.trace(
        TraceRecord(
            name="step_speed",
            point_index=2,
            columns={
                "t_s": [i * 0.001 for i in range(n)],
                "speed_rpm": [float(i) for i in range(n)],
            },
            metrics={"rise_time_s": 0.012, "overshoot_pct": float("inf")},
        )
    )
    sink.event(
        EventRecord(
            t_s=1.5,
            kind="limit_warning",
            message="torque near limit",
            data={"limit": "torque", "value": 50.0, "threshold": 52.0},
        )
    )
    sink.progress(
        Progress(
            points_done=3,
            points_total=4,
            bench_time_s=12.5,
            eta_bench_s=4.0,
            current_label="n=800 rpm",
        )
    )
    trace = repo.get_trace(run_id, "step_speed")
    assert len(trace.columns["t_s"]) <= MAX_TRACE_ROWS
    assert trace.columns["t_s"][0] == 0.0 and trace.columns["t_s"][-1] == pytest.approx(
        (n - 1) * 0.001
    )
    assert trace.metrics == {"rise_time_s": 0.012, "overshoot_pct": None}
    assert [t.name for t in repo.list_traces(run_id)] == ["step_speed"]
    with pytest.raises(NotFound):
        repo.get_trace(run_id, "nope")
    events = repo.list_events(run_id, kinds=["limit_warning"])
    assert [(e.t_s, e.data["limit"]) for e in events] == [(1.5, "torque")]
    everything = repo.list_events(run_id)
    assert repo.list_events(run_id, after_id=everything[0].id) == everything[1:]
    run = repo.get_run(run_id)
    assert (
        run.points_done,
        run.points_total,
        run.bench_time_s,
        run.eta_bench_s,
        run.current_label,
    ) == (3, 4, 12.5, 4.0, "n=800 rpm")


# --- runs -----------------------------------------------------------------------------------


def test_claim_is_atomic_between_two_processes(
    repo: Repository, db_url: str, engines: list[Engine]
) -> None:
    """Two claimers with their own connection pools race for every queued run: each run is
    claimed exactly once, and the other claimer gets the next one or None."""
    run_ids = [new_run(repo) for _ in range(12)]
    claimers = [open_repo(db_url, engines), open_repo(db_url, engines)]
    won: list[list[int]] = [[], []]
    start = threading.Barrier(2)
    errors: list[BaseException] = []

    def claim_all(who: int) -> None:
        try:
            start.wait()
            while (run := claimers[who].claim_next_run("sim-1")) is not None:
                won[who].append(run.id)
        except BaseException as exc:  # reported below
            errors.append(exc)

    threads = [threading.Thread(target=claim_all, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert sorted(won[0] + won[1]) == run_ids  # every run once, none twice
    assert all(r.state == RunState.RUNNING for r in repo.list_runs(limit=100).items)


def test_claim_two_claimers_one_run_one_wins(
    repo: Repository, db_url: str, engines: list[Engine]
) -> None:
    for _ in range(5):
        run_id = new_run(repo)
        claimers = [open_repo(db_url, engines) for _ in range(2)]
        start = threading.Barrier(2)
        results: list[int | None] = []

        def claim(r: Repository, start: threading.Barrier, results: list[int | None]) -> None:
            start.wait()
            got = r.claim_next_run("sim-1")
            results.append(None if got is None else got.id)

        threads = [threading.Thread(target=claim, args=(c, start, results)) for c in claimers]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert sorted(results, key=lambda x: x is None) == [run_id, None]


def test_claim_takes_oldest_of_its_bench_only(repo: Repository) -> None:
    repo.upsert_bench("sim-2", "sim", {})
    first, _other, second = new_run(repo), new_run(repo, "sim-2"), new_run(repo)
    claimed = repo.claim_next_run("sim-1")
    assert claimed is not None and claimed.id == first and claimed.started_at is not None
    assert repo.claim_next_run("sim-1").id == second  # type: ignore[union-attr]
    assert repo.claim_next_run("sim-1") is None
    assert repo.claim_next_run("nonexistent") is None


def test_transitions_follow_the_table(repo: Repository) -> None:
    run_id = new_run(repo)
    with pytest.raises(InvalidTransition, match="queued; cannot go to paused"):
        repo.transition_run(run_id, RunState.PAUSED)
    repo.claim_next_run("sim-1")
    assert repo.transition_run(run_id, "paused").state == RunState.PAUSED
    repo.transition_run(run_id, "running")
    done = repo.transition_run(run_id, "completed", reason="all points measured")
    assert done.ended_at is not None and done.reason == "all points measured" and done.terminal
    with pytest.raises(InvalidTransition):
        repo.transition_run(run_id, "running")
    with pytest.raises(InvalidTransition):
        repo.request_action(run_id, "pause")  # pause of a finished run: 409
    with pytest.raises(InvalidTransition, match="completed, not running"):
        repo.transition_run(run_id, "aborted", expected="running")
    with pytest.raises(NotFound):
        repo.transition_run(999_999, "running")
    states = [e.data["to"] for e in repo.list_events(run_id, kinds=["state"])]
    assert states == ["queued", "running", "paused", "running", "completed"]


def test_requested_actions(repo: Repository) -> None:
    queued = new_run(repo)
    aborted = repo.request_action(queued, "abort", requested_by="alice")
    assert aborted.state == RunState.ABORTED  # nobody executes a queued run: abort at once
    run_id = new_run(repo)
    repo.claim_next_run("sim-1")
    assert repo.request_action(run_id, "pause").requested_action == "pause"
    assert repo.request_action(run_id, "abort", requested_by="bob").requested_action == "abort"
    assert repo.request_action(run_id, "pause").requested_action == "abort"  # abort wins
    assert repo.requested_action(run_id) == "abort"
    repo.clear_requested_action(run_id, "pause")  # not the pending one: kept
    assert repo.requested_action(run_id) == "abort"
    repo.clear_requested_action(run_id)
    assert repo.requested_action(run_id) is None
    repo.request_action(run_id, "pause")
    repo.transition_run(run_id, "paused")
    assert repo.request_action(run_id, "pause").requested_action == "pause"  # idempotent
    resumed = repo.resume_run(run_id)
    assert resumed.state == RunState.PAUSED and resumed.requested_action is None
    ended = repo.transition_run(run_id, "aborted", reason="aborted by operator")
    assert ended.requested_action is None
    with pytest.raises(InvalidTransition):
        repo.resume_run(run_id)


def test_mark_interrupted_at_start_up_and_resume(repo: Repository) -> None:
    running, paused, done, waiting = (new_run(repo) for _ in range(4))
    for _ in range(3):
        repo.claim_next_run("sim-1")  # the first three, in order
    repo.transition_run(paused, "paused")
    repo.transition_run(done, "completed")
    repo.request_action(paused, "abort")  # requested, but the process died first
    repo.add_point(running, point(0))
    repo.add_point(running, point(1))
    reason = "the service stopped while the run was active (found at start-up)"
    changed = repo.mark_interrupted(reason)
    assert sorted(r.id for r in changed) == [running, paused]
    assert all(r.state == RunState.INTERRUPTED and r.requested_action is None for r in changed)
    assert [r.reason for r in changed] == [reason, f"{reason} (pending operator request: abort)"]
    assert repo.get_run(done).state == RunState.COMPLETED
    assert repo.get_run(waiting).state == RunState.QUEUED
    assert repo.mark_interrupted(reason) == []  # nothing left to mark
    events = repo.list_events(running, kinds=["state"])
    assert events[-1].data == {"from": "running", "to": "interrupted", "reason": reason}
    resumed = repo.resume_run(running, requested_by="alice")
    assert resumed.state == RunState.QUEUED and resumed.reason is None
    # the resumed run went back to the end of the queue: `waiting` was queued before it
    first = repo.claim_next_run("sim-1")
    assert first is not None and first.id == waiting
    again = repo.claim_next_run("sim-1")
    assert again is not None and again.id == running
    assert again.started_at == changed[0].started_at  # first start kept
    assert repo.committed_point_indices(running) == frozenset({0, 1})


def test_list_runs_filters_and_pages(repo: Repository) -> None:
    repo.upsert_bench("sim-2", "sim", {})
    ids = [new_run(repo, "sim-1" if i % 2 else "sim-2") for i in range(7)]
    page = repo.list_runs(bench_id="sim-1", limit=2)
    assert page.total == 3 and [r.id for r in page.items] == [ids[5], ids[3]]
    assert [r.id for r in repo.list_runs(bench_id="sim-1", offset=2, limit=2).items] == [ids[1]]
    repo.claim_next_run("sim-2")
    assert repo.list_runs(state="running").total == 1
    assert repo.list_runs(state=["running", "queued"]).total == 7
    assert repo.list_runs(state="queued", bench_id="sim-2").total == 3
    assert repo.active_run("sim-2") is not None and repo.active_run("sim-1") is None


def test_create_run_needs_a_known_bench_and_sequence(repo: Repository) -> None:
    with pytest.raises(NotFound, match="bench"):
        repo.create_run(bench_id="nope", sequence_snapshot={})
    with pytest.raises(NotFound, match="sequence"):
        repo.create_run(bench_id="sim-1", sequence_snapshot={}, sequence_id=12345)
    run = repo.create_run(bench_id="sim-1", sequence_snapshot={"a": 1}, created_by="alice")
    assert run.bench_snapshot["ratings"]["max_torque_nm"] == 52.0  # snapshot of the profile
    assert run.created_by == "alice" and run.state == RunState.QUEUED
    repo.upsert_bench("sim-1", "sim", {"ratings": {"max_torque_nm": 10.0}})
    assert repo.get_run(run.id).bench_snapshot["ratings"]["max_torque_nm"] == 52.0


def test_sequences_are_content_hashed_and_versioned(repo: Repository) -> None:
    body = {"name": "map", "grid": {"speed_rpm": [500, 1000], "torque_nm": [5.0, 10.0]}}
    first = repo.put_sequence("map", body)
    same = repo.put_sequence("map", dict(reversed(list(body.items()))))  # key order irrelevant
    assert same.id == first.id and same.version == 1
    changed = repo.put_sequence("map", {**body, "settle": {"max_s": 3.0}})
    assert changed.id != first.id and changed.version == 2
    assert repo.put_sequence("thermal", {"name": "thermal"}).version == 1
    assert repo.list_sequences(name="map").total == 2
    assert repo.get_sequence(first.id).body == body
    with pytest.raises(NotFound):
        repo.get_sequence(99_999)


def test_audit_log(repo: Repository) -> None:
    repo.audit("abort", "allowed", actor_name="alice", actor_role="operator", run_id=3)
    repo.audit(
        "start",
        "refused",
        actor_name="bob",
        actor_role="viewer",
        detail="role viewer may not start runs",
    )
    page = repo.list_audit()
    assert [(a.action, a.outcome, a.actor_name) for a in page.items] == [
        ("abort", "allowed", "alice"),
        ("start", "refused", "bob"),
    ]
    assert repo.list_audit(run_id=3).total == 1
    with pytest.raises(ValueError, match="outcome"):
        repo.audit("start", "maybe")
