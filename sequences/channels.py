"""A plan against a bench that does not measure every channel (a CAN profile's
``measurements.unavailable``; ``service.bench.features.PartialChannels``).

Checked when a run is submitted (the service: 422) and again before anything moves
(``service.engine.execute``), against the channels the bench declares unavailable:

* a sequence limit on a missing channel (``max_winding_temp_c``, ``max_housing_temp_c``), a
  thermal hold or a cool-down on one: refused (:class:`MissingChannel`, naming the channel and
  the step), because the limit or the step could never be judged;
* a steady criterion on a missing channel (the built-in default waits on ``dc_current_a``) is
  dropped from its ``wait_steady``, and said so in a note (an ``info`` event of the run); a
  ``wait_steady`` left with no criterion is refused;
* a measured channel that is missing has no statistics in the point; a point's efficiency is
  NaN when ``dc_voltage_v`` or ``dc_current_a`` is missing (``service.engine.channels``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence

from sequences.steps import Cooldown, SetDecoupling, Step, ThermalHold, WaitSteady

#: sequence limits and the channel each one watches
LIMIT_CHANNELS: dict[str, str] = {
    "max_winding_temp_c": "winding_temp_c",
    "max_housing_temp_c": "housing_temp_c",
}


class MissingChannel(ValueError):
    """The plan needs a channel the bench does not measure. ``loc``: where in the document
    (``("limits", "max_housing_temp_c")``; empty for a step, whose place is in the message)."""

    def __init__(self, message: str, channel: str, loc: tuple[str | int, ...] = ()) -> None:
        super().__init__(message)
        self.channel = channel
        self.loc = loc


def decoupling_refusal(
    steps: Sequence[Step], missing: Mapping[str, Sequence[str]], bench: str
) -> str | None:
    """Why the plan cannot run on a bench that lacks ``missing[mode]`` for a decoupling mode
    (a CAN profile without the dynamometer's feed-forward, its regulator output or P21's
    parameters), naming the first step that sets such a mode; ``None`` if it can."""
    for i, step in enumerate(steps):
        if isinstance(step, SetDecoupling) and missing.get(step.mode):
            return (
                f"plan step {i} sets decoupling {step.mode!r}, which bench {bench} cannot "
                f"realise: it has no {'; no '.join(missing[step.mode])}"
            )
    return None


def fit_to_channels(
    steps: Sequence[Step], limits: Iterable[str], unavailable: frozenset[str], bench: str
) -> tuple[list[Step], list[str]]:
    """The steps with steady criteria on missing channels dropped, and notes saying which;
    :class:`MissingChannel` for a limit, thermal hold or cool-down on a missing channel."""
    if not unavailable:
        return list(steps), []
    for key in limits:
        ch = LIMIT_CHANNELS.get(key)
        if ch in unavailable:
            raise MissingChannel(
                f"limits.{key}: bench {bench} does not measure {ch} (its profile lists it "
                "under measurements.unavailable), so this limit could never be judged; drop the "
                "limit or run on a bench that measures it",
                ch,
                ("limits", key),
            )
    out: list[Step] = []
    dropped: dict[str, int] = {}
    for i, step in enumerate(steps):
        if isinstance(step, ThermalHold | Cooldown):
            ch = step.criteria.channel if isinstance(step, ThermalHold) else step.channel
            if ch in unavailable:
                kind = "thermal_hold" if isinstance(step, ThermalHold) else "cooldown"
                raise MissingChannel(
                    f"plan step {i} ({kind}) watches {ch}, which bench {bench} does not measure "
                    "(measurements.unavailable of its profile)",
                    ch,
                )
        if isinstance(step, WaitSteady):
            keep = tuple(c for c in step.criteria.channels if c.channel not in unavailable)
            if len(keep) != len(step.criteria.channels):
                if not keep:
                    names = ", ".join(c.channel for c in step.criteria.channels)
                    raise MissingChannel(
                        f"plan step {i} (wait_steady) waits only on {names}, which bench {bench} "
                        "does not measure: give it a channel the bench has",
                        step.criteria.channels[0].channel,
                    )
                for c in step.criteria.channels:
                    if c.channel in unavailable:
                        dropped[c.channel] = dropped.get(c.channel, 0) + 1
                criteria = dataclasses.replace(step.criteria, channels=keep)
                step = dataclasses.replace(step, criteria=criteria)
        out.append(step)
    notes = [
        f"steady criteria on {ch} not judged in {n} wait_steady step(s): bench {bench} does "
        "not measure it"
        for ch, n in sorted(dropped.items())
    ]
    return out, notes
