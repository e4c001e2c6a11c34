"""Numerics of the block simulator: agreement with the per-sample reference and a finer step."""

from __future__ import annotations

import numpy as np
import pytest

from sim import SimParams, Simulator
from sim.model import SimBlock
from sim.reference import ReferenceSimulator

MECH = (
    "speed_rpm",
    "torque_nm",
    "drive_torque_nm",
    "dyno_torque_nm",
    "drive_torque_cmd_nm",
    "speed_cmd_rpm",
)


def scenario(sim: Simulator, decoupling: str) -> list[SimBlock]:
    """Steps, a ramp, a saturating speed step, disable and re-enable."""
    sim.settle(speed_rpm=1000.0, drive_torque_nm=0.0, decoupling=decoupling)
    blocks = [sim.advance(0.2)]
    sim.set_inputs(drive_torque_cmd_nm=26.0)
    blocks.append(sim.advance(0.6))
    sim.set_inputs(speed_cmd_rpm=1600.0, drive_torque_cmd_nm=-20.0, torque_ramp_nm_per_s=100.0)
    blocks.append(sim.advance(1.2))
    sim.set_inputs(enabled=False)
    blocks.append(sim.advance(0.3))
    sim.set_inputs(enabled=True, t_f_nm=3.0)
    blocks.append(sim.advance(0.5))
    return blocks


@pytest.mark.parametrize("decoupling", ["none", "p12", "full"])
@pytest.mark.parametrize("delays", [False, True])
def test_block_simulator_agrees_with_the_per_sample_reference(
    decoupling: str, delays: bool
) -> None:
    p = SimParams(delay_m_s=0.002, delay_d_s=0.003) if delays else SimParams()
    fast = scenario(Simulator(p, noise=False), decoupling)
    ref = scenario(ReferenceSimulator(p, noise=False), decoupling)
    for bf, br in zip(fast, ref, strict=True):
        np.testing.assert_array_equal(bf.t_s, br.t_s)
        for name in MECH:
            np.testing.assert_allclose(bf.truth[name], br.truth[name], rtol=0, atol=1e-6)
        # heat runs on 1 s steps of mean losses in the block simulator, per sample in the reference
        for name in ("winding_temp_c", "housing_temp_c"):
            np.testing.assert_allclose(bf.truth[name], br.truth[name], rtol=0, atol=0.02)
        np.testing.assert_allclose(bf.truth["p_elec_w"], br.truth["p_elec_w"], rtol=1e-4, atol=0.1)


def test_reference_and_block_simulator_noise_have_the_same_spread() -> None:
    for cls in (Simulator, ReferenceSimulator):
        sim = cls(SimParams(), seed=3, noise=True)
        sim.settle(speed_rpm=1000.0, drive_torque_nm=5.0)
        ch = sim.advance(2.0).channels
        assert np.std(ch["speed_rpm"]) == pytest.approx(0.5, rel=0.1)


@pytest.mark.parametrize("decoupling", ["none", "p12", "full"])
@pytest.mark.parametrize("kind", ["torque", "speed"])
def test_one_ms_and_a_tenth_ms_step_agree_within_a_tenth_of_a_percent(
    decoupling: str, kind: str
) -> None:
    runs = {}
    for dt in (1e-3, 1e-4):
        sim = Simulator(SimParams(), noise=False, dt_s=dt)
        sim.settle(speed_rpm=1000.0, drive_torque_nm=0.0, decoupling=decoupling)
        before = sim.advance(0.1)
        if kind == "torque":
            sim.set_inputs(drive_torque_cmd_nm=26.0)
        else:
            sim.set_inputs(speed_cmd_rpm=1500.0)  # saturates the PI: limits switch on and off
        after = sim.advance(1.0)
        runs[dt] = (before, after)
    for name in ("speed_rpm", "torque_nm"):
        coarse = np.concatenate([b.truth[name] for b in runs[1e-3]])
        fine = np.concatenate([b.truth[name] for b in runs[1e-4]])[9::10]  # the same instants
        response = np.ptp(coarse)
        assert np.max(np.abs(coarse - fine)) <= 1e-3 * response


