"""Efficiency over CAN equals the simulated bench's within the noise: the profile's scalings,
quantisation and sample-and-hold do not bias a measurement."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.bench.canbus import open_can_bench
from service.bench.commands import CommandUpdate, Setpoint
from service.bench.port import RPM_TO_RAD_S, Bench
from service.bench.simulated import SimulatedBench
from tests.can_helpers import relaxed_profile

POINTS_NM = (20.0, -20.0)  # at 1000 rpm: motoring, then generating


def _efficiencies(bench: Bench) -> list[float]:
    out = []
    bench.command(CommandUpdate(speed_rpm=Setpoint.ramp(1000.0, 5000.0), enabled=True))
    for torque_nm in POINTS_NM:
        bench.command(
            CommandUpdate(drive_torque_nm=Setpoint.ramp(torque_nm, 400.0), decoupling="p12")
        )
        bench.read(0.6)  # settle
        blk = bench.read(0.4)
        p_mech = float(np.mean(blk["torque_nm"] * blk["speed_rpm"] * RPM_TO_RAD_S))
        p_elec = float(np.mean(blk["dc_voltage_v"] * blk["dc_current_a"]))
        out.append(p_mech / p_elec if torque_nm > 0 else p_elec / p_mech)
    return out


@pytest.fixture(scope="module")
def simulated() -> list[float]:
    with SimulatedBench(seed=3) as bench:
        return _efficiencies(bench)


@pytest.mark.parametrize(
    "profile", ["drivebench-default", "labx-inverter-b", "cm-pm-inverter", "odx-float-drive"]
)
def test_efficiency_over_can_equals_the_simulator(
    profile: str, simulated: list[float], tmp_path: Path
) -> None:
    # receive timeouts of 1 s: the subject is the measurement, not a busy machine's gaps
    with open_can_bench(relaxed_profile(tmp_path, 1.0, profile), seed=3) as bench:
        over_can = _efficiencies(bench)
    # noise: 0.05 N m and 0.01 A per sample over 400 samples held from 80-400 frames: the
    # standard error of each efficiency is below 0.0005
    assert over_can == pytest.approx(simulated, abs=0.002)
    assert 0.85 < min(over_can) and max(over_can) < 0.95
