"""Frames <-> channel values, for one resolved profile.

One :class:`MessageCodec` per DBC message the profile uses, symmetric so the backend and the
emulator share it: the backend encodes commands and decodes measurements, the emulator does the
opposite. Command values are clamped to the bench ratings first (the torque on the bus never
exceeds ``max_torque_nm``), then converted (``signal = (channel - offset) / scale``) and clamped
to the signal's range, then encoded with ``strict=True``. Decoding uses ``decode_choices=False``
so a state signal with value names still comes back as a number.

The golden-frame tests (``tests/unit/test_can_codec.py``) check bytes computed by hand, so a
scaling bug that is symmetric between encoder and decoder still fails.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import cast

import can
from cantools.database.can import Message

from service.bench.canbus.dbcs import quantise, signal_range
from service.bench.canbus.profile import ChannelSignal, EnableSignal, Profile
from service.bench.canbus.protocol import Direction
from service.bench.commands import Setpoint
from service.bench.port import Ratings


class FrameError(ValueError):
    """A received frame cannot be decoded (wrong length, bad content)."""


def rated_limits(ratings: Ratings) -> dict[str, float]:
    """Symmetric limits on command channels, applied before any signal range."""
    return {
        "drive_torque_nm": ratings.max_torque_nm,
        "speed_rpm": ratings.max_speed_rpm,
        "dyno_torque_ff_nm": ratings.max_torque_nm,
    }


@dataclass(frozen=True)
class DecodedFrame:
    channels: dict[str, float]
    enabled: bool | None
    counter: int | None
    #: the multiplexer value of a multiplexed frame
    page: int | None = None


class MessageCodec:
    """Encode/decode one message: its channels, enable bits, constants and rolling counter."""

    def __init__(
        self,
        message: Message,
        channels: tuple[ChannelSignal, ...],
        *,
        enables: tuple[EnableSignal, ...] = (),
        constants: Mapping[str, float] | None = None,
        counter: str | None = None,
        counter_modulo: int = 0,
        safe: Mapping[str, float] | None = None,
        limits: Mapping[str, float] | None = None,
        pages: tuple[int, ...] = (),
        directions: tuple[Direction, ...] = (),
    ) -> None:
        self.message = message
        self.channels = channels
        self.enables = enables
        self.constants = dict(constants or {})
        self.counter_signal = counter
        self.counter_modulo = counter_modulo
        self.safe = dict(safe or {})
        self.limits = dict(limits or {})
        self._counter = 0
        #: a multiplexed message: its multiplexer signal and the pages sent in turn
        self.multiplexer = next((s.name for s in message.signals if s.is_multiplexer), None)
        self.pages = pages
        self._page_i = 0
        #: channels whose sign is a signal of its own (``protocol.direction``): the channel's
        #: signal carries the magnitude
        self.directions = {d.channel: d for d in directions}
        # every signal gets a value: unmapped receive-side signals default to 0 within range
        self._defaults = {}
        for s in message.signals:
            lo, hi = signal_range(s)
            self._defaults[s.name] = min(max(0.0, lo), hi)

    @property
    def frame_id(self) -> int:
        return int(self.message.frame_id)

    def clamp(self, channel: str, value: float) -> float:
        """The value as it will go on the bus: clamped to the rating, then the signal range."""
        if channel in self.directions:  # the magnitude goes on the bus, the sign beside it
            return math.copysign(self._clamp(channel, abs(value)), value)
        return self._clamp(channel, value)

    def _clamp(self, channel: str, value: float) -> float:
        limit = self.limits.get(channel)
        if limit is not None:
            value = min(max(value, -limit), limit)
        for cs in self.channels:
            if cs.channel == channel:
                # the resolution of the signal (as cantools rounds), or a float's precision
                return cs.to_channel(quantise(cs.signal, cs.to_signal(value)))
        return value

    def signal_values(
        self,
        values: Mapping[str, float],
        *,
        enabled: bool = False,
        safe: bool = False,
        overrides: Mapping[str, float] | None = None,
    ) -> dict[str, float]:
        data = dict(self._defaults)
        data.update(self.constants)
        for cs in self.channels:
            if cs.channel in values:
                v = values[cs.channel]
                limit = self.limits.get(cs.channel)
                if limit is not None:
                    v = min(max(v, -limit), limit)
                direction = self.directions.get(cs.channel)
                if direction is not None:  # the sign in its own signal, the magnitude here
                    data[direction.signal] = direction.sign_value(v)
                    v = abs(v)
                data[cs.signal.name] = cs.to_signal(v)
        for e in self.enables:
            data[e.signal.name] = e.on_value if enabled else e.off_value
        if safe:
            data.update(self.safe)
        if overrides:
            data.update(overrides)  # a protocol step's values (``protocol.py``: hold)
        if self.counter_signal is not None:
            data[self.counter_signal] = self._counter
            self._counter = (self._counter + 1) % self.counter_modulo
        if self.multiplexer is not None:
            data = self._page(data)
        return data

    @property
    def frames_per_period(self) -> int:
        """A multiplexed message sends each of its pages once per period."""
        return max(1, len(self.pages))

    def _page(self, data: dict[str, float]) -> dict[str, float]:
        """The signals of the next page in turn, and the multiplexer set to it."""
        page = self.pages[self._page_i % len(self.pages)] if self.pages else 0
        self._page_i += 1
        out = {
            s.name: data[s.name]
            for s in self.message.signals
            if s.multiplexer_ids is None or page in s.multiplexer_ids
        }
        assert self.multiplexer is not None
        out[self.multiplexer] = page
        return out

    def encode(
        self,
        values: Mapping[str, float],
        *,
        enabled: bool = False,
        safe: bool = False,
        overrides: Mapping[str, float] | None = None,
    ) -> bytes:
        """Frame payload; increments the rolling counter (if any) once per call."""
        data = self.signal_values(values, enabled=enabled, safe=safe, overrides=overrides)
        return bytes(self.message.encode(data, scaling=True, strict=True))

    def frame(
        self,
        values: Mapping[str, float],
        *,
        enabled: bool = False,
        safe: bool = False,
        overrides: Mapping[str, float] | None = None,
    ) -> can.Message:
        return can.Message(
            arbitration_id=self.frame_id,
            is_extended_id=bool(self.message.is_extended_frame),
            data=self.encode(values, enabled=enabled, safe=safe, overrides=overrides),
            dlc=int(self.message.length),
        )

    def decode(self, data: bytes | bytearray) -> DecodedFrame:
        """Channel values of a payload; :class:`FrameError` if it is malformed."""
        if len(data) != self.message.length:
            raise FrameError(
                f"{self.message.name}: payload of {len(data)} bytes, the DBC says "
                f"{self.message.length}"
            )
        try:
            sig = cast(
                "Mapping[str, float]",
                self.message.decode(bytes(data), decode_choices=False, scaling=True),
            )
        except Exception as exc:  # cantools DecodeError and friends
            raise FrameError(f"{self.message.name}: {exc}") from exc
        # a multiplexed frame carries the signals of its page only
        channels = {
            cs.channel: cs.to_channel(float(sig[cs.signal.name]))
            for cs in self.channels
            if cs.signal.name in sig
        }
        try:
            for ch, direction in self.directions.items():  # the sign back from its own signal
                if ch in channels and direction.is_negative(float(sig[direction.signal])):
                    channels[ch] = -abs(channels[ch])
            enabled = None
            if self.enables:
                enabled = all(
                    abs(float(sig[e.signal.name]) - e.on_value) < 1e-9 for e in self.enables
                )
            counter = int(sig[self.counter_signal]) if self.counter_signal else None
            page = int(sig[self.multiplexer]) if self.multiplexer else None
        except KeyError as exc:
            raise FrameError(f"{self.message.name}: signal {exc} missing from the frame") from exc
        return DecodedFrame(channels, enabled, counter, page)


class ProfileCodec:
    """All message codecs of a profile, for both directions."""

    def __init__(self, profile: Profile) -> None:
        self.profile = profile
        limits = rated_limits(profile.ratings)
        self.tx: dict[str, MessageCodec] = {
            name: MessageCodec(
                spec.message,
                spec.channels,
                enables=spec.enables,
                constants=spec.constants,
                counter=spec.counter.name if spec.counter else None,
                counter_modulo=spec.counter_modulo,
                safe=spec.safe,
                limits=limits,
                directions=profile.protocol.directions(name, "commands"),
            )
            for name, spec in profile.tx.items()
        }
        self.rx: dict[str, MessageCodec] = {
            name: MessageCodec(
                spec.message,
                spec.channels,
                constants=spec.constants,
                counter=spec.counter.name if spec.counter else None,
                counter_modulo=spec.counter_modulo,
                pages=spec.pages,
                directions=profile.protocol.directions(name, "measurements"),
            )
            for name, spec in profile.rx.items()
        }
        self.tx_by_id = {c.frame_id: c for c in self.tx.values()}
        self.rx_by_id = {c.frame_id: c for c in self.rx.values()}

    def clamp_command(self, channel: str, value: float) -> float:
        """The command value that reaches the bus (rating, signal range, resolution)."""
        cs = self.profile.commands.get(channel)
        if cs is None:
            return value
        return self.tx[cs.message.name].clamp(channel, value)

    def clamp_setpoint(self, channel: str, sp: Setpoint) -> Setpoint:
        """The set point with its value as it reaches the bus (its ramp unchanged)."""
        value = self.clamp_command(channel, sp.value)
        return sp if value == sp.value else Setpoint(value, sp.ramp_per_s)
