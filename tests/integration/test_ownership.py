"""Bench ownership on the real databases: one owner per bench, a refused process that touches
nothing, an owner that stops when its lease connection is cut, a newcomer that waits for it,
a real network outage between a worker and PostgreSQL, durable SQLite commits."""

from __future__ import annotations

import io
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import text

from sequences import compile_sequence, parse_sequence, plan_to_json
from service.bench.simulated import SimulatedBench
from service.composition import BenchSlot
from service.ownership import (
    _PG_CLASS,
    LEASE_CHECK_DEADLINE_S,
    LeaseHeld,
    LeaseLost,
    PgLease,
    open_lease,
    probe_free,
)
from service.runs import operations as ops
from service.runs.orphans import OrphanWatch
from service.runs.states import RunState
from service.settings import Settings
from service.store import DatabaseUnavailable, Repository, connect
from service.store import leases as lease_rows
from service.store.db import check_durable_location
from service.store.testing import fresh_database
from service.worker import Worker
from service.worker.process import EXIT_LEASE, run_worker
from tests.netcut import NetCut, wait_for
from tests.store_helpers import queued_run

BACKENDS = [
    pytest.param("sqlite", id="sqlite"),
    pytest.param("postgresql", id="postgresql", marks=pytest.mark.postgres),
]

MAP: dict[str, Any] = {
    "name": "owned-map",
    "version": 1,
    "steps": [
        {"type": "set_decoupling", "mode": "p12"},
        {"type": "efficiency_map", "speeds_rpm": [500, 800, 1100], "torques_nm": [10, 20]},
    ],
}


@pytest.fixture(params=BACKENDS)
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    with fresh_database(request.param, tmp_path) as url:
        yield url


@pytest.fixture
def in_process_worker() -> Iterator[None]:
    """``run_worker`` is a process's main: it sets this thread's scheduling (SCHED_FIFO for a
    CAN bench) and the SIGTERM/SIGINT handlers. Called in the test process, both are put back
    afterwards, so no later test runs at real-time priority or with a worker's handlers."""
    import os
    import signal

    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        os.sched_setscheduler(0, policy, param)
        for sig, handler in handlers.items():
            signal.signal(sig, handler)


def _slot(
    bench_id: str = "sim-1", *, pace: float | None = None, opened: list[str] | None = None
) -> BenchSlot:
    def open_bench() -> SimulatedBench:
        if opened is not None:
            opened.append(bench_id)
        return SimulatedBench(bench_id, seed=0, pace=pace)

    with SimulatedBench(bench_id) as probe:
        return BenchSlot(bench_id, "sim", open_bench, probe.ratings, probe.snapshot())


def _queue_map(repo: Repository, bench_id: str = "sim-1") -> int:
    plan = compile_sequence(parse_sequence(MAP), SimulatedBench(bench_id).ratings)
    return queued_run(repo, bench_id, document=MAP, plan=plan_to_json(plan), points_total=6)


@pytest.mark.usefixtures("in_process_worker")
def test_a_second_owner_is_refused_before_it_opens_the_bench(db_url: str, tmp_path: Path) -> None:
    """Two workers for one bench (two `drivebench serve` on one database): the second exits
    naming the holder, having opened no bench (so sent no frame) and changed no run."""
    engine, sessions = connect(db_url)
    repo = Repository(sessions)
    try:
        repo.upsert_bench("sim-1", "sim", _slot().snapshot)
        first = open_lease(repo, db_url, "sim-1", engine=engine, takeover_s=0.5)
        first.acquire()
        run_id = _queue_map(repo)
        ops.claim_next(repo, "sim-1")  # the first owner executes it
        opened: list[str] = []
        err = io.StringIO()
        settings = Settings(database_url=db_url, data_dir=tmp_path)
        code = run_worker(settings, slot=_slot(opened=opened), out=io.StringIO(), err=err)
        assert code == EXIT_LEASE
        message = err.getvalue()
        assert "'sim-1' is owned by" in message and f"pid {first.pid}" in message
        assert opened == []  # never opened: no frame, no command
        assert repo.get_run(run_id).state == RunState.RUNNING  # not marked interrupted
        with repo.reading() as s:
            row = lease_rows.get(s, "sim-1")
        assert row is not None and row.token == first.token  # the holder's row untouched
        first.release()  # a clean release: the next owner takes it at once
        second = open_lease(repo, db_url, "sim-1", engine=engine, takeover_s=0.5)
        second.acquire()
        third = open_lease(repo, db_url, "sim-1", engine=engine, takeover_s=0.5)
        with pytest.raises(LeaseHeld, match=f"pid {second.pid}"):
            third.acquire()
        second.release()
    finally:
        engine.dispose()


