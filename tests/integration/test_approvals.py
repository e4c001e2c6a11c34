"""The approval gate and released reports in the store, on a real SQLite file and PostgreSQL.

A bench's policy, a sequence version's review (submitted, approved: frozen with its hash), the
gate at start (``operations.start``), and a released run: its record's SHA-256 recomputed from the
rows by hand (an independent path: ``hashlib`` over ``json.dumps``), every later change to its
results or row refused, by the store with the release named and by the database's triggers for a
write that goes around the store.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import Engine, text
from sqlalchemy.exc import DBAPIError

from service.engine.records import EventRecord, Progress, TraceRecord
from service.runs import operations as ops
from service.runs.states import RunState
from service.store import Repository, approvals, connect, releases, run_store
from service.store.approvals import Who
from service.store.errors import ApprovalRequired, ReviewRefused, RunReleased
from service.store.testing import fresh_database
from tests.integration.test_store import point
from tests.store_helpers import queued_run

BACKENDS = [
    pytest.param("sqlite", id="sqlite"),
    pytest.param("postgresql", id="postgresql", marks=pytest.mark.postgres),
]
OLGA = Who("olga", "operator")
ERIK = Who("erik", "engineer")
ADMIN = Who("ada", "admin")
DOC = {"name": "map", "version": 1, "points": 4}


@pytest.fixture(params=BACKENDS)
def store(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[tuple[Repository, Engine]]:
    with fresh_database(request.param, tmp_path) as url:
        engine, sessions = connect(url)
        repo = Repository(sessions)
        repo.upsert_bench("sim-1", "sim", {"ratings": {"max_torque_nm": 52.0}})
        repo.upsert_bench("sim-2", "sim", {"ratings": {"max_torque_nm": 52.0}})
        yield repo, engine
        engine.dispose()


def require_approval(repo: Repository, bench_id: str = "sim-1") -> None:
    with repo.transaction() as s:
        approvals.set_policy(s, bench_id, True, ADMIN)


def approved(repo: Repository, body: dict[str, object]) -> int:
    seq = repo.put_sequence(str(body["name"]), body)
    with repo.transaction() as s:
        approvals.submit(s, seq.id, OLGA)
    with repo.transaction() as s:
        approvals.approve(s, seq.id, ERIK, "limits checked")
    return seq.id


def test_the_policy_is_off_by_default_and_gates_only_its_bench(
    store: tuple[Repository, Engine],
) -> None:
    repo, _ = store
    queued_run(repo, document=DOC)  # no policy: as before
    require_approval(repo, "sim-1")
    with repo.reading() as s:
        assert approvals.approval_required(s, "sim-1") is True
        assert approvals.approval_required(s, "sim-2") is False
    queued_run(repo, "sim-2", document=DOC)  # the other bench is not gated
    with pytest.raises(ApprovalRequired) as refused:
        queued_run(repo, "sim-1", document={**DOC, "name": "other"})
    text_ = str(refused.value)
    assert "bench 'sim-1' requires approved sequences" in text_
    assert "'other'" in text_ and "is not stored" in text_ and "POST /sequences" in text_
    audit = repo.list_audit().items
    assert [(a.action, a.outcome) for a in audit if a.action == "set_policy"] == [
        ("set_policy", "allowed")
    ]
    assert audit[-1].action == "start" and audit[-1].outcome == "refused"
    assert "requires approved sequences" in (audit[-1].detail or "")


def test_an_approved_version_starts_and_a_changed_one_is_refused(
    store: tuple[Repository, Engine],
) -> None:
    repo, _ = store
    require_approval(repo)
    seq_id = repo.put_sequence("map", DOC).id
    with pytest.raises(ApprovalRequired, match="never submitted"):
        queued_run(repo, document=DOC, sequence_id=seq_id)
    with repo.transaction() as s:
        approvals.submit(s, seq_id, OLGA, "new map")
    with pytest.raises(ApprovalRequired, match="awaiting review"):
        queued_run(repo, document=DOC, sequence_id=seq_id)
    with repo.transaction() as s:
        approval = approvals.approve(s, seq_id, ERIK)
    assert approval.state == "approved" and approval.reviewed_role == "engineer"
    assert approval.content_hash == hashlib.sha256(_canonical(DOC)).hexdigest()
    queued_run(repo, document=DOC, sequence_id=seq_id)  # by id
    queued_run(repo, document=DOC)  # inline: the same body is the same, approved, version

    changed = {**DOC, "points": 5}
    with pytest.raises(ApprovalRequired) as refused:
        queued_run(repo, document=changed)
    message = str(refused.value)
    assert "changed after approval (hash differs)" in message
    assert approval.content_hash[:12] in message
    assert hashlib.sha256(_canonical(changed)).hexdigest()[:12] in message
    # stored as version 2: still refused until it is approved in its turn
    v2 = repo.put_sequence("map", changed)
    assert v2.version == 2
    with pytest.raises(ApprovalRequired, match=r"version 1 .* was approved by erik"):
        queued_run(repo, document=changed, sequence_id=v2.id)
    approved(repo, changed)
    queued_run(repo, document=changed, sequence_id=v2.id)


def test_a_body_changed_behind_the_store_is_refused_at_start(
    store: tuple[Repository, Engine],
) -> None:
    repo, engine = store
    require_approval(repo)
    seq_id = approved(repo, DOC)
    with engine.begin() as conn:  # what no API can do: the stored body edited in place
        conn.execute(
            text("UPDATE sequences SET body = :b WHERE id = :i"),
            {"b": json.dumps({**DOC, "points": 99}), "i": seq_id},
        )
    with pytest.raises(ApprovalRequired, match="changed after approval"):
        queued_run(repo, document=DOC, sequence_id=seq_id)


def test_review_steps_follow_the_state(store: tuple[Repository, Engine]) -> None:
    repo, engine = store
    seq_id = repo.put_sequence("map", DOC).id
    with pytest.raises(ReviewRefused, match="never submitted"), repo.transaction() as s:
        approvals.approve(s, seq_id, ERIK)
    with repo.transaction() as s:
        approvals.submit(s, seq_id, OLGA)
    with pytest.raises(ReviewRefused, match="awaits an engineer's review"), repo.transaction() as s:
        approvals.submit(s, seq_id, OLGA)
    with repo.transaction() as s:
        assert approvals.reject(s, seq_id, ERIK, "no reference point").state == "rejected"
    with repo.transaction() as s:
        assert approvals.submit(s, seq_id, OLGA).reviewed_by is None  # submitted again
    with repo.transaction() as s:
        approvals.approve(s, seq_id, ERIK)
    with pytest.raises(ReviewRefused, match="frozen"), repo.transaction() as s:
        approvals.submit(s, seq_id, OLGA)
    # the approved row is frozen in the database too
    with (
        pytest.raises(DBAPIError, match="approved sequence version is frozen"),
        engine.begin() as conn,
    ):
        conn.execute(text("UPDATE sequence_approvals SET content_hash = 'x'"))
    actions = [(a.action, a.actor_name) for a in repo.list_audit().items]
    assert actions == [
        ("submit_sequence", "olga"),
        ("reject_sequence", "erik"),
        ("submit_sequence", "olga"),
        ("approve_sequence", "erik"),
    ]


def _canonical(value: object) -> bytes:
    return json.dumps(value, sort_keys=True, separators=(",", ":")).encode()


def finished_run(repo: Repository) -> int:
    run_id = queued_run(repo, document=DOC)
    ops.claim_next(repo, "sim-1")
    for i in range(2):
        repo.add_point(run_id, point(i))
    repo.add_trace(run_id, TraceRecord("curve", None, {"t_s": [0.0, 1.0], "speed_rpm": [0, 9]}))
    ops.finish(repo, run_id, "completed", None)
    return run_id


def test_a_release_records_the_hash_of_the_runs_record(store: tuple[Repository, Engine]) -> None:
    repo, engine = store
    run_id = finished_run(repo)
    with repo.transaction() as s:
        found = releases.release(s, run_id, ERIK, "reviewed")
    # the hash by hand, from the rows: run fields, points by index, traces, events
    with engine.connect() as conn:
        run = conn.execute(text("SELECT * FROM runs WHERE id = :r"), {"r": run_id}).mappings()
        run_json = {k: _jsonable(v) for k, v in next(iter(run)).items()}
        pts = conn.execute(
            text("SELECT record FROM points WHERE run_id = :r ORDER BY point_index"), {"r": run_id}
        ).scalars()
        points = [p if isinstance(p, dict) else json.loads(p) for p in pts]
        n_events = conn.execute(
            text("SELECT COUNT(*) FROM events WHERE run_id = :r"), {"r": run_id}
        ).scalar()
    with repo.reading() as s:
        record = releases.run_record(s, run_id)
    assert record["points"] == points and len(record["events"]) == n_events == 3
    assert record["traces"][0]["columns"]["speed_rpm"] == [0, 9]
    for name in ("id", "state", "bench_id", "points_done", "reason"):
        assert record["run"][name] == run_json[name]
    assert found["record_sha256"] == hashlib.sha256(_canonical(record)).hexdigest()
    with repo.reading() as s:
        assert releases.release_of(s, run_id) == found
        assert releases.verify_release(s, run_id) == (found["record_sha256"],) * 2
        assert releases.release_of(s, run_id + 1) is None
    assert found["approver"] == "erik" and found["role"] == "engineer"
    assert [a.action for a in repo.list_audit(run_id=run_id).items][-1] == "release_report"


def _jsonable(value: object) -> object:
    return value if isinstance(value, int | float | str) or value is None else str(value)


def test_a_released_run_cannot_change(store: tuple[Repository, Engine]) -> None:
    repo, engine = store
    run_id = finished_run(repo)
    with repo.transaction() as s:
        releases.release(s, run_id, ERIK)
    with pytest.raises(ReviewRefused, match="released already, by erik"), repo.transaction() as s:
        releases.release(s, run_id, ERIK)
    changes = {
        "storing point 5": lambda: repo.add_point(run_id, point(5)),
        "storing trace 'late'": lambda: repo.add_trace(run_id, TraceRecord("late", None, {})),
        "adding a info event": lambda: repo.add_event(run_id, EventRecord(1.0, "info", "late")),
        "changing the run's progress": lambda: repo.update_progress(
            run_id, Progress(9, 9, 1.0, None)
        ),
    }
    for what, change in changes.items():
        with pytest.raises(RunReleased) as refused:
            change()
        message = str(refused.value)
        assert f"run {run_id} was released by erik" in message and what in message
        assert "cannot change" in message
    with pytest.raises(RunReleased, match=r"changing the run \(reason\)"), repo.transaction() as s:
        run_store.compare_and_set(s, run_id, RunState.COMPLETED, {"reason": "edited"})
    # around the store: the triggers refuse it
    raw = [
        "UPDATE points SET record = '{}' WHERE run_id = :r",
        "DELETE FROM points WHERE run_id = :r",
        "UPDATE traces SET name = 'x' WHERE run_id = :r",
        "DELETE FROM events WHERE run_id = :r",
        "UPDATE runs SET reason = 'edited' WHERE id = :r",
        "DELETE FROM runs WHERE id = :r",
        "UPDATE run_releases SET approver = 'mallory' WHERE run_id = :r",
        "DELETE FROM run_releases WHERE run_id = :r",
    ]
    for statement in raw:
        with pytest.raises(DBAPIError, match=r"released|append-only"), engine.begin() as conn:
            conn.execute(text(statement), {"r": run_id})
    with repo.reading() as s:
        assert releases.verify_release(s, run_id) is not None
        sha_then, sha_now = releases.verify_release(s, run_id) or ("", "")
    assert sha_then == sha_now
    # another run is not frozen
    other = queued_run(repo, document=DOC)
    repo.add_point(other, point(0))


def test_only_an_ended_run_is_released(store: tuple[Repository, Engine]) -> None:
    repo, _ = store
    run_id = queued_run(repo, document=DOC)
    with pytest.raises(ReviewRefused, match="it is queued"), repo.transaction() as s:
        releases.release(s, run_id, ERIK)


def test_the_report_shows_its_release_as_stored(store: tuple[Repository, Engine]) -> None:
    """The report reads the release from the store (no caller passes it): a draft before, the
    engineer, the record's hash and the note after; the report id does not move on release."""
    from service.store.report import collect_report, report_html

    repo, _engine = store
    run_id = finished_run(repo)
    draft = collect_report(repo, run_id)
    assert not draft.released and "not approved" in report_html(draft)
    with repo.transaction() as s:
        found = releases.release(s, run_id, ERIK, "limits and points checked")
    issued = collect_report(repo, run_id)
    assert issued.released and issued.report_id == draft.report_id
    page = report_html(issued)
    assert "erik" in page and found["record_sha256"] in page
    assert "limits and points checked" in page
