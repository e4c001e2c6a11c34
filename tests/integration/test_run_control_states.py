"""Run control as a state machine (hypothesis ``RuleBasedStateMachine``): operators start,
pause, resume, stop and abort runs at any moment, the worker executes them (pauses, requests
and faults land at chosen bench times, in the middle of a point), a worker dies mid-run and the
next owner takes over. Whatever the order, on a real database and the real simulator:

* at most one run per bench is executing (running or paused);
* every run that ended has a reason;
* the drive torque command is zero whenever the run is not running: at the end of every run
  (the bench at rest) and while it is paused (once the unload ramp is over).
"""

from __future__ import annotations

import contextlib
import math
import tempfile
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, rule
from sqlalchemy import bindparam, select

from sequences import compile_sequence, parse_sequence, plan_from_json, plan_to_json
from service.bench.port import AT_REST
from service.bench.simulated import SimulatedBench
from service.engine.execute import execute
from service.engine.runner import UNLOAD_RAMP_NM_PER_S
from service.runs import operations as ops
from service.runs.operations import Actor
from service.runs.states import EXECUTING, TERMINAL, InvalidTransition, RunState
from service.store import Repository, connect
from service.store.migrations import migrate
from service.store.tables import RunTable
from service.worker.control import DbRunControl
from service.worker.sink import RunSink

#: a RAM file system where there is one: synchronous=FULL makes every commit an fsync, which is
#: what a lab wants and what 1,000 examples do not need to measure
_TMPFS = "/dev/shm" if Path("/dev/shm").is_dir() else None
#: one database for all examples (each example has benches of its own): migrating per example
#: would be most of the cost
_DB = Path(tempfile.mkdtemp(prefix="drivebench-states-", dir=_TMPFS)) / "states.sqlite3"
_URL = f"sqlite:///{_DB}"
migrate(_URL)
_ENGINE, _SESSIONS = connect(_URL)
REPO = Repository(_SESSIONS)


def _point(speed_rpm: float, torque_nm: float) -> list[dict[str, Any]]:
    return [
        {
            "type": "set_point",
            "speed_rpm": speed_rpm,
            "torque_nm": torque_nm,
            "speed_ramp_rpm_per_s": 4000,
            "torque_ramp_nm_per_s": 400,
        },
        {"type": "measure", "window_s": 0.15},
    ]


#: four short points: about 1.4 s of bench time, a pause can land between any two of them
DOC: dict[str, Any] = {
    "name": "four-points",
    "version": 1,
    "steps": [*_point(600, 12), *_point(900, 20), *_point(700, 16), *_point(1000, 24)],
}
PLAN = plan_to_json(compile_sequence(parse_sequence(DOC), SimulatedBench("plan").ratings))
ALICE = Actor("alice", "operator")
_STATES = select(RunTable.id, RunTable.state, RunTable.reason).where(
    RunTable.bench_id == bindparam("bench_id")
)
UNLOAD_S = 24.0 / UNLOAD_RAMP_NM_PER_S  # the largest torque of DOC, ramped down

#: what an operator (or the plant) does during an execution, at a bench time
Action = tuple[float, str]


class Crash(BaseException):
    """The worker process dies: nothing catches it, the run is left executing."""


class ScriptedDbControl(DbRunControl):
    """The worker's control over the database, with a script of what happens at bench times
    (operator requests through the lifecycle, a fault, the worker's death), and a check of the
    torque command whenever the run is paused."""

    def __init__(
        self, machine: RunControlMachine, run_id: int, script: list[Action], finally_: str
    ) -> None:
        super().__init__(REPO, run_id, poll_interval_s=0.0)
        self.machine = machine
        self.run_id = run_id
        self.script = sorted(script)
        self.finally_ = finally_  # what the operator does at last to a run left paused
        self.paused_at: float | None = None

    def poll(self) -> None:
        bench = self.machine.bench
        while self.script and bench.time_s >= self.script[0][0]:
            _t, what = self.script.pop(0)
            if what == "crash":
                raise Crash
            if what == "fault":
                bench.inject_stale_data(bench.time_s)
            elif what == "resume":
                self.machine.attempt(ops.resume, ALICE, self.run_id)
            else:
                self.machine.attempt(ops.request, ALICE, self.run_id, what)
        if self.paused_at is not None and bench.time_s > self.paused_at + UNLOAD_S + 0.2:
            sample = bench.last_sample.get("drive_torque_cmd_nm", math.nan)
            if not abs(sample) < 1e-9:  # recorded: the runner would catch an AssertionError
                self.machine.violations.append(f"paused, yet the torque command is {sample}")
            if not self.script:  # the operator comes back: nobody waits for ever
                self.script.append((bench.time_s, self.finally_))
        super().poll()

    def paused(self, t_s: float) -> None:
        super().paused(t_s)
        self.paused_at = t_s

    def resumed(self, t_s: float) -> None:
        super().resumed(t_s)
        self.paused_at = None

    def wait_for_change(self, timeout_s: float) -> None:
        return  # the script is the operator: a paused run must not wait on the wall clock


