"""From a sequence document to the list of expanded steps, checking every commanded point.

``walk(sequence, ratings)`` walks the document once, keeping the commanded state (speed,
torque, their ramps, the decoupling mode), and groups the expanded steps into operating points:

* ``set_point`` opens a point (kind ``setpoint``); ``thermal_hold`` with its own speed/torque
  opens one of kind ``thermal``; ``step_response`` is a point of kind ``step``; an
  ``efficiency_map`` is one point per grid point (kind ``map``) plus its reference points (kind
  ``reference``).
* ``wait_steady``, ``measure``, ``hold`` and a bare ``thermal_hold`` belong to the open point. A
  ``measure`` (or ``wait_steady`` / bare ``thermal_hold``) after the point's measurement opens a new
  point at the same commands, so that every point yields at most one measured record.
* ``set_decoupling`` and ``hold`` before the first point are set-up; a ``set_decoupling`` inside
  an unmeasured point stays there; otherwise it applies from the next point.

Every point is self-contained, so that a resumed run (set-up, then the first point without a
committed result) drives the bench to the same commands as an uninterrupted one: a point's
``SetPoint`` carries both speed and torque (the values in force, with the ramps they were set
with), and its ``SetDecoupling`` follows its ``BeginPoint`` whenever its mode differs from the
set-up mode or from the previous point's.

The walk also collects every error (``ErrorDetail``, from ``sequences.checks``) instead of
stopping at the first, and the efficiency-map points clipped to the envelope. An efficiency map's
points come from ``sequences.efficiency_map``. ``compile_sequence`` (``sequences.compiler``) turns
a walk without errors into a ``Plan``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from sequences import defaults
from sequences.checks import check_limits, commanded_fields, point_errors, steady_errors
from sequences.efficiency_map import expand_map, point_label
from sequences.envelope import Envelope, Quantity, RatingsLike
from sequences.errors import ErrorDetail
from sequences.grid import ClippedPoint
from sequences.identification import corners, design, duration_s
from sequences.models import (
    EfficiencyMapStep,
    HoldStep,
    IdentifyStep,
    MeasureStep,
    Sequence,
    SetDecouplingStep,
    SetPointStep,
    StepResponseStep,
    ThermalHoldStep,
    TuneDecouplerStep,
    WaitSteadyStep,
)
from sequences.plan import PlannedPoint
from sequences.steps import (
    BeginPoint,
    DecouplingMode,
    Hold,
    Identify,
    PointKind,
    Quadrant,
    SetDecoupling,
    SetPoint,
    Step,
    StepResponse,
    ThermalCriteria,
    ThermalHold,
    TuneDecoupler,
)


def quadrant_of(speed_rpm: float, torque_nm: float) -> Quadrant | None:
    """Motoring when torque and speed have the same sign, generating when opposite."""
    p = speed_rpm * torque_nm
    if p > 0:
        return "motoring"
    if p < 0:
        return "generating"
    return None


@dataclass(frozen=True)
class Walk:
    """What one walk of a document found: the expansion, and every problem on the way."""

    steps: tuple[Step, ...]
    points: tuple[PlannedPoint, ...]
    clipped: tuple[ClippedPoint, ...]
    errors: tuple[ErrorDetail, ...]
    #: each ThermalHold's ``estimate_s`` from the document, in the order of the steps
    thermal_estimates_s: tuple[float | None, ...]


@dataclass
class _State:
    speed_rpm: float = 0.0
    torque_nm: float = 0.0
    speed_ramp: float | None = None
    torque_ramp: float | None = None
    mode: DecouplingMode = "none"


@dataclass
class _Draft:
    kind: PointKind
    label: str
    auto_label: bool
    speed_rpm: float
    torque_nm: float
    mode: DecouplingMode  # in force when the point begins
    end_mode: DecouplingMode  # in force when it ends
    source: int
    steps: list[Step] = field(default_factory=list)
    measured: bool = False
    open: bool = True


class _Planner:
    def __init__(self, sequence: Sequence, ratings: RatingsLike) -> None:
        self.seq = sequence
        self.env = Envelope.of(ratings, sequence.limits)
        self.state = _State()
        self.setup: list[Step] = []
        self.drafts: list[_Draft] = []
        self.clipped: list[ClippedPoint] = []
        self.thermal_estimates_s: list[float | None] = []
        self.errors: list[ErrorDetail] = check_limits(ratings, sequence.limits)
        self.errors += steady_errors(None, None, defaults.merge_steady(sequence.steady), "steady")
        self.handlers: dict[type, Callable[[int, Any], None]] = {
            SetPointStep: self._set_point,
            SetDecouplingStep: self._set_decoupling,
            WaitSteadyStep: self._wait_steady,
            MeasureStep: self._measure,
            HoldStep: self._hold,
            ThermalHoldStep: self._thermal_hold,
            EfficiencyMapStep: self._efficiency_map,
            StepResponseStep: self._step_response,
            IdentifyStep: self._identify,
            TuneDecouplerStep: self._tune_decoupler,
        }

    # --- points --------------------------------------------------------------------------------

    @property
    def current(self) -> _Draft | None:
        return self.drafts[-1] if self.drafts else None

    def _open(self, kind: PointKind, label: str | None, source: int) -> _Draft:
        self._close()
        st = self.state
        d = _Draft(
            kind=kind,
            label=label or point_label(st.speed_rpm, st.torque_nm),
            auto_label=label is None,
            speed_rpm=st.speed_rpm,
            torque_nm=st.torque_nm,
            mode=st.mode,
            end_mode=st.mode,
            source=source,
        )
        self.drafts.append(d)
        return d

    def _close(self) -> None:
        if self.current is not None:
            self.current.open = False

    def _unmeasured(self) -> _Draft | None:
        d = self.current
        return d if d is not None and d.open and not d.measured else None

    def _setpoint(self) -> SetPoint:
        """The commands in force, both of them, with the ramps they were set with."""
        st = self.state
        return SetPoint(
            speed_rpm=st.speed_rpm,
            torque_nm=st.torque_nm,
            speed_ramp_rpm_per_s=st.speed_ramp,
            torque_ramp_nm_per_s=st.torque_ramp,
        )

    def _command(
        self,
        speed_rpm: float | None,
        torque_nm: float | None,
        speed_ramp: float | None,
        torque_ramp: float | None,
    ) -> None:
        st = self.state
        if speed_rpm is not None:
            st.speed_rpm, st.speed_ramp = float(speed_rpm) + 0.0, speed_ramp
        if torque_nm is not None:
            st.torque_nm, st.torque_ramp = float(torque_nm) + 0.0, torque_ramp

    def _check_point(
        self,
        i: int,
        step_type: str,
        fields: dict[Quantity, str | None],
        loc_prefix: tuple[str | int, ...] = (),
        point: tuple[float, float] | None = None,
    ) -> None:
        speed, torque = point if point is not None else (self.state.speed_rpm, self.state.torque_nm)
        self.errors += point_errors(self.env, i, step_type, speed, torque, fields, loc_prefix)

    # --- document steps ------------------------------------------------------------------------

    def _set_point(self, i: int, s: SetPointStep) -> None:
        self._command(s.speed_rpm, s.torque_nm, s.speed_ramp_rpm_per_s, s.torque_ramp_nm_per_s)
        self._check_point(
            i,
            s.type,
            commanded_fields(
                "speed_rpm" if s.speed_rpm is not None else None,
                "torque_nm" if s.torque_nm is not None else None,
            ),
        )
        d = self._open("setpoint", s.label, i)
        d.steps.append(self._setpoint())

    def _set_decoupling(self, i: int, s: SetDecouplingStep) -> None:
        d = self._unmeasured()
        self.state.mode = s.mode
        if not self.drafts:
            self.setup.append(SetDecoupling(s.mode))
        elif d is not None:
            d.steps.append(SetDecoupling(s.mode))
            d.end_mode = s.mode
        else:
            self._close()

    def _point_for_wait(self, i: int, label: str | None) -> _Draft:
        d = self._unmeasured()
        if d is None:
            d = self._open("setpoint", label, i)
            d.steps.append(self._setpoint())
        return d

    def _wait_steady(self, i: int, s: WaitSteadyStep) -> None:
        merged = defaults.merge_steady(self.seq.steady, s)
        self.errors += steady_errors(i, s.type, merged, "")
        self._point_for_wait(i, s.label).steps.append(defaults.wait_steady(merged))

    def _measure(self, i: int, s: MeasureStep) -> None:
        d = self._point_for_wait(i, s.label)
        d.steps.append(defaults.measure(defaults.merge_measure(self.seq.measure, s)))
        d.measured = True
        if s.label and d.auto_label:
            d.label, d.auto_label = s.label, False

    def _hold(self, i: int, s: HoldStep) -> None:
        hold = Hold(duration_s=float(s.duration_s))
        d = self.current
        if d is None:
            self.setup.append(hold)
        else:
            d.steps.append(hold)

    def _thermal_hold(self, i: int, s: ThermalHoldStep) -> None:
        hold = ThermalHold(
            criteria=ThermalCriteria(
                channel=s.channel,
                interval_s=float(s.interval_s),
                max_gradient_k_per_h=float(s.max_gradient_k_per_h),
                stop_on_prediction=s.stop_on_prediction,
                prediction_tolerance_k=float(s.prediction_tolerance_k),
                sample_s=float(s.sample_s),
            ),
            min_s=float(s.min_s),
            max_s=float(s.max_s),
            on_timeout=s.on_timeout,
        )
        own = s.speed_rpm is not None or s.torque_nm is not None
        d = None if own else self._unmeasured()
        if d is None:
            if own:
                self._command(
                    s.speed_rpm, s.torque_nm, s.speed_ramp_rpm_per_s, s.torque_ramp_nm_per_s
                )
                self._check_point(
                    i,
                    s.type,
                    commanded_fields(
                        "speed_rpm" if s.speed_rpm is not None else None,
                        "torque_nm" if s.torque_nm is not None else None,
                    ),
                )
            d = self._open("thermal", s.label, i)
            d.steps.append(self._setpoint())
        d.kind = "thermal"
        if s.label and d.auto_label:
            d.label, d.auto_label = s.label, False
        d.steps.append(hold)
        self.thermal_estimates_s.append(s.estimate_s)

    def _step_response(self, i: int, s: StepResponseStep) -> None:
        (n0, t0), (n1, t1) = s.start_point(), s.end_point()
        if s.kind == "torque":
            start, end = (
                commanded_fields("speed_rpm", "torque_from_nm"),
                commanded_fields(None, "torque_to_nm"),
            )
            values, const, unit = (t0, t1), f"at {n0:g} rpm", "N m"
            band = float(s.band_rpm)
        else:
            start, end = (
                commanded_fields("speed_from_rpm", "torque_nm"),
                commanded_fields("speed_to_rpm", None),
            )
            values, const, unit = (n0, n1), f"at {t0:g} N m", "rpm"
            band = float(s.band_nm)
        self._check_point(i, s.type, start, point=(n0, t0))
        self._check_point(i, s.type, end, point=(n1, t1))
        self._command(n0, t0, s.speed_ramp_rpm_per_s, s.torque_ramp_nm_per_s)
        label = s.label or (
            f"{s.kind} step {values[0]:g} -> {values[1]:g} {unit} {const} "
            f"(decoupling {self.state.mode})"
        )
        d = self._open("step", label, i)
        d.steps.append(self._setpoint())
        if s.settle:
            merged = defaults.merge_steady(self.seq.steady, s.steady)
            self.errors += steady_errors(i, s.type, merged, "steady")
            d.steps.append(defaults.wait_steady(merged))
        d.steps.append(
            StepResponse(
                name=label,
                kind=s.kind,
                from_value=values[0],
                to_value=values[1],
                pre_s=float(s.pre_s),
                capture_s=float(s.capture_s),
                band=band,
            )
        )
        # the step itself is a step (no ramp); a later point that keeps a value reuses the ramp
        self._command(n1, t1, s.speed_ramp_rpm_per_s, s.torque_ramp_nm_per_s)
        self._close()

    def _identify(self, i: int, s: IdentifyStep) -> None:
        """A point of its own, without decoupling (the dynamometer's torque is then its speed
        regulator's output); the next point sets the sequence's mode again."""
        for speed, torque, speed_field, torque_field in corners(s):
            self._check_point(
                i,
                s.type,
                {"speed": speed_field, "torque": torque_field, "power": torque_field},
                point=(speed, torque),
            )
        segments = design(s, self.state.speed_rpm)
        label = s.label or "identify J, B" + (
            f" at +-{', '.join(f'{n:g}' for n in s.speeds_rpm)} rpm"
        )
        d = self._open("identify", label, i)
        d.steps.append(SetDecoupling("none"))
        d.end_mode = "none"
        d.steps.append(
            Identify(
                name=label,
                segments=segments,
                duration_s=duration_s(segments, float(s.settle_s)),
                block_s=float(s.block_s),
                ringing_span_s=float(s.ringing_span_s),
                guard_s=float(s.guard_s),
            )
        )
        last = next(g.speed_rpm for g in reversed(segments) if g.speed_rpm is not None)
        self._command(last, 0.0, s.approach_ramp_rpm_per_s, None)
        self._close()

    def _tune_decoupler(self, i: int, s: TuneDecouplerStep) -> None:
        """At the end of the point before it (an ``identify``'s, typically): the decoupler is
        tuned from there on. Needs an ``identify`` earlier in the sequence."""
        if not any(isinstance(st, Identify) for d in self.drafts for st in d.steps):
            self.errors.append(
                ErrorDetail(
                    type="no_identify",
                    msg=f"steps[{i}] ({s.type}): no identify step before it to take the "
                    "estimates from",
                    loc=("steps", i),
                    step=i,
                )
            )
            return
        assert self.current is not None
        self.current.steps.append(TuneDecoupler())

    def _efficiency_map(self, i: int, s: EfficiencyMapStep) -> None:
        self._close()
        m = expand_map(i, s, self.env, self.seq.steady, self.seq.measure)
        self.clipped += m.clipped
        self.errors += m.errors
        for v in m.visits:
            self._command(v.speed_rpm, v.torque_nm, s.speed_ramp_rpm_per_s, s.torque_ramp_nm_per_s)
            d = self._open(v.kind, v.label, i)
            d.steps += [*m.before, self._setpoint(), *m.after]
            d.measured = True
        self._close()

    # --- result --------------------------------------------------------------------------------

    def run(self) -> Walk:
        for i, step in enumerate(self.seq.steps):
            self.handlers[type(step)](i, step)
        setup_mode = self.drafts[0].mode if self.drafts else self.state.mode
        steps: list[Step] = list(self.setup)
        if not any(isinstance(s, SetDecoupling) for s in steps):
            steps.insert(0, SetDecoupling(setup_mode))
        points: list[PlannedPoint] = []
        previous_end = setup_mode
        for index, d in enumerate(self.drafts):
            begin = BeginPoint(
                index=index,
                kind=d.kind,
                label=d.label,
                speed_rpm=d.speed_rpm,
                torque_nm=d.torque_nm,
                quadrant=quadrant_of(d.speed_rpm, d.torque_nm),
            )
            steps.append(begin)
            if d.mode != setup_mode or d.mode != previous_end:
                steps.append(SetDecoupling(d.mode))
            steps += d.steps
            previous_end = d.end_mode
            points.append(PlannedPoint(begin, d.source, d.mode))
        return Walk(
            tuple(steps),
            tuple(points),
            tuple(self.clipped),
            tuple(self.errors),
            tuple(self.thermal_estimates_s),
        )


def walk(sequence: Sequence, ratings: RatingsLike) -> Walk:
    """Expand ``sequence`` against ``ratings`` and collect every error (nothing is raised)."""
    return _Planner(sequence, ratings).run()
