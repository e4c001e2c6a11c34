"""The run engine: executes expanded steps against a Bench, block by block, on the bench's clock.

Steps are data (``sequences.steps``); the runner holds one ``{step type: handler}`` table
(STYLE 1). Every block read goes through the limit supervisor before a handler sees it, so no
step can starve it. Every way a run ends passes through ``bench.safe_stop()`` exactly once, in the
one ``finally`` of ``run()`` (STYLE 4). Nothing here sleeps or reads the wall clock: a one-hour
hold on the simulator takes as long as the simulator needs to compute it.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from sequences.resolution import resolution_warnings
from sequences.steps import (
    BeginPoint,
    Cooldown,
    Hold,
    Identify,
    Measure,
    SetDecoupling,
    SetPoint,
    Step,
    StepResponse,
    ThermalHold,
    TuneDecoupler,
    WaitSteady,
)
from service.bench.features import (
    DeclaredSensors,
    HoldBlocks,
    Resolution,
    WindowMeans,
    unavailable_channels,
)
from service.bench.port import (
    KEEP,
    Bench,
    BenchError,
    BenchFault,
    CommandUpdate,
    SampleBlock,
    Setpoint,
)
from service.engine import identification
from service.engine.channels import efficiency_note
from service.engine.control import RunControl
from service.engine.measure import channel_stats, powers, step_metrics
from service.engine.plausibility import Plausibility
from service.engine.records import (
    Ending,
    EventRecord,
    PointRecord,
    Progress,
    RecordingLost,
    Sink,
    TraceRecord,
)
from service.engine.resolution import resolution_evidence
from service.engine.steady import SteadyDetector
from service.engine.supervisor import LimitAlarm, Limits, Supervisor
from service.engine.thermal import ThermalEquilibrium, ThermalProgress, ThermalStatus
from service.engine.uncertainty import point_uncertainty

if TYPE_CHECKING:
    from sim.fastpath import HoldMeans

log = logging.getLogger(__name__)

#: a commanded ramp counts as finished when the command channel is this close to its target, as a
#: fraction of the rating (hardware reports the command as encoded: scaling quantises it)
RAMP_DONE_FRACTION_OF_RATING = 0.002
#: extra bench time allowed beyond the nominal ramp duration before a set point is a failure
RAMP_MARGIN_S = 2.0


#: torque ramp when the engine unloads the drive by itself (pause, cool-down) and reloads it
UNLOAD_RAMP_NM_PER_S = 100.0
#: block length (bench time) of holds, thermal holds and cool-downs, unless the bench says
DEFAULT_HOLD_BLOCK_S = 1.0
#: the longest block of a measuring window on a bench that offers long blocks: 5x fewer blocks
#: than 0.1 s, each still short enough (500 samples at 1 kHz) for the simulator's prefix scan,
#: so a map never loads its modal filters (``scipy.signal``, 0.5-1.4 s of import per process)
WINDOW_BLOCK_S = 0.5


@dataclass(frozen=True)
class RunOutcome:
    state: Ending
    reason: str | None
    points_done: int
    points_total: int
    bench_time_s: float


class _Aborted(Exception):
    pass


class _Stopped(Exception):
    pass


class StepFailed(Exception):
    """A step could not do what it declares (timeout with on_timeout=fail, ramp never reached)."""


@dataclass
class _PointState:
    begin: BeginPoint
    t_start_s: float
    settle_s: float = math.nan
    steady: bool | None = None
    evidence: dict[str, Any] = field(default_factory=dict)
    #: its record was stored (and counted done): the loop does not count it again
    recorded: bool = False


def _split(steps: Sequence[Step]) -> tuple[list[Step], list[tuple[BeginPoint, list[Step]]]]:
    """Set-up steps before the first BeginPoint, then (BeginPoint, its steps) per point."""
    setup: list[Step] = []
    points: list[tuple[BeginPoint, list[Step]]] = []
    for s in steps:
        if isinstance(s, BeginPoint):
            points.append((s, []))
        elif points:
            points[-1][1].append(s)
        else:
            setup.append(s)
    return setup, points


class Runner:
    def __init__(
        self,
        bench: Bench,
        steps: Sequence[Step],
        sink: Sink,
        *,
        control: RunControl | None = None,
        limits: Limits | None = None,
        skip_points: frozenset[int] | set[int] = frozenset(),
        block_s: float = 0.1,
        hold_block_s: float | None = None,
        run_label: str = "run",
        on_block: Callable[[SampleBlock], None] | None = None,
        plausibility: Plausibility | None = None,
    ) -> None:
        if hold_block_s is None:
            # holds read longer blocks: abort latency is one block of bench time, so a bench that
            # computes faster than real time may ask for longer ones (``features.HoldBlocks``)
            hold_block_s = (
                float(bench.hold_block_s) if isinstance(bench, HoldBlocks) else DEFAULT_HOLD_BLOCK_S
            )
        # a measuring window needs no decision inside it: a bench that computes faster than
        # real time (``HoldBlocks``) delivers it in longer blocks (every sample is still read
        # and supervised); a real bench keeps ``block_s``, the supervision's reaction time
        self._window_block_s = (
            max(block_s, min(float(bench.hold_block_s), WINDOW_BLOCK_S))
            if isinstance(bench, HoldBlocks)
            else block_s
        )
        if not (block_s > 0 and hold_block_s > 0):
            raise ValueError(f"block_s ({block_s}) and hold_block_s ({hold_block_s}) must be > 0")
        self._bench = bench
        self._steps = list(steps)
        self._setup, self._points = _split(steps)
        self._resolution_checked = False
        self._sink = sink
        self._control = control or RunControl()
        self._unavailable = unavailable_channels(bench)
        self._supervisor = Supervisor(
            limits or Limits.from_ratings(bench.ratings), unavailable=self._unavailable
        )
        self._efficiency_note = efficiency_note(self._unavailable)
        self._skip = frozenset(skip_points)
        self._block_s = block_s
        self._hold_block_s = hold_block_s
        self._label = run_label
        self._on_block = on_block
        #: judges every measured point against the bench's calibration (``engine.plausibility``)
        self._plausibility = plausibility
        self._point: _PointState | None = None
        self._last_block: SampleBlock | None = None
        self._points_done = 0
        self._executed_bench_s = 0.0
        self._executed_points = 0
        self._handlers: dict[type, Callable[[Any], None]] = {
            BeginPoint: self._begin_point,
            SetDecoupling: self._set_decoupling,
            SetPoint: self._set_point,
            WaitSteady: self._wait_steady,
            Measure: self._measure,
            Hold: self._hold,
            ThermalHold: self._thermal_hold,
            Cooldown: self._cooldown,
            StepResponse: self._step_response,
            Identify: self._identify,
            TuneDecoupler: self._tune_decoupler,
        }
        #: the last ``identify`` result of this run (what ``tune_decoupler`` applies)
        self.identified: dict[str, Any] | None = None

    @property
    def points_total(self) -> int:
        return len(self._points)

    # --- the run ---------------------------------------------------------------------------

    def run(self) -> RunOutcome:
        """Execute every step; whatever happens, the bench ends in ``safe_stop()`` (once)."""
        state: Ending = "completed"
        reason: str | None = None
        try:
            self._bench.command(CommandUpdate(enabled=True))
            for step in self._setup:
                self._execute(step)
            # skipped points (committed before an interruption) are not driven through: only the
            # last decoupling mode and set point they left behind are applied, before the next
            # point that is executed
            pending: dict[type, Step] = {}
            for begin, steps in self._points:
                self._between_points()
                if begin.index in self._skip:
                    pending.update((type(s), s) for s in steps if isinstance(s, SetDecoupling))
                    pending.update((type(s), s) for s in steps if isinstance(s, SetPoint))
                    self._points_done += 1
                    continue
                for kind in (SetDecoupling, SetPoint):
                    if kind in pending:
                        self._execute(pending.pop(kind))
                self._execute(begin)
                for step in steps:
                    self._execute(step)
                if self._point is not None and not self._point.recorded:
                    self._count_done(self._point)
                    self._report_progress(None)
        except _Stopped:
            reason = self._control.reason or "stopped by operator"
            reason = f"{reason} after {self._points_done} of {self.points_total} points"
            self._request_taken("stop", reason)
        except _Aborted:
            state, reason = "aborted", self._control.reason or "aborted by operator"
            self._request_taken("abort", reason)
        except LimitAlarm as alarm:
            state, reason = "aborted", str(alarm)
            self._ending_event("limit_alarm", str(alarm), alarm.data())
        except BenchFault as fault:
            state, reason = "aborted", f"bench fault {fault.limit}: {fault}"
            self._ending_event(
                "fault",
                reason,
                {**fault.details, "limit": fault.limit, "value": fault.value, "t_s": fault.t_s},
            )
        except RecordingLost as exc:
            state, reason = "interrupted", f"results could not be recorded: {exc}"
        except StepFailed as exc:
            state, reason = "failed", str(exc)
        except BenchError as exc:
            state, reason = "failed", f"bench error: {exc}"
        except Exception as exc:  # a bug must still end in a safe stop and a recorded failure
            log.exception("%s: internal error", self._label)
            state, reason = "failed", f"internal error: {exc!r}"
        finally:
            self._bench.safe_stop()
        if reason is None:  # every ending says why, a complete run too
            reason = f"all {self.points_total} points done"
        return RunOutcome(state, reason, self._points_done, self.points_total, self._bench.time_s)

    def _execute(self, step: Step) -> None:
        handler = self._handlers.get(type(step))
        if handler is None:
            raise StepFailed(f"no handler for step type {type(step).__name__}")
        handler(step)

    # --- reading, supervision, operator requests --------------------------------------------

    def _read(self, duration_s: float) -> SampleBlock:
        self._control.poll()
        if self._control.requested == "abort":
            raise _Aborted
        block = self._bench.read(duration_s)
        if not self._resolution_checked:
            self._check_resolution(block)
        if self._on_block is not None:
            self._on_block(block)
        for warning in self._supervisor.check(block):
            self._event("limit_warning", warning.message(), warning.data())
        self._last_block = block
        return block

    def _read_means(self, duration_s: float, span_s: float) -> HoldMeans | None:
        """``_read`` for a span the bench gives as means over ``span_s`` (``WindowMeans``):
        taken only if the supervisor can tell from the bounds on its samples that none of them
        would warn or alarm (``Supervisor.clear_of``); else ``None`` and nothing moved."""
        assert isinstance(self._bench, WindowMeans)
        self._control.poll()
        if self._control.requested == "abort":
            raise _Aborted
        means = self._bench.read_means(duration_s, span_s, self._supervisor.clear_of)
        if means is not None:
            self._supervisor.passed(means.t_end_s)
            self._last_block = None  # no sample of the bench's present: the next step reads one
        return means

    def _check_resolution(self, block: SampleBlock) -> None:
        """Once, at the first block (which gives the DC voltage): a warning event per channel
        whose resolution is coarse for the sequence (``sequences.resolution``)."""
        self._resolution_checked = True
        if not isinstance(self._bench, Resolution):
            return
        voltage = block.fresh_values("dc_voltage_v") if "dc_voltage_v" in block.channels else None
        dc_voltage_v = float(voltage.mean()) if voltage is not None and voltage.size else None
        if dc_voltage_v is not None and not (math.isfinite(dc_voltage_v) and dc_voltage_v > 0):
            dc_voltage_v = None
        for w in resolution_warnings(
            self._steps, self._bench.resolution, dc_voltage_v=dc_voltage_v
        ):
            self._event("info", f"resolution warning: {w.message}", {"resolution": w.to_dict()})

    def _blocks(self, total_s: float, block_s: float) -> Iterator[SampleBlock]:
        """Blocks covering ``total_s`` of bench time, each at most ``block_s`` long."""
        end = self._bench.time_s + total_s
        while True:
            remaining = end - self._bench.time_s
            if remaining <= 1e-9:
                return
            yield self._read(min(block_s, remaining))

    def _between_points(self) -> None:
        """Operator requests that take effect at a point boundary: stop and pause."""
        self._control.poll()
        req = self._control.requested
        if req == "abort":
            raise _Aborted
        if req == "stop":
            raise _Stopped
        if req != "pause":
            return
        self._control.paused(self._bench.time_s)
        held = self._bench.commands.drive_torque_nm.value
        self._bench.command(CommandUpdate(drive_torque_nm=Setpoint(0.0, UNLOAD_RAMP_NM_PER_S)))
        while True:
            # the bench stays supervised while paused; we wait for the operator, not the bench
            self._read(self._block_s)
            self._control.wait_for_change(self._block_s)
            self._control.poll()
            req = self._control.requested
            if req == "abort":
                raise _Aborted
            if req != "pause":
                break
        self._bench.command(CommandUpdate(drive_torque_nm=Setpoint(held, UNLOAD_RAMP_NM_PER_S)))
        self._control.resumed(self._bench.time_s)
        if req == "stop":
            raise _Stopped

    # --- records ------------------------------------------------------------------------------

    def _request_taken(self, request: str, reason: str) -> None:
        """The bench time at which the run took an operator's stop or abort (the safe stop
        starts here): the evidence of how fast it reacted."""
        self._ending_event(
            "info",
            f"{request} taken at {self._bench.time_s:.3f} s: {reason}",
            {"request": request, "reason": reason},
        )

    def _ending_event(self, kind: Any, message: str, data: dict[str, Any]) -> None:
        """An event of the run's ending: one the store cannot take (the database is gone) is
        logged, and the run still ends as it must (its reason carries the message)."""
        try:
            self._event(kind, message, data)
        except RecordingLost:
            log.warning("%s: %s event not recorded: %s", self._label, kind, message)

    def _event(self, kind: Any, message: str, data: dict[str, Any] | None = None) -> None:
        self._sink.event(EventRecord(self._bench.time_s, kind, message, data or {}))

    def _count_done(self, point: _PointState) -> None:
        self._points_done += 1
        self._executed_points += 1
        self._executed_bench_s += self._bench.time_s - point.t_start_s

    def _report_progress(
        self,
        label: str | None,
        *,
        thermal: dict[str, Any] | None = None,
        finishing: _PointState | None = None,
    ) -> None:
        """Progress: points done (with ``finishing``, the point about to be stored, counted),
        bench time, ETA (from the points executed so far; during a thermal hold, its own
        estimate to equilibrium plus the other points' if known)."""
        done, executed_n, executed_s = (
            self._points_done,
            self._executed_points,
            self._executed_bench_s,
        )
        if finishing is not None:
            done, executed_n = done + 1, executed_n + 1
            executed_s += self._bench.time_s - finishing.t_start_s
        remaining = self.points_total - done
        eta = executed_s / executed_n * remaining if executed_n else None
        if thermal is not None and thermal.get("eta_equilibrium_s") is not None:
            others = executed_s / executed_n * (remaining - 1) if executed_n else 0.0
            eta = float(thermal["eta_equilibrium_s"]) + others
        self._sink.progress(
            Progress(done, self.points_total, self._bench.time_s, eta, label, thermal)
        )

    def _require_point(self, step: object) -> _PointState:
        if self._point is None:
            raise StepFailed(f"{type(step).__name__} outside an operating point")
        return self._point

    # --- handlers -------------------------------------------------------------------------------

    def _begin_point(self, step: BeginPoint) -> None:
        self._point = _PointState(step, self._bench.time_s)
        self._report_progress(step.label)

    def _set_decoupling(self, step: SetDecoupling) -> None:
        self._bench.command(CommandUpdate(decoupling=step.mode))

    def _set_point(self, step: SetPoint) -> None:
        before = self._bench.commands
        self._bench.command(
            CommandUpdate(
                speed_rpm=KEEP
                if step.speed_rpm is None
                else Setpoint.of(step.speed_rpm, step.speed_ramp_rpm_per_s),
                drive_torque_nm=KEEP
                if step.torque_nm is None
                else Setpoint.of(step.torque_nm, step.torque_ramp_nm_per_s),
            )
        )
        ratings = self._bench.ratings
        targets = {
            "speed_cmd_rpm": (step.speed_rpm, before.speed_rpm.value, step.speed_ramp_rpm_per_s),
            "drive_torque_cmd_nm": (
                step.torque_nm,
                before.drive_torque_nm.value,
                step.torque_ramp_nm_per_s,
            ),
        }
        tolerance = {
            "speed_cmd_rpm": RAMP_DONE_FRACTION_OF_RATING * ratings.max_speed_rpm,
            "drive_torque_cmd_nm": RAMP_DONE_FRACTION_OF_RATING * ratings.max_torque_nm,
        }
        ramp_s = 0.0
        waiting: dict[str, float] = {}
        for channel, (target, old, rate) in targets.items():
            if target is None:
                continue
            waiting[channel] = target
            if rate:
                ramp_s = max(ramp_s, abs(target - old) / rate)
        deadline = self._bench.time_s + ramp_s + RAMP_MARGIN_S
        while waiting:
            block = self._read(self._block_s)
            for channel, target in list(waiting.items()):
                if channel not in block.channels:
                    del waiting[channel]  # this bench does not report the command: trust it
                elif abs(block.channels[channel][-1] - target) <= tolerance[channel]:
                    del waiting[channel]
            if waiting and self._bench.time_s > deadline:
                raise StepFailed(
                    f"set_point: commands {sorted(waiting)} did not reach their targets "
                    f"{waiting} within {ramp_s + RAMP_MARGIN_S:.1f} s of bench time"
                )

    def _watch(
        self, done: Callable[[SampleBlock], bool], block_s: float, min_s: float, max_s: float
    ) -> bool:
        """Feed blocks to ``done`` until it says so (not before ``min_s`` of bench time) or
        ``max_s`` has passed; True if it said so. Every block is judged, also before ``min_s``."""
        return self._watch_verdicts(lambda: done(self._read(block_s)), min_s, max_s)

    def _watch_verdicts(self, next_verdict: Callable[[], bool], min_s: float, max_s: float) -> bool:
        """``_watch`` with the reading in ``next_verdict`` (a block or a span of means)."""
        t0 = self._bench.time_s
        while True:
            verdict = next_verdict()
            elapsed = self._bench.time_s - t0
            if elapsed >= min_s and verdict:
                return True
            if elapsed >= max_s:
                return False

    def _wait_steady(self, step: WaitSteady) -> None:
        point = self._require_point(step)
        resolution = (
            {ch: r.step for ch, r in self._bench.resolution.items()}
            if isinstance(self._bench, Resolution)
            else None
        )
        detector = SteadyDetector(step.criteria, resolution=resolution)
        t0 = self._bench.time_s
        steady = self._watch(
            lambda block: detector.update(block).steady, self._block_s, step.min_s, step.max_s
        )
        settle_s = self._bench.time_s - point.t_start_s
        evidence = {
            "steady": detector.evidence(),
            "time_to_steady_s": settle_s if steady else None,
            "max_dwell_s": step.max_s,
            "time_saved_s": max(0.0, step.max_s - (self._bench.time_s - t0)) if steady else 0.0,
        }
        point.steady, point.settle_s = steady, settle_s
        point.evidence.update(evidence)
        verdict = "steady" if steady else f"not steady after {step.max_s:g} s"
        self._event(
            "steady", f"{point.begin.label}: {verdict}", {"point": point.begin.index, **evidence}
        )
        if not steady and step.on_timeout == "fail":
            raise StepFailed(
                f"{point.begin.label}: not steady within max_s={step.max_s:g} s "
                f"(wait_steady on_timeout=fail)"
            )

    def _measure(self, step: Measure) -> None:
        point = self._require_point(step)
        t0 = self._bench.time_s
        block = SampleBlock.concat(list(self._blocks(step.window_s, self._window_block_s)))
        settle = point.settle_s if math.isfinite(point.settle_s) else t0 - point.t_start_s
        self._emit_point(
            point,
            block,
            dict.fromkeys((*step.channels, "speed_rpm", "torque_nm")),
            settle_s=settle,
            measure_s=self._bench.time_s - t0,
            evidence=dict(point.evidence) or {"method": "none (no wait_steady before measure)"},
        )

    def _emit_point(
        self,
        point: _PointState,
        block: SampleBlock,
        channels: Iterable[str],
        *,
        settle_s: float,
        measure_s: float,
        evidence: dict[str, Any],
        identified: dict[str, Any] | None = None,
    ) -> None:
        """One point record from the samples of its measuring window (or capture)."""
        p_mech, p_elec, eta = powers(block)
        if self._efficiency_note is not None:  # said in every point, not only in the docs
            evidence = {**evidence, "efficiency": self._efficiency_note}
        resolution = self._bench.resolution if isinstance(self._bench, Resolution) else None
        if resolution is not None:
            evidence = {
                **evidence,
                "resolution": resolution_evidence(
                    resolution, block, p_mech_w=p_mech, p_elec_w=p_elec, efficiency=eta
                ),
            }
        u = point_uncertainty(
            block,
            sensors=self._bench.sensor_specs if isinstance(self._bench, DeclaredSensors) else None,
            resolution=resolution,
            p_mech_w=p_mech,
            p_elec_w=p_elec,
            efficiency=eta,
            t_h=self._bench.time_s / 3600.0,
        )
        evidence = {**evidence, "uncertainty": u}
        begin = point.begin
        record = PointRecord(
            index=begin.index,
            kind=begin.kind,
            label=begin.label,
            speed_target_rpm=begin.speed_rpm,
            torque_target_nm=begin.torque_nm,
            quadrant=begin.quadrant,
            stats=channel_stats(block, channels),
            p_mech_w=p_mech,
            p_mech_w_u95=_u95(u, "p_mech_w"),
            p_elec_w=p_elec,
            p_elec_w_u95=_u95(u, "p_elec_w"),
            loss_w=p_elec - p_mech,
            loss_w_u95=_u95(u, "loss_w"),
            efficiency=eta,
            efficiency_u95=_u95(u, "efficiency"),
            steady=bool(point.steady),
            settle_s=settle_s,
            measure_s=measure_s,
            t_start_s=point.t_start_s,
            t_end_s=self._bench.time_s,
            evidence=evidence,
            identified=identified,
        )
        # the progress with this point done comes before the point: a store that holds
        # progress commits it in the point's transaction (``DbSink(hold=True)``)
        self._report_progress(None, finishing=point)
        self._sink.point(record)
        point.recorded = True
        self._count_done(point)
        self._judge_plausibility(record, block)

    def _judge_plausibility(self, record: PointRecord, block: SampleBlock) -> None:
        """A warning event when the point disagrees with the calibration in force (judged over
        the span of the samples it was measured from)."""
        if self._plausibility is None:
            return
        span_s = float(block.t_s[-1] - block.t_s[0]) if len(block) > 1 else math.nan
        record = dataclasses.replace(record, measure_s=span_s)
        verdict = self._plausibility.judge(record, self._bench.commands.decoupling)
        if verdict is not None and verdict.drifted:
            data = {"point": record.index, "calibration": self._plausibility.calibration}
            self._event(
                "plausibility",
                verdict.message(record.label),
                {**data, "plausibility": verdict.data()},
            )

    def _hold(self, step: Hold) -> None:
        for _ in self._blocks(step.duration_s, self._hold_block_s):
            pass

    def _thermal_hold(self, step: ThermalHold) -> None:
        point = self._require_point(step)
        detector = ThermalEquilibrium(step.criteria)
        t0 = self._bench.time_s
        progress = ThermalProgress(step, t0)

        # means without samples (``features.WindowMeans``) when nothing else sees the blocks;
        # until the bench gives them (the shaft still settling), blocks short enough for the
        # simulator's prefix scan: a hold that reaches its fixed point never loads the modal
        # filters (``scipy.signal``)
        fast = isinstance(self._bench, WindowMeans) and self._on_block is None
        sample_block_s = min(self._hold_block_s, WINDOW_BLOCK_S) if fast else self._hold_block_s

        def judged(status: ThermalStatus) -> bool:
            if progress.due(self._bench.time_s):
                self._report_progress(point.begin.label, thermal=progress.of(status))
            return status.stop

        def next_verdict() -> bool:
            if fast and detector.takes_means:
                means = self._read_means(self._hold_block_s, step.criteria.sample_s)
                if means is not None:
                    channel = step.criteria.channel
                    return judged(
                        detector.update_means(means.t_s, means.means[channel], means.t_end_s)
                    )
            return judged(detector.update(self._read(sample_block_s)))

        try:
            reached = self._watch_verdicts(next_verdict, step.min_s, step.max_s)
        except Exception as exc:  # aborted, alarm, fault: the curve so far is kept
            self._keep_partial_thermal(point, detector, exc)
            raise
        thermal_evidence: dict[str, Any] = detector.evidence()
        evidence = {"thermal": thermal_evidence, "hold_s": self._bench.time_s - t0}
        point.evidence.update(evidence)
        point.steady = reached
        point.settle_s = self._bench.time_s - point.t_start_s
        curve = detector.trace()
        self._sink.trace(
            TraceRecord(
                name=f"thermal_{point.begin.index}",
                point_index=point.begin.index,
                columns=curve,
                metrics=thermal_evidence,
            )
        )
        verdict = "thermal equilibrium" if reached else f"no equilibrium within {step.max_s:g} s"
        self._event(
            "thermal", f"{point.begin.label}: {verdict}", {"point": point.begin.index, **evidence}
        )
        if not reached and step.on_timeout == "fail":
            raise StepFailed(f"{point.begin.label}: {verdict} (thermal_hold on_timeout=fail)")

    def _keep_partial_capture(
        self,
        step: StepResponse,
        point: _PointState,
        blocks: list[SampleBlock],
        t_step: float,
        exc: Exception,
    ) -> None:
        """A step response that did not end keeps its capture so far as ``<name>_partial``
        (time from the step, or from the capture's start if the step was not given yet)."""
        if isinstance(exc, RecordingLost) or not blocks:
            return
        trace = SampleBlock.concat(blocks)
        t0 = t_step if math.isfinite(t_step) else float(trace.t_s[0])
        metrics = {"partial": True, "ended_by": self._ended_by(exc), "stepped": t0 == t_step}
        try:
            self._sink.trace(
                TraceRecord(
                    f"{step.name}_partial",
                    point.begin.index,
                    _capture_columns(trace, t0),
                    metrics,
                )
            )
        except Exception:
            log.warning("%s: the partial capture was not recorded", self._label)

    def _ended_by(self, exc: Exception) -> str:
        """What ended a step early, in words (for a partial trace)."""
        if isinstance(exc, _Aborted):
            return self._control.reason or "aborted"
        if isinstance(exc, LimitAlarm):
            return str(exc)
        if isinstance(exc, BenchFault):
            return f"bench fault: {exc}"
        return type(exc).__name__

    def _keep_partial_thermal(
        self, point: _PointState, detector: ThermalEquilibrium, exc: Exception
    ) -> None:
        """A hold that did not end keeps its curve so far, as ``thermal_<i>_partial`` with
        what ended it (an abort at 3,700 s keeps its heat-up curve). Never raises: the run is
        ending already, and a store that is gone cannot take it anyway."""
        if isinstance(exc, RecordingLost) or detector.status.t_s != detector.status.t_s:
            return  # the store is gone, or not one sample was read (t_s is NaN)
        metrics = {**detector.evidence(), "partial": True, "ended_by": self._ended_by(exc)}
        try:
            self._sink.trace(
                TraceRecord(
                    name=f"thermal_{point.begin.index}_partial",
                    point_index=point.begin.index,
                    columns=detector.trace(),
                    metrics=metrics,
                )
            )
        except Exception:
            log.warning("%s: the partial thermal curve was not recorded", self._label)

    def _cooldown(self, step: Cooldown) -> None:
        block = self._last_block if self._last_block is not None else self._read(self._block_s)
        if step.channel not in block.channels:
            raise StepFailed(f"cooldown: the bench does not report channel {step.channel!r}")
        temp = float(block.channels[step.channel][-1])
        if temp <= step.above_c:
            return
        self._event(
            "cooldown",
            f"{step.channel} {temp:.1f} C above {step.above_c:g} C: "
            f"zero torque until below {step.below_c:g} C",
            {"channel": step.channel, "value_c": temp},
        )
        self._bench.command(CommandUpdate(drive_torque_nm=Setpoint(0.0, UNLOAD_RAMP_NM_PER_S)))
        t0 = self._bench.time_s
        while temp > step.below_c:
            if self._bench.time_s - t0 > step.max_s:
                raise StepFailed(
                    f"cooldown: {step.channel} still {temp:.1f} C after "
                    f"max_s={step.max_s:g} s (limit below_c={step.below_c:g} C)"
                )
            block = self._read(self._hold_block_s)
            temp = float(block.channels[step.channel].mean())
        self._event(
            "cooldown",
            f"{step.channel} {temp:.1f} C: cooled down in {self._bench.time_s - t0:.0f} s",
            {"channel": step.channel, "value_c": temp},
        )

    def _step_response(self, step: StepResponse) -> None:
        point = self._require_point(step)
        t_start = self._bench.time_s
        blocks: list[SampleBlock] = []
        t_step = math.nan
        try:
            blocks.extend(self._blocks(step.pre_s, self._block_s))
            t_step = self._bench.time_s
            if step.kind == "torque":  # Fig. 5: the speed's answer to a drive torque step
                self._bench.command(CommandUpdate(drive_torque_nm=Setpoint.step(step.to_value)))
                watched, unit = "speed_rpm", "rpm"
            else:  # Fig. 6: the shaft torque's answer to a speed step
                self._bench.command(CommandUpdate(speed_rpm=Setpoint.step(step.to_value)))
                watched, unit = "torque_nm", "nm"
            blocks.extend(self._blocks(step.capture_s, self._block_s))
        except Exception as exc:  # aborted, alarm, fault: the capture so far is kept
            self._keep_partial_capture(step, point, blocks, t_step, exc)
            raise
        trace = SampleBlock.concat(blocks)
        metrics = step_metrics(trace.t_s, trace.channels[watched], t_step, step.band, unit)
        after = trace.t_s > t_step
        metrics.update(
            {
                # the shaft torque's swing after the step (identify_and_tune compares it)
                "shaft_torque_p2p_nm": float(np.ptp(trace.channels["torque_nm"][after]))
                if after.any()
                else math.nan,
                "watched": watched,
                "kind": step.kind,
                f"from_{'nm' if step.kind == 'torque' else 'rpm'}": step.from_value,
                f"to_{'nm' if step.kind == 'torque' else 'rpm'}": step.to_value,
                "decoupling": self._bench.commands.decoupling,
            }
        )
        columns = _capture_columns(trace, t_step)
        self._sink.trace(TraceRecord(step.name, point.begin.index, columns, metrics))
        settle = point.settle_s if math.isfinite(point.settle_s) else t_start - point.t_start_s
        self._emit_point(
            point,
            trace,
            ("speed_rpm", "torque_nm"),
            settle_s=settle,
            measure_s=self._bench.time_s - t_start,
            evidence={"step_response": metrics, **point.evidence},
        )

    def _identify(self, step: Identify) -> None:
        """Run the excitation (``sequences.identification``) on the bench's clock, then fit
        (``service.engine.identify``); the point's record carries the result."""
        point = self._require_point(step)
        t0 = self._bench.time_s
        run = identification.run_excitation(step, self._bench, self._blocks, self._block_s)
        try:
            identified = identification.fit(step, run)
        except identification.IdentificationError as exc:
            raise StepFailed(f"{point.begin.label}: {exc}") from exc
        self.identified = identified
        self._sink.trace(
            TraceRecord(step.name, point.begin.index, identification.trace_columns(run), identified)
        )
        self._event("info", identification.summary(identified), {"identified": identified})
        self._emit_point(
            point,
            run.block,
            ("speed_rpm", "torque_nm"),
            settle_s=0.0,
            measure_s=self._bench.time_s - t0,
            evidence={"identify": {"duration_s": step.duration_s, "block_s": step.block_s}},
            identified=identified,
        )

    def _tune_decoupler(self, step: TuneDecoupler) -> None:
        """The decoupler's estimates (eq. 12) from this run's last identification."""
        if self.identified is None:
            raise StepFailed("tune_decoupler: no identify step has run before it in this run")
        try:
            applied = identification.apply_to_decoupler(self._bench, self.identified)
        except identification.IdentificationError as exc:
            raise StepFailed(f"tune_decoupler: {exc}") from exc
        self._event(
            "info",
            "decoupler tuned from the identification: "
            + ", ".join(f"{k} = {v:.5g}" for k, v in applied.items()),
            {"decoupler_estimates": applied},
        )


def _capture_columns(trace: SampleBlock, t0: float) -> dict[str, list[float]]:
    """A step response's trace columns: time from ``t0`` (the step), then the channels."""
    columns = {"t_s": (trace.t_s - t0).tolist()}
    for name in ("speed_rpm", "torque_nm", "speed_cmd_rpm", "drive_torque_cmd_nm"):
        if name in trace.channels:
            columns[name] = trace.channels[name].tolist()
    return columns


def _u95(uncertainty: dict[str, Any], quantity: str) -> float:
    """A quantity's expanded uncertainty from ``evidence["uncertainty"]`` (NaN: undefined)."""
    value = uncertainty[quantity]["u95"]
    return math.nan if value is None else float(value)
