"""The emulator's transport latency and the P12 path: how a torque step disturbs the speed.

With ``p12`` decoupling the backend sends the dynamometer the feed-forward ``-mu_c1`` (eq. 9,
``P12 = -1``) in the same transmit pass as the drive's torque command; over a real bus each
command reaches its device late and each measurement comes back late. This opens a profile
over the emulator with ``emulator_latency_s`` each way, spins the shaft at 1000 rpm, steps the
drive torque 0 -> 20 N m and prints, per latency, the delay from the torque command to the
shaft torque's half-way point (as the bench sees it, bench time) and the largest speed
deviation in the 0.5 s after the step, with and without the decoupler.

    .venv/bin/python benchmarks/can_latency.py [--profile cm-pm-inverter] [--latency-ms 0 5 10 20]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import yaml

from service.bench.canbus import open_can_bench
from service.bench.canbus.profile import PROFILES_DIR
from service.bench.commands import CommandUpdate, Setpoint
from service.bench.port import SampleBlock


def relaxed(profile: str, directory: Path) -> Path:
    """The shipped profile with 0.5 s receive timeouts (the subject is the latency)."""
    data = yaml.safe_load((PROFILES_DIR / f"{profile}.yaml").read_text())
    data["dbc"] = str(PROFILES_DIR / data["dbc"])
    for spec in data["receive"].values():
        spec["timeout_s"] = 0.5
    path = directory / f"{profile}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def step(path: Path, latency_s: float, decoupling: str) -> tuple[float, float]:
    with open_can_bench(path, seed=1, noise=False, emulator_latency_s=latency_s) as bench:
        bench.command(
            CommandUpdate(
                speed_rpm=Setpoint.ramp(1000.0, 5000.0),
                enabled=True,
                decoupling=decoupling,  # type: ignore[arg-type]
            )
        )
        bench.read(0.8)
        bench.command(CommandUpdate(drive_torque_nm=Setpoint.step(20.0)))
        blk: SampleBlock = bench.read(0.5)
    t, cmd, tq, n = blk.t_s, blk["drive_torque_cmd_nm"], blk["torque_nm"], blk["speed_rpm"]
    t_cmd = t[int(np.argmax(cmd > 10.0))]
    t_half = t[int(np.argmax(tq > 10.0))]
    return (t_half - t_cmd) * 1e3, float(np.max(np.abs(n - 1000.0)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="cm-pm-inverter")
    ap.add_argument("--latency-ms", type=float, nargs="+", default=[0.0, 5.0, 10.0, 20.0])
    args = ap.parse_args()
    path = relaxed(args.profile, Path(tempfile.mkdtemp(prefix="can-latency-")))
    print(f"profile {args.profile}: torque step 0 -> 20 N m at 1000 rpm")
    print(f"{'latency ms':>10} {'decoupling':>10} {'cmd->torque ms':>15} {'max |dn| rpm':>13}")
    for latency_ms in args.latency_ms:
        for decoupling in ("none", "p12"):
            delay_ms, dip = step(path, latency_ms / 1e3, decoupling)
            print(f"{latency_ms:>10.1f} {decoupling:>10} {delay_ms:>15.1f} {dip:>13.2f}")


if __name__ == "__main__":
    main()
