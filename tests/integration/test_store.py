"""The store on a real SQLite file and the real PostgreSQL server (never skipped).

Each test gets a freshly migrated database: a new SQLite file in tmp_path, or a new schema on the
PostgreSQL test server (dropped afterwards).
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import Column, Engine, Integer, MetaData, Table, event, inspect, text

from service.engine.records import ChannelStats, EventRecord, PointRecord, Progress, TraceRecord
from service.runs import operations as ops
from service.runs.operations import Actor
from service.runs.states import InvalidTransition, RunState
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
from service.store.results import MAX_TRACE_ROWS
from service.store.tables import Base
from service.store.testing import fresh_database
from tests.store_helpers import ALICE, queued_run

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


BOB = Actor("bob", "operator")
new_run = queued_run


def claim(repo: Repository, bench_id: str = "sim-1") -> int | None:
    run = ops.claim_next(repo, bench_id)
    return None if run is None else run.id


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
    assert stored[1].record == point(1)  # the point comes back as it was measured
    assert stored[1].record.mean("speed_rpm") == pytest.approx(600.2)


def test_a_point_index_is_never_stored_twice(repo: Repository) -> None:
    run_id = new_run(repo)
    repo.add_point(run_id, point(0, efficiency=0.9))
    with pytest.raises(DuplicatePoint, match="point index 0"):
        repo.add_point(run_id, point(0, efficiency=0.5))
    stored = repo.list_points(run_id)
    assert len(stored) == 1 and stored[0].record.efficiency == pytest.approx(0.9)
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
    repo.add_point(run_id, rec)
    with repo.reading() as s:
        stored = s.execute(text("SELECT record FROM points")).scalar_one()
    if isinstance(stored, str):  # SQLite hands JSON back as text
        import json

        stored = json.loads(stored)
    assert stored["efficiency"] is None and stored["stats"]["speed_rpm"]["mean"] is None
    back = repo.list_points(run_id)[0].record
    assert math.isnan(back.efficiency) and math.isnan(back.mean("speed_rpm"))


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
            while (run_id := claim(claimers[who])) is not None:
                won[who].append(run_id)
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

        def race(r: Repository, start: threading.Barrier, results: list[int | None]) -> None:
            start.wait()
            results.append(claim(r))

        threads = [threading.Thread(target=race, args=(c, start, results)) for c in claimers]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert sorted(results, key=lambda x: x is None) == [run_id, None]


def test_claim_takes_oldest_of_its_bench_only(repo: Repository) -> None:
    repo.upsert_bench("sim-2", "sim", {})
    first, _other, second = new_run(repo), new_run(repo, "sim-2"), new_run(repo)
    claimed = ops.claim_next(repo, "sim-1")
    assert claimed is not None and claimed.id == first and claimed.started_at is not None
    assert claim(repo) == second
    assert claim(repo) is None
    assert claim(repo, "nonexistent") is None


def test_the_worker_reports_follow_the_table(repo: Repository) -> None:
    run_id = new_run(repo)
    with pytest.raises(InvalidTransition, match="queued; cannot go to paused"):
        ops.paused(repo, run_id, reason=None, t_s=None)
    claim(repo)
    assert ops.paused(repo, run_id, reason="coffee", t_s=3.0).state == RunState.PAUSED
    ops.resumed(repo, run_id, t_s=9.0)
    done = ops.finish(repo, run_id, "completed", "all points measured", t_s=12.0)
    assert done.ended_at is not None and done.reason == "all points measured" and done.terminal
    assert ops.finish(repo, run_id, "failed", "late news") == done  # ended: stays as it is
    with pytest.raises(InvalidTransition):
        ops.resumed(repo, run_id, t_s=None)
    with pytest.raises(InvalidTransition):
        ops.request(repo, ALICE, run_id, "pause")  # pause of a finished run: 409
    with pytest.raises(NotFound):
        ops.resumed(repo, 999_999, t_s=None)
    events = repo.list_events(run_id, kinds=["state"])
    assert [e.data["to"] for e in events] == ["queued", "running", "paused", "running", "completed"]
    assert [e.t_s for e in events][2:] == [3.0, 9.0, 12.0]  # bench time of the worker's reports
    assert events[2].message == "coffee"


def test_each_change_commits_with_its_event_and_audit_row(repo: Repository) -> None:
    """One transaction per use case: the change, the state event and the audit row."""
    run_id = new_run(repo)
    assert [e.data["to"] for e in repo.list_events(run_id)] == ["queued"]
    assert [(a.action, a.run_id) for a in repo.list_audit().items] == [("start", run_id)]
    ops.request(repo, BOB, run_id, "abort", "wrong sequence")
    run = repo.get_run(run_id)
    assert run.state == RunState.ABORTED and run.reason == "wrong sequence"
    assert [e.data["to"] for e in repo.list_events(run_id)] == ["queued", "aborted"]
    audit = repo.list_audit(run_id=run_id).items
    assert [(a.action, a.outcome, a.actor_name) for a in audit] == [
        ("start", "allowed", "alice"),
        ("abort", "allowed", "bob"),
    ]
    with pytest.raises(InvalidTransition):
        ops.request(repo, BOB, run_id, "pause")
    assert [(a.action, a.outcome) for a in repo.list_audit(run_id=run_id).items][-1] == (
        "pause",
        "refused",
    )


def test_a_failed_start_leaves_nothing_behind(repo: Repository) -> None:
    with pytest.raises(NotFound, match="bench"):
        new_run(repo, "nope")
    assert repo.list_runs().total == 0 and repo.list_sequences().total == 0
    (refusal,) = repo.list_audit().items
    assert refusal.outcome == "refused" and "nope" in (refusal.detail or "")


def test_requested_actions(repo: Repository) -> None:
    queued = new_run(repo)
    aborted = ops.request(repo, ALICE, queued, "abort")
    assert aborted.state == RunState.ABORTED  # nobody executes a queued run: abort at once
    run_id = new_run(repo)
    claim(repo)
    assert ops.request(repo, ALICE, run_id, "pause").requested_action == "pause"
    row = ops.request(repo, BOB, run_id, "abort", "smoke")
    assert (row.requested_action, row.requested_by, row.request_reason) == ("abort", "bob", "smoke")
    assert ops.request(repo, ALICE, run_id, "pause").requested_action == "abort"  # abort wins
    assert repo.requested_action(run_id) == "abort"
    with pytest.raises(InvalidTransition, match="only a paused or interrupted run"):
        ops.resume(repo, ALICE, run_id)  # an abort is pending: nothing to resume
    ended = ops.finish(repo, run_id, "aborted", "smoke")
    assert ended.requested_action is None and ended.request_reason is None
    other = new_run(repo)
    claim(repo)
    ops.request(repo, ALICE, other, "pause")
    ops.paused(repo, other, reason=None, t_s=None)
    assert ops.request(repo, ALICE, other, "pause").requested_action == "pause"  # idempotent
    resumed = ops.resume(repo, ALICE, other)
    assert resumed.state == RunState.PAUSED and resumed.requested_action is None
    ops.finish(repo, other, "aborted", "aborted by operator")
    with pytest.raises(InvalidTransition):
        ops.resume(repo, ALICE, other)


def test_mark_interrupted_at_start_up_and_resume(repo: Repository) -> None:
    running, paused, done, waiting = (new_run(repo) for _ in range(4))
    for _ in range(3):
        claim(repo)  # the first three, in order
    ops.paused(repo, paused, reason=None, t_s=None)
    ops.finish(repo, done, "completed", None)
    ops.request(repo, ALICE, paused, "abort", "smoke")  # requested, but the process died first
    ops.request(repo, ALICE, running, "stop")
    repo.add_point(running, point(0))
    repo.add_point(running, point(1))
    reason = "the service stopped while the run was active (found at start-up)"
    changed = ops.mark_interrupted(repo, reason)
    assert sorted(r.id for r in changed) == [running, paused]
    assert all(r.requested_action is None for r in changed)
    first, second = changed
    assert first.state == RunState.INTERRUPTED
    assert first.reason == f"{reason} (pending operator request: stop)"
    # the operator's abort is carried out: nothing left to resume
    assert second.state == RunState.ABORTED and second.reason == f"smoke ({reason})"
    assert repo.get_run(done).state == RunState.COMPLETED
    assert repo.get_run(waiting).state == RunState.QUEUED
    assert ops.mark_interrupted(repo, reason) == []  # nothing left to mark
    events = repo.list_events(running, kinds=["state"])
    assert events[-1].data == {
        "from": "running",
        "to": "interrupted",
        "reason": f"{reason} (pending operator request: stop)",
    }
    resumed = ops.resume(repo, ALICE, running)
    assert resumed.state == RunState.QUEUED and resumed.reason is None
    # the resumed run went back to the end of the queue: `waiting` was queued before it
    assert claim(repo) == waiting
    again = ops.claim_next(repo, "sim-1")
    assert again is not None and again.id == running
    assert again.started_at == changed[0].started_at  # first start kept
    assert repo.committed_point_indices(running) == frozenset({0, 1})


def test_list_runs_filters_and_pages(repo: Repository) -> None:
    repo.upsert_bench("sim-2", "sim", {})
    ids = [new_run(repo, "sim-1" if i % 2 else "sim-2") for i in range(7)]
    page = repo.list_runs(bench_id="sim-1", limit=2)
    assert page.total == 3 and [r.id for r in page.items] == [ids[5], ids[3]]
    assert [r.id for r in repo.list_runs(bench_id="sim-1", offset=2, limit=2).items] == [ids[1]]
    claim(repo, "sim-2")
    assert repo.list_runs(state="running").total == 1
    assert repo.list_runs(state=["running", "queued"]).total == 7
    assert repo.list_runs(state="queued", bench_id="sim-2").total == 3
    assert [r.bench_id for r in repo.executing_runs()] == ["sim-2"]


def test_list_runs_total_is_exact_on_every_page(repo: Repository) -> None:
    # a short page gives the total without a count; a full one or one past the end counts
    for _ in range(5):
        new_run(repo)
    for offset, limit, n_items in [
        (0, 2, 2),
        (2, 2, 2),
        (4, 2, 1),
        (0, 5, 5),
        (0, 9, 5),
        (5, 2, 0),
        (7, 2, 0),
        (3, 9, 2),
    ]:
        page = repo.list_runs(offset=offset, limit=limit)
        assert (len(page.items), page.total) == (n_items, 5), (offset, limit)
    assert repo.list_runs(state="running").total == 0


def test_concurrent_readers_keep_their_connections_and_sqlite_its_pragmas(
    db_url: str, engines: list[Engine]
) -> None:
    # a pool sized to its readers opens each connection once: no connection is opened (and,
    # on SQLite, given its PRAGMAs again) per checkout
    engine, sessions = connect(db_url, pool_size=8)
    engines.append(engine)
    repo = Repository(sessions)
    repo.upsert_bench("sim-1", "sim", {})
    run_id = new_run(repo)
    opened: list[object] = []
    event.listen(engine, "connect", lambda conn, _record: opened.append(conn))
    barrier = threading.Barrier(8)

    def read() -> None:
        barrier.wait()
        for _ in range(200):
            assert repo.get_run(run_id).id == run_id

    threads = [threading.Thread(target=read) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(opened) <= 8
    if engine.dialect.name == "sqlite":
        with engine.connect() as conn:
            pragmas = [
                conn.exec_driver_sql(f"PRAGMA {name}").scalar()
                for name in ("journal_mode", "foreign_keys", "synchronous", "busy_timeout")
            ]
        assert pragmas == ["wal", 1, 2, 10_000]  # synchronous 2: FULL


def test_start_needs_a_known_bench_and_sequence_and_keeps_its_snapshots(
    repo: Repository,
) -> None:
    with pytest.raises(NotFound, match="bench"):
        new_run(repo, "nope")
    with pytest.raises(NotFound, match="sequence"):
        new_run(repo, sequence_id=12345)
    run = repo.get_run(new_run(repo, document={"name": "map", "a": 1}))
    docs = repo.get_run_documents(run.id)
    assert docs.bench_snapshot["ratings"]["max_torque_nm"] == 52.0  # snapshot of the profile
    assert run.created_by == "alice" and run.state == RunState.QUEUED
    assert docs.sequence_snapshot == {"name": "map", "a": 1} and docs.plan == {"format": "stand-in"}
    assert run.sequence_name == "map"
    assert run.sequence_id is not None  # the document was stored as a sequence
    repo.upsert_bench("sim-1", "sim", {"ratings": {"max_torque_nm": 10.0}})
    assert repo.get_run_documents(run.id).bench_snapshot["ratings"]["max_torque_nm"] == 52.0
    with pytest.raises(ops.BenchBusy, match=rf"run {run.id} queued, waiting for the bench"):
        new_run(repo, now=True)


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


def test_upgrading_from_0001_keeps_every_point_and_compiles_open_runs(
    db_url: str, engines: list[Engine]
) -> None:
    """A lab's database from before points were records: nothing measured is lost, and the
    runs that can still execute get the plan the worker now needs."""
    from sequences import plan_from_json

    command.downgrade(alembic_config(db_url), "0001")
    engine = make_engine(db_url)
    engines.append(engine)
    doc = {
        "name": "tiny",
        "version": 1,
        "steps": [{"type": "efficiency_map", "speeds_rpm": [500], "torques_nm": [10, 20]}],
    }
    ratings = {
        "max_torque_nm": 52.0,
        "max_speed_rpm": 2000.0,
        "max_power_w": 11000.0,
        "max_winding_temp_c": 155.0,
        "max_housing_temp_c": 100.0,
    }
    with engine.begin() as c:
        c.execute(
            text(
                "INSERT INTO benches (id, kind, profile, created_at, updated_at) VALUES "
                "('sim-1', 'sim', :p, CURRENT_TIMESTAMP, CURRENT_TIMESTAMP)"
            ),
            {"p": json.dumps({"ratings": ratings})},
        )
        for run_id, state in ((1, "interrupted"), (2, "completed")):
            c.execute(
                text(
                    "INSERT INTO runs (id, bench_id, sequence_snapshot, bench_snapshot, state, "
                    "created_at, queued_at, updated_at, points_done, points_total, bench_time_s)"
                    " VALUES (:id, 'sim-1', :doc, :bench, :state, CURRENT_TIMESTAMP, "
                    "CURRENT_TIMESTAMP, CURRENT_TIMESTAMP, 1, 2, 3.5)"
                ),
                {
                    "id": run_id,
                    "doc": json.dumps(doc),
                    "bench": json.dumps({"ratings": ratings}),
                    "state": state,
                },
            )
        c.execute(
            text(
                "INSERT INTO points (run_id, point_index, kind, label, speed_target_rpm, "
                "torque_target_nm, quadrant, stats, p_mech_w, p_elec_w, efficiency, steady, "
                "settle_s, measure_s, t_start_s, t_end_s, evidence, created_at) VALUES "
                "(1, 0, 'map', '500 rpm 10 N m', 500, 10, 'motoring', :stats, 523.5, 590.1, "
                "NULL, :steady, 1.25, 4.0, 0.0, 6.0, :ev, CURRENT_TIMESTAMP)"
            ),
            {
                "stats": json.dumps(
                    {
                        "speed_rpm": {
                            "mean": 500.1,
                            "std": 0.5,
                            "min": 499.0,
                            "max": 501.0,
                            "n": 4000,
                        }
                    }
                ),
                "steady": True,
                "ev": json.dumps({"steady": {"method": "combined"}}),
            },
        )
    assert migrate(db_url) == head_revision()
    repo = open_repo(db_url, engines)
    (stored,) = repo.list_points(1)
    p = stored.record
    assert (p.index, p.kind, p.label, p.quadrant, p.steady) == (
        0,
        "map",
        "500 rpm 10 N m",
        "motoring",
        True,
    )
    assert (p.speed_target_rpm, p.p_mech_w, p.settle_s, p.t_end_s) == (500.0, 523.5, 1.25, 6.0)
    assert math.isnan(p.efficiency) and p.stats["speed_rpm"].mean == 500.1
    assert p.evidence == {"steady": {"method": "combined"}}
    plan = plan_from_json(repo.get_run_documents(1).plan or {})
    assert plan.name == "tiny" and plan.points_total == 2
    assert repo.get_run_documents(2).plan is None  # ended before 0002: nothing to execute
    assert repo.get_run(1).sequence_name == "tiny"  # 0003


def test_downgrading_to_0001_keeps_every_point_and_event(
    repo: Repository, db_url: str, engines: list[Engine]
) -> None:
    """On SQLite a rebuilt runs table would cascade to every point, event and trace."""
    run_id = new_run(repo)
    repo.add_point(run_id, point(0))
    repo.add_point(run_id, point(1))
    command.downgrade(alembic_config(db_url), "0001")
    engine = make_engine(db_url)
    engines.append(engine)
    with engine.connect() as conn:
        counts = {
            t: conn.execute(text(f"SELECT COUNT(*) FROM {t}")).scalar_one()
            for t in ("runs", "points", "events")
        }
        effs = conn.execute(text("SELECT efficiency FROM points ORDER BY point_index")).scalars()
        assert list(effs) == [0.9, 0.9]
    assert counts == {"runs": 1, "points": 2, "events": 1}
    assert migrate(db_url) == head_revision()
    assert [p.record for p in repo.list_points(run_id)] == [point(0), point(1)]


def test_a_pending_abort_survives_a_racing_resume_or_pause(
    repo: Repository, db_url: str, engines: list[Engine]
) -> None:
    """Two operators at once on a run with a pause pending: one resumes (or pauses again), the
    other aborts. Whatever the order, the abort is what is pending at the end (the
    compare-and-set checks the pending request, not only the state)."""
    for i in range(12):
        run_id = new_run(repo)
        claim(repo)
        ops.request(repo, ALICE, run_id, "pause")
        if i % 2:
            ops.paused(repo, run_id, reason=None, t_s=None)
        others = [open_repo(db_url, engines), open_repo(db_url, engines)]
        start = threading.Barrier(2)
        errors: list[BaseException] = []

        def act(
            r: Repository,
            what: str,
            run_id: int = run_id,
            start: threading.Barrier = start,
            errors: list[BaseException] = errors,
        ) -> None:
            try:
                start.wait()
                if what == "abort":
                    ops.request(r, BOB, run_id, "abort", "smoke")
                elif what == "resume":
                    ops.resume(r, ALICE, run_id)
                else:
                    ops.request(r, ALICE, run_id, "pause")
            except InvalidTransition:
                pass  # resume after the abort: refused, fine
            except BaseException as exc:
                errors.append(exc)

        second = "resume" if i % 3 else "pause"
        threads = [
            threading.Thread(target=act, args=(others[0], "abort")),
            threading.Thread(target=act, args=(others[1], second)),
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert errors == []
        run = repo.get_run(run_id)
        assert (run.requested_action, run.request_reason) == ("abort", "smoke"), (i, second)
        ops.finish(repo, run_id, "aborted", "smoke")


def test_the_compare_and_set_refuses_a_request_that_moved(repo: Repository) -> None:
    from service.store import run_store

    run_id = new_run(repo)
    claim(repo)
    ops.request(repo, BOB, run_id, "abort")
    with repo.transaction() as s:
        cleared = run_store.compare_and_set(
            s, run_id, RunState.RUNNING, {"requested_action": None}, expected_request="pause"
        )
    assert not cleared and repo.requested_action(run_id) == "abort"


def test_two_starts_now_on_one_bench_one_wins(
    repo: Repository, db_url: str, engines: list[Engine]
) -> None:
    for _ in range(4):
        starters = [open_repo(db_url, engines) for _ in range(2)]
        start = threading.Barrier(2)
        outcomes: list[str] = []

        def go(
            r: Repository, start: threading.Barrier = start, outcomes: list[str] = outcomes
        ) -> None:
            start.wait()
            try:
                queued_run(r, now=True)
                outcomes.append("queued")
            except ops.BenchBusy:
                outcomes.append("busy")

        threads = [threading.Thread(target=go, args=(r,)) for r in starters]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert sorted(outcomes) == ["busy", "queued"]
        (active,) = repo.list_runs(state="queued").items
        ops.request(repo, ALICE, active.id, "abort")


def test_migration_0006_bench_stops_up_and_down_in_place(
    repo: Repository, db_url: str, engines: list[Engine]
) -> None:
    """0006 adds the bench stop request (benches), the stop's sample (bench_leases) and a
    thermal hold's progress (runs) in place:
    down and up again, every bench, run and audit row is kept, the audit log stays append-only,
    and a bench from before counts no stop request."""
    from service.store import bench_stops

    run_id = new_run(repo)
    with repo.transaction() as s:
        assert bench_stops.request(s, "sim-1", "alice", "smoke").pending
    command.downgrade(alembic_config(db_url), "0005")
    engine = make_engine(db_url)
    engines.append(engine)
    columns = {c["name"] for c in inspect(engine).get_columns("benches")}
    assert "stop_requests" not in columns and "stop_requested_by" not in columns
    assert "stop_sample" not in {c["name"] for c in inspect(engine).get_columns("bench_leases")}
    assert "progress_thermal" not in {c["name"] for c in inspect(engine).get_columns("runs")}
    with engine.begin() as conn:
        assert conn.execute(text("SELECT COUNT(*) FROM runs")).scalar_one() == 1
        audited = conn.execute(text("SELECT COUNT(*) FROM audit")).scalar_one()
        assert audited == 1
    with pytest.raises(Exception, match="append-only"), engine.begin() as conn:
        conn.execute(text("DELETE FROM audit"))
    engine.dispose()
    assert migrate(db_url) == head_revision()
    with repo.transaction() as s:
        stop = bench_stops.get(s, "sim-1")
    assert stop is not None and (stop.number, stop.served, stop.pending) == (0, 0, False)
    assert repo.get_run(run_id).state == RunState.QUEUED
    assert repo.get_run(run_id).progress_thermal is None
    with pytest.raises(Exception, match="append-only"), repo.transaction() as s:
        s.execute(text("DELETE FROM audit"))
