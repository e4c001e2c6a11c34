"""The one place concrete bench adapters are chosen (DESIGN: composition from configuration).

``build_benches(settings)`` turns the ``benches`` setting into ``BenchSlot`` values: ``"sim"``
-> a simulated bench with the paper's Table 1 parameters (``sim-1``, ``sim-2``, ... when repeated;
``"sim:NAME"`` names it, so that hosts sharing one database do not both have a ``sim-1``),
anything else -> a CAN profile path (``service.bench.canbus``), talking to the in-process
emulator when ``emulate`` is set. Building a slot opens nothing: a slot opens a fresh bench for
each run (``slot.open()``, in the worker that holds the bench's lease), so every run starts from
the same bench state (a simulated bench at ambient temperature).
"""

from __future__ import annotations

import importlib
import logging
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from service.bench.port import Bench, ChannelResolution, Ratings
from service.bench.sensors import CalibrationPolicy
from service.settings import Settings

log = logging.getLogger(__name__)


#: the name of a simulated bench given as ``sim:NAME`` (default names: sim-1, sim-2, ...)
SIM_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}")


class CompositionError(Exception):
    """A bench entry in the settings cannot be turned into a bench (the message says why)."""


@dataclass(frozen=True)
class BenchSlot:
    """A bench this process drives: how to open it, and what it is."""

    id: str
    kind: str  # "sim" | "can"
    open: Callable[[], Bench] = field(repr=False)
    ratings: Ratings
    snapshot: dict[str, Any]
    #: step, period and signal of each measured channel (for the resolution warnings)
    resolution: dict[str, ChannelResolution] = field(default_factory=dict)


def _sim_slot(
    bench_id: str, seed: int, pace: float | None, policy: CalibrationPolicy = "refuse"
) -> BenchSlot:
    from service.bench.simulated import SimulatedBench
    from sim.params import SimParams

    def make() -> SimulatedBench:
        return SimulatedBench(
            name=bench_id, params=SimParams(), seed=seed, pace=pace, calibration_policy=policy
        )

    def open_bench() -> Bench:
        return make()

    with make() as probe:
        return BenchSlot(
            bench_id,
            "sim",
            open_bench,
            probe.ratings,
            dict(probe.snapshot()),
            dict(probe.resolution),
        )


def _can_slot(profile_path: str, settings: Settings, taken: set[str]) -> BenchSlot:
    """A CAN bench from a profile file (or the name of a shipped profile). With ``emulate`` it
    talks to the in-process emulator on a virtual bus, else to ``can_interface``/``can_channel``.
    Building the slot loads the profile and its DBC only: nothing is opened, nothing is sent
    (that is the worker's, after it took the bench's lease)."""
    try:
        canbus: Any = importlib.import_module("service.bench.canbus")
        opener = canbus.open_bench
        profile = canbus.load_profile(profile_path)
    except (ImportError, AttributeError) as exc:
        raise CompositionError(
            f"bench {profile_path!r}: the CAN adapter (service.bench.canbus.open_bench) is not "
            f"available in this build ({exc})"
        ) from exc
    except Exception as exc:  # ProfileError names the file, the key and the value
        raise CompositionError(f"bench {profile_path!r}: {exc}") from exc
    for warning in profile.warnings:  # what `drivebench can check` prints
        log.warning("bench %s: %s", profile.name, warning)
    if settings.emulate:
        bus: dict[str, Any] = {"interface": "virtual", "emulate": True}
    else:
        bus = {
            "interface": settings.can_interface,
            "channel": settings.can_channel,
            "emulate": False,
        }
    if profile.name in taken:
        raise CompositionError(
            f"bench {profile_path!r}: the name {profile.name!r} is already used by another bench"
        )

    def open_bench() -> Bench:
        bench: Bench = opener(profile, **bus)
        return bench

    snapshot = {
        "kind": "can",
        "name": profile.name,
        "ratings": profile.ratings.model_dump(),
        "profile": profile.snapshot(),
        "interface": bus["interface"],
        "channel": bus.get("channel") or "virtual (emulated)",
    }
    resolution = importlib.import_module("service.bench.canbus.resolution").profile_resolution(
        profile
    )
    _warn_resolution(profile.name, profile.ratings, resolution)
    return BenchSlot(profile.name, "can", open_bench, profile.ratings, snapshot, resolution)


def _warn_resolution(name: str, ratings: Ratings, resolution: dict[str, ChannelResolution]) -> None:
    """At profile load: a logged warning for each shipped sequence the profile's signal
    resolution is coarse for (``sequences.resolution``; a run warns again for its own)."""
    from sequences import SequenceError, compile_sequence, library
    from sequences.resolution import resolution_warnings

    for seq_name, sequence in sorted(library().items()):
        try:
            steps = compile_sequence(sequence, ratings).steps
        except SequenceError:
            continue  # does not fit this bench: nothing to warn about
        for w in resolution_warnings(steps, resolution):
            log.warning("bench %s, shipped sequence %s: %s", name, seq_name, w.message)


def build_benches(settings: Settings) -> list[BenchSlot]:
    """One slot per entry of ``settings.benches``, in order; ids are unique."""
    slots: list[BenchSlot] = []
    n_sim = 0
    for entry in settings.benches:
        taken = {s.id for s in slots}
        if entry == "sim" or entry.startswith("sim:"):
            n_sim += 1
            name = entry[4:] or f"sim-{n_sim}"
            if not SIM_NAME.fullmatch(name) or name in taken:
                raise CompositionError(
                    f"bench {entry!r}: name a simulated bench 'sim:NAME' with a NAME of letters, "
                    "digits, '.', '_' or '-' that no other bench has"
                )
            slots.append(
                _sim_slot(
                    name,
                    seed=n_sim - 1,
                    pace=settings.pace,
                    policy=settings.sim_calibration_policy,
                )
            )
        else:
            slots.append(_can_slot(entry, settings, taken))
    log.info("benches: %s", ", ".join(f"{s.id} ({s.kind})" for s in slots))
    return slots
