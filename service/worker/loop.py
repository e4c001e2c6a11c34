"""The worker: owns one bench, claims its queued runs and executes their stored plans.

One ``Worker`` per bench, in a process of its own (``drivebench worker``; ``drivebench serve``
starts one per configured bench). It meets the API only in the database and on the wake-up
channel: runs are claimed from the database (``operations.claim_next`` is atomic across
processes), operator requests are read back from it (``DbRunControl``), every record is stored as
it comes (``RunSink``) and the run ends through the lifecycle (``operations.finish``).

Ownership: with a ``Lease`` the worker commands the bench only while it holds the lease. A
heartbeat (``heartbeat_s``) checks the lease and writes what the bench is doing to its
``bench_leases`` row; a lost lease stops the run at once (abort: the bench is brought to a safe
stop) and the run ends ``interrupted``. The worker then takes the lease again when it can, and
marks the runs its bench left executing as interrupted (their owner is gone: it holds the lease).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sequences import Plan, SequenceError, plan_from_json
from service.bench.features import CertifiedSensors, RawLogging
from service.bench.port import Bench, SampleBlock
from service.composition import BenchSlot
from service.engine.execute import execute
from service.engine.identification import IdentificationError, apply_to_decoupler
from service.engine.plausibility import Plausibility
from service.engine.records import EventRecord
from service.jsonsafe import finite_or_none
from service.live import Broker
from service.ownership import Lease, LeaseError, LeaseLost
from service.runs import operations
from service.runs.states import RunState
from service.store import Repository, bench_stops, calibrations
from service.store import leases as lease_rows
from service.store.artifacts import next_can_log_path
from service.store.bench_stops import StopRequest
from service.store.calibrations import CalibrationRow
from service.store.rows import RunDocuments, RunRow
from service.store.sensors import certified_terms
from service.wakeup import Listener
from service.worker.control import DbRunControl
from service.worker.sink import RunSink

log = logging.getLogger(__name__)

#: the abort reason of a run the service stops under (it ends interrupted: resumable)
SHUTDOWN_REASON = "service shutting down"
INTERRUPTED_BY_SHUTDOWN = (
    "the service was stopped during the run (the bench was brought to a safe stop); "
    "POST /runs/{id}/resume continues at the first point without a result"
)
#: how often the owner checks its lease and writes its heartbeat
HEARTBEAT_S = 0.5
#: how often a worker that lost its lease tries to take it again
RETAKE_S = 1.0
#: the longest a worker waits between two attempts to record a run's end
FINISH_RETRY_S = 1.0


#: the longest a wake-up listener waits before looking whether its worker is stopping
LISTEN_S = 0.5


@dataclass
class LiveState:
    run_id: int | None = None
    state: str = "idle"
    last_sample: dict[str, float | None] | None = None
    last_sample_t_s: float | None = None


class Worker:
    """Executes the queued runs of one bench, one at a time, oldest first."""

    def __init__(
        self,
        slot: BenchSlot,
        repo: Repository,
        *,
        broker: Broker | None = None,
        lease: Lease | None = None,
        listener: Listener | None = None,
        poll_s: float = 0.5,
        heartbeat_s: float = HEARTBEAT_S,
        data_dir: Path | None = None,
        on_interrupt: Callable[[str], None] | None = None,
    ) -> None:
        self.slot = slot
        self._data_dir = data_dir
        self._repo = repo
        self._broker = broker
        self._lease = lease
        self._listener = listener
        self._poll_s = poll_s
        self._heartbeat_s = heartbeat_s
        self._on_interrupt = on_interrupt
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._beat_thread: threading.Thread | None = None
        self._listen_thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._control: DbRunControl | None = None
        self._interrupt_reason: str | None = None
        self._live = LiveState()

    # --- hooks ------------------------------------------------------------------------------

    def wake(self) -> None:
        """A run was queued, or an operator asked something: look now, not at the next poll."""
        self._wake.set()
        with self._lock:
            control = self._control
        if control is not None:
            control.refresh()

    @property
    def current_run_id(self) -> int | None:
        with self._lock:
            return self._live.run_id

    def live(self) -> LiveState:
        with self._lock:
            return LiveState(**vars(self._live))

    # --- the loop ---------------------------------------------------------------------------

    def start(self) -> None:
        """Run the loop (and the heartbeat) in threads of their own."""
        if self._thread is not None:
            return
        self._stopping.clear()
        self._thread = threading.Thread(
            target=self.run_forever, name=f"worker-{self.slot.id}", daemon=True
        )
        self._thread.start()

    def request_stop(self) -> None:
        """Stop the run in progress (safe stop; it ends interrupted) and end the loop after it.
        Returns at once (a signal handler may call it)."""
        self._stopping.set()
        self._wake.set()
        self.interrupt(SHUTDOWN_REASON)

    def stop(self, timeout_s: float = 30.0) -> None:
        """``request_stop`` and wait for the loop's thread (``start``) to end."""
        self.request_stop()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def interrupt(self, reason: str) -> None:
        """Stop the run in progress at once (safe stop); it ends ``interrupted`` with ``reason``
        (resumable), not ``aborted``."""
        with self._lock:
            control = self._control
            if control is not None and self._interrupt_reason is None:
                self._interrupt_reason = reason
        if control is not None:
            control.abort(reason)

    def run_forever(self) -> None:
        log.info("worker %s: started", self.slot.id)
        self._start_heartbeat()
        self._start_listening()
        try:
            while not self._stopping.is_set():
                self._wake.clear()  # before looking: a wake-up from now on ends the wait below
                try:
                    ran = self._held() and (self.serve_stop() or self.run_next())
                except Exception:
                    log.exception("worker %s: error between runs", self.slot.id)
                    ran = False
                if not ran:
                    self._wait(self._poll_s)
        finally:
            self._stopping.set()
            if self._beat_thread is not None:
                self._beat_thread.join(2.0 * self._heartbeat_s + 1.0)
            if self._listen_thread is not None:
                self._listen_thread.join(LISTEN_S + 1.0)
                self._listen_thread = None
            log.info("worker %s: stopped", self.slot.id)

    def serve_stop(self) -> bool:
        """Carry out a pending bench stop (``POST /benches/{id}/stop``) while no run executes:
        the bench brought to a safe stop and the stop recorded with the sample after it. False
        if none was pending. (A stop asked for during a run aborts the run; its end is the safe
        stop, recorded by ``execute``.)"""
        try:
            stop = operations.pending_stop(self._repo, self.slot.id)
        except Exception as exc:
            log.warning("worker %s: cannot look for a bench stop: %s", self.slot.id, exc)
            return False
        if stop is None:
            return False
        log.warning(
            "worker %s: %s: bringing the bench to a safe stop", self.slot.id, stop.describe()
        )
        self._set_state("stopping")
        try:
            bench = self.slot.open()
            with bench:
                bench.safe_stop()
                self._record_stop(bench, stop.describe(), served=stop.number)
        except Exception:
            log.exception("worker %s: the bench stop failed", self.slot.id)
        finally:
            self._set_state("idle")
        return True

    def run_next(self) -> bool:
        """Claim and execute the next queued run; False if there was none."""
        run = operations.claim_next(self._repo, self.slot.id)
        if run is None:
            return False
        self.execute(run)
        return True

    def execute(self, run: RunRow) -> RunRow:
        """Execute a claimed (``running``) run to its end; returns the final row."""
        self._publish(run.id, {"state": run.state.value})
        control = DbRunControl(self._repo, run.id, on_state=self._set_state)
        with self._lock:
            self._control = control
            self._interrupt_reason = None
            self._live.run_id = run.id
        self._set_state("running")
        sink = RunSink(self._repo, run.id, broker=self._broker)
        try:
            try:
                documents = self._repo.get_run_documents(run.id)
                plan = _plan_of(run, documents)
                skip = self._repo.committed_point_indices(run.id)
                certified = certified_terms(documents.bench_snapshot)
                bench = self.slot.open()
                if certified and isinstance(bench, CertifiedSensors):  # the run's certificates
                    bench.certify_sensors(certified)
            except Exception as exc:
                log.exception("run %d: could not start", run.id)
                return self._finish(run, RunState.FAILED, f"could not start: {exc}")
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
                    cal = self._apply_calibration(bench, sink)
                    judge = None if cal is None else Plausibility(cal.identified, cal.version)
                    outcome = self._execute_logged(
                        bench, plan, sink, control, skip, run.id, plausibility=judge
                    )
                    stop = self._stop_to_serve()
                    self._record_stop(
                        bench,
                        outcome.reason or outcome.state,
                        served=stop.number if stop is not None else None,
                    )
                    if stop is not None:  # the run's events say the bench stop was carried out
                        self._stop_event(sink, stop)
                        self._flush(sink, run.id)
            except Exception as exc:  # whatever it was, the run ends (the bench is closed)
                log.exception("run %d: failed outside the engine", run.id)
                return self._finish(run, RunState.FAILED, f"{type(exc).__name__}: {exc}")
            interrupted = self._interrupt_reason
            if outcome.state == "aborted" and interrupted is not None:
                # not the operator's abort: the run can be resumed like after a crash
                why = (
                    INTERRUPTED_BY_SHUTDOWN.format(id=run.id)
                    if interrupted == SHUTDOWN_REASON
                    else f"{interrupted}; the bench was brought to a safe stop, POST "
                    f"/runs/{run.id}/resume continues at the first point without a result"
                )
                return self._finish(run, RunState.INTERRUPTED, why, outcome.bench_time_s)
            return self._finish(run, outcome.state, outcome.reason, outcome.bench_time_s)
        finally:
            with self._lock:
                self._control = None
                self._live.run_id = None
            self._set_state("idle")

    # --- ownership ----------------------------------------------------------------------------

    def _held(self) -> bool:
        """True if this worker may command the bench now (taking the lease again if it was
        lost and is free)."""
        lease = self._lease
        if lease is None or lease.held:
            return True
        try:
            lease.acquire()
        except LeaseError as exc:
            log.warning("worker %s: %s", self.slot.id, exc)
            return False
        except Exception as exc:  # the database is still away
            log.warning("worker %s: cannot take the lease again yet: %s", self.slot.id, exc)
            return False
        log.warning("worker %s: lease taken again", self.slot.id)
        recover(self._repo, self.slot.id)
        return True

    def _set_state(self, state: str) -> None:
        """What the bench is doing changed: say so in the heartbeat row now, not in 0.5 s."""
        with self._lock:
            self._live.state = state
        self._beat()

    def start_heartbeat(self) -> None:
        """Check the lease and write the heartbeat every ``heartbeat_s`` (``run_forever`` does
        this itself)."""
        self._start_heartbeat()

    def _start_heartbeat(self) -> None:
        if self._lease is None or self._beat_thread is not None:
            return
        self._beat_thread = threading.Thread(
            target=self._heartbeat_loop, name=f"heartbeat-{self.slot.id}", daemon=True
        )
        self._beat_thread.start()

    def _heartbeat_loop(self) -> None:
        lease = self._lease
        assert lease is not None
        while not self._stopping.wait(self._heartbeat_s):
            if not lease.held:
                if self.current_run_id is not None:  # still bringing the bench to rest
                    self._beat(lost=True)
                continue
            try:
                lease.check()
            except LeaseLost as exc:
                self._lose_lease(str(exc))
                continue
            self._beat()

    def _beat(self, *, lost: bool = False) -> None:
        """Write the heartbeat row: the bench's state, its run, its newest sample. ``lost``: the
        lease is gone and the run in progress is being brought to a safe stop; the row says
        ``stopping`` (this worker is alive: nobody else reconciles its run) until it is over,
        unless a newcomer's row has replaced ours already."""
        lease = self._lease
        if lease is None or not (lease.held or lost):
            return
        live = self.live()
        if lost:
            live.state = "stopping"
        try:
            with self._repo.transaction() as s:
                ours = lease_rows.beat(
                    s,
                    self.slot.id,
                    lease.token,
                    state=live.state,
                    run_id=live.run_id,
                    last_sample=live.last_sample,
                    last_sample_t_s=live.last_sample_t_s,
                )
        except Exception as exc:  # the row is a description; the lock is the lease
            log.warning("worker %s: heartbeat not written: %s", self.slot.id, exc)
            return
        if not ours and not lost:
            self._lose_lease("the lease row names another holder")

    def _lose_lease(self, reason: str) -> None:
        log.error("worker %s: lease lost (%s): stopping the bench", self.slot.id, reason)
        self.interrupt(f"bench lease lost ({reason})")
        if self._lease is not None:
            self._lease.drop()
        if self._on_interrupt is not None:
            self._on_interrupt(reason)

    def _wait(self, timeout_s: float) -> None:
        self._wake.wait(timeout_s)

    def _start_listening(self) -> None:
        """Wake-ups are heard all the time, in a thread of their own, not only between runs: an
        abort reaches the run in progress at its next block, not at its next poll."""
        if self._listener is None or self._listen_thread is not None:
            return
        self._listen_thread = threading.Thread(
            target=self._listen_loop, name=f"wakeup-{self.slot.id}", daemon=True
        )
        self._listen_thread.start()

    def _listen_loop(self) -> None:
        listener = self._listener
        assert listener is not None
        while not self._stopping.is_set():
            if listener.wait(LISTEN_S):
                self.wake()

    # --- a run's pieces -----------------------------------------------------------------------

    def _execute_logged(
        self,
        bench: Bench,
        plan: Plan,
        sink: RunSink,
        control: DbRunControl,
        skip: frozenset[int],
        run_id: int,
        *,
        plausibility: Plausibility | None = None,
    ) -> Any:
        """``execute``, with the bench's raw log of the run when it keeps one."""
        raw_log = self._start_raw_log(bench, run_id)
        if raw_log is not None:
            message = f"raw CAN log: {raw_log.name}"
            sink.event(EventRecord(bench.time_s, "info", message, {"can_log": raw_log.name}))
        try:
            return execute(
                bench,
                plan,
                sink,
                control=control,
                skip_points=skip,
                on_block=self._observe,
                label=f"run {run_id}",
                plausibility=plausibility,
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
            self._flush(sink, run_id)

    def _apply_calibration(self, bench: Bench, sink: RunSink) -> CalibrationRow | None:
        """The decoupler's estimates of the bench's calibration in force (the one an operator
        applied last, ``service.store.calibrations``), set before the run, said in an event;
        the calibration (the run's points are judged against it: ``engine.plausibility``)."""
        with self._repo.reading() as s:
            cal = calibrations.in_force(s, self.slot.id)
        if cal is None:
            return None
        try:
            applied = apply_to_decoupler(bench, cal.identified)
        except IdentificationError as exc:
            message = f"calibration v{cal.version} not applied: {exc}"
            sink.event(EventRecord(bench.time_s, "info", message, {"calibration": cal.version}))
            return cal
        sink.event(
            EventRecord(
                bench.time_s,
                "info",
                f"decoupler estimates from calibration v{cal.version} (run {cal.run_id}): "
                + ", ".join(f"{k} = {v:.5g}" for k, v in applied.items()),
                {"calibration": cal.version, "decoupler_estimates": applied},
            )
        )
        return cal

    def _start_raw_log(self, bench: Bench, run_id: int) -> Path | None:
        """A bench that records its raw frames (CAN) records each run to its own file."""
        if not isinstance(bench, RawLogging) or self._data_dir is None:
            return None
        path = next_can_log_path(self._data_dir, run_id)
        path.parent.mkdir(parents=True, exist_ok=True)
        return bench.start_raw_log(path)

    def _flush(self, sink: RunSink, run_id: int) -> None:
        """The records the sink holds for the run's next point (its ending events, its last
        progress) are stored as the run ends; a store that is gone loses them, not the run's
        end (its points are committed, its reason says why it ended)."""
        try:
            sink.flush()
        except Exception as exc:
            log.warning("run %d: its last events and progress were not recorded: %s", run_id, exc)

    def _stop_event(self, sink: RunSink, stop: StopRequest) -> None:
        """A safe-stop event on the run a bench stop aborted, with the sample after the stop."""
        live = self.live()
        try:
            sink.event(
                EventRecord(
                    live.last_sample_t_s if live.last_sample_t_s is not None else 0.0,
                    "info",
                    f"{stop.describe()}: the bench is at a safe stop",
                    {"bench_stop": stop.number, "sample": live.last_sample},
                )
            )
        except Exception as exc:  # the bench's own record (last_stop) has it anyway
            log.warning("worker %s: the bench stop event was not recorded: %s", self.slot.id, exc)

    def _stop_to_serve(self) -> StopRequest | None:
        """A bench stop pending as a run ends: the run's end (its safe stop) carries it out."""
        try:
            return operations.pending_stop(self._repo, self.slot.id)
        except Exception:  # the database is away: the loop serves it later
            return None

    def _record_stop(self, bench: Bench, reason: str, *, served: int | None = None) -> None:
        """The bench is at a safe stop: say so, with a sample at rest (``served``: the bench
        stop requests this stop carried out, marked in the same transaction)."""
        lease = self._lease
        if lease is not None and not lease.held:
            return  # not ours to describe any more (the loop serves a pending stop later)
        try:
            block = bench.read(0.05)  # the bench at rest, after the safe stop
            self._observe(block)
            live = self.live()
            with self._repo.transaction() as s:
                if lease is not None:  # a worker without a lease has no row to write
                    lease_rows.record_stop(
                        s,
                        self.slot.id,
                        lease.token,
                        reason=reason,
                        last_sample=live.last_sample,
                        last_sample_t_s=live.last_sample_t_s,
                    )
                if served is not None:
                    bench_stops.serve(s, self.slot.id, served)
        except Exception as exc:
            log.warning("worker %s: safe stop not recorded: %s", self.slot.id, exc)

    def _finish(
        self, run: RunRow, state: Any, reason: str | None, t_s: float | None = None
    ) -> RunRow:
        """End the run in the database; while the database is away, keep trying (the bench is
        stopped already) every ``FINISH_RETRY_S`` at most: an ended run must not stay
        ``running``, and its end is best recorded by the one who knows why. Only this execution
        is ended (``attempt``): one the reconciler ended, and an operator resumed, is not."""
        run_id = run.id
        delay_s = 0.1
        while True:
            try:
                row = operations.finish(
                    self._repo, run_id, state, reason, t_s=t_s, attempt=run.queued_at
                )
                break
            except Exception as exc:
                if self._stopping.is_set() and delay_s >= FINISH_RETRY_S:
                    raise
                log.warning("run %d: cannot record its end yet (%s); retrying", run_id, exc)
                time.sleep(delay_s)  # wall clock: the database's outage, not the bench's time
                delay_s = min(2.0 * delay_s, FINISH_RETRY_S)
        self._publish(run_id, {"state": row.state.value})
        log.info("run %d: %s%s", run_id, row.state.value, f" ({row.reason})" if row.reason else "")
        return row

    def _observe(self, block: SampleBlock) -> None:
        if not len(block):
            return
        sample = {name: finite_or_none(values[-1]) for name, values in block.channels.items()}
        with self._lock:
            self._live.last_sample = sample
            self._live.last_sample_t_s = finite_or_none(block.t_s[-1])

    def _publish(self, run_id: int, data: dict[str, Any]) -> None:
        if self._broker is not None:
            self._broker.publish(run_id, "state", data)


def recover(repo: Repository, bench_id: str) -> list[RunRow]:
    """The worker that took ``bench_id``'s lease: runs its bench left executing have lost their
    owner (it holds the lease now): they become interrupted (an abort pending on one: aborted)."""
    return operations.mark_interrupted(
        repo,
        "the process executing the run stopped (its bench's lease was free when the next owner "
        "took it); POST /runs/{id}/resume continues at the first point without a result",
        bench_id=bench_id,
    )


def _plan_of(run: RunRow, documents: RunDocuments) -> Plan:
    if documents.plan is None:
        raise SequenceError(
            f"run {run.id} has no compiled plan (its sequence did not compile when the database "
            "was upgraded); start the sequence again as a new run"
        )
    return plan_from_json(documents.plan)
