"""CAN-attached benches: a bench profile (YAML) maps the bench's channels onto a lab's DBC.

Public API::

    from service.bench.canbus import open_can_bench, load_profile, CanBench, Emulator

    bench = open_can_bench("drivebench-default")          # virtual bus + in-process emulator
    bench = open_can_bench("lab.yaml", interface="socketcan", channel="can0", emulate=False)
    bench.start_raw_log("runs/42/can.blf"); ...; bench.stop_raw_log(); bench.raw_log_path
    bench.reset()                                         # operator reset of a latched fault

See ``docs/can.md``.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from service.bench.canbus.backend import CanBench, Mode
from service.bench.canbus.profile import Profile, ProfileError, builtin_profile, load_profile

__all__ = [
    "CanBench",
    "Emulator",
    "Mode",
    "Profile",
    "ProfileError",
    "builtin_profile",
    "load_profile",
    "open_bench",
    "open_can_bench",
    "tune_for_realtime",
]

BusWrapper = Callable[[Any], Any]


def open_can_bench(
    profile_path: Path | str | Profile,
    interface: str = "virtual",
    channel: str | None = None,
    emulate: bool = True,
    sim_params: Any = None,
    seed: int = 0,
    *,
    name: str | None = None,
    noise: bool = True,
    bus_kwargs: dict[str, Any] | None = None,
    bus_wrapper: BusWrapper | None = None,
    emulator_bus_wrapper: BusWrapper | None = None,
    realtime_tuning: bool = True,
    emulator_latency_s: float | None = None,
) -> CanBench:
    """Open a CAN bench from a profile (a path, or the name of a shipped profile).

    ``emulate=True`` starts :class:`Emulator` in this process on its own bus object on the same
    channel (on ``virtual`` a fresh channel name is chosen unless one is given, so benches do not
    hear each other). ``sim_params`` (``SimParams``, a mapping or a file) and ``seed`` configure
    the emulated bed. ``bus_wrapper``/``emulator_bus_wrapper`` wrap the buses (for instance in
    :class:`~service.bench.canbus.faultbus.FaultInjectingBus`). The bench stops the emulator on
    ``close()``. ``emulator_latency_s`` overrides the emulator's transport latency
    (``protocol.emulated.latency_s``). ``realtime_tuning`` applies :func:`tune_for_realtime`
    to this process (once per process, whatever the number of benches) and gives this bench's
    transmit, receive and emulator threads SCHED_FIFO priority where permitted.
    """
    import can

    from service.bench.canbus.emulator import Emulator

    if realtime_tuning:
        tune_for_realtime()

    profile = profile_path if isinstance(profile_path, Profile) else load_profile(profile_path)
    if channel is None:
        if interface != "virtual":
            raise ValueError(f"interface {interface!r} needs a channel (for example can0)")
        channel = f"drivebench-{uuid.uuid4().hex[:8]}"
    kwargs = dict(bus_kwargs or {})
    emulator: Emulator | None = None
    if emulate:
        ebus = can.Bus(interface=interface, channel=channel, **kwargs)
        if emulator_bus_wrapper is not None:
            ebus = emulator_bus_wrapper(ebus)
        emulator = Emulator(
            profile,
            ebus,
            params=sim_params,
            seed=seed,
            noise=noise,
            realtime=realtime_tuning,
            latency_s=emulator_latency_s,
        )
        emulator.start()
    try:
        bus = can.Bus(interface=interface, channel=channel, **kwargs)
        if bus_wrapper is not None:
            bus = bus_wrapper(bus)
        on_close = [emulator.stop] if emulator is not None else []
        bench = CanBench(profile, bus, name=name, on_close=on_close, realtime=realtime_tuning)
    except BaseException:
        if emulator is not None:
            emulator.stop()
        raise
    bench.emulator = emulator
    return bench


#: the name ``service.composition`` looks up
open_bench = open_can_bench


def tune_for_realtime() -> bool:
    """See :func:`service.bench.canbus.realtime.tune_process` (once per process; ``True`` if
    this call tuned it)."""
    from service.bench.canbus.realtime import tune_process

    return tune_process()


def __getattr__(name: str) -> Any:
    if name == "Emulator":  # imports sim/ only when asked for
        from service.bench.canbus.emulator import Emulator

        return Emulator
    raise AttributeError(name)
