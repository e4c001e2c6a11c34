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
from service.bench.sensors import SensorSpec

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
class DeclaredSensors(Protocol):
    """The error bounds of the bench's sensors (``service.bench.sensors``), channel -> spec:
    the engine states each point's uncertainty from them. A bench without this feature, or
    with a channel missing, gets a budget without those terms and a warning in the evidence."""

    @property
    def sensor_specs(self) -> Mapping[str, SensorSpec]: ...


@runtime_checkable
class CertifiedSensors(Protocol):
    """A bench whose declared sensor bounds a run's calibration certificates replace: the
    worker hands it the bounds of the sensors registered for the run (``service.store.sensors``)
    before the run, channel by channel; the channels without one keep the declared bounds."""

    def certify_sensors(self, specs: Mapping[str, SensorSpec]) -> None: ...


@runtime_checkable
class DecouplerTuning(Protocol):
    """The decoupler's estimates of the mechanics, P21 = (J_M s + B_M) / (J_DN s + B_D) (eq. 12),
    can be set while the bench runs (an identification's result applied): the simulator's
    ``dec_*``, a CAN bench's host-side P21. Full decoupling continues bumplessly."""

    @property
    def decoupler_estimates(self) -> tuple[float, float, float, float]:
        """(J_M, B_M, J_DN, B_D) in use, kg m^2 and N m s/rad."""
        ...

    def set_decoupler_estimates(self, j_m: float, b_m: float, j_dn: float, b_d: float) -> None:
        """Use these estimates from the next command sample on (ValueError if J_M, J_DN or B_D
        is not > 0 or B_M < 0)."""
        ...


def check_decoupler_estimates(j_m: float, b_m: float, j_dn: float, b_d: float) -> None:
    """ValueError naming the estimate that P21 cannot use (eq. 12)."""
    for name, value, positive in (
        ("j_m", j_m, True),
        ("b_m", b_m, False),
        ("j_dn", j_dn, True),
        ("b_d", b_d, True),
    ):
        ok = value > 0 if positive else value >= 0
        if not (isinstance(value, int | float) and ok and value < float("inf")):
            raise ValueError(
                f"decoupler estimate {name} = {value!r} is invalid: must be "
                f"{'> 0' if positive else '>= 0'} and finite"
            )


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
