"""The worker: claims queued runs for its bench and executes their stored plans.

One ``Worker`` per bench. Nothing here depends on running in the API's process: runs are claimed
from the database (``operations.claim_next`` is atomic across processes), operator requests are
read back from it (``DbRunControl``), every record is stored as it comes (``RunSink``), and the
run ends through the lifecycle (``operations.finish``). In the API's process the API also hands
requests straight to the worker (``notify``) and wakes it when it queues a run (``wake``).
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sequences import Plan, SequenceError, plan_from_json
from service.bench.features import RawLogging
from service.bench.port import Bench, SampleBlock
from service.composition import BenchSlot
from service.engine.control import Request
from service.engine.execute import execute
from service.engine.records import EventRecord
from service.jsonsafe import finite_or_none
from service.live import Broker
from service.runs import operations
from service.runs.states import RunState
from service.store import Repository
from service.store.artifacts import next_can_log_path
from service.store.rows import RunDocuments, RunRow
from service.worker.control import DbRunControl
from service.worker.sink import RunSink

log = logging.getLogger(__name__)

#: the abort reason of a run the service stops under (it ends interrupted: resumable)
SHUTDOWN_REASON = "service shutting down"
INTERRUPTED_BY_SHUTDOWN = (
    "the service was stopped during the run (the bench was brought to a safe stop); "
    "POST /runs/{id}/resume continues at the first point without a result"
)


@dataclass
class LiveState:
    run_id: int | None = None
    last_sample: dict[str, float | None] | None = None
    last_sample_t_s: float | None = None


class Worker:
    """Executes the queued runs of one bench, one at a time, oldest first."""

    def __init__(
        self,
        slot: BenchSlot,
        repo: Repository,
        broker: Broker,
        *,
        poll_s: float = 0.5,
        data_dir: Path | None = None,
    ) -> None:
        self.slot = slot
        self._data_dir = data_dir
        self._repo = repo
        self._broker = broker
        self._poll_s = poll_s
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._control: DbRunControl | None = None
        self._live = LiveState()

    # --- in-process hooks (the API) ---------------------------------------------------------

    def wake(self) -> None:
        """A run was queued (or resumed from interruption): look now, not at the next poll."""
        self._wake.set()

    def notify(
        self,
        run_id: int,
        action: Request | None,
        reason: str | None = None,
        by: str | None = None,
    ) -> bool:
        """Hand the request in force to the run if this worker executes it now."""
        with self._lock:
            control = self._control if self._live.run_id == run_id else None
        if control is None:
            return False
        control.apply(action, reason, by)
        return True

    @property
    def current_run_id(self) -> int | None:
        with self._lock:
            return self._live.run_id

    def live(self) -> LiveState:
        with self._lock:
            return LiveState(self._live.run_id, self._live.last_sample, self._live.last_sample_t_s)

    # --- the loop ---------------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stopping.clear()
        self._thread = threading.Thread(
            target=self.run_forever, name=f"worker-{self.slot.id}", daemon=True
        )
        self._thread.start()

    def stop(self, timeout_s: float = 30.0) -> None:
        """Abort the run in progress (it ends through safe_stop, interrupted) and end the loop."""
        self._stopping.set()
        self._wake.set()
        with self._lock:
            control = self._control
        if control is not None:
            control.abort(SHUTDOWN_REASON)
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def run_forever(self) -> None:
        log.info("worker %s: started", self.slot.id)
        while not self._stopping.is_set():
            self._wake.clear()  # before looking: a run queued from now on wakes the wait below
            try:
                ran = self.run_next()
            except Exception:
                log.exception("worker %s: error between runs", self.slot.id)
                ran = False
            if not ran:
                self._wake.wait(self._poll_s)
        log.info("worker %s: stopped", self.slot.id)

    def run_next(self) -> bool:
        """Claim and execute the next queued run; False if there was none."""
        run = operations.claim_next(self._repo, self.slot.id)
        if run is None:
            return False
        self.execute(run)
        return True

    def execute(self, run: RunRow) -> RunRow:
        """Execute a claimed (``running``) run to its end; returns the final row."""
        self._broker.publish(run.id, "state", {"state": run.state.value})
        control = DbRunControl(self._repo, run.id)
        with self._lock:
            self._control = control
            self._live.run_id = run.id
        sink = RunSink(self._repo, self._broker, run.id)
        try:
            try:
                plan = _plan_of(run, self._repo.get_run_documents(run.id))
                skip = self._repo.committed_point_indices(run.id)
                bench = self.slot.open()
            except Exception as exc:
                log.exception("run %d: could not start", run.id)
                return self._finish(run.id, RunState.FAILED, f"could not start: {exc}")
            try:
                with bench:
                    if skip:
                        sink.event(
                            EventRecord(
                                bench.time_s,
                                "info",
                                f"resuming: {len(skip)} points already committed",
                                {"skipped": sorted(skip)},
                            )
                        )
                    outcome = self._execute_logged(bench, plan, sink, control, skip, run.id)
            except Exception as exc:  # whatever it was, the run ends (the bench is closed)
                log.exception("run %d: failed outside the engine", run.id)
                return self._finish(run.id, RunState.FAILED, f"{type(exc).__name__}: {exc}")
            if (
                outcome.state == "aborted"
                and self._stopping.is_set()
                and control.reason == SHUTDOWN_REASON
            ):  # not the operator's abort: the run can be resumed like after a crash
                return self._finish(
                    run.id, RunState.INTERRUPTED, INTERRUPTED_BY_SHUTDOWN.format(id=run.id)
                )
            return self._finish(run.id, outcome.state, outcome.reason, outcome.bench_time_s)
        finally:
            with self._lock:
                self._control = None
                self._live.run_id = None

    def _execute_logged(
        self,
        bench: Bench,
        plan: Plan,
        sink: RunSink,
        control: DbRunControl,
        skip: frozenset[int],
        run_id: int,
    ) -> Any:
        """``execute``, with the bench's raw log of the run when it keeps one."""
        raw_log = self._start_raw_log(bench, run_id)
        if raw_log is not None:
            sink.event(
                EventRecord(
                    bench.time_s, "info", f"raw CAN log: {raw_log.name}", {"can_log": raw_log.name}
                )
            )
        try:
            return execute(
                bench,
                plan,
                sink,
                control=control,
                skip_points=skip,
                on_block=self._observe,
                label=f"run {run_id}",
            )
        finally:
            if raw_log is not None and isinstance(bench, RawLogging):
                bench.stop_raw_log()
                if bench.raw_log_error:  # the run is kept, but its raw log is incomplete
                    sink.event(
                        EventRecord(
                            bench.time_s,
                            "fault",
                            f"raw CAN log {raw_log.name} is incomplete: {bench.raw_log_error}",
                            {"can_log": raw_log.name, "error": str(bench.raw_log_error)},
                        )
                    )

    def _start_raw_log(self, bench: Bench, run_id: int) -> Path | None:
        """A bench that records its raw frames (CAN) records each run to its own file."""
        if not isinstance(bench, RawLogging) or self._data_dir is None:
            return None
        path = next_can_log_path(self._data_dir, run_id)
        path.parent.mkdir(parents=True, exist_ok=True)
        return bench.start_raw_log(path)

    def _finish(
        self, run_id: int, state: Any, reason: str | None, t_s: float | None = None
    ) -> RunRow:
        row = operations.finish(self._repo, run_id, state, reason, t_s=t_s)
        self._broker.publish(run_id, "state", {"state": row.state.value})
        log.info("run %d: %s%s", run_id, row.state.value, f" ({row.reason})" if row.reason else "")
        return row

    def _observe(self, block: SampleBlock) -> None:
        if not len(block):
            return
        sample = {name: finite_or_none(values[-1]) for name, values in block.channels.items()}
        with self._lock:
            self._live.last_sample = sample
            self._live.last_sample_t_s = finite_or_none(block.t_s[-1])


def _plan_of(run: RunRow, documents: RunDocuments) -> Plan:
    if documents.plan is None:
        raise SequenceError(
            f"run {run.id} has no compiled plan (its sequence did not compile when the database "
            "was upgraded); start the sequence again as a new run"
        )
    return plan_from_json(documents.plan)
