"""Real-time factor of the simulated test bed, block simulator against the per-sample reference.

Full model at 1 kHz: mechanics, P-norm decoupler (``full``: P12 and the P21 lead-lag), PI with
anti-windup, losses, two-node heat, sensor noise on. Two workloads:

(a) a one-hour hold at one operating point (ramped to from standstill, then held);
(b) the command profile of a 10 x 10 efficiency map (speed 200..2000 rpm x torque 5..50 N m,
    ramps 1000 rpm/s and 100 N m/s, 4 s dwell per point).

Both run with the block simulator (``sim.Simulator``) and with the straightforward per-sample loop
(``sim.reference.ReferenceSimulator``) in the same process. The reference is slow, so it runs the
map profile whole but only the first ``--ref-hold-s`` seconds of the hold; its real-time factor
is the simulated span over its wall time. Prints real-time factors and ratios.

    .venv/bin/python benchmarks/sim_speed.py [--ref-hold-s 60] [--repeat 5]
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from sim import SimParams, Simulator
from sim.reference import ReferenceSimulator

HOLD_S = 3600.0
SPEEDS_RPM = np.linspace(200.0, 2000.0, 10)
TORQUES_NM = np.linspace(5.0, 50.0, 10)
DWELL_S = 4.0
SPEED_RAMP_RPM_PER_S = 1000.0
TORQUE_RAMP_NM_PER_S = 100.0


def hold(sim: Simulator, duration_s: float, block_s: float) -> float:
    """Ramp from standstill to 1500 rpm / 30 N m, then hold; returns the simulated time."""
    sim.set_inputs(
        decoupling="full",
        speed_cmd_rpm=1500.0,
        drive_torque_cmd_nm=30.0,
        speed_ramp_rpm_per_s=SPEED_RAMP_RPM_PER_S,
        torque_ramp_nm_per_s=TORQUE_RAMP_NM_PER_S,
        enabled=True,
    )
    t = 0.0
    while t < duration_s - 1e-9:
        span = min(block_s, duration_s - t)
        sim.advance(span)
        t += span
    return t


def map_profile(sim: Simulator, block_s: float | None) -> float:
    """Ramp to every point of a 10 x 10 speed x torque grid and dwell there.

    ``block_s=None``: one ``advance`` per ramp and one per dwell (a caller that knows the
    profile); otherwise fixed blocks, as the engine reads them, until the ramps have finished
    and the dwell has passed. Returns the simulated time.
    """
    sim.set_inputs(
        decoupling="full",
        speed_ramp_rpm_per_s=SPEED_RAMP_RPM_PER_S,
        torque_ramp_nm_per_s=TORQUE_RAMP_NM_PER_S,
        enabled=True,
    )
    t = 0.0
    prev_speed = prev_torque = 0.0
    for speed in SPEEDS_RPM:
        for torque in TORQUES_NM:
            sim.set_inputs(speed_cmd_rpm=float(speed), drive_torque_cmd_nm=float(torque))
            if block_s is None:
                ramp_s = max(
                    abs(speed - prev_speed) / SPEED_RAMP_RPM_PER_S,
                    abs(torque - prev_torque) / TORQUE_RAMP_NM_PER_S,
                )
                ramp_s = math.ceil(ramp_s / sim.dt_s - 1e-9) * sim.dt_s
                sim.advance(ramp_s)
                sim.advance(DWELL_S)
                t += ramp_s + DWELL_S
                prev_speed, prev_torque = speed, torque
                continue
            dwell_s = 0.0
            while not sim.commands_settled or dwell_s < DWELL_S - 1e-9:
                sim.advance(block_s)
                t += block_s
                dwell_s = dwell_s + block_s if sim.commands_settled else 0.0
    return t


def hold_fresh(new: Callable[[], Simulator], block_s: float) -> float:
    return hold(new(), HOLD_S, block_s)


class Timing(NamedTuple):
    sim_s: float  # simulated seconds
    wall_s: float  # best wall-clock time over the repeats
    cpu_s: float  # best CPU time of this process over the repeats (one core, load-independent)


def timed(run: Callable[[], float], repeat: int) -> Timing:
    best_wall = best_cpu = float("inf")
    sim_s = 0.0
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        sim_s = run()
        best_wall = min(best_wall, time.perf_counter() - w0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return Timing(sim_s, best_wall, best_cpu)


def line(label: str, t: Timing) -> tuple[float, float]:
    """Print and return the real-time factors (wall, CPU)."""
    rtf_wall, rtf_cpu = t.sim_s / t.wall_s, t.sim_s / t.cpu_s
    print(
        f"    {label:<44} {t.sim_s:6.0f} s in {t.wall_s:7.3f} s wall ({t.cpu_s:7.3f} s CPU)"
        f" = {rtf_wall:8,.0f}x real time ({rtf_cpu:8,.0f}x on CPU time)"
    )
    return rtf_wall, rtf_cpu


def ratio(label: str, fast: tuple[float, float], ref: tuple[float, float]) -> None:
    print(
        f"    ratio block/reference, {label}: {fast[0] / ref[0]:,.0f}x wall, "
        f"{fast[1] / ref[1]:,.0f}x CPU"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--ref-hold-s", type=float, default=60.0, help="hold span of the reference")
    ap.add_argument("--repeat", type=int, default=5, help="best of N runs (block simulator)")
    args = ap.parse_args()
    p = SimParams()

    def new(cls: type[Simulator] = Simulator) -> Simulator:
        return cls(p, seed=1, noise=True)

    print("simulated test bed, full model at 1 kHz (noise on, decoupling full)")
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print("(a) one-hour hold at 1500 rpm / 30 N m (ramped to from standstill)")
    hold_rtf = {}
    for block in (60.0, 10.0, 1.0, 0.2):
        t = timed(functools.partial(hold_fresh, new, block), args.repeat)
        hold_rtf[block] = line(f"block simulator, advance({block:g} s)", t)
    t = timed(lambda: hold(new(ReferenceSimulator), args.ref_hold_s, 10.0), 1)
    ref_rtf = line(f"per-sample reference, first {args.ref_hold_s:g} s", t)
    ratio("advance(10 s)", hold_rtf[10.0], ref_rtf)
    ratio("advance(0.2 s)", hold_rtf[0.2], ref_rtf)

    print(f"(b) 10 x 10 efficiency-map command profile (ramps + {DWELL_S:g} s dwell per point)")
    map_seg = line(
        "block simulator, one advance per segment",
        timed(lambda: map_profile(new(), None), args.repeat),
    )
    map_02 = line(
        "block simulator, advance(0.2 s)", timed(lambda: map_profile(new(), 0.2), args.repeat)
    )
    ref = new(ReferenceSimulator)
    ref_rtf = line(
        "per-sample reference, one advance per segment", timed(lambda: map_profile(ref, None), 1)
    )
    ratio("per segment", map_seg, ref_rtf)
    ratio("advance(0.2 s)", map_02, ref_rtf)
    fast = new()
    map_profile(fast, None)
    print(
        f"    end state, block vs reference: speed {fast.state['omega']:.9f} vs "
        f"{ref.state['omega']:.9f} rad/s, winding {fast.winding_temp_c:.4f} vs "
        f"{ref.winding_temp_c:.4f} C"
    )
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
