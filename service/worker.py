"""The worker: claims queued runs for its bench and executes them with the engine's Runner.

One ``Worker`` per bench. ``drivebench serve`` runs each as a thread in the API process, but
nothing here depends on that: runs are claimed from the database (``claim_next_run`` is atomic
across processes), operator requests are read back from the database (``DbRunControl.poll``),
and every record goes to the database as it comes (``DbSink``). A separate worker process per
bench sharing a PostgreSQL database needs only ``Worker(slot, repo, Broker()).run_forever()``.

The in-process API also hands requests straight to the worker (``notify``), so a pause or abort
does not wait for the next database poll, and ``wake()`` so a queued run starts at once.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from service.bench.port import Bench, Commands, Ratings, SampleBlock
from service.composition import BenchSlot
from service.engine.control import RunControl
from service.engine.records import EventRecord, PointRecord, Progress, TraceRecord
from service.engine.states import TERMINAL, InvalidTransition, RunState
from service.live import Broker, json_safe
from service.store import DbSink, Repository
from service.store.rows import RunRow

log = logging.getLogger(__name__)

#: how often (wall clock) a run's control re-reads operator requests from the database
CONTROL_POLL_S = 0.2
#: the abort reason of a run the service stops under (it ends interrupted: resumable)
SHUTDOWN_REASON = "service shutting down"
INTERRUPTED_BY_SHUTDOWN = (
    "the service was stopped during the run (the bench was brought to a safe stop); "
    "POST /runs/{id}/resume continues at the first point without a result"
)


class DbRunControl(RunControl):
    """A ``RunControl`` that also reads the run's pending request from the database.

    The runner calls ``poll()`` once per block; the database is read at most every
    ``poll_interval_s`` of wall time (requests made in this process arrive directly instead).
    """

    def __init__(
        self,
        repo: Repository,
        run_id: int,
        *,
        poll_interval_s: float = CONTROL_POLL_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__()
        self._repo = repo
        self._run_id = run_id
        self._interval_s = poll_interval_s
        self._clock = clock
        self._next_poll = 0.0

    def poll(self) -> None:
        now = self._clock()
        if now < self._next_poll:
            return
        self._next_poll = now + self._interval_s
        try:
            action = self._repo.requested_action(self._run_id)
        except Exception:  # the database hiccuped: keep running, try again at the next poll
            log.warning("run %d: could not read operator requests", self._run_id, exc_info=True)
            return
        self.apply(action)

    def apply(self, action: str | None, reason: str | None = None) -> None:
        if action == "abort":
            self.abort(reason or "aborted by operator")
        elif action == "stop":
            if self.requested != "stop":
                self.stop(reason or "stopped by operator")
        elif action == "pause":
            if self.requested is None:
                self.pause(reason or "paused by operator")
        elif action is None and self.requested == "pause":
            self.resume()


class _ObservedBench:
    """Delegates to a bench and keeps the last value of every channel it read (live state)."""

    def __init__(self, bench: Bench, on_block: Callable[[SampleBlock], None]) -> None:
        self._bench = bench
        self._on_block = on_block
        self.name = bench.name

    @property
    def ratings(self) -> Ratings:
        return self._bench.ratings

    @property
    def time_s(self) -> float:
        return self._bench.time_s

    @property
    def commands(self) -> Commands:
        return self._bench.commands

    def set_commands(self, **kwargs: Any) -> None:
        self._bench.set_commands(**kwargs)

    def read(self, duration_s: float) -> SampleBlock:
        block = self._bench.read(duration_s)
        self._on_block(block)
        return block

    def safe_stop(self) -> None:
        self._bench.safe_stop()

    def snapshot(self) -> dict[str, object]:
        return self._bench.snapshot()

    def close(self) -> None:
        self._bench.close()

    def __enter__(self) -> _ObservedBench:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RunSink:
    """The runner's sink for one run: the database first (``DbSink``), then the live stream.

    Pause and resume state events also move the run row (the runner does not touch the
    database); the final state is set by the worker from the runner's outcome.
    """

    def __init__(self, repo: Repository, broker: Broker, run_id: int) -> None:
        self._db = DbSink(repo, run_id)
        self._repo = repo
        self._broker = broker
        self._run_id = run_id

    def point(self, record: PointRecord) -> None:
        self._db.point(record)
        self._broker.publish(self._run_id, "point", json_safe(point_message(record)))

    def trace(self, record: TraceRecord) -> None:
        self._db.trace(record)
        self._broker.publish(
            self._run_id,
            "trace",
            {
                "name": record.name,
                "point_index": record.point_index,
                "metrics": json_safe(record.metrics),
            },
        )

    def event(self, record: EventRecord) -> None:
        row = self._repo.add_event(self._run_id, record)
        message = {
            "id": row.id,
            "t_s": row.t_s,
            "wall_at": row.wall_at.isoformat(),
            "kind": row.kind,
            "message": row.message,
            "data": row.data,
        }
        self._broker.publish(self._run_id, "event", json_safe(message))
        if record.kind == "state" and record.data.get("to") in ("paused", "running"):
            try:
                run = self._repo.transition_run(
                    self._run_id, record.data["to"], record_event=False, t_s=record.t_s
                )
            except InvalidTransition as exc:
                log.warning("run %d: %s", self._run_id, exc)
                return
            self._broker.publish(self._run_id, "state", run_message(run))

    def progress(self, progress: Progress) -> None:
        self._db.progress(progress)
        self._broker.publish(
            self._run_id,
            "progress",
            json_safe(
                {
                    "points_done": progress.points_done,
                    "points_total": progress.points_total,
                    "bench_time_s": progress.bench_time_s,
                    "eta_bench_s": progress.eta_bench_s,
                    "current_label": progress.current_label,
                }
            ),
        )


def point_message(record: PointRecord) -> dict[str, Any]:
    return {
        "index": record.index,
        "kind": record.kind,
        "label": record.label,
        "speed_target_rpm": record.speed_target_rpm,
        "torque_target_nm": record.torque_target_nm,
        "quadrant": record.quadrant,
        "speed_rpm": record.mean("speed_rpm"),
        "torque_nm": record.mean("torque_nm"),
        "p_mech_w": record.p_mech_w,
        "p_elec_w": record.p_elec_w,
        "efficiency": record.efficiency,
        "steady": record.steady,
        "t_end_s": record.t_end_s,
    }


def run_message(row: RunRow) -> dict[str, Any]:
    return json_safe(
        {
            "id": row.id,
            "state": row.state.value,
            "reason": row.reason,
            "points_done": row.points_done,
            "points_total": row.points_total,
            "bench_time_s": row.bench_time_s,
        }
    )


@dataclass
class LiveState:
    run_id: int | None = None
    last_sample: dict[str, float | None] | None = None
    last_sample_t_s: float | None = None


StepsFor = Callable[[RunRow, Ratings], tuple[list[Any], dict[str, float] | None]]


def default_steps_for(run: RunRow, ratings: Ratings) -> tuple[list[Any], dict[str, float] | None]:
    """The expanded steps of the run's sequence snapshot and the sequence's own limits."""
    from service.sequencing import expand_snapshot

    return expand_snapshot(run.sequence_snapshot, ratings)


class Worker:
    """Executes the queued runs of one bench, one at a time, oldest first."""

    def __init__(
        self,
        slot: BenchSlot,
        repo: Repository,
        broker: Broker,
        *,
        poll_s: float = 0.5,
        steps_for: StepsFor = default_steps_for,
        data_dir: Path | None = None,
    ) -> None:
        self.slot = slot
        self._data_dir = data_dir
        self._repo = repo
        self._broker = broker
        self._poll_s = poll_s
        self._steps_for = steps_for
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

    def notify(self, run_id: int, action: str | None, reason: str | None = None) -> bool:
        """Hand an operator request to the run if this worker executes it now."""
        with self._lock:
            control = self._control if self._live.run_id == run_id else None
        if control is None:
            return False
        control.apply(action, reason)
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
        """Abort the run in progress (it ends through safe_stop) and end the loop."""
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
        run = self._repo.claim_next_run(self.slot.id)
        if run is None:
            return False
        self.execute(run)
        return True

    def execute(self, run: RunRow) -> RunRow:
        """Execute a claimed (``running``) run to its end; returns the final row."""
        from service.engine.runner import Runner
        from service.engine.supervisor import Limits

        self._broker.publish(run.id, "state", run_message(run))
        control = DbRunControl(self._repo, run.id)
        with self._lock:
            self._control = control
            self._live.run_id = run.id
        sink = RunSink(self._repo, self._broker, run.id)
        try:
            try:
                steps, sequence_limits = self._steps_for(run, self.slot.ratings)
                skip = self._repo.committed_point_indices(run.id)
                raw_bench = self.slot.open()
                bench = _ObservedBench(raw_bench, self._observe)
            except Exception as exc:
                log.exception("run %d: could not start", run.id)
                return self._finish(run.id, RunState.FAILED, f"could not start: {exc}")
            if skip:
                sink.event(
                    EventRecord(
                        bench.time_s,
                        "info",
                        f"resuming: {len(skip)} points already committed",
                        {"skipped": sorted(skip)},
                    )
                )
            with bench:
                raw_log = self._start_raw_log(raw_bench, run.id)
                if raw_log is not None:
                    sink.event(
                        EventRecord(
                            bench.time_s,
                            "info",
                            f"raw CAN log: {raw_log.name}",
                            {"can_log": raw_log.name},
                        )
                    )
                runner = Runner(
                    bench,
                    steps,
                    sink,
                    control=control,
                    limits=Limits.from_ratings(bench.ratings, sequence_limits),
                    skip_points=skip,
                    run_label=f"run {run.id}",
                )
                try:
                    outcome = runner.run()
                finally:
                    if raw_log is not None:
                        raw_bench.stop_raw_log()  # type: ignore[attr-defined]
                        log_error = getattr(raw_bench, "raw_log_error", None)
                        if log_error:  # the run is kept, but its raw log is incomplete
                            sink.event(
                                EventRecord(
                                    bench.time_s,
                                    "fault",
                                    f"raw CAN log {raw_log.name} is incomplete: {log_error}",
                                    {"can_log": raw_log.name, "error": str(log_error)},
                                )
                            )
            if (
                outcome.state == RunState.ABORTED
                and self._stopping.is_set()
                and control.reason == SHUTDOWN_REASON
            ):  # not the operator's abort: the run can be resumed like after a crash
                return self._finish(
                    run.id, RunState.INTERRUPTED, INTERRUPTED_BY_SHUTDOWN.format(id=run.id)
                )
            return self._finish(run.id, outcome.state, outcome.reason)
        finally:
            with self._lock:
                self._control = None
                self._live.run_id = None

    def _start_raw_log(self, bench: Bench, run_id: int) -> Path | None:
        """A bench that can record its raw frames (CAN) records each run to its own file."""
        start = getattr(bench, "start_raw_log", None)
        if start is None or self._data_dir is None:
            return None
        path = next_can_log_path(self._data_dir, run_id)
        path.parent.mkdir(parents=True, exist_ok=True)
        started: Path = start(path)
        return started

    def _finish(self, run_id: int, state: RunState, reason: str | None) -> RunRow:
        current = self._repo.get_run(run_id)
        if current.state in TERMINAL:
            return current
        try:
            row = self._repo.transition_run(run_id, state, reason=reason, record_event=False)
        except InvalidTransition:
            # e.g. an internal error while paused (paused -> failed is not in the table): the
            # run still ends, as aborted, with what happened as the reason
            why = f"{state.value} while {current.state.value}: {reason or 'no reason given'}"
            row = self._repo.transition_run(run_id, RunState.ABORTED, reason=why)
        self._broker.publish(run_id, "state", run_message(row))
        log.info("run %d: %s%s", run_id, state.value, f" ({reason})" if reason else "")
        return row

    def _observe(self, block: SampleBlock) -> None:
        if not len(block):
            return
        sample = {name: _finite(values[-1]) for name, values in block.channels.items()}
        with self._lock:
            self._live.last_sample = sample
            self._live.last_sample_t_s = _finite(block.t_s[-1])


def _finite(value: Any) -> float | None:
    v = float(value)
    return v if math.isfinite(v) else None


def can_logs(data_dir: Path, run_id: int) -> list[Path]:
    """The raw CAN logs of a run, oldest first (a resumed run has one per attempt)."""
    folder = data_dir / "runs" / str(run_id)
    found = [p for p in folder.glob("can*.blf") if p.is_file()] if folder.is_dir() else []
    return sorted(found, key=lambda p: (len(p.name), p.name))


def next_can_log_path(data_dir: Path, run_id: int) -> Path:
    existing = can_logs(data_dir, run_id)
    name = "can.blf" if not existing else f"can-{len(existing) + 1}.blf"
    return data_dir / "runs" / str(run_id) / name


def recover_interrupted(repo: Repository, bench_ids: list[str]) -> list[RunRow]:
    """At start-up: runs of these benches left running or paused become ``interrupted``."""
    changed: list[RunRow] = []
    for bench_id in bench_ids:
        changed.extend(
            repo.mark_interrupted(
                "the service stopped while the run was executing (found at start-up); "
                "POST /runs/{id}/resume continues at the first point without a result",
                bench_id=bench_id,
            )
        )
    return changed