@pytest.mark.usefixtures("in_process_worker")
def test_a_refused_can_worker_sends_not_one_frame(db_url: str, tmp_path: Path) -> None:
    """The shipped CAN profile on a bus a listener watches (python-can's virtual interface):
    a worker refused its lease sends 0 frames; the same bench, opened, sends its frames at once
    (so the listener would have seen them)."""
    import can

    from service.composition import build_benches

    channel = f"refused-{tmp_path.name}"
    settings = Settings(
        database_url=db_url,
        data_dir=tmp_path,
        benches=["drivebench-default"],
        can_interface="virtual",
        can_channel=channel,
    )
    (slot,) = build_benches(settings)
    engine, sessions = connect(db_url)
    repo = Repository(sessions)
    listener = can.Bus(interface="virtual", channel=channel)
    try:
        repo.upsert_bench(slot.id, "can", slot.snapshot)
        first = open_lease(repo, db_url, slot.id, engine=engine, takeover_s=0.5)
        first.acquire()
        err = io.StringIO()
        assert run_worker(settings, slot.id, out=io.StringIO(), err=err) == EXIT_LEASE
        assert f"pid {first.pid}" in err.getvalue()
        assert listener.recv(timeout=0.5) is None  # refused: not one frame
        bench = slot.open()  # the owner's bench: its first frames (the safe ones) at once
        try:
            assert listener.recv(timeout=2.0) is not None
        finally:
            bench.close()
        first.release()
    finally:
        listener.shutdown()
        engine.dispose()


@pytest.mark.postgres
def test_an_owner_cut_off_from_postgresql_stops_its_run_at_once(tmp_path: Path) -> None:
    """The server ends the lease's connection (pg_terminate_backend): the lock is gone, so the
    owner must stop commanding: its run stops within a heartbeat and a safe stop and ends
    interrupted (resumable), before a newcomer could take over."""
    with fresh_database("postgresql", tmp_path) as url:
        engine, sessions = connect(url)
        repo = Repository(sessions)
        try:
            repo.upsert_bench("sim-1", "sim", _slot().snapshot)
            lease = PgLease(repo, "sim-1", engine, takeover_s=3.0)
            lease.acquire()
            worker = Worker(_slot(pace=4.0), repo, lease=lease, poll_s=0.05, heartbeat_s=0.2)
            run_id = _queue_map(repo)
            worker.start()
            assert wait_for(lambda: len(repo.committed_point_indices(run_id)) >= 1, 30.0)
            with engine.connect() as conn:
                pid = conn.execute(
                    text(
                        "SELECT pid FROM pg_locks WHERE locktype = 'advisory' AND granted "
                        "AND classid = :c AND objid = :o"
                    ),
                    {"c": _PG_CLASS, "o": lease._key[1]},
                ).scalar_one()
                t_cut = time.monotonic()
                conn.execute(text("SELECT pg_terminate_backend(:p)"), {"p": pid})
                conn.commit()
            assert wait_for(lambda: repo.get_run(run_id).state != RunState.RUNNING, 10.0)
            stopped_s = time.monotonic() - t_cut
            run = repo.get_run(run_id)
            assert run.state == RunState.INTERRUPTED and "lease lost" in (run.reason or "")
            assert stopped_s < 3.0  # before the takeover wait a newcomer would honour
            points_at_stop = len(repo.committed_point_indices(run_id))
            assert points_at_stop < 6
            worker.stop()
            lease.release()
        finally:
            engine.dispose()


