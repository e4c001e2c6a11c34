"""What a bench without DC channels means for a point's efficiency (see ``sequences.channels``
for what it means for a plan)."""

from __future__ import annotations

#: the channels electrical power (and so efficiency) needs: p_elec_w = dc_voltage_v x dc_current_a
ELECTRICAL: tuple[str, ...] = ("dc_voltage_v", "dc_current_a")


def efficiency_note(unavailable: frozenset[str]) -> str | None:
    """Why every point's efficiency is NaN on this bench, or None."""
    missing = [c for c in ELECTRICAL if c in unavailable]
    if not missing:
        return None
    return (
        f"NaN: the bench does not measure {' or '.join(missing)}, so there is no electrical "
        "power (p_elec_w = dc_voltage_v x dc_current_a)"
    )
