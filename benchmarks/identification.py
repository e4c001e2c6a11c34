"""Identification on the simulated bench (issue 11): ``identify`` recovers parameters it has
not seen.

The plant's mechanics are not the defaults (``UNSEEN``: other J_M, J_D, J_N, B_M, B_D and, where
the simulator has a compliant shaft, its stiffness and damping), and every realism effect the
simulator offers is switched on (``REALISM``: in-loop speed measurement with loop sampling,
filter, encoder and noise, transport delays, transducer offset; those the simulator does not
know are listed as not applied). For each seed the shipped engine runs one ``identify`` step
(its defaults) on a fresh bench; printed per seed: each estimate's error against the truth and
whether the truth lies inside the stated 95 % interval; then the goals:

* J_M, J_DN, B_M, B_D within 5 % in every seed, the resonance within 5 % where the shaft rings;
* the truth inside the 95 % interval in at least 19 of 20 seeds, per parameter.

    .venv/bin/python benchmarks/identification.py [--seeds 20] [--rigid] [--stiffness 2500]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from typing import Any

from sequences import compile_sequence, load_sequence
from service.bench.simulated import SimulatedBench
from service.engine.execute import execute
from service.engine.records import MemorySink
from sim import SimParams

#: mechanics the identification has not seen (the defaults: 0.042, 0.042, 0.013, 0.003, 0.005)
UNSEEN: dict[str, float] = {
    "j_m": 0.051,
    "j_d": 0.034,
    "j_n": 0.009,
    "b_m": 0.0041,
    "b_d": 0.0068,
}
#: the compliant shaft (where the simulator has one)
SHAFT: dict[str, float] = {"shaft_stiffness_nm_per_rad": 3600.0, "shaft_damping_nm_s_per_rad": 0.6}
#: the realistic plant: in-loop sensing, delays, transducer offset (where the simulator has them)
REALISM: dict[str, float] = {
    "loop_sample_s": 0.0005,
    "speed_meas_tau_s": 0.001,
    "encoder_counts_per_rev": 4096.0,
    "speed_meas_noise_rpm": 0.5,
    "delay_m_s": 0.001,
    "delay_d_s": 0.002,
    "torque_offset_nm": 0.3,
}
GOAL_REL = 0.05
GOAL_COVERED = 19  # of 20
SEQ = "name: identify\nversion: 1\nsteps:\n  - {type: identify}\n"
KEYS = ("j_m", "j_dn", "b_m", "b_d")


def plant(rigid: bool, stiffness: float | None = None) -> tuple[SimParams, list[str], list[str]]:
    """The benchmark's plant, and which realism parameters were applied / are unknown."""
    known = {f.name for f in dataclasses.fields(SimParams)}
    shaft = dict(SHAFT)
    if stiffness is not None:
        shaft["shaft_stiffness_nm_per_rad"] = stiffness
    wanted = {**REALISM, **({} if rigid else shaft)}
    applied = {k: v for k, v in wanted.items() if k in known}
    missing = sorted(set(wanted) - set(applied))
    return SimParams.from_mapping({**UNSEEN, **applied}), sorted(applied), missing


def truth(p: SimParams) -> dict[str, float]:
    out = {"j_m": p.j_m, "j_dn": p.j_d + p.j_n, "b_m": p.b_m, "b_d": p.b_d}
    k = getattr(p, "shaft_stiffness_nm_per_rad", None)
    if k:
        j_red = out["j_m"] * out["j_dn"] / (out["j_m"] + out["j_dn"])
        out["resonance_hz"] = math.sqrt(k / j_red) / (2 * math.pi)
    return out


def run_one(p: SimParams, seed: int) -> dict[str, Any]:
    bench = SimulatedBench("sim-id", p, seed=seed)
    sink = MemorySink()
    with bench:
        outcome = execute(bench, compile_sequence(load_sequence(SEQ), bench.ratings), sink)
    if outcome.state != "completed":
        raise SystemExit(f"seed {seed}: the identify run ended {outcome.state}: {outcome.reason}")
    ident = sink.points[-1].identified
    assert ident is not None
    return ident


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--rigid", action="store_true", help="no compliant shaft")
    ap.add_argument("--stiffness", type=float, help="shaft stiffness, N m/rad (default 3600)")
    args = ap.parse_args(argv)
    p, applied, missing = plant(args.rigid, args.stiffness)
    true = truth(p)
    print(f"plant: {UNSEEN}; realism applied: {applied or 'none'}")
    if missing:
        print(f"not in this simulator (not applied): {missing}")
    print("true: " + ", ".join(f"{k} = {v:.5g}" for k, v in true.items()))
    keys = [k for k in (*KEYS, "resonance_hz") if k in true]
    worst = dict.fromkeys(keys, 0.0)
    covered = dict.fromkeys(keys, 0)
    found = dict.fromkeys(keys, 0)
    t0 = time.monotonic()
    for seed in range(args.seeds):
        r = run_one(p, seed)
        cells = []
        for k in keys:
            if k not in r or not math.isfinite(r[k]):
                cells.append(f"{k} --")
                continue
            found[k] += 1
            err = r[k] / true[k] - 1.0
            lo, hi = r[f"{k}_ci95"]
            inside = lo <= true[k] <= hi
            covered[k] += inside
            worst[k] = max(worst[k], abs(err))
            cells.append(f"{k} {100 * err:+6.2f}% {'in ' if inside else 'OUT'}")
        print(f"seed {seed:2d}: " + "  ".join(cells) + f"  residual {r['residual_nm']:.3f} N m")
    wall = time.monotonic() - t0
    print(f"\n{args.seeds} seeds in {wall:.1f} s wall")
    ok = True
    for k in keys:
        need = math.ceil(GOAL_COVERED / 20 * args.seeds)
        good = found[k] == args.seeds and worst[k] <= GOAL_REL and covered[k] >= need
        ok &= good
        print(
            f"{k:13s} worst error {100 * worst[k]:5.2f} % (goal {100 * GOAL_REL:.0f} %), "
            f"truth inside the 95 % interval in {covered[k]}/{args.seeds} (goal >= {need}), "
            f"found in {found[k]}/{args.seeds}: {'ok' if good else 'MISSED'}"
        )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