@pytest.mark.postgres
def test_the_reconciler_leaves_a_cut_off_owner_that_is_still_stopping_alone(
    tmp_path: Path,
) -> None:
    """Before: the API's reconciler marked the run interrupted 0.11 s after its owner's lease
    connection was cut, while the owner was still bringing the bench to rest, with the false
    reason that the worker was gone (benchmarks/reliability.py, case 5). Now the owner beats
    `stopping` while it stops, the reconciler waits for a heartbeat that stands still, and the
    run carries the owner's own reason. The reconciler looks every 50 ms and waits 0.3 s of
    silence; the safe stop from 2000 rpm, at real time, lasts about 1 s."""
    with fresh_database("postgresql", tmp_path) as url:
        engine, sessions = connect(url)
        repo = Repository(sessions)
        try:
            repo.upsert_bench("sim-1", "sim", _slot().snapshot)
            lease = PgLease(repo, "sim-1", engine, takeover_s=3.0)
            lease.acquire()
            worker = Worker(_slot(pace=1.0), repo, lease=lease, poll_s=0.05, heartbeat_s=0.1)
            fast = {
                "name": "fast",
                "version": 1,
                "steps": [
                    {"type": "set_point", "speed_rpm": 2000, "speed_ramp_rpm_per_s": 4000},
                    {"type": "hold", "duration_s": 60},
                ],
            }
            plan = compile_sequence(parse_sequence(fast), SimulatedBench("sim-1").ratings)
            run_id = queued_run(repo, "sim-1", document=fast, plan=plan_to_json(plan))
            worker.start()
            assert wait_for(
                lambda: (worker.live().last_sample or {}).get("speed_rpm", 0.0) > 1900, 20.0
            )
            watch = OrphanWatch(repo, quiet_s=0.3)
            states: list[str] = []
            with engine.connect() as conn:
                conn.execute(
                    text(
                        "SELECT pg_terminate_backend(pid) FROM pg_locks WHERE "
                        "locktype = 'advisory' AND granted AND classid = :c AND objid = :o"
                    ),
                    {"c": _PG_CLASS, "o": lease._key[1]},
                )
                conn.commit()
                deadline = time.monotonic() + 10.0
                while repo.get_run(run_id).state == RunState.RUNNING:
                    assert time.monotonic() < deadline
                    watch.look(lambda b: probe_free(url, b, conn))
                    with repo.reading() as s:
                        row = lease_rows.get(s, "sim-1")
                    assert row is not None
                    states.append(row.state)
                    time.sleep(0.05)
            run = repo.get_run(run_id)
            assert run.state == RunState.INTERRUPTED, run.reason
            assert "lease lost" in (run.reason or ""), run.reason
            assert "stopping" in states  # the owner said so while it stopped the bench
            worker.stop()
            lease.release()
        finally:
            engine.dispose()


