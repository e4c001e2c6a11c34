"""``drivebench emulate --profile FILE``: the simulated test bed behind a bench profile, on a bus.

The emulator plays the drive inverter, the dynamometer drive and the torque/speed transducer of
the profile: it decodes the command frames, advances the simulator in real time and sends the
measurement frames at their periods, with its own command timeout. On a real interface
(``--interface socketcan --channel can0``, or any python-can interface) it stands in for missing
devices. python-can's ``virtual`` bus only reaches buses in the same process: to emulate a bench
for the service, use ``drivebench serve --bench FILE --emulate``, which runs it in-process.

Runs until interrupted (or for ``--duration-s``), printing a status line every ``--every`` s.
Exit status 2 on a bad profile, parameters or interface.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path
from typing import Any


def add_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "emulate",
        help="emulate a CAN-attached bench (inverter, dynamometer, transducer) on a bus",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--profile",
        required=True,
        help="bench profile YAML, or the name of a shipped one (drivebench-default)",
    )
    p.add_argument("--interface", default="virtual", help="python-can interface (default virtual)")
    p.add_argument(
        "--channel",
        default=None,
        help="bus channel (for example can0; default 'drivebench' on virtual)",
    )
    p.add_argument(
        "--bitrate", type=int, default=None, help="bit rate, where the interface needs it"
    )
    p.add_argument(
        "--params", type=Path, default=None, help="simulator parameter file (JSON/YAML, any subset)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise", choices=("on", "off"), default="on")
    p.add_argument("--duration-s", type=float, default=None, help="stop after this long")
    p.add_argument("--every", type=float, default=1.0, help="status line period in seconds")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    import can

    from service.bench.canbus.emulator import Emulator
    from service.bench.canbus.profile import ProfileError, load_profile
    from service.bench.canbus.realtime import tune_process
    from sim import ParamError

    try:
        profile = load_profile(args.profile)
    except ProfileError as exc:
        print(f"drivebench emulate: {exc}", file=sys.stderr)
        return 2
    channel = args.channel or ("drivebench" if args.interface == "virtual" else None)
    if channel is None:
        print(f"drivebench emulate: --interface {args.interface} needs --channel", file=sys.stderr)
        return 2
    if args.interface == "virtual":
        print(
            "note: the virtual bus reaches only this process; for the service use "
            "'drivebench serve --bench FILE --emulate'",
            file=sys.stderr,
        )
    kwargs: dict[str, Any] = {}
    if args.bitrate:
        kwargs["bitrate"] = args.bitrate
    try:
        bus = can.Bus(interface=args.interface, channel=channel, **kwargs)
    except (can.CanError, ValueError, ImportError, OSError) as exc:
        print(f"drivebench emulate: cannot open {args.interface}:{channel}: {exc}", file=sys.stderr)
        return 2
    try:
        emulator = Emulator(
            profile, bus, params=args.params, seed=args.seed, noise=args.noise == "on"
        )
    except (ParamError, OSError, ValueError) as exc:
        bus.shutdown()
        print(f"drivebench emulate: {exc}", file=sys.stderr)
        return 2
    tune_process()
    stop = threading.Event()
    t_end = None if args.duration_s is None else time.monotonic() + args.duration_s
    print(
        f"emulating {profile.name} on {args.interface}:{channel} "
        f"(tx {', '.join(profile.rx)}; rx {', '.join(profile.tx)})",
        flush=True,
    )
    with emulator:
        try:
            while t_end is None or time.monotonic() < t_end:
                wait = args.every if t_end is None else min(args.every, t_end - time.monotonic())
                stop.wait(max(wait, 0.0))
                s, latest = emulator.stats, emulator.latest
                print(
                    f"t={emulator.sim.time_s:8.2f}s speed={latest.get('speed_rpm', 0.0):8.1f}rpm "
                    f"torque={latest.get('torque_nm', 0.0):7.2f}Nm "
                    f"cmd_frames={s['command_frames']} sent={s['frames_sent']} "
                    f"timeouts={s['command_timeouts']}"
                    + (" COMMAND-TIMEOUT" if emulator.command_timed_out else ""),
                    flush=True,
                )
        except KeyboardInterrupt:
            pass
    return 0
