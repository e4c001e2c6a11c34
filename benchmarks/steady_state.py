"""Steady-state detection on the simulated bench: detector vs oracle vs a fixed dwell.

Runs ``sequences/library/efficiency_map.yaml`` (105 points) on ``SimulatedBench`` four ways,
each from a fresh bench with the same seed:

(a) ``detector``: the engine as shipped (``Runner`` and its ``wait_steady`` handler, which uses
    ``SteadyDetector(criteria)`` on the measured channels).
(b) ``oracle``: the same expanded steps, but every ``wait_steady`` decides with
    ``SteadyDetector(criteria, source="truth")``: the same criteria on the noise-free signals.
(c) ``fixed``: every ``wait_steady`` replaced by a 20 s ``hold``.
(d) ``textbook``: for comparison, ``combined`` as it was before the R-test's memory was bounded
    by the window (the textbook R filters, unbounded memory, and the window test, both required).

In (a), (b) and (d) an oracle fed the same blocks looks over the decider's shoulder: at each
decision, were the *true* signals steady (the oracle's window test on ``block.truth``,
``SteadyStatus.window_steady``)? A "no" is a false-steady point. All four then measure with the
sequence's measuring window. Printed: total bench time (to the end of the last measurement),
waiting time, the ratios detector/oracle and fixed/detector, the largest and mean error of the
measured efficiency against ``sim.true_efficiency`` at the commanded speed and drive torque and
the measured mean winding temperature (and the part of it left with the noise taken away, and
the noise's expected standard deviation), and the number of false-steady points, for each seed,
then the worst over the seeds against the goals of issue 3.

    .venv/bin/python benchmarks/steady_state.py [--seeds 0 1 2] [--fixed-dwell-s 20]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sequences import expand, load_sequence
from sequences.steps import BeginPoint, Hold, Measure, SteadyCriteria, Step, WaitSteady
from service.bench.port import RPM_TO_RAD_S, SampleBlock
from service.bench.simulated import SimulatedBench
from service.engine.records import MemorySink, PointRecord
from service.engine.runner import Runner, StepFailed
from service.engine.steady import SteadyDetector
from sim import SimParams, true_efficiency

ROOT = Path(__file__).resolve().parents[1]
SEQUENCE = ROOT / "sequences" / "library" / "efficiency_map.yaml"

#: goals of issue 3 ("Performance and quality")
GOAL_DETECTOR_OVER_ORACLE = 1.25
GOAL_FIXED_OVER_DETECTOR = 4.0
GOAL_EFFICIENCY_ERROR_PP = 0.1
#: the simulated bench's sample interval
SAMPLE_S = 1e-3


class CapturingRunner(Runner):
    """The shipped runner, keeping the blocks of every measuring window (to compute the
    efficiency of the true signals over the same window)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._capture: list[SampleBlock] | None = None
        self.windows: dict[int, SampleBlock] = {}

    def _read(self, duration_s: float) -> SampleBlock:
        block = super()._read(duration_s)
        if self._capture is not None:
            self._capture.append(block)
        return block

    def _measure(self, step: Measure) -> None:
        self._capture = []
        try:
            super()._measure(step)
        finally:
            blocks, self._capture = self._capture, None
        self.windows[self._require_point(step).begin.index] = SampleBlock.concat(blocks)


Judges = Callable[[SteadyCriteria], list[SteadyDetector]]


def oracle_judges(criteria: SteadyCriteria) -> list[SteadyDetector]:
    """The oracle: the same criteria on the noise-free signals."""
    return [SteadyDetector(criteria, source="truth")]


def textbook_judges(criteria: SteadyCriteria) -> list[SteadyDetector]:
    """``combined`` as it was before its R-test's memory was bounded by the window: the textbook
    R filters (``r_test``, unbounded memory) and the window test, both required."""
    return [
        SteadyDetector(dataclasses.replace(criteria, method="r_test")),
        SteadyDetector(dataclasses.replace(criteria, method="slope")),
    ]


