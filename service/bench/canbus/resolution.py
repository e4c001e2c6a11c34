"""The resolution of a profile's measured channels, from the profile and its DBC alone.

A channel's step is ``|DBC factor x profile scale|``: the DBC factor is the signal's own
resolution in its unit (``0.1`` for a current sent in 0.1 A steps), the profile's ``scale``
converts it into the channel's unit. A float signal has no step (0). The period is that of the
message carrying it (``receive.MSG.period_s``).
"""

from __future__ import annotations

from service.bench.canbus.profile import Profile
from service.bench.port import CHANNELS, ChannelResolution

__all__ = ["profile_resolution"]


def profile_resolution(profile: Profile) -> dict[str, ChannelResolution]:
    """Channel -> step, period and ``MESSAGE.Signal`` of each measured bench channel."""
    return {
        ch: ChannelResolution(
            step=0.0 if cs.signal.is_float else abs(float(cs.signal.scale) * cs.scale),
            period_s=profile.rx[cs.message.name].period_s,
            signal=f"{cs.message.name}.{cs.signal.name}",
        )
        for ch, cs in profile.measurements.items()
        if ch in CHANNELS
    }
