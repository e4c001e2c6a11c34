"""The shipped efficiency map over CAN against the simulated bench: same efficiencies?

Expands ``sequences/library/efficiency_map.yaml`` for the bench ratings, keeps every
``--stride``-th operating point (all 105 with ``--stride 1``; the CAN bench runs in real time,
about 6 s per point), and runs the same steps through the engine's ``Runner`` on, per profile,

* the CAN backend with the in-process emulator (``CAN``);
* the simulated bench with the profile's signal resolution applied to its sensors (``same``:
  ``service.bench.simulated.resolution_settings``, the quantisation steps |DBC factor x profile
  scale| and the message periods as sensor report periods);
* the simulated bench with ideal sensors (``ideal``: 1 kHz, not quantised).

It prints per point the three efficiencies, CAN - same (the goal: within 0.1 percentage point)
and CAN - ideal (what the profile's resolution costs), whether each point was steady, and per
profile the spread. ``--profile`` may be repeated (a shipped profile's name or a file); by
default every shipped profile. ``--sensor-noise off`` takes the noise out of the sensors of
``same`` and of the emulator: what remains between CAN and ``same`` is systematic, and against
``ideal`` (which keeps the simulator's noise: without any, a slow thermal drift is a trend
against no noise, never steady) it is the quantisation bias with nothing to dither it, the
worst case.

    .venv/bin/python benchmarks/can_map.py [--profile NAME_OR_FILE]... [--stride 11]
                                           [--sensor-noise on|off] [--rx-timeout-s S]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from sequences import expand, library_sequence
from sequences.channels import fit_to_channels
from sequences.steps import BeginPoint, Step
from service.bench.canbus import open_can_bench
from service.bench.canbus.profile import PROFILES_DIR, builtin_profile, load_profile
from service.bench.canbus.resolution import profile_resolution
from service.bench.port import Bench
from service.bench.simulated import SimulatedBench, resolution_settings
from service.engine.records import MemorySink, PointRecord
from service.engine.runner import Runner
from sim import SimParams


def subset(steps: list[Step], stride: int) -> list[Step]:
    """The steps before the first point, and every ``stride``-th point's steps."""
    out: list[Step] = []
    keep = True
    n = -1
    for step in steps:
        if isinstance(step, BeginPoint):
            n += 1
            keep = n % stride == 0
        if keep or n < 0:
            out.append(step)
    return out


@dataclass
class Result:
    points: dict[int, PointRecord]
    wall_s: float
    state: str


def run(bench: Bench, steps: list[Step]) -> Result:
    sink = MemorySink()
    t0 = time.monotonic()
    outcome = Runner(bench, steps, sink, block_s=0.1).run()
    wall = time.monotonic() - t0
    state = outcome.state + ("" if outcome.state == "completed" else f" ({outcome.reason})")
    return Result({p.index: p for p in sink.points}, wall, state)


def _eta(r: Result, idx: int) -> float:
    p = r.points.get(idx)
    return p.efficiency if p is not None else float("nan")


def _p_mech(r: Result, idx: int) -> float:
    p = r.points.get(idx)
    return p.p_mech_w if p is not None else float("nan")


def _steady(r: Result, idx: int) -> str:
    p = r.points.get(idx)
    return "-" if p is None else ("y" if p.steady else "N")


def _summary(name: str, d: np.ndarray) -> str:
    ok = d[np.isfinite(d)]
    if not ok.size:
        return f"{name}: no points"
    std = ok.std(ddof=1) if ok.size > 1 else 0.0
    return (
        f"{name} over {ok.size} points: mean {ok.mean():+.3f} pp, std {std:.3f} pp, "
        f"max |diff| {np.abs(ok).max():.3f} pp"
    )


#: the sensors without noise (``--sensor-noise off``): quantisation and rates alone
NOISE_FREE = SimParams(
    noise_speed_rpm=0.0,
    noise_torque_nm=0.0,
    noise_voltage_v=0.0,
    noise_current_a=0.0,
    noise_temp_c=0.0,
)


def relaxed(path: Path, timeout_s: float, directory: Path) -> Path:
    """The profile with every receive timeout set to ``timeout_s`` (the subject here is the
    measurement: on a machine shared with other work a scheduling gap would abort the run)."""
    data = yaml.safe_load(path.read_text())
    data["dbc"] = str((path.parent / data["dbc"]).resolve())
    for spec in data["receive"].values():
        spec["timeout_s"] = timeout_s
    out = directory / f"{path.stem}-rx{timeout_s:g}.yaml"
    out.write_text(yaml.safe_dump(data))
    return out


