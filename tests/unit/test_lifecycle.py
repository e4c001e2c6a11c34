"""The run lifecycle's pure parts: the precedence of requests and what a transition writes."""

from __future__ import annotations

from dataclasses import replace
from datetime import UTC, datetime

import pytest

from service.runs.actions import ACTIONS, PRECEDENCE, TARGET, replaces
from service.runs.states import ALLOWED, TERMINAL, InvalidTransition, RunState
from service.runs.transitions import changes
from service.store.rows import RunRow

T0 = datetime(2026, 12, 15, 9, 0, tzinfo=UTC)
NOW = datetime(2026, 12, 15, 10, 0, tzinfo=UTC)


def run_in(state: RunState, **kw: object) -> RunRow:
    base = RunRow(
        id=1,
        bench_id="sim-1",
        sequence_id=None,
        sequence_name="map",
        state=state,
        requested_action=None,
        requested_by=None,
        request_reason=None,
        created_by="alice",
        created_at=T0,
        queued_at=T0,
        started_at=None,
        ended_at=None,
        updated_at=T0,
        reason="old reason",
        points_done=0,
        points_total=4,
        bench_time_s=0.0,
        current_label=None,
        eta_bench_s=None,
    )
    return replace(base, **kw)  # type: ignore[arg-type]


def test_abort_beats_stop_beats_pause() -> None:
    assert [a for a, _ in sorted(PRECEDENCE.items(), key=lambda kv: kv[1])] == [
        "pause",
        "stop",
        "abort",
    ]
    for new in ACTIONS:
        assert replaces(new, None)
        assert replaces(new, new)
    assert replaces("abort", "stop") and replaces("stop", "pause")
    assert not replaces("pause", "stop") and not replaces("stop", "abort")
    assert TARGET == {
        "pause": RunState.PAUSED,
        "stop": RunState.COMPLETED,
        "abort": RunState.ABORTED,
    }


@pytest.mark.parametrize("current", list(RunState))
@pytest.mark.parametrize("target", list(RunState))
def test_changes_follow_the_table(current: RunState, target: RunState) -> None:
    run = run_in(current)
    if target in ALLOWED[current]:
        assert changes(run, target, now=NOW)["state"] == target.value
    else:
        with pytest.raises(InvalidTransition):
            changes(run, target, now=NOW)


def test_a_claimed_run_starts_once_and_forgets_requests() -> None:
    fresh = changes(run_in(RunState.QUEUED, requested_action="pause"), RunState.RUNNING, now=NOW)
    assert fresh["started_at"] == NOW and fresh["requested_action"] is None
    resumed = changes(run_in(RunState.QUEUED, started_at=T0), RunState.RUNNING, now=NOW)
    assert "started_at" not in resumed  # a resumed run keeps its first start


def test_back_in_the_queue_clears_the_end_the_reason_and_the_request() -> None:
    v = changes(
        run_in(RunState.INTERRUPTED, ended_at=T0, requested_action="abort", request_reason="x"),
        RunState.QUEUED,
        now=NOW,
    )
    assert v["queued_at"] == NOW and v["ended_at"] is None and v["reason"] is None
    assert v["requested_action"] is None and v["request_reason"] is None


@pytest.mark.parametrize("target", sorted(TERMINAL))
def test_an_ending_sets_the_end_time_and_clears_the_request(target: RunState) -> None:
    v = changes(run_in(RunState.RUNNING, requested_action="stop"), target, now=NOW, reason="why")
    assert v["ended_at"] == NOW and v["requested_action"] is None and v["reason"] == "why"


def test_a_pause_keeps_its_request_until_resume_clears_it() -> None:
    v = changes(run_in(RunState.RUNNING, requested_action="pause"), RunState.PAUSED, now=NOW)
    assert "requested_action" not in v and "reason" not in v  # the reason is kept as it is
