"""``include:``: a profile takes another file's devices (say, the lab's dynamometer and
transducer) instead of repeating them.

The included file is read as YAML and merged into the including one before validation, key by
key, the including file winning:

* ``dbc``: the included file's DBC files are added after the profile's own (each relative to
  the file that names it);
* ``commands``, ``measurements``: per channel, what the including file gives (a mapping, or the
  channel listed under ``measurements.unavailable``) wins; a channel it does not mention is
  taken from the included file. ``commands.enable`` lists are joined (one enable per drive);
* ``transmit``, ``receive``: per message, the including file wins.

Nothing else of the included file is used (its name, ratings, safe stop...): a file written
only for inclusion holds only these keys; any other key it has is reported as a warning. An
included file may include another; a cycle is an error. :func:`expand` returns where every
merged entry came from, so an error in it names the included file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

#: the keys an included file contributes
MERGED_KEYS: tuple[str, ...] = ("dbc", "commands", "measurements", "transmit", "receive")
#: keys an included file may have that are not merged, without a warning
QUIET_KEYS = frozenset({"include", "description"})


class IncludeError(Exception):
    def __init__(self, file: Path, key: str, message: str) -> None:
        self.file = file
        self.key = key
        super().__init__(message)


def read_yaml(path: Path, key: str = "file") -> dict[str, Any]:
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise IncludeError(path, key, f"cannot read {path}: {exc}") from exc
    except yaml.YAMLError as exc:
        raise IncludeError(path, key, f"not valid YAML: {exc}") from exc
    if not isinstance(raw, dict):
        raise IncludeError(path, key, "a profile is a YAML mapping at the top level")
    return raw


def _dbc_list(raw: dict[str, Any], base: Path) -> list[str]:
    value = raw.get("dbc")
    items = [value] if isinstance(value, str) else list(value or [])
    # relative to the file that names them (an absolute path stays as it is)
    return [str(base / i) if isinstance(i, str) else i for i in items]


def _names(value: Any) -> list[str]:
    """A list of channel names as written (one name alone counts as a list of one)."""
    if isinstance(value, str):
        return [value]
    return [v for v in value if isinstance(v, str)] if isinstance(value, list) else []


def expand(
    path: Path, raw: dict[str, Any], _chain: tuple[Path, ...] = ()
) -> tuple[dict[str, Any], dict[str, Path], list[str]]:
    """``raw`` (read from ``path``) with its ``include`` merged in; the file each merged entry
    came from (dotted keys); warnings."""
    raw = dict(raw)
    target = raw.pop("include", None)
    if target is None:
        return raw, {}, []
    if not isinstance(target, str):
        raise IncludeError(path, "include", f"give one file name, not {target!r}")
    inc_path = (path.parent / target).resolve()
    if inc_path in (*_chain, path):
        chain = " -> ".join(p.name for p in (*_chain, path, inc_path))
        raise IncludeError(path, "include", f"include cycle: {chain}")
    try:
        inc_data = read_yaml(inc_path, "include")
    except IncludeError as exc:  # the including file's key is what is wrong
        raise IncludeError(path, "include", f"include {target}: {exc}") from exc
    inc_raw, origin, warnings = expand(inc_path, inc_data, (*_chain, path))
    unused = sorted(set(inc_raw) - set(MERGED_KEYS) - QUIET_KEYS)
    if unused:
        warnings.append(
            f"{path}: include {target}: its keys {', '.join(unused)} are not used (an included "
            f"file contributes only {', '.join(MERGED_KEYS)})"
        )
    merged_origin: dict[str, Path] = {}

    own_value = raw.get("dbc")
    own_dbc = [own_value] if isinstance(own_value, str) else list(own_value or [])
    inc_dbc = _dbc_list(inc_raw, inc_path.parent)
    own_resolved = {(path.parent / d).resolve() for d in own_dbc if isinstance(d, str)}
    extra = [d for d in inc_dbc if Path(d).resolve() not in own_resolved]
    if own_dbc or extra:
        raw["dbc"] = own_dbc + extra

    for section in ("commands", "measurements", "transmit", "receive"):
        if not isinstance(inc_raw.get(section) or {}, dict):
            raise IncludeError(inc_path, section, f"{section} must be a mapping (included)")
        if not isinstance(raw.get(section) or {}, dict):
            return raw, merged_origin, warnings  # not a mapping: validation says so
    for section in ("commands", "measurements"):
        own = dict(raw.get(section) or {})
        inc = dict(inc_raw.get(section) or {})
        own_unavail = set(_names(own.get("unavailable")))
        inc_unavail = set(_names(inc.get("unavailable")))
        decided = (set(own) - {"enable", "unavailable"}) | own_unavail
        for ch, ref in inc.items():
            if ch in ("enable", "unavailable") or ch in decided:
                continue
            own[ch] = ref
            merged_origin[f"{section}.{ch}"] = origin.get(f"{section}.{ch}", inc_path)
        if section == "commands" and "enable" in inc:
            mine = own.get("enable") or []
            mine = [mine] if isinstance(mine, dict) else list(mine)
            theirs = inc["enable"]
            theirs = [theirs] if isinstance(theirs, dict) else list(theirs)
            for i in range(len(theirs)):
                where = origin.get(f"commands.enable.{i}", inc_path)
                merged_origin[f"commands.enable.{len(mine) + i}"] = where
            own["enable"] = mine + theirs
        taken_unavail = sorted(inc_unavail - decided)
        if section == "measurements" and (own_unavail or taken_unavail):
            own["unavailable"] = sorted(own_unavail) + taken_unavail
        if own:
            raw[section] = own

    for section in ("transmit", "receive"):
        own = dict(raw.get(section) or {})
        for name, spec in (inc_raw.get(section) or {}).items():
            if name not in own:
                own[name] = spec
                merged_origin[f"{section}.{name}"] = origin.get(f"{section}.{name}", inc_path)
        if own:
            raw[section] = own
    return raw, merged_origin, warnings
