"""A process stall, for real: a CAN bench and its emulator in a subprocess (as ``drivebench serve
--emulate`` runs them: the virtual bus is in-process), stopped with SIGSTOP for 2 s in the middle
of a measuring window, then continued. Judged by what the subprocess recorded (every frame on
its bus with its send stamp, every block the engine got, the points the run stored) and by the
bench's latched fault (``stall_child.py``).

Twice: stopped by this process (``parent``: whichever of the child's threads the scheduler runs
first afterwards), and by the child's engine thread itself (``engine``: that thread holds the
interpreter lock across the stall and runs first afterwards, as after a garbage collection in
it; before the fix its reads returned the 2 s as data, held from the last frames, and the point,
whose 1.5 s window ended inside the stall, was stored as steady).
"""

from __future__ import annotations

import itertools
import signal
from typing import Any

import pytest

from service.bench.canbus import load_profile
from service.bench.canbus.codec import ProfileCodec
from tests.can_helpers import relaxed_profile
from tests.integration.can.stall_child import run_stalled

STALL_S = 2.0
DRIVE_CMD, DYNO_CMD, XDCR = 0x100, 0x101, 0x210

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="needs SIGSTOP")


def gap_in(times: list[float], at_least_s: float) -> tuple[float, float]:
    """The first gap of at least ``at_least_s`` in sorted ``times``: (before, after)."""
    for a, b in itertools.pairwise(times):
        if b - a >= at_least_s:
            return a, b
    raise AssertionError(f"no gap of {at_least_s} s in {len(times)} time stamps")


@pytest.fixture(scope="module", params=["parent", "engine"])
def stalled(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Any:
    # receive timeouts of 0.5 s: the subject is a 2 s stall, not the machine's own hiccups
    # (and a process_stall of those before the point measures starts the run again, see
    # stall_child.ATTEMPTS)
    directory = tmp_path_factory.mktemp("stall")
    profile = relaxed_profile(directory, 0.5)
    engine = request.param == "engine"
    result = run_stalled(
        profile,
        directory / "result.json",
        stall_s=STALL_S,
        stop_self=engine,
        measure_s=1.5 if engine else 3.0,  # the window ends inside the stall / after it
    )
    result["codec"] = ProfileCodec(load_profile(profile))
    return result


def test_a_stall_latches_a_fault(stalled: dict[str, Any]) -> None:
    fault = stalled["fault"]
    assert fault is not None, stalled["outcome"]
    assert fault["limit"] == "process_stall", fault
    assert fault["value"] >= STALL_S * 0.9
    # found once the process ran again (generous bound: a loaded machine may take its time)
    assert stalled["t_cont"] <= fault["t_mono"] <= stalled["t_cont"] + 1.0
    assert stalled["outcome"]["state"] == "aborted"
    assert "process_stall" in stalled["outcome"]["reason"]


def test_nothing_from_the_stall_is_taken_as_data(stalled: dict[str, Any]) -> None:
    # no block the engine got reaches into the stall (it would hold the last values through
    # it, or carry what came in late), and the run stored no point from its window
    t_stop = stalled["t_stop"]
    late = [(t0, t1) for t0, t1 in stalled["blocks"] if t1 > t_stop + 0.01]
    assert not late, f"{len(late)} blocks reach into the stall (from {t_stop}): {late[:3]}"
    assert stalled["points"] == []


def test_the_first_command_frames_after_the_stall_are_safe(stalled: dict[str, Any]) -> None:
    codec: ProfileCodec = stalled["codec"]
    frames = stalled["frames"]
    for fid in (DRIVE_CMD, DYNO_CMD):
        c = codec.tx_by_id[fid]
        sent = sorted((s, d) for _, s, i, d in frames if i == fid)
        before, after = gap_in([s for s, _ in sent], STALL_S * 0.9)
        assert before <= stalled["t_stop"] + 0.01 and after >= stalled["t_cont"]
        later = [bytes.fromhex(d) for s, d in sent if s >= after]
        first = c.decode(later[0])
        # torque, speed and feed-forward zero, drives disabled: the profile's safe values
        assert first.enabled is False and set(first.channels.values()) == {0.0}, first
        assert all(c.decode(d).enabled is False for d in later)
        raw = c.message.decode(later[0], decode_choices=False)
        assert all(raw[sig] == v for sig, v in c.safe.items()), (raw, c.safe)
    assert codec.tx_by_id[DRIVE_CMD].safe["ControlMode"] == 0  # "off", not torque control


def test_the_emulated_drives_stopped_by_themselves_during_the_stall(
    stalled: dict[str, Any],
) -> None:
    # as real ones would (their clocks do not stop with the service): the drive's and the
    # dynamometer's own command timeouts tripped in the simulated span of the stall, and the
    # dynamometer ramped the shaft down (500 rpm at 2000 rpm/s: 0.25 s of the 2 s)
    codec: ProfileCodec = stalled["codec"]
    c = codec.rx_by_id[XDCR]
    sent = sorted((s, d) for _, s, i, d in stalled["frames"] if i == XDCR)
    before, after = gap_in([s for s, _ in sent], STALL_S * 0.9)
    speed = [(s, c.decode(bytes.fromhex(d)).channels["speed_rpm"]) for s, d in sent]
    assert dict(speed)[before] == pytest.approx(500.0, abs=25.0)
    # the first frame after the gap may be one the stall caught the emulator sending; the next
    # one reports what the simulation, caught up, says (before issue 9: still 500 rpm)
    after_stall = [v for s, v in speed if s >= after][1:4]
    assert max(abs(v) for v in after_stall) < 25.0, after_stall
    assert stalled["emulator"]["command_timeouts"] >= 2, stalled["emulator"]
