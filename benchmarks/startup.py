"""Start-up of the ``drivebench`` command against a bare numpy import (issue 14).

Measures the wall time of whole processes, side by side in one run: each repeat runs every
command once, in a rotating order (so a burst of load elsewhere hits them all alike), and the
median over the repeats is printed with its ratio to ``python -c "import numpy"``:

* ``python -c "import numpy"`` (the floor) and ``python -c "import numpy, scipy.linalg"``;
* ``drivebench --help``, ``drivebench sim params`` (goal: at most 1.3x the floor);
* ``drivebench sim hold`` for ``--hold-s`` seconds of bench time (a short simulation).

The load average is printed before and after: on a shared machine it says how far to trust
the figures. ``--compare-tree DIR`` runs the three drivebench commands a second time from
another source tree in the same rotation (``python -m service.cli`` with ``DIR`` first on the
path; for example ``git archive COMMIT | tar -x -C DIR``), to show a change side by side.

    .venv/bin/python benchmarks/startup.py [--repeat 15] [--hold-s 60] [--compare-tree DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GOAL = 1.3  # drivebench --help and sim params, against the bare numpy import


def drivebench() -> list[str]:
    """The console script beside this interpreter, else ``python -m service.cli``."""
    script = Path(sys.executable).with_name("drivebench")
    if script.exists():
        return [str(script)]
    found = shutil.which("drivebench")
    return [found] if found else [sys.executable, "-m", "service.cli"]


Command = tuple[list[str], Path | None]  # argv, and the source tree to run it from


def commands(hold_s: float, out_dir: Path, other: Path | None) -> dict[str, Command]:
    db = drivebench()
    hold = ["sim", "hold", "--speed-rpm", "1500", "--torque-nm", "30"]
    here: dict[str, list[str]] = {
        'python -c "import numpy"': [sys.executable, "-c", "import numpy"],
        'python -c "import numpy, scipy.linalg"': [
            sys.executable,
            "-c",
            "import numpy, scipy.linalg",
        ],
        "drivebench --help": [*db, "--help"],
        "drivebench sim params": [*db, "sim", "params"],
        f"drivebench sim hold ({hold_s:g} s)": [
            *db,
            *hold,
            "--duration-s",
            f"{hold_s:g}",
            "--csv",
            str(out_dir / "hold.csv"),
        ],
    }
    cmds: dict[str, Command] = {name: (argv, None) for name, argv in here.items()}
    if other is not None:
        for name, argv in list(here.items())[2:]:
            if argv[0] == db[0]:
                cmds[f"{name} [{other.name}]"] = (
                    [sys.executable, "-m", "service.cli", *argv[len(db) :]],
                    other,
                )
    return cmds


def wall_s(command: Command) -> float:
    argv, tree = command
    env = None if tree is None else {**os.environ, "PYTHONPATH": str(tree)}
    t0 = time.perf_counter()
    subprocess.run(
        argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True, cwd=tree, env=env
    )
    return time.perf_counter() - t0


def load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} {five:.2f} {fifteen:.2f} (1, 5, 15 min) on {os.cpu_count()} cores"


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15, help="runs of each command (median)")
    ap.add_argument("--hold-s", type=float, default=60.0, help="bench time of the sim hold")
    ap.add_argument("--compare-tree", type=Path, help="another source tree, run alongside")
    args = ap.parse_args()
    other = args.compare_tree.resolve() if args.compare_tree else None
    with tempfile.TemporaryDirectory(prefix="drivebench-startup-") as tmp:
        cmds = commands(args.hold_s, Path(tmp), other)
        names = list(cmds)
        for command in cmds.values():  # warm the file cache and the bytecode once
            wall_s(command)
        print(f"load average before: {load()}")
        times: dict[str, list[float]] = {name: [] for name in names}
        for i in range(args.repeat):
            for name in names[i % len(names) :] + names[: i % len(names)]:
                times[name].append(wall_s(cmds[name]))
        print(f"load average after:  {load()}")
    floor = statistics.median(times[names[0]])
    print(f"\n{args.repeat} interleaved runs each, wall time of the whole process")
    print(f"{'command':<52} {'median':>9} {'min':>9} {'max':>9} {'/ numpy':>8}")
    for name in names:
        t = times[name]
        med = statistics.median(t)
        print(
            f"{name:<52} {med * 1e3:7.0f} ms {min(t) * 1e3:6.0f} ms {max(t) * 1e3:6.0f} ms "
            f"{med / floor:7.2f}x"
        )
    worst = max(statistics.median(times[n]) for n in names[2:4]) / floor
    verdict = "met" if worst <= GOAL else "missed"
    print(
        f"\n--help and sim params: worst {worst:.2f}x the bare numpy import "
        f"(goal <= {GOAL}x): {verdict}"
    )


if __name__ == "__main__":
    main()
