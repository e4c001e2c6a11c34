"""DBC files -> one cantools database, and what a signal can carry.

A profile's ``dbc:`` is one file or a list (the inverter vendor's, the dynamometer's, the
transducer's). Each file is loaded on its own in cantools' strict mode (overlapping signals are
an error), then their messages go into one :class:`~cantools.database.can.Database`. cantools
itself would let a later file overwrite a message with the same frame id or name (with a log
line); here that is an error naming both files (:class:`DbcClash`), because which device owns
the id would otherwise depend on the order of the list.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cantools
from cantools.database.can import Database, Message, Signal

#: the largest finite value of an IEEE float of 32 and 64 bits
FLOAT_MAX = {32: struct.unpack("<f", bytes.fromhex("ffff7f7f"))[0], 64: 1.7976931348623157e308}


class DbcError(Exception):
    """A DBC file cannot be used; ``path`` is the file."""

    def __init__(self, path: Path, message: str) -> None:
        self.path = path
        super().__init__(message)


class DbcClash(DbcError):
    """Two DBC files define the same frame id or message name."""


@dataclass(frozen=True)
class Dbcs:
    """The database of every file, and which file each message came from."""

    db: Database
    paths: tuple[Path, ...]
    origin: dict[str, Path]

    def file_of(self, message: str) -> str:
        return self.origin[message].name

    def names(self) -> str:
        return ", ".join(p.name for p in self.paths)


def _frame_key(message: Message) -> str:
    bits = 29 if message.is_extended_frame else 11
    return f"0x{message.frame_id:X} ({bits}-bit)"


def load_dbcs(paths: Sequence[Path]) -> Dbcs:
    """Load every file (strict mode) into one database; a clash of frame id or message name
    between two files is a :class:`DbcClash` naming both."""
    messages: list[Message] = []
    origin: dict[str, Path] = {}
    by_id: dict[tuple[int, bool], tuple[str, Path]] = {}
    for path in paths:
        try:
            db = cantools.database.load_file(str(path), strict=True)
        except FileNotFoundError:
            raise DbcError(path, f"DBC file {path} not found") from None
        except Exception as exc:  # cantools raises several parse error types
            raise DbcError(path, f"cannot load DBC file {path}: {exc}") from exc
        if not isinstance(db, Database):
            raise DbcError(path, f"{path} is not a CAN database")
        for m in db.messages:
            if m.name in origin:
                raise DbcClash(
                    path,
                    f"message {m.name!r} is defined in {origin[m.name].name} and again in "
                    f"{path.name}: rename it in one of them",
                )
            key = (int(m.frame_id), bool(m.is_extended_frame))
            if key in by_id:
                other, other_path = by_id[key]
                raise DbcClash(
                    path,
                    f"frame id {_frame_key(m)} is message {other!r} in {other_path.name} and "
                    f"message {m.name!r} in {path.name}: two devices cannot send one id",
                )
            by_id[key] = (m.name, path)
            origin[m.name] = path
            messages.append(m)
    db = Database(messages=messages, strict=True)
    db.refresh()
    return Dbcs(db, tuple(paths), origin)


def signal_range(signal: Signal) -> tuple[float, float]:
    """Physical range of a signal: its DBC minimum/maximum, else what its bits hold (an IEEE
    float holds +-its largest finite value, whatever sign the DBC gives its raw value)."""
    if signal.is_float:
        raw_hi = FLOAT_MAX[signal.length]
        raw_lo = -raw_hi
    elif signal.is_signed:
        raw_lo, raw_hi = -(2 ** (signal.length - 1)), 2 ** (signal.length - 1) - 1
    else:
        raw_lo, raw_hi = 0, 2**signal.length - 1
    a, b = raw_lo * signal.scale + signal.offset, raw_hi * signal.scale + signal.offset
    lo, hi = min(a, b), max(a, b)
    if signal.minimum is not None:
        lo = max(lo, float(signal.minimum))
    if signal.maximum is not None:
        hi = min(hi, float(signal.maximum))
    return float(lo), float(hi)


def quantise(signal: Signal, value: float) -> float:
    """The physical value as the signal carries it: rounded to its resolution (integer
    signals, as cantools rounds), or to the float's precision (IEEE float signals)."""
    if signal.is_float:
        if signal.length == 32:
            raw = (value - signal.offset) / signal.scale
            raw = struct.unpack("<f", struct.pack("<f", raw))[0]
            return float(raw * signal.scale + signal.offset)
        return value
    raw_int = round((value - signal.offset) / signal.scale)
    return float(raw_int * signal.scale + signal.offset)