class ShadowedRunner(CapturingRunner):
    """The shipped runner; an oracle watches every block of every ``wait_steady``.

    With ``judges=None`` the decision is the runner's own handler (``super()._wait_steady``);
    otherwise ``judges(criteria)`` decide, all of them steady, exactly as the handler does it (the
    first block past ``min_s`` that is steady, or ``max_s``). Either way ``_read`` also feeds the
    blocks of the wait to ``SteadyDetector(criteria, source="truth")``; after the decision its
    ``window_steady`` says whether the true signals met the criteria at that moment.
    """

    def __init__(self, *args: Any, judges: Judges | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._judges = judges
        self._shadow: SteadyDetector | None = None
        self.true_steady_at_decision: dict[int, bool] = {}

    def _read(self, duration_s: float) -> SampleBlock:
        block = super()._read(duration_s)
        if self._shadow is not None:
            self._shadow.update(block)
        return block

    def _wait_steady(self, step: WaitSteady) -> None:
        shadow = self._shadow = SteadyDetector(step.criteria, source="truth")
        try:
            if self._judges is None:
                super()._wait_steady(step)
            else:
                self._judged_wait(step, self._judges(step.criteria))
        finally:
            self._shadow = None
        point = self._require_point(step)
        if point.steady:
            self.true_steady_at_decision[point.begin.index] = shadow.status.window_steady

    def _judged_wait(self, step: WaitSteady, judges: list[SteadyDetector]) -> None:
        point = self._require_point(step)
        t0 = self._bench.time_s
        steady = False
        while True:
            block = self._read(self._block_s)
            verdicts = [j.update(block).steady for j in judges]
            elapsed = self._bench.time_s - t0
            if elapsed >= step.min_s and all(verdicts):
                steady = True
                break
            if elapsed >= step.max_s:
                break
        point.steady = steady
        point.settle_s = self._bench.time_s - point.t_start_s
        point.evidence.update({"steady": judges[0].evidence()})
        if not steady and step.on_timeout == "fail":
            raise StepFailed(f"{point.begin.label}: not steady within {step.max_s:g} s")


@dataclass(frozen=True)
class PointError:
    """One point's efficiency against the simulator's truth, in percentage points."""

    label: str
    error_pp: float  # |measured - true steady-state efficiency|
    settling_pp: float  # the same for the noise-free signals over the same window
    noise_sigma_pp: float  # standard deviation expected from the sensor noise alone


@dataclass
class RunResult:
    how: str
    wall_s: float
    bench_s: float  # bench time at the end of the last measurement
    wait_s: float  # sum over points of the time from reaching the set point to measuring
    points: list[PointRecord]
    not_steady: int
    false_steady: int | None  # None: not judged (oracle and fixed dwell)
    errors: list[PointError] = field(default_factory=list)

    @property
    def worst(self) -> PointError:
        return max(self.errors, key=lambda e: e.error_pp)

    def max_pp(self, attr: str = "error_pp") -> float:
        return max(float(getattr(e, attr)) for e in self.errors)

    def mean_pp(self) -> float:
        return statistics.fmean(e.error_pp for e in self.errors)

    def p_noise_exceeds(self, limit_pp: float) -> float:
        """Probability that the sensor noise alone puts some point beyond ``limit_pp``."""
        p_ok = 1.0
        for e in self.errors:
            p_ok *= 1.0 - math.erfc(limit_pp / (e.noise_sigma_pp * math.sqrt(2.0)))
        return 1.0 - p_ok


def what_if(
    steps: Sequence[Step],
    *,
    r_critical: float | None = None,
    steady_window_s: float | None = None,
    min_s: float | None = None,
    measure_window_s: float | None = None,
) -> list[Step]:
    """The same steps with some of the sequence's settings overridden (``None``: as shipped)."""
    out: list[Step] = []
    for s in steps:
        if isinstance(s, WaitSteady):
            c = s.criteria
            c = dataclasses.replace(
                c,
                r_critical=c.r_critical if r_critical is None else r_critical,
                window_s=c.window_s if steady_window_s is None else steady_window_s,
            )
            s = dataclasses.replace(s, criteria=c, min_s=s.min_s if min_s is None else min_s)
        elif isinstance(s, Measure) and measure_window_s is not None:
            s = dataclasses.replace(s, window_s=measure_window_s)
        out.append(s)
    return out


def fixed_dwell(steps: Sequence[Step], dwell_s: float) -> list[Step]:
    """The same steps with every ``wait_steady`` replaced by a ``hold`` of ``dwell_s``."""
    return [Hold(duration_s=dwell_s) if isinstance(s, WaitSteady) else s for s in steps]


def _eta(p_mech_w: float, p_elec_w: float) -> float:
    return p_mech_w / p_elec_w if p_mech_w > 0 else p_elec_w / p_mech_w


def point_errors(
    params: SimParams, points: list[PointRecord], windows: dict[int, SampleBlock]
) -> list[PointError]:
    """Each point with a defined efficiency against ``sim.true_efficiency`` at the commanded
    speed and drive torque and the measured mean winding temperature (the temperature the copper
    loss had, on average, over the window).

    ``settling_pp`` applies the engine's formula to the noise-free signals of the same window: what
    is left when the sensor noise is taken away (a point measured before it settled shows here).
    ``noise_sigma_pp`` propagates the per-sample noise of torque, speed, voltage and current
    through the window means: ``var(mean(x y)) = (y^2 s_x^2 + x^2 s_y^2) / n``.
    """
    out = []
    for p in points:
        if not math.isfinite(p.efficiency):
            continue
        assert p.speed_target_rpm is not None and p.torque_target_nm is not None
        eta_true = float(
            true_efficiency(
                params, p.speed_target_rpm, p.torque_target_nm, p.mean("winding_temp_c")
            )
        )
        w = windows[p.index].truth
        omega = w["speed_rpm"] * RPM_TO_RAD_S
        p_mech = float(np.mean(w["torque_nm"] * omega))
        p_elec = float(np.mean(w["dc_voltage_v"] * w["dc_current_a"]))
        n = w["speed_rpm"].size
        t, om = float(np.mean(w["torque_nm"])), float(np.mean(omega))
        v, i = float(np.mean(w["dc_voltage_v"])), float(np.mean(w["dc_current_a"]))
        s_om = params.noise_speed_rpm * RPM_TO_RAD_S
        var_mech = (om**2 * params.noise_torque_nm**2 + t**2 * s_om**2) / n
        var_elec = (i**2 * params.noise_voltage_v**2 + v**2 * params.noise_current_a**2) / n
        rel = math.sqrt(var_mech / p_mech**2 + var_elec / p_elec**2)
        out.append(
            PointError(
                label=p.label,
                error_pp=abs(p.efficiency - eta_true) * 100.0,
                settling_pp=abs(_eta(p_mech, p_elec) - eta_true) * 100.0,
                noise_sigma_pp=eta_true * rel * 100.0,
            )
        )
    return out


JUDGES: dict[str, Judges | None] = {
    "detector": None,  # the runner's own wait_steady handler, as shipped
    "oracle": oracle_judges,
    "textbook": textbook_judges,
}


def run(how: str, steps: list[Step], seed: int) -> RunResult:
    bench = SimulatedBench("sim-bench", seed=seed)
    sink = MemorySink()
    runner: CapturingRunner
    if how == "fixed":
        runner = CapturingRunner(bench, steps, sink)
    else:
        runner = ShadowedRunner(bench, steps, sink, judges=JUDGES[how])
    t0 = time.perf_counter()
    with bench:
        outcome = runner.run()
    wall = time.perf_counter() - t0
    if outcome.points_done != outcome.points_total:
        raise SystemExit(f"{how}: run ended {outcome.state.value}: {outcome.reason}")
    points = list(sink.points)
    if how == "fixed":
        wait = sum(s.duration_s for s in steps if isinstance(s, Hold))
    else:
        wait = sum(p.settle_s - _ramp_s(p) for p in points)
    false_steady = None
    if isinstance(runner, ShadowedRunner):
        false_steady = sum(not ok for ok in runner.true_steady_at_decision.values())
    return RunResult(
        how=how,
        wall_s=wall,
        bench_s=max(p.t_end_s for p in points),
        wait_s=wait,
        points=points,
        not_steady=sum(not p.steady for p in points) if how != "fixed" else 0,
        false_steady=false_steady,
        errors=point_errors(bench.params, points, runner.windows),
    )


def _ramp_s(p: PointRecord) -> float:
    """Bench time from the point's start until its set point was reached (the first sample the
    steady detector saw, one sample after it)."""
    ev = p.evidence.get("steady", {})
    t = ev.get("t_start_s") if isinstance(ev, dict) else None
    return float(t) - SAMPLE_S - p.t_start_s if t is not None else 0.0


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--fixed-dwell-s", type=float, default=20.0)
    what = ap.add_argument_group("what if (override the sequence's settings; default: as shipped)")
    what.add_argument("--r-critical", type=float)
    what.add_argument("--steady-window-s", type=float)
    what.add_argument("--min-s", type=float)
    what.add_argument("--measure-window-s", type=float)
    args = ap.parse_args(argv)

    sequence = load_sequence(SEQUENCE)
    steps = what_if(
        list(expand(sequence, SimulatedBench("ratings").ratings)),
        r_critical=args.r_critical,
        steady_window_s=args.steady_window_s,
        min_s=args.min_s,
        measure_window_s=args.measure_window_s,
    )
    n_points = sum(isinstance(s, BeginPoint) for s in steps)
    waits = [s for s in steps if isinstance(s, WaitSteady)]
    measures = [s for s in steps if isinstance(s, Measure)]
    crit = waits[0].criteria
    print(
        f"{SEQUENCE.relative_to(ROOT)}: {n_points} points; measuring window "
        f"{measures[0].window_s:g} s; fixed dwell {args.fixed_dwell_s:g} s"
    )
    print(
        f"steady: method {crit.method}, window {crit.window_s:g} s, min_s {waits[0].min_s:g} s, "
        f"max_s {waits[0].max_s:g} s, r_critical {crit.r_critical:g}, r_sample "
        f"{crit.r_sample_s:g} s; "
        + ", ".join(
            f"{c.channel} (slope {c.max_slope_per_s:g}/s, band {c.band:g})" for c in crit.channels
        )
    )
    print(
        "columns: bench = bench time to the end of the last measurement; wait = set point "
        "reached -> measuring;\n  eta = |measured - true| efficiency (percentage points); "
        "settled = the same for the noise-free\n  signals of the window; sigma = expected noise "
        "std of the worst point; false = steady while the truth was not"
    )
    print()
    head = (
        f"{'seed':>4} {'how':<8} {'bench s':>8} {'wait s':>7} {'wait/pt':>7} {'wall s':>6} "
        f"{'eta max':>8} {'eta mean':>8} {'settled':>8} {'sigma':>6} {'not st.':>7} "
        f"{'false':>5}  worst point"
    )
    print(head)
    print("-" * (len(head) + 14))
    summary: list[dict[str, float]] = []
    for seed in args.seeds:
        res = {
            "detector": run("detector", steps, seed),
            "oracle": run("oracle", steps, seed),
            "textbook": run("textbook", steps, seed),
            "fixed": run("fixed", fixed_dwell(steps, args.fixed_dwell_s), seed),
        }
        for r in res.values():
            fs = "-" if r.false_steady is None else str(r.false_steady)
            w = r.worst
            print(
                f"{seed:>4} {r.how:<8} {r.bench_s:8.1f} {r.wait_s:7.1f} "
                f"{r.wait_s / len(r.points):7.2f} {r.wall_s:6.2f} {r.max_pp():8.3f} "
                f"{r.mean_pp():8.4f} {r.max_pp('settling_pp'):8.4f} "
                f"{r.max_pp('noise_sigma_pp'):6.3f} {r.not_steady:>7} {fs:>5}  "
                f"{w.label} ({w.error_pp / w.noise_sigma_pp:.1f} sigma)"
            )
        d, o, f, tb = res["detector"], res["oracle"], res["fixed"], res["textbook"]
        ratios = {
            "det_over_oracle": d.bench_s / o.bench_s,
            "det_over_oracle_wait": d.wait_s / o.wait_s,
            "fixed_over_det": f.bench_s / d.bench_s,
            "eta_max_pp": d.max_pp(),
            "false_steady": float(d.false_steady or 0),
            "not_steady": float(d.not_steady),
        }
        summary.append(ratios)
        p_exceed = d.p_noise_exceeds(GOAL_EFFICIENCY_ERROR_PP)
        print(
            f"{seed:>4} ratios   detector/oracle {ratios['det_over_oracle']:.3f} (waiting alone "
            f"{ratios['det_over_oracle_wait']:.3f}), fixed/detector {ratios['fixed_over_det']:.2f}"
            f", textbook/detector {tb.bench_s / d.bench_s:.3f} (waiting alone "
            f"{tb.wait_s / d.wait_s:.2f}); P(noise alone puts a point beyond "
            f"{GOAL_EFFICIENCY_ERROR_PP:g} pp) {100 * p_exceed:.2f} %"
        )
        print()
    checks = [
        (
            "detector/oracle bench time",
            max(s["det_over_oracle"] for s in summary),
            "<=",
            GOAL_DETECTOR_OVER_ORACLE,
        ),
        (
            "fixed/detector bench time",
            min(s["fixed_over_det"] for s in summary),
            ">=",
            GOAL_FIXED_OVER_DETECTOR,
        ),
        (
            "detector efficiency error (pp)",
            max(s["eta_max_pp"] for s in summary),
            "<=",
            GOAL_EFFICIENCY_ERROR_PP,
        ),
        ("false-steady points", max(s["false_steady"] for s in summary), "<=", 0.0),
        ("points not steady by max_s", max(s["not_steady"] for s in summary), "<=", 0.0),
    ]
    print(f"worst over seeds {' '.join(map(str, args.seeds))}:")
    ok_all = True
    for name, value, op, goal in checks:
        ok = value <= goal if op == "<=" else value >= goal
        ok_all &= ok
        print(f"  {name:<32} {value:8.3f}   goal {op} {goal:g}   {'met' if ok else 'NOT MET'}")
    return 0 if ok_all else 1


if __name__ == "__main__":
    sys.exit(main())
