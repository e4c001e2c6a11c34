"""Thermal equilibrium on the simulated bench: ``sequences/library/temperature_rise.yaml``.

Runs the sequence (1500 rpm, 25 N m from ambient until the IEC 60034-1 criterion holds: at most
2 K/h from straight-line fits over two successive 900 s intervals) with the shipped ``Runner``.
Two shadows watch the same blocks of the ``thermal_hold``:

* ``ThermalEquilibrium(criteria)`` on the measured channel: the runner's own detector, repeated
  (its decision time is checked against the one the runner recorded), to follow the
  extrapolation of the final temperature fit by fit;
* ``ThermalEquilibrium(criteria)`` on the simulator's noise-free winding temperature
  (``block.truth``): when the 2 K/h rule holds on the true curve, with the same intervals on the
  same clock;
* ``MarginRule``, a what-if that is not the engine's criterion: the same rule on the measured
  channel with each gradient's uncertainty added (``|gradient| + 2 standard errors <= limit``).

After the runner's decision (recorded as it was) the script keeps holding until the true rule
and the what-if have held too, to say how early or late each decision was.

Printed per seed: the bench time at which equilibrium was declared and when the rule first held
on the true curve (the goal: never earlier), the true gradients at the declaration, the final
winding temperature against the analytic steady state of the thermal network
(``sim.steady_state``), and the extrapolation: time of the first valid prediction, its error,
and the error of the latest prediction by 2.5 housing time constants (``c_h * r_ha``; goal
within 1 K).

    .venv/bin/python benchmarks/thermal_hold.py [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sequences import expand, load_sequence
from sequences.steps import BeginPoint, SetPoint, ThermalCriteria, ThermalHold
from service.bench.port import SampleBlock
from service.bench.simulated import SimulatedBench
from service.engine.records import MemorySink
from service.engine.runner import Runner
from service.engine.stats import BinMeans
from service.engine.thermal import ThermalEquilibrium, ThermalStatus
from sim import steady_state

ROOT = Path(__file__).resolve().parents[1]
SEQUENCE = ROOT / "sequences" / "library" / "temperature_rise.yaml"

#: goals of issue 3: prediction within this of the analytic final value by this many housing
#: time constants
GOAL_PREDICTION_K = 1.0
GOAL_HOUSING_TAUS = 2.5
#: at most this much bench time is held beyond an early declaration to find the true rule's time
EXTRA_HOLD_MAX_S = 1800.0
#: the what-if criterion: gradient plus this many standard errors at most the limit
MARGIN_SE = 2.0


@dataclass(frozen=True)
class Fit:
    """One prediction of the final temperature, as the hold's detector had it."""

    elapsed_s: float  # since the start of the hold
    final_c: float
    uncertainty_k: float
    valid: bool


@dataclass
class Shadow:
    measured: ThermalEquilibrium
    truth: ThermalEquilibrium
    t_start_s: float = math.nan
    fits: list[Fit] = field(default_factory=list)
    truth_rule_s: float | None = None  # first bench time the rule held on the true curve
    truth_at_decision: ThermalStatus | None = None
    extra_s: float = 0.0  # held beyond the runner's decision to find truth_rule_s
    measured_end_s: float = math.nan
    margin: MarginRule | None = None