def test_the_reconciler_takes_the_runs_of_an_owner_whose_heartbeat_stands_still(
    db_url: str,
) -> None:
    """An owner that died: its lease is free and its heartbeat does not move. Its run is left
    alone for quiet_s of the reconciler's own clock (no clock of another host compared), then
    interrupted with a reason that says what was seen; one whose lease is held, never."""
    engine, sessions = connect(db_url)
    repo = Repository(sessions)
    try:
        repo.upsert_bench("sim-1", "sim", {})
        repo.upsert_bench("sim-2", "sim", {})
        with repo.transaction() as s:
            lease_rows.take(s, "sim-1", "dead-owner", "bench-host", 4242)
            lease_rows.take(s, "sim-2", "live-owner", "bench-host", 4243)
        dead = queued_run(repo, "sim-1")
        live = queued_run(repo, "sim-2")
        assert ops.claim_next(repo, "sim-1") is not None
        assert ops.claim_next(repo, "sim-2") is not None
        now = [100.0]
        watch = OrphanWatch(repo, quiet_s=2.0, clock=lambda: now[0])

        def is_free(bench_id: str) -> bool:
            return bench_id == "sim-1"

        assert watch.look(is_free) == []  # first seen free: not yet
        now[0] += 1.9
        assert watch.look(is_free) == []
        now[0] += 0.2
        (changed,) = watch.look(is_free)
        assert changed.id == dead and changed.state == RunState.INTERRUPTED
        assert "heartbeat has not moved for 2.1 s" in (changed.reason or "")
        now[0] += 60.0
        assert watch.look(is_free) == []
        assert repo.get_run(live).state == RunState.RUNNING
    finally:
        engine.dispose()


def test_the_reconciler_waits_while_a_free_lease_still_beats(db_url: str) -> None:
    engine, sessions = connect(db_url)
    repo = Repository(sessions)
    try:
        repo.upsert_bench("sim-1", "sim", {})
        with repo.transaction() as s:
            lease_rows.take(s, "sim-1", "stopping-owner", "bench-host", 4242)
        run_id = queued_run(repo, "sim-1")
        assert ops.claim_next(repo, "sim-1") is not None
        now = [0.0]
        watch = OrphanWatch(repo, quiet_s=2.0, clock=lambda: now[0])
        for _ in range(10):  # 15 s of a lost lease whose owner beats while it stops
            assert watch.look(lambda _b: True) == []
            time.sleep(0.002)  # the heartbeat's time stamp must change
            with repo.transaction() as s:
                assert lease_rows.beat(
                    s,
                    "sim-1",
                    "stopping-owner",
                    state="stopping",
                    run_id=run_id,
                    last_sample=None,
                    last_sample_t_s=None,
                )
            now[0] += 1.5
        assert watch.look(lambda _b: True) == []  # then it stops beating
        assert repo.get_run(run_id).state == RunState.RUNNING
        now[0] += 2.1
        assert len(watch.look(lambda _b: True)) == 1
        assert repo.get_run(run_id).state == RunState.INTERRUPTED
    finally:
        engine.dispose()


@pytest.mark.postgres
def test_a_newcomer_waits_until_a_cut_off_owner_must_have_stopped(tmp_path: Path) -> None:
    with fresh_database("postgresql", tmp_path) as url:
        engine, sessions = connect(url)
        repo = Repository(sessions)
        try:
            repo.upsert_bench("sim-1", "sim", {})
            old = PgLease(repo, "sim-1", engine, takeover_s=2.0)
            old.acquire()
            with engine.connect() as conn:  # the old owner's connection is cut off
                conn.execute(
                    text(
                        "SELECT pg_terminate_backend(pid) FROM pg_locks WHERE "
                        "locktype = 'advisory' AND granted AND classid = :c AND objid = :o"
                    ),
                    {"c": _PG_CLASS, "o": old._key[1]},
                )
                conn.commit()
            waited: list[float] = []
            new = PgLease(repo, "sim-1", engine, takeover_s=2.0, sleep=waited.append)
            new.acquire()  # the lock is free at once; the newcomer must not command yet
            assert len(waited) == 1 and 1.5 < waited[0] <= 2.0
            clean = PgLease(repo, "sim-1", engine, takeover_s=2.0, sleep=waited.append)
            new.release()  # a clean release: the next one need not wait
            clean.acquire()
            assert len(waited) == 1
            clean.release()
        finally:
            engine.dispose()


