"""One table of run-state transitions, enforced in one place."""

from __future__ import annotations

import pytest

from service.runs.states import ALLOWED, TERMINAL, InvalidTransition, RunState, check_transition


def test_every_state_has_a_row() -> None:
    assert set(ALLOWED) == set(RunState)


def test_terminal_states() -> None:
    assert TERMINAL == {RunState.COMPLETED, RunState.FAILED, RunState.ABORTED}


@pytest.mark.parametrize("current", list(RunState))
@pytest.mark.parametrize("wanted", list(RunState))
def test_check_transition_follows_the_table(current: RunState, wanted: RunState) -> None:
    if wanted in ALLOWED[current]:
        assert check_transition(current.value, wanted.value) is wanted
    else:
        with pytest.raises(InvalidTransition) as exc:
            check_transition(current, wanted)
        assert current.value in str(exc.value) and wanted.value in str(exc.value)


def test_interrupted_run_is_resumed_by_requeueing() -> None:
    assert check_transition("interrupted", "queued") is RunState.QUEUED
    with pytest.raises(InvalidTransition):
        check_transition("interrupted", "running")  # never restarts by itself
