"""Optional bench features: small protocols, checked with ``isinstance`` (never ``getattr``).

A bench implements the ones it has; the engine and the worker ask::

    if isinstance(bench, RawLogging):
        bench.start_raw_log(path)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from service.bench.port import ChannelResolution

if TYPE_CHECKING:  # the simulator is not imported with the port (a CAN bench has none)
    from sim.fastpath import HoldMeans


@runtime_checkable
class HoldBlocks(Protocol):
    """The block length the engine should read during holds (thermal holds, cool-downs).

    A simulated bench computing as fast as it can asks for long blocks: a 10 s block costs a few
    milliseconds, and an abort still lands within one block of bench time."""

    @property
    def hold_block_s(self) -> float: ...


@runtime_checkable
class RawLogging(Protocol):
    """Records every frame sent and received (a CAN bench) to a file per run."""

    def start_raw_log(self, path: Path | str) -> Path: ...

    def stop_raw_log(self) -> Path | None: ...

    @property
    def raw_log_error(self) -> str | None:
        """Why the current (or last) log stopped early; ``None`` while it records every frame."""
        ...


@runtime_checkable
class Resettable(Protocol):
    """An operator reset clears a latched fault and starts over from stopped."""

    def reset(self) -> None: ...


@runtime_checkable
class StaleDataInjection(Protocol):
    """For tests and demonstrations: from bench time ``after_s`` the measurements stop."""

    def inject_stale_data(self, after_s: float | None) -> None: ...


@runtime_checkable
class LastSample(Protocol):
    """The newest value of every channel, readable from other threads."""

    @property
    def last_sample(self) -> dict[str, float]: ...


@runtime_checkable
class PartialChannels(Protocol):
    """A bench that does not measure every channel of the port (a CAN profile's
    ``measurements.unavailable``): those channels are NaN in every block, and the engine does
    not supervise them; a sequence that needs one is refused before anything moves."""

    @property
    def unavailable_channels(self) -> frozenset[str]: ...


def unavailable_channels(bench: object) -> frozenset[str]:
    """The channels ``bench`` does not measure (none, for a bench that measures all)."""
    return bench.unavailable_channels if isinstance(bench, PartialChannels) else frozenset()


@runtime_checkable
class PartialDecoupling(Protocol):
    """A bench that cannot realise every decoupling mode (a CAN profile without the
    dynamometer's feed-forward, its regulator output or P21's parameters): a sequence that sets
    such a mode is refused before anything moves."""

    def decoupling_missing(self, mode: str) -> list[str]: ...


def decoupling_missing(bench: object, mode: str) -> list[str]:
    """What ``bench`` lacks for decoupling ``mode`` (nothing, for a bench that has every mode)."""
    return bench.decoupling_missing(mode) if isinstance(bench, PartialDecoupling) else []


@runtime_checkable
class Resolution(Protocol):
    """The quantisation step and report period of each measured channel: the engine states
    their effect in a point's evidence, and a sequence is checked against them."""

    @property
    def resolution(self) -> Mapping[str, ChannelResolution]: ...


@runtime_checkable
class WindowMeans(Protocol):
    """Means over consecutive windows of a hold, without the samples (the simulator at a steady
    operating point: ``sim.fastpath``). ``read_means(duration_s, span_s)`` advances the bench
    like ``read(duration_s)`` and returns the means over each ``span_s``
    (``sim.fastpath.HoldMeans``: ``t_s``, ``means``, ``truth``, ``peak``, ``t_end_s``,
    ``n_per_mean``), or ``None`` without advancing when it
    cannot give them exactly or ``accept(peak)`` refuses the bounds on every sample (then the
    caller reads the samples). For a step that judges only
    means and no sample is logged or traced: the engine's thermal hold."""

    def read_means(
        self,
        duration_s: float,
        span_s: float,
        accept: Callable[[Mapping[str, float]], bool] | None = None,
    ) -> HoldMeans | None: ...
