"""``drivebench can check PROFILE``: load a bench profile and show what it maps, before any bus.

Loads the profile (a file, or the name of a shipped one) with its ``include`` and its DBC
files exactly as a bench would, then prints every channel's mapping (direction, channel,
message and frame id, signal and page, scale, offset, unit, period and where it comes from,
timeout), the enables, the fault words with their bit names, the channels declared
unavailable, and every warning. Nothing is sent. Exit status 0 if the profile loads, 2 with
the ``ProfileError`` (file, key, value, limit) if it does not.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, TextIO


def add_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "can",
        help="CAN bench profiles: check one against its DBC files",
        description="CAN bench profiles.",
    )
    can_sub = p.add_subparsers(dest="can_command", metavar="CAN_COMMAND", required=True)
    check = can_sub.add_parser(
        "check",
        help="load a profile and print its mapping and warnings",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    check.add_argument("profile", help="bench profile YAML, or the name of a shipped one")
    check.set_defaults(func=main_check)
    return p


def main_check(args: argparse.Namespace) -> int:
    from service.bench.canbus.profile import ProfileError, load_profile

    try:
        profile = load_profile(args.profile)
    except ProfileError as exc:
        print(f"drivebench can check: {exc}", file=sys.stderr)
        return 2
    print_profile(profile, sys.stdout)
    return 0


def _num(v: float) -> str:
    return f"{v:.10g}"


def print_profile(profile: Any, out: TextIO) -> None:
    """The mapping of a resolved ``Profile``, one line per channel, then the warnings."""
    from service.bench.canbus.profile import ChannelSignal

    w = out.write
    w(f"profile {profile.name}: {profile.path}\n")
    w(f"dbc: {', '.join(str(p) for p in profile.dbc_paths)}\n")
    r = profile.ratings
    w(
        f"ratings: {_num(r.max_torque_nm)} N m, {_num(r.max_speed_rpm)} rpm, "
        f"{_num(r.max_power_w)} W, winding {_num(r.max_winding_temp_c)} C, housing "
        f"{_num(r.max_housing_temp_c)} C\n\n"
    )
    rows: list[tuple[str, ...]] = [
        ("dir", "channel", "message", "id", "signal", "mux", "scale", "offset", "unit", "period")
    ]

    def row(direction: str, cs: ChannelSignal, period: str) -> None:
        msg = cs.message
        rows.append(
            (
                direction,
                cs.channel,
                msg.name,
                f"0x{msg.frame_id:X}{' (29-bit)' if msg.is_extended_frame else ''}",
                cs.signal.name + (" (float)" if cs.signal.is_float else ""),
                "-" if cs.mux is None else str(cs.mux),
                _num(cs.scale),
                _num(cs.offset),
                cs.signal.unit or "-",
                period,
            )
        )

    def period(spec: Any, timeout: bool) -> str:
        text = f"{spec.period_s * 1e3:g} ms" + (" (DBC)" if spec.period_from_dbc else "")
        return text + (f", timeout {spec.timeout_s * 1e3:g} ms" if timeout else "")

    for cs in profile.commands.values():
        row("tx", cs, period(profile.tx[cs.message.name], False))
    for cs in profile.measurements.values():
        row("rx", cs, period(profile.rx[cs.message.name], True))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r_ in rows:
        w("  ".join(c.ljust(n) for c, n in zip(r_, widths, strict=True)).rstrip() + "\n")
    w("\n")
    for e in profile.enables:
        w(
            f"enable: {e.message.name}.{e.signal.name} on {_num(e.on_value)}, "
            f"off {_num(e.off_value)}\n"
        )
    for fw in profile.fault_words:
        bits = ", ".join(f"{b}: {n}" for b, n in sorted(fw.bits.items())) or "no bit names"
        w(f"fault word {fw.channel.channel}: {fw.name} ({fw.channel.signal.length} bits; {bits})\n")
    for name, spec in profile.tx.items():
        extra = []
        if spec.constants:
            extra.append(f"constants {spec.constants}")
        if spec.counter is not None:
            extra.append(f"counter {spec.counter.name}")
        if extra:
            w(f"transmit {name}: {'; '.join(extra)}\n")
    for name, rspec in profile.rx.items():
        if rspec.pages:
            w(f"receive {name}: multiplexed, pages {', '.join(map(str, rspec.pages))}\n")
        if rspec.counter is not None:
            w(f"receive {name}: counter {rspec.counter.name}\n")
    w(f"unavailable: {', '.join(sorted(profile.unavailable)) or 'none'}\n")
    p21 = profile.p21
    modes = [m for m in ("p12", "full") if not profile.decoupling_missing(m)]
    w(f"decoupling: none{''.join(', ' + m for m in modes)}")
    if p21 is not None:
        w(
            f" (P21: J_M {_num(p21.j_m)}, B_M {_num(p21.b_m)}, J_DN {_num(p21.j_dn)}, "
            f"B_D {_num(p21.b_d)})"
        )
    w("\n")
    _print_protocol(profile.protocol, w)
    for warning in profile.warnings:
        w(f"warning: {warning}\n")
    if not profile.warnings:
        w("no warnings\n")


def _print_protocol(protocol: Any, w: Any) -> None:
    """The device protocol: sign signals, polled messages and the steps of each sequence."""
    for d in (*protocol.command_directions, *protocol.measurement_directions):
        w(
            f"direction: {d.channel}'s sign in {d.message}.{d.signal} "
            f"(positive {_num(d.positive)}, negative {_num(d.negative)}); magnitude on the bus\n"
        )
    for poll in protocol.polled:
        how = "remote frame" if poll.request is None else f"request {poll.request.name}"
        w(f"polled: {poll.message.name} every {poll.period_s * 1000:g} ms by {how}\n")
    for name in ("startup", "enable", "shutdown"):
        for step in getattr(protocol, name):
            w(f"{name} step: {_describe_step(step)}\n")


def _describe_step(step: Any) -> str:
    from service.bench.canbus.protocol import Hold, SendOnce

    if isinstance(step, Hold):
        return f"hold {step.message} {step.values} for {step.for_s:g} s"
    if isinstance(step, SendOnce):
        return f"send once {step.message.name} {step.values}"
    return (
        f"wait until {step.message}.{step.signal.name} {step.expected}, "
        f"timeout {step.timeout_s:g} s"
    )
