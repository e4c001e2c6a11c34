"""The Bench port: what the engine needs of a test bed, and nothing more.

One protocol, many adapters (``simulated.py`` over ``sim/``, ``canbus/`` over python-can). The
engine only ever talks to this protocol; ``tests/contract/`` runs one suite against every adapter.

Time is the bench's: ``read(duration_s)`` returns the samples covering the next ``duration_s`` of
bench time. A simulated bench computes them (as fast as it can, or paced); a hardware bench waits
for them. Nothing above the port sleeps or reads the wall clock.

Commands are one value type (``service.bench.commands``): ``bench.command(CommandUpdate(
drive_torque_nm=Setpoint.step(30.0)))`` changes the torque set point and nothing else. Optional
features (raw logging, reset, fault injection, hold block length) are the small protocols of
``service.bench.features``, checked with ``isinstance``. The efficiency rule (``efficiency``,
``POWER_FLOOR_W``) is the simulator's truth's own (``sim.efficiency``), so measurement and truth
cannot disagree on what "no efficiency" means.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from service.bench.commands import (
    AT_REST,
    KEEP,
    NO_CHANGE,
    Commands,
    CommandUpdate,
    DecouplingMode,
    Keep,
    Setpoint,
)
from sim.efficiency import POWER_FLOOR_W, efficiency

__all__ = [
    "AT_REST",
    "CHANNELS",
    "KEEP",
    "NO_CHANGE",
    "POWER_FLOOR_W",
    "RPM_TO_RAD_S",
    "Bench",
    "BenchClosed",
    "BenchError",
    "BenchFault",
    "ChannelResolution",
    "CommandUpdate",
    "Commands",
    "DecouplingMode",
    "Keep",
    "Ratings",
    "SampleBlock",
    "Setpoint",
    "StaleData",
    "efficiency",
]

#: Measured channels every bench delivers, with their units in their names (DESIGN.md).
CHANNELS: tuple[str, ...] = (
    "speed_rpm",
    "torque_nm",
    "drive_torque_cmd_nm",
    "speed_cmd_rpm",
    "dc_voltage_v",
    "dc_current_a",
    "winding_temp_c",
    "housing_temp_c",
)

RPM_TO_RAD_S = 2.0 * math.pi / 60.0


class Ratings(BaseModel):
    """The bench envelope. Sequences are validated against it before anything moves."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    max_torque_nm: float = Field(
        default=52.0, gt=0, description="peak drive torque, both directions"
    )
    max_speed_rpm: float = Field(
        default=2000.0, gt=0, description="peak shaft speed, both directions"
    )
    max_power_w: float = Field(
        default=11000.0, gt=0, description="peak mechanical power |T * omega|"
    )
    max_winding_temp_c: float = Field(
        default=155.0, gt=0, description="winding temperature alarm limit"
    )
    max_housing_temp_c: float = Field(
        default=100.0, gt=0, description="housing temperature alarm limit"
    )


class BenchError(Exception):
    """Base of everything a bench adapter raises."""


class BenchFault(BenchError):
    """The bench reports (or the adapter detected) a condition that requires a safe stop.

    ``limit`` names the check (for example ``stale_data``, ``bus_off``, ``drive_fault``),
    ``value`` what was seen and ``t_s`` the bench time at which it was seen; ``details`` what
    else the adapter knows (a drive fault: its fault words and the names of the bits set), for
    the run's events.
    """

    def __init__(
        self,
        limit: str,
        message: str,
        *,
        value: float | None = None,
        t_s: float | None = None,
        details: Mapping[str, object] | None = None,
    ) -> None:
        super().__init__(message)
        self.limit = limit
        self.value = value
        self.t_s = t_s
        self.details: dict[str, object] = dict(details or {})


class StaleData(BenchFault):
    """A required measurement stopped arriving (or never arrived)."""

    def __init__(
        self, message: str, *, value: float | None = None, t_s: float | None = None
    ) -> None:
        super().__init__("stale_data", message, value=value, t_s=t_s)


class BenchClosed(BenchError):
    """The bench was used after ``close()``."""


@dataclass(frozen=True)
class ChannelResolution:
    """How finely and how often a bench reports one channel.

    ``step``: the quantisation step in the channel's unit (0 where the value is not quantised:
    a float signal, an ideal sensor). A CAN signal's is ``|DBC factor x profile scale|``.
    ``period_s``: how often a new value arrives (a CAN message's period; the simulator's sample
    interval, or its configured sensor report period).
    """

    step: float
    period_s: float
    #: what carries it: ``MESSAGE.Signal`` on CAN, ``sensor`` on the simulator
    signal: str = ""

    def to_dict(self) -> dict[str, float | str]:
        return {"signal": self.signal, "step": self.step, "period_s": self.period_s}


