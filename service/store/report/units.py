"""A quantity's unit from its name: the unit is the name's last part (DESIGN.md conventions)."""

from __future__ import annotations

#: name suffix -> unit as printed (the longest suffix that matches wins)
SUFFIX_UNITS: dict[str, str] = {
    "_k_per_h": "K/h",
    "_rpm_per_s": "rpm/s",
    "_nm_per_s": "N m/s",
    "_pct": "%",
    "_rpm": "rpm",
    "_nm": "N m",
    "_w": "W",
    "_v": "V",
    "_a": "A",
    "_c": "°C",
    "_k": "K",
    "_s": "s",
}
_BY_LENGTH = sorted(SUFFIX_UNITS.items(), key=lambda item: -len(item[0]))


def unit_of(name: str) -> str:
    """``speed_rpm`` -> ``rpm``, ``winding_temp_c`` -> ``°C``, ``t_s`` -> ``s``; ``""`` for a
    name that carries no unit (``efficiency``, ``steady``). An uncertainty has its quantity's
    unit: ``loss_w_u95`` -> ``W``."""
    name = name.removesuffix("_u95")
    for suffix, unit in _BY_LENGTH:
        if name.endswith(suffix) or name == suffix[1:]:
            return unit
    return ""