@pytest.mark.postgres
def test_an_owner_takes_its_own_lost_lease_back_without_the_takeover_wait(tmp_path: Path) -> None:
    """The takeover wait is for a newcomer, who cannot know whether the last holder stopped.
    An owner that lost its lease knows: it ended its run (safe stop) before taking it back.
    Before: it waited its own heartbeat out, 10.6 s after an outage (benchmarks/reliability.py
    case 6)."""
    with fresh_database("postgresql", tmp_path) as url:
        engine, sessions = connect(url)
        repo = Repository(sessions)
        try:
            repo.upsert_bench("sim-1", "sim", {})
            waited: list[float] = []
            lease = PgLease(repo, "sim-1", engine, takeover_s=5.0, sleep=waited.append)
            lease.acquire()
            with engine.connect() as conn:
                conn.execute(
                    text(
                        "SELECT pg_terminate_backend(pid) FROM pg_locks WHERE locktype = "
                        "'advisory' AND granted AND classid = :c AND objid = :o"
                    ),
                    {"c": _PG_CLASS, "o": lease._key[1]},
                )
                conn.commit()
            with pytest.raises(LeaseLost):
                lease.check()
            lease.drop()
            lease.acquire()
            assert waited == []
            lease.check()
            lease.release()
        finally:
            engine.dispose()


@pytest.mark.postgres
def test_an_owner_whose_network_falls_silent_stops_within_the_check_deadline(
    tmp_path: Path,
) -> None:
    """A network that says nothing (no reset: a cable, a switch): the lease check's query would
    wait for TCP to give up, minutes, while the bench went on. Now the check gives up after
    LEASE_CHECK_DEADLINE_S and the owner stops its run; the server's side of the lease
    connection probes its client (keepalives), so a vanished host's lock is freed in seconds,
    not PostgreSQL's default 2 hours."""
    net = NetCut()
    try:
        with fresh_database("postgresql", tmp_path, postgres_url=net.url()) as url:
            engine, sessions = connect(url)
            repo = Repository(sessions)
            try:
                repo.upsert_bench("sim-1", "sim", _slot().snapshot)
                lease = PgLease(repo, "sim-1", engine, takeover_s=1.0)
                lease.acquire()
                assert lease._conn is not None
                shown = lease._conn.execute(text("SHOW tcp_keepalives_idle")).scalar()
                assert shown in ("5", "5s")
                lost: list[float] = []
                worker = Worker(
                    _slot(pace=4.0),
                    repo,
                    lease=lease,
                    poll_s=0.05,
                    heartbeat_s=0.2,
                    on_interrupt=lambda _why: lost.append(time.monotonic()),
                )
                run_id = _queue_map(repo)
                worker.start()
                assert wait_for(lambda: len(repo.committed_point_indices(run_id)) >= 1, 30.0)
                t_freeze = time.monotonic()
                net.freeze()
                assert wait_for(lambda: bool(lost), 10.0)
                assert lost[0] - t_freeze < LEASE_CHECK_DEADLINE_S + 1.0
                net.thaw()
                assert wait_for(lambda: repo.get_run(run_id).state != RunState.RUNNING, 20.0)
                run = repo.get_run(run_id)
                assert run.state == RunState.INTERRUPTED, run.reason
                assert "did not answer the lease check" in (run.reason or ""), run.reason
                worker.stop()
                lease.release()
            finally:
                engine.dispose()
    finally:
        net.close()


