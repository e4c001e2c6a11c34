"""A real drive's coarse DC signals over CAN (issue 10, item 6): the DC current in 0.1 A steps,
the voltage in 1 V steps, the status every 100 ms (``tests/profiles/coarse-dc.yaml``).

The map's weakest points measured over the emulator and on the simulated bench with the same
resolution, with the sensors' noise taken out so that both read exactly what the quantiser
makes of the truth: the points are steady (not waiting their 30 s), the statistics count the
40 frames of the 4 s window, the efficiencies agree within 0.1 percentage point, and the
difference to an ideal bench, the quantisation's bias, stays within the bound the point states.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from sequences import expand, library_sequence
from sequences.steps import BeginPoint, Step
from service.bench.canbus import open_can_bench
from service.bench.canbus.profile import load_profile
from service.bench.canbus.resolution import profile_resolution
from service.bench.port import Bench
from service.bench.simulated import SimulatedBench, resolution_settings
from service.engine.records import MemorySink, PointRecord
from service.engine.runner import Runner
from sim import SimParams

COARSE = Path(__file__).resolve().parents[2] / "profiles" / "coarse-dc.yaml"
#: the sensors without noise: the quantiser alone decides what is read
NOISE_FREE = SimParams(
    noise_speed_rpm=0.0,
    noise_torque_nm=0.0,
    noise_voltage_v=0.0,
    noise_current_a=0.0,
    noise_temp_c=0.0,
)
#: 200 rpm / 5 N m (0.37 A) and 400 rpm / 5 N m (0.56 A), the lowest-power map points
POINTS = ("200 rpm 5 N m", "400 rpm 5 N m")


def _relaxed(tmp_path: Path) -> Path:
    """The coarse profile with receive timeouts of 1 s: the subject is the measurement, not a
    busy machine's scheduling gaps (the emulator runs in the test process)."""
    data = yaml.safe_load(COARSE.read_text())
    data["dbc"] = str(COARSE.parent / data["dbc"])
    for spec in data["receive"].values():
        spec["timeout_s"] = 1.0
    path = tmp_path / "coarse-dc-relaxed.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _steps() -> list[Step]:
    out: list[Step] = []
    keep = True
    for step in expand(library_sequence("efficiency_map"), load_profile(COARSE).ratings):
        if isinstance(step, BeginPoint):
            keep = step.label in POINTS
        if keep:
            out.append(step)
    return out


def _run(bench: Bench) -> tuple[dict[str, PointRecord], MemorySink]:
    sink = MemorySink()
    outcome = Runner(bench, _steps(), sink, block_s=0.1).run()
    assert outcome.state == "completed", outcome.reason
    return {p.label: p for p in sink.points}, sink


@pytest.fixture(scope="module")
def simulated() -> tuple[dict[str, PointRecord], dict[str, PointRecord]]:
    params, periods = resolution_settings(profile_resolution(load_profile(COARSE)), NOISE_FREE)
    with SimulatedBench("same", params, sensor_period_s=periods) as bench:
        same, _ = _run(bench)
    with SimulatedBench("ideal", NOISE_FREE) as bench:
        ideal, _ = _run(bench)
    return same, ideal


def test_coarse_current_over_can_is_steady_counted_by_frames_and_as_biased_as_stated(
    simulated: tuple[dict[str, PointRecord], dict[str, PointRecord]], tmp_path: Path
) -> None:
    same, ideal = simulated
    with open_can_bench(_relaxed(tmp_path), sim_params=NOISE_FREE, seed=1) as bench:
        over_can, sink = _run(bench)
    assert set(over_can) == set(POINTS)
    for label, p in over_can.items():
        assert p.steady and p.settle_s < 10.0, (label, p.settle_s)  # not the 30 s max_s
        assert 38 <= p.stats["dc_current_a"].n <= 42  # 4 s of 100 ms frames, not 4,000
        res = p.evidence["resolution"]
        cur = res["channels"]["dc_current_a"]
        assert (cur["signal"], cur["step"], cur["max_mean_bias"]) == (
            "DB_DRIVE_STAT.DcCurrent",
            pytest.approx(0.1),
            pytest.approx(0.05),
        )
        # the same resolution on the simulator measures the same (within 0.1 pp) ...
        assert p.efficiency == pytest.approx(same[label].efficiency, abs=0.001)
        # ... and the ideal bench differs by the quantisation's bias, within the stated bound
        bias = abs(p.efficiency - ideal[label].efficiency)
        assert bias <= res["efficiency_max_bias"]
    # at 0.37 A the bias is large (0.4 A is read): several tenths of a percentage point
    assert abs(over_can[POINTS[0]].efficiency - ideal[POINTS[0]].efficiency) > 0.003
    warned = [e for e in sink.events if e.kind == "info" and "resolution" in e.data]
    assert any(
        e.data["resolution"]["channel"] == "dc_current_a"
        and e.data["resolution"]["signal"] == "DB_DRIVE_STAT.DcCurrent"
        for e in warned
    )