class RunControlMachine(RuleBasedStateMachine):
    _benches = 0

    def __init__(self) -> None:
        super().__init__()
        RunControlMachine._benches += 1
        self.bench_id = f"b{RunControlMachine._benches}"
        REPO.upsert_bench(
            self.bench_id, "sim", {"ratings": SimulatedBench("r").ratings.model_dump()}
        )
        self.bench = SimulatedBench(self.bench_id, seed=0, noise=False)
        self.runs: list[int] = []
        self.violations: list[str] = []

    def attempt(self, op: Any, *args: Any) -> None:
        with contextlib.suppress(InvalidTransition):  # the table refused it: its job
            op(REPO, *args)

    @rule(now=st.booleans())
    def start(self, now: bool) -> None:
        try:
            row = ops.start(
                REPO,
                ALICE,
                bench_id=self.bench_id,
                document=DOC,
                sequence_name="four-points",
                plan=PLAN,
                points_total=4,
                now=now,
            )
        except ops.BenchBusy:
            return
        self.runs.append(row.id)

    @rule(data=st.data(), action=st.sampled_from(["pause", "stop", "abort", "resume"]))
    def operator(self, data: st.DataObject, action: str) -> None:
        if not self.runs:
            return
        run_id = data.draw(st.sampled_from(self.runs))
        if action == "resume":
            self.attempt(ops.resume, ALICE, run_id)
        else:
            self.attempt(ops.request, ALICE, run_id, action)

    @rule(
        script=st.lists(
            st.tuples(
                st.floats(0.0, 1.6),  # within the run (and its pauses)
                st.sampled_from(
                    ["pause", "pause", "pause", "resume", "stop", "abort", "fault", "crash"]
                ),
            ),
            max_size=4,
        ),
        finally_=st.sampled_from(["resume", "stop", "abort"]),
    )
    def execute_next(self, script: list[Action], finally_: str) -> None:
        run = ops.claim_next(REPO, self.bench_id)
        if run is None:
            return
        bench = self.bench = SimulatedBench(self.bench_id, seed=0, noise=False)
        t0 = bench.time_s
        control = ScriptedDbControl(self, run.id, [(t0 + t, what) for t, what in script], finally_)
        plan = plan_from_json(REPO.get_run_documents(run.id).plan or {})
        try:
            with bench:
                outcome = execute(
                    bench,
                    plan,
                    RunSink(REPO, run.id),
                    control=control,
                    skip_points=REPO.committed_point_indices(run.id),
                )
        except Crash:  # the worker died: the bench's lease is free, the next owner recovers
            assert REPO.get_run(run.id).state in EXECUTING
            ops.mark_interrupted(REPO, "the worker died", bench_id=self.bench_id)
            return
        ops.finish(REPO, run.id, outcome.state, outcome.reason, t_s=outcome.bench_time_s)
        assert bench.commands == AT_REST

    @invariant()
    def one_executing_run_per_bench_and_every_ended_run_says_why(self) -> None:
        # every run of the bench, its state and reason: one prepared select (the invariant is
        # checked after every step of 1,000 examples; a page of whole run rows cost 2 ms each)
        with _ENGINE.connect() as conn:
            runs = conn.execute(_STATES, {"bench_id": self.bench_id}).all()
        executing = [run_id for run_id, state, _ in runs if RunState(state) in EXECUTING]
        assert len(executing) <= 1, executing
        for run_id, state, reason in runs:
            if RunState(state) in TERMINAL or RunState(state) == RunState.INTERRUPTED:
                assert reason, (run_id, state)

    @invariant()
    def the_torque_command_is_zero_unless_running(self) -> None:
        assert self.violations == []
        # between executions nothing runs: the bench of the last one is at rest (safe stop)
        assert self.bench.commands == AT_REST
        assert self.bench.sim.commands_settled and not self.bench.sim.enabled


RunControlMachine.TestCase.settings = settings(
    max_examples=1000,
    stateful_step_count=8,
    deadline=None,
    derandomize=True,  # a fixed seed: the same 1,000 examples on every run
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
    database=None,
)
TestRunControl = RunControlMachine.TestCase