@pytest.mark.postgres
def test_a_network_outage_stops_the_bench_and_the_run_resumes_after_it(tmp_path: Path) -> None:
    """6 s without the database in the middle of a map (a real outage: the connections are
    reset and new ones refused). Before: the run failed, or stayed `running` forever with no
    worker and another run executing. Now: the owner stops the bench at once (its lease went
    with the connection), the run ends interrupted when the database is back, no point is lost
    or stored twice, and a resume completes the map."""
    net = NetCut()
    try:
        with fresh_database("postgresql", tmp_path, postgres_url=net.url()) as url:
            engine, sessions = connect(url)
            repo = Repository(sessions)
            try:
                repo.upsert_bench("sim-1", "sim", _slot().snapshot)
                lease = open_lease(repo, url, "sim-1", engine=engine, takeover_s=1.0)
                lease.acquire()
                worker = Worker(_slot(pace=4.0), repo, lease=lease, poll_s=0.05, heartbeat_s=0.2)
                run_id = _queue_map(repo)
                worker.start()
                assert wait_for(lambda: len(repo.committed_point_indices(run_id)) >= 1, 30.0)
                net.cut()
                time.sleep(6.0)  # the outage itself: wall-clock time is what it is
                net.heal()
                assert wait_for(lambda: repo.get_run(run_id).state != RunState.RUNNING, 20.0)
                run = repo.get_run(run_id)
                assert run.state == RunState.INTERRUPTED, run.reason
                assert wait_for(lambda: lease.held, 10.0)  # the owner took its lease back
                done = repo.committed_point_indices(run_id)
                assert 1 <= len(done) < 6
                ops.resume(repo, ops.Actor("alice", "operator"), run_id)
                worker.wake()
                assert wait_for(lambda: repo.get_run(run_id).state == RunState.COMPLETED, 60.0)
                with engine.connect() as conn:
                    counts = conn.execute(
                        text("SELECT point_index, COUNT(*) FROM points GROUP BY point_index")
                    ).all()
                assert sorted(tuple(c) for c in counts) == [(i, 1) for i in range(6)]
                worker.stop()
                lease.release()
            finally:
                engine.dispose()
    finally:
        net.close()


def test_sqlite_commits_are_on_disk_when_reported(tmp_path: Path) -> None:
    with fresh_database("sqlite", tmp_path) as url:
        engine, _ = connect(url)
        try:
            with engine.connect() as conn:
                assert conn.execute(text("PRAGMA synchronous")).scalar() == 2  # FULL
                assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        finally:
            engine.dispose()


def test_a_sqlite_file_on_a_network_file_system_is_refused(tmp_path: Path) -> None:
    mountinfo = (
        "22 1 8:1 / / rw,relatime shared:1 - ext4 /dev/sda1 rw\n"
        f"40 22 0:50 / {tmp_path} rw,relatime shared:20 - nfs4 nas:/lab rw,vers=4.2\n"
    )
    url = f"sqlite:///{tmp_path / 'db.sqlite3'}"
    with pytest.raises(DatabaseUnavailable, match=r"network file system \(nfs4"):
        check_durable_location(url, mountinfo)
    local = "22 1 8:1 / / rw,relatime shared:1 - ext4 /dev/sda1 rw\n"
    check_durable_location(url, local)  # a local disk is fine
    check_durable_location("postgresql+psycopg://x@h/db", mountinfo)  # not a file


def test_a_late_end_from_a_cut_off_owner_leaves_a_later_execution_alone(db_url: str) -> None:
    """An owner cut off from the database records its run's end once it is back; meanwhile the
    reconciler interrupted the run, an operator resumed it and a new owner executes it. The late
    end (seen during an outage, benchmarks/reliability.py case 6) must not end that execution."""
    engine, sessions = connect(db_url)
    repo = Repository(sessions)
    try:
        repo.upsert_bench("sim-1", "sim", {})
        run_id = queued_run(repo, "sim-1")
        first = ops.claim_next(repo, "sim-1")
        assert first is not None
        ops.mark_interrupted(repo, "the owner is gone", bench_id="sim-1")
        time.sleep(0.002)  # queued_at must differ from the first queueing
        ops.resume(repo, ops.Actor("alice", "operator"), run_id)
        second = ops.claim_next(repo, "sim-1")
        assert second is not None and second.queued_at != first.queued_at
        late = ops.finish(
            repo, run_id, RunState.INTERRUPTED, "bench lease lost", attempt=first.queued_at
        )
        assert late.state == RunState.RUNNING
        assert repo.get_run(run_id).state == RunState.RUNNING
        ended = ops.finish(repo, run_id, "completed", "all 4 points done", attempt=second.queued_at)
        assert ended.state == RunState.COMPLETED
    finally:
        engine.dispose()