class MarginRule:
    """What-if, not the engine's criterion: the IEC rule with the gradients' uncertainty, at
    most the limit after adding ``k`` standard errors of each line's slope (from its residuals).

    Fed the same blocks of the measured channel, decimated to means over ``sample_s`` as
    ``ThermalEquilibrium`` does, judged with the same two intervals at each block's end.
    """

    def __init__(self, criteria: ThermalCriteria, k: float = 2.0) -> None:
        self.criteria = criteria
        self.k = k
        self._bins = BinMeans(criteria.sample_s, 1)
        self._t: list[float] = []
        self._y: list[float] = []
        self._t0 = math.nan
        self.t_rule_s: float | None = None

    def update(self, block: SampleBlock) -> None:
        if math.isnan(self._t0):
            self._t0 = float(block.t_s[0])
        tm, ym = self._bins.push(block.t_s, block.channels[self.criteria.channel][None, :])
        self._t.extend(tm.tolist())
        self._y.extend(ym[0].tolist())
        c = self.criteria
        t_end = float(block.t_s[-1])
        if self.t_rule_s is not None or t_end - self._t0 < 2.0 * c.interval_s - c.sample_s:
            return
        t, y = np.asarray(self._t), np.asarray(self._y)
        i0 = int(np.searchsorted(t, t_end - 2.0 * c.interval_s, side="right"))
        i1 = int(np.searchsorted(t, t_end - c.interval_s, side="right"))
        worst = max(self._bound(t[i0:i1], y[i0:i1]), self._bound(t[i1:], y[i1:]))
        if worst <= c.max_gradient_k_per_h:
            self.t_rule_s = t_end

    def _bound(self, t: NDArray[np.float64], y: NDArray[np.float64]) -> float:
        """|slope| + k standard errors, K/h."""
        tc = t - t.mean()
        s_tt = float(tc @ tc)
        slope = float(tc @ (y - y.mean())) / s_tt
        resid = y - y.mean() - slope * tc
        se = math.sqrt(float(resid @ resid) / (t.size - 2) / s_tt)
        return (abs(slope) + self.k * se) * 3600.0


