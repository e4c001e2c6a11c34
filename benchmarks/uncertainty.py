"""Does the stated u95 of efficiency cover the true error, and is it honest (not padded)?

Runs the shipped ``sequences/library/efficiency_map.yaml`` on ``SimulatedBench`` for each seed.
The bench declares its sensors (``service.bench.simulated.DEFAULT_SIM_SENSORS``: the bounds a
data sheet or certificate states); the plant's actual sensor errors (``SimParams``: offsets,
gain errors, drifts of the torque transducer and the DC channels) are drawn per seed uniformly
within those bounds, as a calibration certificate promises. Each point's measured efficiency is
compared with the true efficiency over its measuring window: the simulator's truth
(``SimBlock.truth``: ``p_mech_w``, ``p_elec_w``, noise- and error-free) averaged over the same
samples, by the one efficiency rule (``sim.efficiency``).

Printed per seed and over all: the coverage (the share of points with ``|error| <= u95``), the
median u95, the median ``|error|`` and their ratio. Goals (issue 13): coverage >= 95 %, median
ratio <= 3.

    .venv/bin/python benchmarks/uncertainty.py [--seeds 0 1 2 3 4 5 6 7 8 9] [--sequence NAME]
        [--param ripple_amp_nm=0.5]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from service import sequencing
from service.bench.port import SampleBlock, efficiency
from service.bench.simulated import DEFAULT_SIM_SENSORS, ERROR_FIELDS, SimulatedBench
from service.engine.execute import execute
from service.engine.records import MemorySink, PointRecord
from sim.params import SimParams

ROOT = Path(__file__).resolve().parents[1]
SEQUENCE = "efficiency_map"
GOAL_COVERAGE = 0.95
GOAL_RATIO = 3.0


def drawn_errors(seed: int) -> dict[str, float]:
    """The plant's sensor errors for ``seed``: each uniform within its declared bound."""
    rng = np.random.default_rng(1000 + seed)
    out: dict[str, float] = {}
    for name, (channel, term) in ERROR_FIELDS.items():
        bound = float(getattr(DEFAULT_SIM_SENSORS[channel], term))
        out[name] = float(rng.uniform(-bound, bound))
    return out


class TruthRecorder:
    """Keeps the true powers of every block the engine reads (``execute(on_block=...)``)."""

    def __init__(self) -> None:
        self._t: list[np.ndarray] = []
        self._pm: list[np.ndarray] = []
        self._pe: list[np.ndarray] = []

    def __call__(self, block: SampleBlock) -> None:
        self._t.append(np.asarray(block.t_s))
        self._pm.append(np.asarray(block.truth["p_mech_w"]))
        self._pe.append(np.asarray(block.truth["p_elec_w"]))

    def true_efficiency(self, p: PointRecord) -> float:
        """The true efficiency over the point's measuring window ``(t_end - measure_s, t_end]``."""
        t = np.concatenate(self._t)
        inside = (t > p.t_end_s - p.measure_s + 1e-9) & (t <= p.t_end_s + 1e-9)
        pm = float(np.concatenate(self._pm)[inside].mean())
        pe = float(np.concatenate(self._pe)[inside].mean())
        return float(efficiency(pm, pe))


def one_seed(
    seed: int, sequence: str = SEQUENCE, extra: dict[str, float] | None = None
) -> list[tuple[float, float]]:
    """(u95, |error|) of every point with a defined efficiency; ``extra``: more ``SimParams``
    (a torque ripple, say), the same for every seed."""
    errors = drawn_errors(seed)
    params = SimParams.from_mapping({**errors, **(extra or {})})
    recorder = TruthRecorder()
    sink = MemorySink()
    with SimulatedBench(params=params, seed=seed) as bench:
        compiled = sequencing.compile_document(sequencing.library_document(sequence), bench.ratings)
        outcome = execute(bench, compiled.plan, sink, on_block=recorder, label=sequence)
    if outcome.state != "completed":
        raise SystemExit(f"seed {seed}: the run ended {outcome.state}: {outcome.reason}")
    out: list[tuple[float, float]] = []
    for p in sink.points:
        if not (math.isfinite(p.efficiency) and math.isfinite(p.efficiency_u95)):
            continue
        out.append((p.efficiency_u95, abs(p.efficiency - recorder.true_efficiency(p))))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    ap.add_argument(
        "--sequence",
        default=SEQUENCE,
        help="a shipped sequence (efficiency_map_4q: both quadrants)",
    )
    ap.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="another simulator parameter for every seed, e.g. ripple_amp_nm=0.5",
    )
    args = ap.parse_args(argv)
    extra = {k: float(v) for k, v in (p.split("=", 1) for p in args.param)}
    rows: list[tuple[float, float]] = []
    print(
        f"{'seed':>4} {'points':>6} {'coverage':>9} {'med u95 pp':>10} {'med |err| pp':>12} ratio"
    )
    started = time.perf_counter()
    for seed in args.seeds:
        got = one_seed(seed, args.sequence, extra)
        rows += got
        u, e = [r[0] for r in got], [r[1] for r in got]
        cov = sum(ei <= ui for ui, ei in got) / len(got)
        mu, me = statistics.median(u), statistics.median(e)
        print(
            f"{seed:>4} {len(got):>6} {100 * cov:>8.1f}% {100 * mu:>10.4f} {100 * me:>12.4f} "
            f"{mu / me:5.2f}"
        )
    coverage = sum(e <= u for u, e in rows) / len(rows)
    med_u = statistics.median(r[0] for r in rows)
    med_e = statistics.median(r[1] for r in rows)
    ratio = med_u / med_e
    print(
        f"all  {len(rows):>6} {100 * coverage:>8.1f}% {100 * med_u:>10.4f} {100 * med_e:>12.4f} "
        f"{ratio:5.2f}   ({time.perf_counter() - started:.1f} s)"
    )
    ok_cov, ok_ratio = coverage >= GOAL_COVERAGE, ratio <= GOAL_RATIO
    print(
        f"coverage {100 * coverage:.1f} % (goal >= {100 * GOAL_COVERAGE:.0f} %): "
        f"{'met' if ok_cov else 'NOT met'}; median u95 / median |error| = {ratio:.2f} "
        f"(goal <= {GOAL_RATIO:g}): {'met' if ok_ratio else 'NOT met'}"
    )
    return 0 if ok_cov and ok_ratio else 1


if __name__ == "__main__":
    sys.exit(main())
