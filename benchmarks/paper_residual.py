"""What explains the paper's Fig. 7 with P12: 32 r/min peak-to-peak and 13 ms regulation time?

The experiment (Siemens S120 bench, unidirectional decoupling P12) steps the drive torque "from
up to down"; the paper gives 211 -> 32 r/min peak-to-peak and 415 -> 13 ms regulation time, but
not the step, the speed, the band, the loop's gains or delays. This script runs the step
+26 -> -26 N m at 1000 r/min (noise off) on the default plant and on plants with each effect of
issue 11 (compliant shaft, transport delays, sampled and filtered speed measurement) and prints,
per case: the speed peak-to-peak, the regulation time for several band definitions (last exit
from +-5 and +-10 r/min, first return into +-5 r/min) and the band the speed holds from 13 ms
after the step on. Then the P12 residual per ms of dynamometer delay (against the open-loop
impulse) and the 0 -> 52 N m step with and without anti-windup after the decoupler.

    .venv/bin/python benchmarks/paper_residual.py
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from sim import SimParams, Simulator
from sim.analysis import band_held_after, first_return_s, step_metrics

SPEED_RPM = 1000.0
T_UP_NM, T_DOWN_NM = 26.0, -26.0
AT_S, DURATION_S = 0.1, 1.5
BENCH_DELAYS = {"delay_m_s": 0.001, "delay_d_s": 0.002}
SAMPLED = {"loop_sample_s": 0.001, "speed_meas_tau_s": 0.002, "encoder_counts_per_rev": 4096.0}


@dataclass(frozen=True)
class Case:
    label: str
    params: dict[str, Any]
    decoupling: str = "p12"


SHAFT = {"shaft_stiffness_nm_per_rad": 5000.0, "shaft_damping_nm_s_per_rad": 2.0}  # zeta 0.09

CASES = (
    Case("no decoupling, default plant", {}, "none"),
    Case("P12, default plant (rigid, no delay)", {}),
    Case("P12, equal lags tau_m = tau_d = 4 ms (Figs. 5/6)", {"tau_m_s": 0.004}),
    Case("P12, dyno delay 2 ms", {"delay_d_s": 0.002}),
    Case("P12, delays 1 ms drive / 2 ms dyno", BENCH_DELAYS),
    Case("P12, 1 ms loop, 2 ms filter, 4096 counts", SAMPLED),
    Case("P12, shaft 5000 N m/rad, undamped", {"shaft_stiffness_nm_per_rad": 5000.0}),
    Case("P12, shaft 5000 N m/rad, d = 2 N m s/rad", SHAFT),
    Case(
        "P12, shaft 2500 N m/rad, d = 2 N m s/rad",
        {"shaft_stiffness_nm_per_rad": 2500.0, "shaft_damping_nm_s_per_rad": 2.0},
    ),
    Case(
        "P12, shaft 5000 undamped + delays 1/2 ms",
        {"shaft_stiffness_nm_per_rad": 5000.0, **BENCH_DELAYS},
    ),
    Case("P12, shaft 5000 d 2 + delays 1/2 ms", {**SHAFT, **BENCH_DELAYS}),
    Case("P12, shaft 5000 d 2 + delays + sampled loop", {**SHAFT, **BENCH_DELAYS, **SAMPLED}),
    Case("P12, stiff PI kp 6 ki 300", {"kp": 6.0, "ki": 300.0}),
    Case(
        "P12, stiff PI + shaft 5000 d 2 + delays",
        {"kp": 6.0, "ki": 300.0, **SHAFT, **BENCH_DELAYS},
    ),
)


def run(case: Case, t_from: float = T_UP_NM, t_to: float = T_DOWN_NM) -> dict[str, float]:
    sim = Simulator(SimParams.from_mapping(case.params), noise=False)
    sim.settle(speed_rpm=SPEED_RPM, drive_torque_nm=t_from, decoupling=case.decoupling)
    sim.advance(AT_S)
    sim.set_inputs(drive_torque_cmd_nm=t_to)
    blk = sim.advance(DURATION_S - AT_S)
    t, speed = blk.t_s, blk.truth["speed_rpm"]
    t0 = AT_S
    m5 = step_metrics(t, speed, t0, reference=SPEED_RPM, band=5.0)
    m10 = step_metrics(t, speed, t0, reference=SPEED_RPM, band=10.0)
    tsh = step_metrics(t, blk.truth["torque_nm"], t0)
    after = t >= t0
    dev = abs(speed[after] - SPEED_RPM)
    return {
        "peak_ms": (t[after][dev.argmax()] - t0) * 1e3,
        "p2p_rpm": m5.peak_to_peak,
        "maxdev_rpm": m5.max_deviation,
        "reg5_ms": m5.regulation_time_s * 1e3,
        "reg10_ms": m10.regulation_time_s * 1e3,
        "ret5_ms": first_return_s(t, speed, t0, SPEED_RPM, 5.0) * 1e3,
        "band13_rpm": band_held_after(t, speed, t0, SPEED_RPM, 0.013),
        "tsh_p2p_nm": tsh.peak_to_peak,
    }


def main() -> None:
    print(
        f"torque step {T_UP_NM:+g} -> {T_DOWN_NM:+g} N m at {SPEED_RPM:g} r/min, noise off; "
        "paper Fig. 7: none 211 r/min / 415 ms, P12 32 r/min / 13 ms"
    )
    head = (
        f"{'case':<50} {'p2p':>7} {'peak':>6} {'reg+-5':>7} {'reg+-10':>7} {'ret+-5':>7} "
        f"{'band@13ms':>9} {'T_sh p2p':>8}"
    )
    print(head)
    print(f"{'':<50} {'r/min':>7} {'ms':>6} {'ms':>7} {'ms':>7} {'ms':>7} {'r/min':>9} {'N m':>8}")
    for case in CASES:
        r = run(case)
        print(
            f"{case.label:<50} {r['p2p_rpm']:7.1f} {r['peak_ms']:6.0f} {r['reg5_ms']:7.0f} "
            f"{r['reg10_ms']:7.0f} {r['ret5_ms']:7.0f} {r['band13_rpm']:9.1f} "
            f"{r['tsh_p2p_nm']:8.1f}"
        )
    print(
        "peak: time of the largest deviation; reg+-b: last exit from +-b r/min "
        "(sim.analysis.step_metrics);\nret+-5: first return into +-5 r/min; band@13ms: the band "
        "the speed holds from 13 ms after the step on"
    )
    delay_sweep()
    anti_windup()


def delay_sweep() -> None:
    """P12 residual per ms of dyno delay, against the open-loop impulse 52 N m x 1 ms / J."""
    per_ms = (T_UP_NM - T_DOWN_NM) * 1e-3 / SimParams().j_total * 60.0 / (2.0 * math.pi)
    print(f"\ndyno delay (same step, P12): open-loop impulse adds {per_ms:.2f} r/min per ms")
    print(f"{'delay_d_s':>10} {'p2p r/min':>10} {'max dev r/min':>14} {'reg+-5 ms':>10}")
    for d in (0.0, 0.001, 0.002, 0.005, 0.010):
        r = run(Case("", {"delay_d_s": d}))
        print(f"{d:10.3f} {r['p2p_rpm']:10.1f} {r['maxdev_rpm']:14.1f} {r['reg5_ms']:10.0f}")


def anti_windup() -> None:
    """0 -> 52 N m with P12: the dyno saturates after the decoupler (mu_c2 - 52 N m)."""
    print("\n0 -> 52 N m at 1000 r/min, P12: regulation time into +-5 r/min")
    for label, params in (
        ("anti-windup on the PI's limit only (default)", {}),
        ("t_aw_after_decoupler_s = 0.01", {"t_aw_after_decoupler_s": 0.01}),
        ("dyno with headroom (t_max_d_nm = 60, no windup)", {"t_max_d_nm": 60.0}),
    ):
        r = run(Case(label, params), t_from=0.0, t_to=52.0)
        print(f"  {label:<50} {r['reg5_ms']:5.0f} ms, p2p {r['p2p_rpm']:5.1f} r/min")


if __name__ == "__main__":
    main()