def compare(
    profile: str, stride: int, seed: int, noise: bool, rx_timeout_s: float | None, tmp: Path
) -> None:
    path = Path(builtin_profile(profile) if not profile.endswith((".yaml", ".yml")) else profile)
    if rx_timeout_s is not None:
        path = relaxed(path, rx_timeout_s, tmp)
    prof = load_profile(path)
    resolution = profile_resolution(prof)
    base = SimParams() if noise else NOISE_FREE
    params, periods = resolution_settings(resolution, base)
    steps = subset(list(expand(library_sequence("efficiency_map"), prof.ratings)), stride)
    # as the engine runs a plan on this bench (``engine.execute``): no steady criterion on a
    # channel the bench does not measure, the same steps on all three benches
    steps, _notes = fit_to_channels(steps, (), prof.unavailable, prof.name)
    labels = {s.index: s.label for s in steps if isinstance(s, BeginPoint)}
    # the ideal bench keeps its noise: without any, a slow thermal drift is a trend against no
    # noise at all, and the R-test rightly never calls it steady
    with SimulatedBench("ideal", seed=seed, ratings=prof.ratings) as bench:
        ideal = run(bench, steps)
    with SimulatedBench(
        "same", params, seed=seed, ratings=prof.ratings, sensor_period_s=periods
    ) as bench:
        same = run(bench, steps)
    load = os.getloadavg()[0]
    with open_can_bench(path, sim_params=base, seed=seed) as can_bench:
        can = run(can_bench, steps)

    print(
        f"\n== {prof.name}: every {stride}th point of the shipped map, sensor noise "
        f"{'on' if noise else 'off'}, receive timeouts "
        f"{'as shipped' if rx_timeout_s is None else f'{rx_timeout_s:g} s'}, load average "
        f"{load:.1f} at the CAN run's start"
    )
    print(
        "   resolution: "
        + ", ".join(f"{ch} {r.step:g} / {r.period_s * 1000:g} ms" for ch, r in resolution.items())
    )
    print(
        f"   ideal {ideal.state} in {ideal.wall_s:.1f} s, same {same.state} in "
        f"{same.wall_s:.1f} s, CAN {can.state} in {can.wall_s:.1f} s"
    )
    print(
        f"{'point':>5}  {'label':<28} {'ideal %':>8} {'same %':>8} {'CAN %':>8} "
        f"{'CAN-same':>8} {'CAN-ideal':>9} {'bound':>6} {'steady i/s/C':>12} {'n I':>4}"
    )
    d_same, d_ideal = [], []
    for idx in sorted(labels):
        a, b, c = _eta(ideal, idx), _eta(same, idx), _eta(can, idx)
        d_same.append((c - b) * 100)
        d_ideal.append((c - a) * 100)
        p = can.points.get(idx)
        bound = (p.evidence.get("resolution", {}).get("efficiency_max_bias") if p else None) or 0
        n_i = p.stats["dc_current_a"].n if p and "dc_current_a" in p.stats else 0
        print(
            f"{idx:>5}  {labels[idx]:<28} {a * 100:>8.3f} {b * 100:>8.3f} {c * 100:>8.3f} "
            f"{d_same[-1]:>8.3f} {d_ideal[-1]:>9.3f} {bound * 100:>6.2f} "
            f"{_steady(ideal, idx) + '/' + _steady(same, idx) + '/' + _steady(can, idx):>12} "
            f"{n_i:>4}"
        )
    steady_all = all(
        idx in r.points and r.points[idx].steady for r in (same, can) for idx in labels
    )
    print("   " + _summary("CAN - same resolution", np.asarray(d_same)))
    print("   " + _summary("CAN - ideal bench", np.asarray(d_ideal)))
    if not np.isfinite(np.asarray(d_same)).any():
        # no efficiency over CAN (the profile has no DC current or voltage): what the bench does
        # measure, the mechanical power, against the same-resolution simulation
        d_mech = [100 * (_p_mech(can, i) / _p_mech(same, i) - 1) for i in sorted(labels)]
        missing = ", ".join(sorted(prof.unavailable))
        print(
            f"   efficiency not measured over CAN (unavailable: {missing}); "
            + _summary("p_mech CAN / same - 1", np.asarray(d_mech)).replace(" pp", " %")
        )
    print(f"   all points steady (same, CAN): {'yes' if steady_all else 'NO'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--profile",
        action="append",
        help="a shipped profile's name or a profile file (repeatable; default: every shipped)",
    )
    ap.add_argument("--stride", type=int, default=11)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--sensor-noise",
        choices=("on", "off"),
        default="on",
        help="off: every sensor without noise (quantisation and rates alone, no sampling error)",
    )
    ap.add_argument(
        "--rx-timeout-s",
        type=float,
        help="set every receive timeout to this (default: as in the profile)",
    )
    args = ap.parse_args()
    profiles = args.profile or sorted(p.stem for p in PROFILES_DIR.glob("*.yaml"))
    with tempfile.TemporaryDirectory(prefix="can-map-") as tmp:
        for profile in profiles:
            compare(
                profile,
                args.stride,
                args.seed,
                args.sensor_noise == "on",
                args.rx_timeout_s,
                Path(tmp),
            )


if __name__ == "__main__":
    main()
