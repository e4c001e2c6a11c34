"""``drivebench emulate --profile FILE``: the simulated test bed behind a bench profile, on a bus.

The emulator plays the drive inverter, the dynamometer drive and the torque/speed transducer of
the profile: it decodes the command frames, advances the simulator in real time and sends the
measurement frames at their periods, with the drives' own command timeouts. On a real interface
(``--interface socketcan --channel can0``, or any python-can interface) it stands in for missing
devices. python-can's ``virtual`` bus only reaches buses in the same process: to emulate a bench
for the service, use ``drivebench serve --bench FILE --emulate``, which runs it in-process.

Runs until interrupted (or for ``--duration-s``), printing a status line every ``--every`` s.
Exit status 2 on a bad profile, parameters, interface or fault option.

Fault injection, to reproduce by hand what the bench must survive: ``--drop MSG`` (a receive
message the devices stop sending, or a command message they stop hearing: that device's own
command timeout trips), ``--freeze-drive`` (the drive hangs: its messages repeat the same bytes,
rolling counters included, and it no longer reacts), ``--bus-off`` (an error frame with
CAN_ERR_BUSOFF where the interface can send one, then the devices neither send nor hear
anything). They start ``--fault-at`` seconds after the emulation and end ``--fault-for`` seconds
later (default: never), for example ``--drop DB_DRIVE_STAT --fault-at 10 --fault-for 2``.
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
    f = p.add_argument_group("fault injection (times from the start of the emulation)")
    f.add_argument(
        "--drop",
        action="append",
        default=[],
        metavar="MSG",
        help="stop sending the receive message MSG, or stop receiving the command message MSG "
        "(its device's command timeout then trips); repeatable",
    )
    f.add_argument(
        "--freeze-drive",
        action="store_true",
        help="hang the drive: its messages repeat the same bytes (rolling counters included) "
        "and it no longer reacts to commands",
    )
    f.add_argument(
        "--bus-off",
        action="store_true",
        help="take the devices off the bus: an error frame with CAN_ERR_BUSOFF (where the "
        "interface can send one), then nothing is sent or received",
    )
    f.add_argument(
        "--fault-at", type=float, default=0.0, metavar="S", help="start the faults (default 0)"
    )
    f.add_argument(
        "--fault-for", type=float, default=None, metavar="S", help="end them S seconds later"
    )
    p.set_defaults(func=run)
    return p


class _Faults:
    """The faults the options ask for, injected and healed on the emulator."""

    def __init__(self, args: argparse.Namespace, emulator: Any) -> None:
        self._emulator = emulator
        rx, tx = emulator.receive_messages(), emulator.command_messages()
        unknown = [m for m in args.drop if m not in rx and m not in tx]
        if unknown:
            raise ValueError(
                f"--drop {unknown[0]}: the profile has no such message; receive messages "
                f"(the devices send): {', '.join(rx)}; command messages (they hear): "
                f"{', '.join(tx)}"
            )
        self.silence = [m for m in args.drop if m in rx]
        self.ignore = [m for m in args.drop if m in tx]
        self.freeze = bool(args.freeze_drive)
        self.bus_off = bool(args.bus_off)
        self.active = False
        parts = [f"drop {m}" for m in args.drop]
        parts += ["freeze-drive"] * self.freeze + ["bus-off"] * self.bus_off
        self.label = ", ".join(parts)

    def __bool__(self) -> bool:
        return bool(self.label)

    def inject(self) -> None:
        e = self._emulator
        if self.silence:
            e.silence(self.silence)
        if self.ignore:
            e.ignore(self.ignore)
        if self.freeze:
            e.freeze()
        if self.bus_off and not e.bus_off():
            print(
                "note: this interface cannot send an error frame; the devices only fall silent",
                file=sys.stderr,
            )
        self.active = True

    def heal(self) -> None:
        e = self._emulator
        if self.bus_off:
            e.bus_off(False)
        if self.freeze:
            e.freeze(False)
        if self.ignore:
            e.ignore(None)
        if self.silence:
            e.unsilence()
        self.active = False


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
    problem = _check_fault_times(args)
    if problem:
        print(f"drivebench emulate: {problem}", file=sys.stderr)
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
        faults = _Faults(args, emulator)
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
    timers: list[threading.Timer] = []
    with emulator:
        t0 = time.monotonic()
        if faults:
            timers = _schedule(faults, args, t0)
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
                    + (" COMMAND-TIMEOUT" if emulator.command_timed_out else "")
                    + (f" FAULT({faults.label})" if faults.active else ""),
                    flush=True,
                )
        except KeyboardInterrupt:
            pass
        finally:
            for timer in timers:
                timer.cancel()
    return 0


def _check_fault_times(args: argparse.Namespace) -> str | None:
    any_fault = bool(args.drop or args.freeze_drive or args.bus_off)
    if args.fault_at < 0 or (args.fault_for is not None and args.fault_for <= 0):
        return "--fault-at must be >= 0 and --fault-for > 0 (seconds)"
    if not any_fault and (args.fault_at or args.fault_for is not None):
        return "--fault-at/--fault-for need a fault: --drop MSG, --freeze-drive or --bus-off"
    return None


def _schedule(faults: _Faults, args: argparse.Namespace, t0: float) -> list[threading.Timer]:
    """Inject at ``--fault-at``, heal ``--fault-for`` later; each says so on stdout."""

    def at(t_s: float, action: Any, verb: str) -> threading.Timer:
        def fire() -> None:
            action()
            print(f"t={time.monotonic() - t0:8.2f}s fault {verb}: {faults.label}", flush=True)

        timer = threading.Timer(max(0.0, t0 + t_s - time.monotonic()), fire)
        timer.daemon = True
        timer.start()
        return timer

    timers = [at(args.fault_at, faults.inject, "injected")]
    if args.fault_for is not None:
        timers.append(at(args.fault_at + args.fault_for, faults.heal, "healed"))
    return timers
