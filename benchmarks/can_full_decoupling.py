"""``full`` decoupling over CAN against the simulator: the paper's Fig. 6 (shaft torque on the
torque-controlled drive after a speed step of the dynamometer) and Fig. 5 (shaft speed after a
drive torque step).

Fig. 6: a 500 -> 600 rpm step of the speed command at zero drive torque; Fig. 5: a 0 -> 15 N m
step of the drive torque command at 500 rpm. On the simulated bench and on
``drivebench-default`` over the in-process emulator (virtual bus, receive timeouts relaxed to
1 s), with ``p12`` and with ``full``; noise off. Each trace is the disturbed channel minus its
value before the step, aligned on the first sample where the other channel moved. Prints the
peak and RMS of each disturbance over 300 ms and CAN minus simulator in 10 ms bins; writes the
figure (two panels).

    .venv/bin/python benchmarks/can_full_decoupling.py [--out can_full_decoupling.png]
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
from service.bench.port import Bench
from service.bench.simulated import SimulatedBench

BEFORE, AFTER = 20, 300  # samples (1 ms) around the step


def relaxed(directory: Path) -> Path:
    data = yaml.safe_load((PROFILES_DIR / "drivebench-default.yaml").read_text())
    data["dbc"] = str(PROFILES_DIR / data["dbc"])
    for spec in data["receive"].values():
        spec["timeout_s"] = 1.0
    path = directory / "drivebench-default-relaxed.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def speed_step(bench: Bench, mode: str) -> np.ndarray:
    bench.command(
        CommandUpdate(
            enabled=True,
            decoupling=mode,  # type: ignore[arg-type]
            speed_rpm=Setpoint.ramp(500.0, 2000.0),
            drive_torque_nm=Setpoint.step(0.0),
        )
    )
    bench.read(1.4)
    before = bench.read(0.1)
    bench.command(CommandUpdate(speed_rpm=Setpoint.step(600.0)))
    after = bench.read(0.5)
    bench.safe_stop()
    names = ("speed_cmd_rpm", "speed_rpm", "torque_nm")
    cmd, speed, torque = (np.concatenate([before[ch], after[ch]]) for ch in names)
    i0 = int(np.argmax(cmd > 550.0))
    i = i0 + int(np.argmax(speed[i0:] > speed[i0 - BEFORE : i0].mean() + 0.5))
    out: np.ndarray = torque[i - BEFORE : i + AFTER] - torque[i - BEFORE : i].mean()
    return out


def torque_step(bench: Bench, mode: str) -> np.ndarray:
    bench.command(
        CommandUpdate(
            enabled=True,
            decoupling=mode,  # type: ignore[arg-type]
            speed_rpm=Setpoint.ramp(500.0, 2000.0),
            drive_torque_nm=Setpoint.step(0.0),
        )
    )
    bench.read(1.4)
    before = bench.read(0.1)
    bench.command(CommandUpdate(drive_torque_nm=Setpoint.step(15.0)))
    after = bench.read(0.5)
    bench.safe_stop()
    speed, torque = (np.concatenate([before[ch], after[ch]]) for ch in ("speed_rpm", "torque_nm"))
    i = int(np.argmax(np.abs(torque - torque[:100].mean()) > 0.5))
    out: np.ndarray = speed[i - BEFORE : i + AFTER] - speed[i - BEFORE : i].mean()
    return out


def bins(trace: np.ndarray, width: int = 10) -> np.ndarray:
    body = trace[BEFORE:]
    return body[: body.size // width * width].reshape(-1, width).mean(axis=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("can_full_decoupling.png"))
    args = ap.parse_args()
    figures = {
        "fig6": (speed_step, "N m", "500 -> 600 rpm speed step, 0 N m (Fig. 6)", "shaft torque"),
        "fig5": (torque_step, "rpm", "0 -> 15 N m torque step, 500 rpm (Fig. 5)", "shaft speed"),
    }
    traces: dict[tuple[str, str, str], np.ndarray] = {}
    with tempfile.TemporaryDirectory() as tmp:
        profile = relaxed(Path(tmp))
        for fig_name, (run, *_rest) in figures.items():
            for mode in ("p12", "full"):
                with SimulatedBench(noise=False) as sim:
                    traces[fig_name, "sim", mode] = run(sim, mode)
                with open_can_bench(profile, seed=1, noise=False) as can_bench:
                    traces[fig_name, "can", mode] = run(can_bench, mode)
    for fig_name, (_run, unit, title, _label) in figures.items():
        print(f"{title}:")
        print(f"  {'bench':6} {'mode':5} {'peak ' + unit:>9} {'rms ' + unit:>8}")
        for mode in ("p12", "full"):
            for kind in ("sim", "can"):
                v = traces[fig_name, kind, mode]
                print(f"  {kind:6} {mode:5} {np.max(np.abs(v)):9.3f} {np.sqrt(np.mean(v**2)):8.3f}")
        for mode in ("p12", "full"):
            d = bins(traces[fig_name, "can", mode]) - bins(traces[fig_name, "sim", mode])
            print(
                f"  {mode}: CAN - simulator, 10 ms bins: first {d[0]:+.3f} {unit}, max after it "
                f"{np.max(np.abs(d[1:])):.3f} {unit}, rms {np.sqrt(np.mean(d**2)):.3f} {unit}"
            )
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t_ms = np.arange(-BEFORE, AFTER)
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5))
    styles = {"sim": "-", "can": "--"}
    for ax, (fig_name, (_run, unit, title, label)) in zip(axes, figures.items(), strict=True):
        for mode in ("p12", "full"):
            for kind in ("sim", "can"):
                name = f"{'simulated' if kind == 'sim' else 'CAN'} {mode}"
                ax.plot(t_ms, traces[fig_name, kind, mode], styles[kind], label=name)
        ax.set_xlabel("time after the step, ms")
        ax.set_ylabel(f"{label} disturbance, {unit}")
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f"figure: {args.out}")


if __name__ == "__main__":
    main()
