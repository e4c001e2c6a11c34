"""What the sensor errors and heat paths of ``sim.sensors`` / ``sim.thermal`` do to a measured
point (the figures of docs/simulator.md, "Sensor errors and heat paths").

(a) Efficiency error of one 2 s point (noise on, p12) under transducer and DC current errors
    and torque ripple, the powers as the engine forms them (mean of torque * speed, of V * I).
(b) Window-mean error of the transducer torque under a 0.5 N m 24th-order ripple near the 1 kHz
    sampling rate (noise off: the error is the ripple alone).
(c) Thermal equilibrium at 2000 rpm / 30 N m with the heat paths of issue 2 and with friction
    heat and the P_0 share (``steady_state``: the closed form of the network).

    .venv/bin/python benchmarks/sensor_errors.py
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sim import SimParams, Simulator
from sim.efficiency import efficiency
from sim.sensors import alias_frequency_hz, ripple_frequencies_hz
from sim.steady import steady_state

RPM_TO_RAD_S = 2 * np.pi / 60
FS_HZ = 1000.0


def point(values: dict[str, Any], speed_rpm: float, torque_nm: float) -> tuple[float, float]:
    """(measured, true) efficiency of a 2 s hold at the steady state."""
    sim = Simulator(SimParams.from_mapping(values), seed=1)
    sim.settle(speed_rpm, torque_nm, decoupling="p12")
    blk = sim.advance(2.0)
    c, t = blk.channels, blk.truth
    p_mech = float((c["torque_nm"] * c["speed_rpm"]).mean()) * RPM_TO_RAD_S
    p_elec = float((c["dc_voltage_v"] * c["dc_current_a"]).mean())
    return efficiency(p_mech, p_elec), efficiency(
        float(t["p_mech_w"].mean()), float(t["p_elec_w"].mean())
    )


def main() -> None:
    print("(a) efficiency of a 2 s point, measured - true (noise on, seed 1)")
    cases: list[tuple[str, dict[str, Any]]] = [
        ("no systematic error", {}),
        (
            "torque gain +0.1 %, offset +0.05 N m",
            {"torque_gain_error": 0.001, "torque_offset_nm": 0.05},
        ),
        ("DC current gain -0.2 %", {"dc_current_gain_error": -0.002}),
        (
            "ripple 0.5 N m, 24th order, phase 1 rad",
            {"ripple_amp_nm": 0.5, "ripple_phase_rad": 1.0},
        ),
    ]
    for name, values in cases:
        for speed, torque in ((1500.0, 30.0), (2500.0, 10.0)):
            em, et = point(values, speed, torque)
            print(
                f"    {name:40s} {speed:5.0f} rpm / {torque:4.0f} N m: eta {100 * em:7.3f} % "
                f"(true {100 * et:7.3f} %), error {100 * (em - et):+.3f} pp"
            )
    print("(b) ripple 0.5 N m, 24th order (6 x 4 pole pairs), phase 1 rad, sampled at 1 kHz")
    p = SimParams.from_mapping({"ripple_amp_nm": 0.5, "ripple_phase_rad": 1.0})
    for speed in (1500.0, 2500.0, 2510.0, 2600.0):
        sim = Simulator(p, noise=False)
        sim.settle(speed, 10.0, decoupling="p12")
        blk = sim.advance(1.0)
        err = blk.channels["torque_nm"] - blk.truth["torque_nm"]
        f_hz = ripple_frequencies_hz(p, speed)[0]
        f_alias = alias_frequency_hz(f_hz, FS_HZ)
        means = ", ".join(
            f"{w:.1f} s {err[: round(w * 1000)].mean():+.4f}" for w in (0.1, 0.2, 1.0)
        )
        print(
            f"    {speed:5.0f} rpm: ripple {f_hz:6.0f} Hz, alias {f_alias:5.0f} Hz;"
            f" window-mean error (N m) {means}"
        )
    print("(c) thermal equilibrium at 2000 rpm / 30 N m (closed form, steady_state)")
    for name, values in (
        ("issue 2 (friction heats nothing, P_0 in the housing)", {}),
        ("friction heat B_M omega^2 into the housing", {"friction_heat_to_motor_frac": 1.0}),
        (
            "friction heat, 25 % of it into the winding",
            {"friction_heat_to_motor_frac": 1.0, "friction_heat_to_winding_frac": 0.25},
        ),
        (
            "friction heat into the housing, P_0 out of the motor",
            {"friction_heat_to_motor_frac": 1.0, "inverter_loss_to_motor_frac": 0.0},
        ),
    ):
        ss = steady_state(SimParams.from_mapping(values), 2000.0, 30.0, "p12")
        print(f"    {name:54s} T_w {ss.winding_temp_c:6.2f} C, T_h {ss.housing_temp_c:6.2f} C")


if __name__ == "__main__":
    main()