@dataclass(frozen=True)
class SampleBlock:
    """Samples covering one span of bench time: ``t_s`` and one float64 array per channel.

    ``fresh`` says, per channel, which samples are new arrivals (a frame received in the grid
    interval that ends at the sample): a bench that resamples slower reports onto its grid
    (sample and hold) gives the channel a boolean mask; a channel without one is fresh at every
    sample (the simulator's sensors, unless it is given a report period). Statistics are taken
    over the fresh samples only (``fresh_values``): the held copies are not measurements.
    """

    t_s: NDArray[np.float64]
    channels: Mapping[str, NDArray[np.float64]]
    #: Noise-free values where the bench knows them (the simulator); empty on hardware.
    truth: Mapping[str, NDArray[np.float64]] = field(default_factory=dict)
    #: Channel -> which samples are fresh arrivals; a channel not here is fresh at every sample.
    fresh: Mapping[str, NDArray[np.bool_]] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def __getitem__(self, channel: str) -> NDArray[np.float64]:
        return self.channels[channel]

    @property
    def t_end_s(self) -> float:
        return float(self.t_s[-1]) if len(self) else math.nan

    def fresh_mask(self, channel: str) -> NDArray[np.bool_]:
        """Which samples of ``channel`` are fresh arrivals (all of them without a mask)."""
        mask = self.fresh.get(channel)
        return np.ones(len(self), dtype=np.bool_) if mask is None else mask

    def fresh_values(self, channel: str) -> NDArray[np.float64]:
        """The values of ``channel`` that arrived in this block (not the held copies)."""
        values = self.channels[channel]
        mask = self.fresh.get(channel)
        return values if mask is None else values[mask]

    @staticmethod
    def concat(blocks: list[SampleBlock]) -> SampleBlock:
        """Join consecutive blocks (channels present in every block)."""
        blocks = [b for b in blocks if len(b)]
        if not blocks:
            return SampleBlock(np.empty(0), {})
        names = set(blocks[0].channels).intersection(*(b.channels for b in blocks[1:]))
        truth_names = set(blocks[0].truth).intersection(*(b.truth for b in blocks[1:]))
        masked = sorted(n for n in names if any(n in b.fresh for b in blocks))
        return SampleBlock(
            np.concatenate([b.t_s for b in blocks]),
            {n: np.concatenate([b.channels[n] for b in blocks]) for n in sorted(names)},
            {n: np.concatenate([b.truth[n] for b in blocks]) for n in sorted(truth_names)},
            {n: np.concatenate([b.fresh_mask(n) for b in blocks]) for n in masked},
        )


@runtime_checkable
class Bench(Protocol):
    """A test bed: a torque-controlled drive motor against a speed-controlled dynamometer.

    Contract (checked by ``tests/contract/``):

    * context manager; ``close()`` is idempotent and calls ``safe_stop()`` first;
    * ``command`` only stores set points (clamped to the ratings is the adapter's duty on
      hardware; the engine validates before); they take effect from the next command sample;
      a step reaches the command channel within ``command_period_s``, a ramp moves it at its
      rate from where it is, and a field the update keeps is not touched;
    * ``read(duration_s)`` returns a block whose ``t_s`` continues the previous block's without
      gap or overlap, covering ``duration_s`` of bench time (a hardware bench may return fewer
      samples; it raises ``StaleData`` when required data is missing); a channel reported slower
      than the grid and held onto it has a ``fresh`` mask marking the samples where a value
      arrived, and between them the samples hold the last arrival;
    * ``safe_stop()`` is idempotent and never raises: drive torque ramps to zero, then speed ramps
      to zero, then the drives are disabled;
    * ``time_s`` is the bench time of the last sample read.
    """

    name: str

    @property
    def ratings(self) -> Ratings: ...

    @property
    def time_s(self) -> float: ...

    @property
    def commands(self) -> Commands: ...

    @property
    def command_period_s(self) -> float:
        """How often the bench takes a new command: a step reaches the command channel within
        one such period (the simulator: one sample; CAN: the fastest command message)."""
        ...

    def command(self, update: CommandUpdate) -> None:
        """Apply ``update`` (``service.bench.commands``): kept fields stay exactly as they are,
        a ramp in flight included; a new set point starts from the command's present value."""
        ...

    def read(self, duration_s: float) -> SampleBlock: ...

    def safe_stop(self) -> None: ...

    def snapshot(self) -> dict[str, object]:
        """What this bench is (kind, ratings, parameters or profile), stored with each run."""
        ...

    def close(self) -> None: ...

    def __enter__(self) -> Bench: ...

    def __exit__(self, *exc: object) -> None: ...