class ShadowedRunner(Runner):
    """The shipped runner; the blocks of every ``thermal_hold`` also go to two shadows."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._shadow: Shadow | None = None
        self.shadows: list[Shadow] = []

    def _read(self, duration_s: float) -> SampleBlock:
        block = super()._read(duration_s)
        sh = self._shadow
        if sh is not None:
            if math.isnan(sh.t_start_s):
                sh.t_start_s = float(block.t_s[0])
            if sh.measured.t_decision_s is None:
                before = sh.measured.fits_done
                st = sh.measured.update(block)
                if sh.measured.fits_done != before:
                    p = st.prediction
                    sh.fits.append(Fit(p.t_s - sh.t_start_s, p.final_c, p.uncertainty_k, p.valid))
                sh.measured_end_s = block.t_end_s
            if sh.margin is not None:
                sh.margin.update(block)
            name = sh.truth.criteria.channel
            truth = sh.truth.update(SampleBlock(block.t_s, {name: block.truth[name]}))
            if sh.truth_at_decision is None and sh.measured.t_decision_s is not None:
                sh.truth_at_decision = truth
            if truth.equilibrium and sh.truth_rule_s is None:
                sh.truth_rule_s = truth.t_s
        return block

    def _thermal_hold(self, step: ThermalHold) -> None:
        # the truth's shadow only judges the gradients: no exponential fits
        sh = self._shadow = Shadow(
            ThermalEquilibrium(step.criteria),
            ThermalEquilibrium(step.criteria, fit_every_s=math.inf),
            margin=MarginRule(step.criteria, k=MARGIN_SE),
        )
        try:
            super()._thermal_hold(step)
            # Declared before the rule held on the true curve (or before the what-if rule)? Then
            # keep holding (after the runner's decision, which is recorded) until it does, to
            # say how early it was.
            t_end = self._bench.time_s + EXTRA_HOLD_MAX_S
            while self._bench.time_s < t_end and (
                sh.truth_rule_s is None or (sh.margin is not None and sh.margin.t_rule_s is None)
            ):
                self._read(self._hold_block_s)
                sh.extra_s = self._bench.time_s - sh.measured_end_s
        finally:
            self.shadows.append(sh)
            self._shadow = None


def _fmt_grad(g: tuple[float, float] | None) -> str:
    return "n/a" if g is None else f"{g[0]:.4f} / {g[1]:.4f} K/h"


def run(seed: int) -> dict[str, float]:
    seq = load_sequence(SEQUENCE)
    bench = SimulatedBench("sim-thermal", seed=seed)
    steps = list(expand(seq, bench.ratings))
    hold = next(s for s in steps if isinstance(s, ThermalHold))
    sp = next(s for s in steps if isinstance(s, SetPoint))
    begin = next(s for s in steps if isinstance(s, BeginPoint))
    assert sp.speed_rpm is not None and sp.torque_nm is not None
    sink = MemorySink()
    # the shadows see every sample block: a block observer keeps the hold on samples (without
    # one the runner takes the bench's window means, which no shadow would see)
    runner = ShadowedRunner(bench, steps, sink, on_block=lambda block: None)
    t0 = time.perf_counter()
    with bench:
        outcome = runner.run()
    wall_s = time.perf_counter() - t0
    if outcome.points_done != outcome.points_total:
        raise SystemExit(f"run ended {outcome.state.value}: {outcome.reason}")
    (sh,) = runner.shadows
    (point,) = sink.points
    ev = point.evidence["thermal"]
    p = bench.params
    analytic = steady_state(p, sp.speed_rpm, sp.torque_nm, decoupling="p12").winding_temp_c
    tau_h_s = p.c_h * p.r_ha
    by_s = GOAL_HOUSING_TAUS * tau_h_s

    declared_s = ev["t_decision_s"]
    hold_start = sh.t_start_s
    assert sh.measured.t_decision_s == declared_s, "the shadow detector disagrees with the runner"
    st = sh.measured.status
    truth_st = sh.truth_at_decision
    assert truth_st is not None
    valid = [f for f in sh.fits if f.valid]
    first_valid = valid[0] if valid else None
    upto = [f for f in sh.fits if f.elapsed_s <= by_s]
    at_goal = upto[-1] if upto else None
    # from when on every later prediction stayed within the goal
    settled_from = None
    for f in reversed(sh.fits):
        if abs(f.final_c - analytic) > GOAL_PREDICTION_K:
            break
        settled_from = f.elapsed_s
    never_early = sh.truth_rule_s is not None and declared_s >= sh.truth_rule_s
    t_true_end = float(truth_st.temp_c)

    print(f"seed {seed}: {begin.label}; hold started at {hold_start:.1f} s bench time")
    print(
        f"  equilibrium declared at {declared_s:.1f} s bench time ({declared_s - hold_start:.0f} s"
        f" into the hold; wall {wall_s:.2f} s for {outcome.bench_time_s:.0f} s of bench time)"
    )
    if sh.truth_rule_s is not None:
        late = declared_s - sh.truth_rule_s
        print(
            f"  2 K/h rule on the true curve first held at {sh.truth_rule_s:.1f} s: declared "
            f"{abs(late):.1f} s {'after' if late >= 0 else 'BEFORE'} it"
            f" (the script held on {sh.extra_s:.0f} s past the declaration for these checks)"
        )
    else:
        print(
            f"  2 K/h rule on the true curve did NOT hold within {EXTRA_HOLD_MAX_S:g} s of the "
            "declaration"
        )
    mr = sh.margin.t_rule_s if sh.margin is not None else None
    if mr is not None:
        rel = f"{mr - sh.truth_rule_s:+.1f} s" if sh.truth_rule_s is not None else "n/a"
        print(
            f"  what if |gradient| + {MARGIN_SE:g} standard errors <= the limit: {mr:.1f} s "
            f"({mr - declared_s:+.1f} s against the declaration, {rel} against the true rule)"
        )
    print(
        f"  gradients at the declaration: measured {_fmt_grad(st.gradients_k_per_h)}, "
        f"true {_fmt_grad(truth_st.gradients_k_per_h)} "
        f"(limit {hold.criteria.max_gradient_k_per_h:g})"
    )
    print(
        f"  winding temperature: measured mean after the hold {point.mean('winding_temp_c'):.3f} C,"
        f" true at the declaration {t_true_end:.3f} C, analytic steady state {analytic:.3f} C "
        f"({t_true_end - analytic:+.3f} K: the criterion stops short of the final value)"
    )
    if first_valid is not None:
        print(
            f"  first valid prediction {first_valid.elapsed_s:.0f} s into the hold: "
            f"{first_valid.final_c:.3f} C ({first_valid.final_c - analytic:+.3f} K, uncertainty "
            f"{first_valid.uncertainty_k:.3f} K)"
        )
    else:
        print("  no valid prediction during the hold")
    if at_goal is not None:
        print(
            f"  by {GOAL_HOUSING_TAUS:g} housing time constants ({by_s:.0f} s; c_h r_ha = "
            f"{tau_h_s:.0f} s): prediction of {at_goal.elapsed_s:.0f} s {at_goal.final_c:.3f} C "
            f"({at_goal.final_c - analytic:+.3f} K, valid {at_goal.valid})"
        )
    last = sh.fits[-1] if sh.fits else None
    if last is not None:
        print(
            f"  last prediction ({last.elapsed_s:.0f} s): {last.final_c:.3f} C "
            f"({last.final_c - analytic:+.4f} K); within {GOAL_PREDICTION_K:g} K from "
            f"{settled_from:.0f} s on ({len(sh.fits)} fits)"
            if settled_from is not None
            else f"  last prediction ({last.elapsed_s:.0f} s): {last.final_c:.3f} C"
        )
    at_goal_err = abs(at_goal.final_c - analytic) if at_goal is not None else math.inf
    return {
        "margin_late_s": (mr - sh.truth_rule_s)
        if mr is not None and sh.truth_rule_s is not None
        else math.nan,
        "margin_cost_s": (mr - declared_s) if mr is not None else math.nan,
        "never_early": float(never_early),
        "early_by_s": (sh.truth_rule_s - declared_s) if sh.truth_rule_s is not None else math.inf,
        "at_goal_err_k": at_goal_err if at_goal is not None and at_goal.valid else math.inf,
        "first_valid_s": first_valid.elapsed_s if first_valid else math.inf,
        "wall_s": wall_s,
    }


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = ap.parse_args(argv)
    results = []
    for seed in args.seeds:
        results.append(run(seed))
        print()
    never_early = all(r["never_early"] for r in results)
    worst_err = max(r["at_goal_err_k"] for r in results)
    print(f"over seeds {' '.join(map(str, args.seeds))}:")
    print(
        f"  equilibrium never declared before the 2 K/h rule held on the true curve: "
        f"{'met' if never_early else 'NOT MET'}"
        + ("" if never_early else f" (worst: {max(r['early_by_s'] for r in results):.1f} s early)")
    )
    ok_pred = worst_err <= GOAL_PREDICTION_K
    print(
        f"  valid prediction within {GOAL_PREDICTION_K:g} K by {GOAL_HOUSING_TAUS:g} housing time "
        f"constants: worst {worst_err:.3f} K   {'met' if ok_pred else 'NOT MET'}"
    )
    print(
        f"  what-if criterion (|gradient| + {MARGIN_SE:g} SE <= limit): after the true rule by "
        f"{min(r['margin_late_s'] for r in results):+.1f} to "
        f"{max(r['margin_late_s'] for r in results):+.1f} s, later than the shipped criterion by "
        f"{min(r['margin_cost_s'] for r in results):+.1f} to "
        f"{max(r['margin_cost_s'] for r in results):+.1f} s"
    )
    print(
        f"  first valid prediction: {min(r['first_valid_s'] for r in results):.0f}-"
        f"{max(r['first_valid_s'] for r in results):.0f} s into the hold"
    )
    return 0 if never_early and ok_pred else 1


if __name__ == "__main__":
    sys.exit(main())