def test_advance_is_independent_of_how_the_span_is_cut() -> None:
    def run(pieces: int) -> np.ndarray:
        sim = Simulator(SimParams(), noise=False)
        sim.settle(speed_rpm=1000.0, drive_torque_nm=0.0, decoupling="p12")
        sim.set_inputs(drive_torque_cmd_nm=40.0, torque_ramp_nm_per_s=200.0, speed_cmd_rpm=1300.0)
        return np.concatenate([sim.advance(1.0 / pieces).truth["speed_rpm"] for _ in range(pieces)])

    np.testing.assert_allclose(run(1), run(25), rtol=0, atol=1e-9)


def test_ramps_reach_their_targets_and_report_settled() -> None:
    sim = Simulator(SimParams(), noise=False)
    sim.settle(speed_rpm=500.0, drive_torque_nm=0.0)
    sim.set_inputs(
        speed_cmd_rpm=1500.0,
        speed_ramp_rpm_per_s=1000.0,
        drive_torque_cmd_nm=10.0,
        torque_ramp_nm_per_s=20.0,
    )
    blk = sim.advance(0.5)
    assert not sim.commands_settled
    assert blk.truth["speed_cmd_rpm"][-1] == pytest.approx(1000.0)
    assert blk.truth["drive_torque_cmd_nm"][-1] == pytest.approx(10.0)
    sim.advance(0.5)
    assert sim.commands_settled
    assert sim.time_s == pytest.approx(1.0)


def test_zero_length_advance_returns_an_empty_block() -> None:
    sim = Simulator(SimParams())
    blk = sim.advance(0.0)
    assert blk.t_s.shape == (0,) and blk.channels["speed_rpm"].shape == (0,)
    with pytest.raises(ValueError, match="duration_s"):
        sim.advance(-1.0)


def test_delay_modes_use_the_scan_and_match_a_plain_recursion() -> None:
    from sim import plant
    from sim.model import scan

    p = SimParams(delay_m_s=0.003, delay_d_s=0.002)
    d = plant.discrete(p, ("none", True, 0, 0, 0), 1e-3)
    rng = np.random.default_rng(0)
    z0 = rng.normal(size=d.f.shape[0])
    w = rng.normal(size=(plant.N_W, 300))
    z = np.empty((d.f.shape[0], 301))
    z[:, 0] = z0
    for k in range(300):
        z[:, k + 1] = d.f @ z[:, k] + d.g @ w[:, k]
    np.testing.assert_allclose(scan(d.f, d.g, z0, w), z, rtol=1e-9, atol=1e-9)


def test_transport_delay_shifts_the_drive_torque_response() -> None:
    def first_move(p: SimParams) -> int:
        sim = Simulator(p, noise=False)
        sim.settle(speed_rpm=1000.0, drive_torque_nm=0.0, decoupling="none")
        sim.set_inputs(drive_torque_cmd_nm=10.0)
        return int(np.flatnonzero(np.abs(sim.advance(0.05).truth["drive_torque_nm"]) > 1e-9)[0])

    assert first_move(SimParams(delay_m_s=0.005)) - first_move(SimParams()) == 5


@pytest.mark.parametrize(("decoupling", "delays"), [("none", False), ("full", True)])
def test_block_simulator_agrees_with_the_reference_when_every_limit_is_hit(
    decoupling: str, delays: bool
) -> None:
    p = SimParams(delay_m_s=0.002, delay_d_s=0.001) if delays else SimParams()

    def run(sim: Simulator) -> list[SimBlock]:
        sim.settle(speed_rpm=500.0, drive_torque_nm=40.0, decoupling=decoupling)
        sim.set_inputs(speed_cmd_rpm=2000.0, drive_torque_cmd_nm=50.0)  # PI and dyno saturate
        blocks = [sim.advance(1.5)]
        sim.set_inputs(speed_cmd_rpm=0.0, drive_torque_cmd_nm=-50.0)
        blocks.append(sim.advance(1.5))
        sim.set_inputs(drive_torque_cmd_nm=70.0)  # beyond the drive's 52 N m
        blocks.append(sim.advance(0.5))
        return blocks

    fast, ref = run(Simulator(p, noise=False)), run(ReferenceSimulator(p, noise=False))
    assert fast[2].truth["drive_torque_nm"].max() == pytest.approx(52.0)
    for bf, br in zip(fast, ref, strict=True):
        for name in MECH:
            np.testing.assert_allclose(bf.truth[name], br.truth[name], rtol=0, atol=1e-6)
