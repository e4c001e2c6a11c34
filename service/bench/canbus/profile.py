"""Bench profiles: which DBC signal carries which bench channel, and how the bus is timed.

A profile is a YAML file validated by pydantic (``extra="forbid"``, so a misspelt key is an
error) and then *resolved* against its DBC file: every message and signal name must exist, every
signal of a transmitted message must get a value (a command channel, a constant or the rolling
counter), and the unit a profile states for a signal must be the unit the DBC gives it. All of
this happens in :func:`load_profile`, before anything is sent; every error names the profile
file, the key and the name that did not resolve (:class:`ProfileError`).

Conversion convention, one for both directions (see ``docs/can.md``)::

    channel value = signal value * scale + offset

so a torque command carried as a q-axis current through a torque constant of 0.13 N m/A has
``scale: 0.13`` and ``unit: A``; a speed measured in rad/s has ``scale: 9.549296585513721``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cantools
import yaml
from cantools.database.can import Database, Message, Signal
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from service.bench.canbus.protocol import (
    DeviceProtocol,
    ProtocolModel,
    fed_signals,
    resolve_protocol,
)
from service.bench.port import BenchError, Ratings

#: Command channels a profile may map. ``dyno_torque_ff_nm`` is optional (P12 decoupler).
COMMAND_CHANNELS: tuple[str, ...] = ("drive_torque_nm", "speed_rpm", "dyno_torque_ff_nm")
REQUIRED_COMMANDS: tuple[str, ...] = ("drive_torque_nm", "speed_rpm")
#: Measured channels (bench channel names, units in the names). The last two are optional.
MEASURED_CHANNELS: tuple[str, ...] = (
    "speed_rpm",
    "torque_nm",
    "dc_voltage_v",
    "dc_current_a",
    "winding_temp_c",
    "housing_temp_c",
    "drive_state",
    "fault_code",
)
OPTIONAL_MEASUREMENTS: frozenset[str] = frozenset({"drive_state", "fault_code"})

PROFILES_DIR = Path(__file__).resolve().parent / "profiles"


class ProfileError(BenchError):
    """A bench profile is invalid. ``file``, ``key`` (dotted path) and ``name`` say where."""

    def __init__(self, file: Path | str, key: str, message: str, *, name: str | None = None):
        self.file = str(file)
        self.key = key
        self.name = name
        super().__init__(f"{self.file}: {key}: {message}")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SignalRef(_Model):
    """One channel carried by one DBC signal: ``channel = signal * scale + offset``."""

    message: str
    signal: str
    scale: float = 1.0
    offset: float = 0.0
    #: unit of the *signal*, as the DBC states it ("" for none); checked against the DBC
    unit: str = ""

    @field_validator("scale")
    @classmethod
    def _scale_nonzero(cls, v: float) -> float:
        if v == 0 or not math.isfinite(v):
            raise ValueError(f"scale must be finite and non-zero, got {v}")
        return v


class EnableRef(_Model):
    """A signal that enables a drive: ``on_value`` when enabled, ``off_value`` otherwise."""

    message: str
    signal: str
    on_value: float = 1.0
    off_value: float = 0.0


class Commands(_Model):
    drive_torque_nm: SignalRef
    speed_rpm: SignalRef
    #: dynamometer torque feed-forward; the backend sends ``P12 * mu_c1 = -drive torque``
    #: here in ``p12``/``full`` mode (paper eqs. 9-12, Fig. 4)
    dyno_torque_ff_nm: SignalRef | None = None
    enable: list[EnableRef] = Field(min_length=1)

    @field_validator("enable", mode="before")
    @classmethod
    def _one_or_many(cls, v: Any) -> Any:
        return [v] if isinstance(v, dict) else v


class Measurements(_Model):
    speed_rpm: SignalRef
    torque_nm: SignalRef
    dc_voltage_v: SignalRef
    dc_current_a: SignalRef
    winding_temp_c: SignalRef
    housing_temp_c: SignalRef
    drive_state: SignalRef | None = None
    #: non-zero means the drive reports a fault: the backend latches ``drive_fault``
    fault_code: SignalRef | None = None


class TransmitMessage(_Model):
    period_s: float = Field(gt=0, le=1.0)
    #: signals sent with a fixed value (control words, mode requests)
    constants: dict[str, float] = Field(default_factory=dict)
    #: rolling counter signal, incremented per frame modulo its range
    counter: str | None = None
    #: values sent after a safe stop and while stopped (default: 0 / enable off_value)
    safe: dict[str, float] = Field(default_factory=dict)


class ReceiveMessage(_Model):
    #: the device's transmit period (used by the emulator; must be below the timeout)
    period_s: float = Field(gt=0, le=10.0)
    #: no frame for this long (also before the first one) -> stale-data fault
    timeout_s: float = Field(gt=0, le=30.0)
    #: rolling counter the device sends; gaps are counted as lost frames
    counter: str | None = None
    #: values the emulator puts in signals no channel maps
    constants: dict[str, float] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _timeout_above_period(self) -> ReceiveMessage:
        if self.timeout_s <= self.period_s:
            raise ValueError(f"timeout_s ({self.timeout_s}) must exceed period_s ({self.period_s})")
        return self


class SafeStop(_Model):
    torque_ramp_nm_per_s: float = Field(200.0, gt=0)
    speed_ramp_rpm_per_s: float = Field(2000.0, gt=0)
    #: after the speed command reached zero, the drives are disabled once the measured speed
    #: stayed within +-stopped_rpm for settle_s (or after max_settle_s in any case)
    stopped_rpm: float = Field(2.0, gt=0)
    settle_s: float = Field(0.1, ge=0)
    max_settle_s: float = Field(2.0, gt=0)


class Supervision(_Model):
    #: this many send errors in a row latch a ``send_error`` fault
    max_consecutive_send_errors: int = Field(3, ge=1)
    #: how often the transmit thread checks timeouts and thread liveness
    check_period_s: float = Field(0.002, gt=0, le=0.1)


class EmulatorSettings(_Model):
    #: the emulated drive sets its torque to zero, and the emulated dynamometer ramps its speed
    #: to zero, when no fresh frame of its command message came this long
    command_timeout_s: float = Field(0.05, gt=0)
    #: the rate of the dynamometer's own ramp to zero speed after its command timeout
    dyno_stop_ramp_rpm_per_s: float = Field(2000.0, gt=0)
    tick_s: float = Field(0.001, gt=0, le=0.05)


class ProfileModel(_Model):
    name: str
    description: str = ""
    dbc: str
    ratings: Ratings
    #: regular grid the received frames are resampled onto (sample and hold)
    sample_period_s: float = Field(0.001, gt=0, le=0.1)
    commands: Commands
    measurements: Measurements
    transmit: dict[str, TransmitMessage] = Field(min_length=1)
    receive: dict[str, ReceiveMessage] = Field(min_length=1)
    safe_stop: SafeStop = SafeStop.model_validate({})
    supervision: Supervision = Supervision.model_validate({})
    emulator: EmulatorSettings = EmulatorSettings.model_validate({})
    #: the device protocol (start-up/shut-down steps, direction bits, polled messages), see
    #: ``protocol.py``
    protocol: ProtocolModel | None = None


# --------------------------------------------------------------------------- resolved form


@dataclass(frozen=True)
class ChannelSignal:
    """A channel bound to a resolved DBC signal."""

    channel: str
    message: Message
    signal: Signal
    scale: float
    offset: float
    #: signal's physical range (DBC minimum/maximum, else what its raw bits can hold)
    signal_min: float
    signal_max: float

    def to_signal(self, channel_value: float) -> float:
        """Channel value -> signal value, clamped to the signal's range."""
        v = (channel_value - self.offset) / self.scale
        return min(max(v, self.signal_min), self.signal_max)

    def to_channel(self, signal_value: float) -> float:
        return signal_value * self.scale + self.offset


@dataclass(frozen=True)
class EnableSignal:
    message: Message
    signal: Signal
    on_value: float
    off_value: float


@dataclass(frozen=True)
class TxSpec:
    message: Message
    period_s: float
    constants: dict[str, float]
    counter: Signal | None
    counter_modulo: int
    safe: dict[str, float]
    #: command channels carried by this message
    channels: tuple[ChannelSignal, ...]
    enables: tuple[EnableSignal, ...]


@dataclass(frozen=True)
class RxSpec:
    message: Message
    period_s: float
    timeout_s: float
    counter: Signal | None
    counter_modulo: int
    constants: dict[str, float]
    channels: tuple[ChannelSignal, ...]


@dataclass(frozen=True)
class Profile:
    """A profile resolved against its DBC: what codec, backend and emulator work from."""

    path: Path
    model: ProfileModel
    db: Database
    commands: dict[str, ChannelSignal]
    enables: tuple[EnableSignal, ...]
    measurements: dict[str, ChannelSignal]
    tx: dict[str, TxSpec]
    rx: dict[str, RxSpec]
    #: ``protocol:`` resolved (empty sequences where the profile has none)
    protocol: DeviceProtocol = dataclasses.field(default_factory=DeviceProtocol)

    @property
    def name(self) -> str:
        return self.model.name

    @property
    def ratings(self) -> Ratings:
        return self.model.ratings

    @property
    def dbc_path(self) -> Path:
        return (self.path.parent / self.model.dbc).resolve()

    def snapshot(self) -> dict[str, object]:
        """The profile as stored with a run: its settings and the DBC it was resolved with."""
        return {
            "path": str(self.path),
            "dbc_path": str(self.dbc_path),
            "dbc_text": self.dbc_path.read_text(encoding="utf-8", errors="replace"),
            "profile": self.model.model_dump(mode="json"),
        }


def signal_range(signal: Signal) -> tuple[float, float]:
    """Physical range of a signal: its DBC minimum/maximum, else what its raw bits hold."""
    if signal.is_signed:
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


def counter_modulo(signal: Signal) -> int:
    _lo, hi = signal_range(signal)
    return min(2**signal.length, int(hi) + 1)


def builtin_profile(name: str) -> Path:
    """Path of a shipped profile (``drivebench-default``, ``labx-inverter-b``)."""
    path = PROFILES_DIR / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in PROFILES_DIR.glob("*.yaml"))
        raise ProfileError(path, "profile", f"no shipped profile {name!r}; shipped: {known}")
    return path


def load_profile(path: Path | str) -> Profile:
    """Load a profile YAML file, validate it and resolve it against its DBC file."""
    path = Path(path)
    if not path.is_file() and not path.suffix and (PROFILES_DIR / f"{path}.yaml").is_file():
        path = PROFILES_DIR / f"{path}.yaml"
    path = path.resolve()
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        shipped = sorted(p.stem for p in PROFILES_DIR.glob("*.yaml"))
        raise ProfileError(
            path,
            "file",
            f"cannot read the profile ({exc}); give a profile file or the name "
            f"of a shipped profile: {', '.join(shipped)}",
        ) from exc
    except yaml.YAMLError as exc:
        raise ProfileError(path, "file", f"not valid YAML: {exc}") from exc
    if not isinstance(raw, dict):
        raise ProfileError(path, "file", "a profile is a YAML mapping at the top level")
    try:
        model = ProfileModel.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(p) for p in err["loc"]) or "(top level)"
        more = f" (and {exc.error_count() - 1} more errors)" if exc.error_count() > 1 else ""
        raise ProfileError(path, key, f"{err['msg']}{more}", name=key) from exc
    return _Resolver(path, model).resolve()


class _Resolver:
    def __init__(self, path: Path, model: ProfileModel) -> None:
        self.path = path
        self.model = model
        dbc_path = (path.parent / model.dbc).resolve()
        try:
            db = cantools.database.load_file(str(dbc_path), strict=True)
        except FileNotFoundError as exc:
            raise ProfileError(
                path, "dbc", f"DBC file {dbc_path} not found", name=model.dbc
            ) from exc
        except Exception as exc:  # cantools raises several parse error types
            raise ProfileError(
                path, "dbc", f"cannot load DBC file {dbc_path}: {exc}", name=model.dbc
            ) from exc
        if not isinstance(db, Database):
            raise ProfileError(path, "dbc", f"{dbc_path} is not a CAN database", name=model.dbc)
        self.db: Database = db
        self.dbc_path = dbc_path

    def fail(self, key: str, message: str, name: str | None = None) -> ProfileError:
        return ProfileError(self.path, key, message, name=name)

    def _hint(self, name: str, choices: Iterable[str]) -> str:
        close = difflib.get_close_matches(name, list(choices), n=3)
        return f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""

    def message(self, key: str, name: str) -> Message:
        try:
            return self.db.get_message_by_name(name)
        except KeyError:
            names = [m.name for m in self.db.messages]
            raise self.fail(
                key,
                f"message {name!r} is not in {self.dbc_path.name}{self._hint(name, names)}",
                name,
            ) from None

    def signal(self, key: str, message: Message, name: str) -> Signal:
        for s in message.signals:
            if s.name == name:
                return s
        names = [s.name for s in message.signals]
        raise self.fail(
            key,
            f"signal {name!r} is not in message {message.name!r} of "
            f"{self.dbc_path.name}{self._hint(name, names)}",
            name,
        )

    def channel(self, key: str, channel: str, ref: SignalRef) -> ChannelSignal:
        msg = self.message(f"{key}.message", ref.message)
        sig = self.signal(f"{key}.signal", msg, ref.signal)
        dbc_unit = sig.unit or ""
        if ref.unit != dbc_unit:
            raise self.fail(
                f"{key}.unit",
                f"unit {ref.unit!r} does not match the unit "
                f"{dbc_unit!r} the DBC gives signal {msg.name}.{sig.name}",
                ref.signal,
            )
        lo, hi = signal_range(sig)
        return ChannelSignal(channel, msg, sig, ref.scale, ref.offset, lo, hi)

    def check_value(self, key: str, msg: Message, name: str, value: float) -> Signal:
        sig = self.signal(key, msg, name)
        lo, hi = signal_range(sig)
        if not lo <= value <= hi:
            raise self.fail(
                key,
                f"value {value} of {msg.name}.{name} is outside the signal range [{lo}, {hi}]",
                name,
            )
        return sig

    def resolve(self) -> Profile:
        m = self.model
        commands: dict[str, ChannelSignal] = {}
        for ch in COMMAND_CHANNELS:
            ref = getattr(m.commands, ch)
            if ref is not None:
                commands[ch] = self.channel(f"commands.{ch}", ch, ref)
        enables: list[EnableSignal] = []
        for i, e in enumerate(m.commands.enable):
            key = f"commands.enable.{i}"
            msg = self.message(f"{key}.message", e.message)
            sig = self.signal(f"{key}.signal", msg, e.signal)
            for field in ("on_value", "off_value"):
                self.check_value(f"{key}.{field}", msg, e.signal, getattr(e, field))
            enables.append(EnableSignal(msg, sig, e.on_value, e.off_value))
        measurements: dict[str, ChannelSignal] = {}
        for ch in MEASURED_CHANNELS:
            ref = getattr(m.measurements, ch)
            if ref is not None:
                measurements[ch] = self.channel(f"measurements.{ch}", ch, ref)

        self.protocol_fed = fed_signals(
            m.protocol, {ch: cs.message.name for ch, cs in commands.items()}
        )
        tx: dict[str, TxSpec] = {}
        for name, spec in m.transmit.items():
            tx[name] = self.tx_spec(name, spec, commands, enables)
        for ch, cs in commands.items():
            if cs.message.name not in tx:
                raise self.fail(
                    f"commands.{ch}.message",
                    f"message {cs.message.name!r} is not "
                    "listed under transmit (give its period_s there)",
                    cs.message.name,
                )
        for i, en in enumerate(enables):
            if en.message.name not in tx:
                raise self.fail(
                    f"commands.enable.{i}.message",
                    f"message {en.message.name!r} is "
                    "not listed under transmit (give its period_s there)",
                    en.message.name,
                )

        rx: dict[str, RxSpec] = {}
        for name, rspec in m.receive.items():
            rx[name] = self.rx_spec(name, rspec, measurements)
        for ch, cs in measurements.items():
            if cs.message.name not in rx:
                raise self.fail(
                    f"measurements.{ch}.message",
                    f"message {cs.message.name!r} is "
                    "not listed under receive (give its period_s and timeout_s "
                    "there)",
                    cs.message.name,
                )
        ids = [t.message.frame_id for t in tx.values()] + [r.message.frame_id for r in rx.values()]
        if len(set(ids)) != len(ids):
            raise self.fail("transmit", "a message is listed under both transmit and receive")
        protocol = DeviceProtocol()
        if m.protocol is not None:
            protocol = resolve_protocol(
                self,
                m.protocol,
                command_messages={ch: cs.message for ch, cs in commands.items()},
                measurement_messages={ch: cs.message for ch, cs in measurements.items()},
                command_signals=frozenset(
                    f"{cs.message.name}.{cs.signal.name}" for cs in commands.values()
                ),
                tx=frozenset(tx),
                rx=frozenset(rx),
            )
        return Profile(
            self.path, m, self.db, commands, tuple(enables), measurements, tx, rx, protocol
        )

    def tx_spec(
        self,
        name: str,
        spec: TransmitMessage,
        commands: dict[str, ChannelSignal],
        enables: list[EnableSignal],
    ) -> TxSpec:
        key = f"transmit.{name}"
        msg = self.message(key, name)
        chans = tuple(c for c in commands.values() if c.message.name == name)
        ens = tuple(e for e in enables if e.message.name == name)
        for sig_name, value in spec.constants.items():
            self.check_value(f"{key}.constants.{sig_name}", msg, sig_name, value)
        counter = self.signal(f"{key}.counter", msg, spec.counter) if spec.counter else None
        fed = {c.signal.name for c in chans} | {e.signal.name for e in ens}
        fed |= set(spec.constants) | ({counter.name} if counter else set())
        fed |= self.protocol_fed.get(name, set())  # direction signals
        for s in msg.signals:
            if s.name not in fed:
                raise self.fail(
                    f"{key}",
                    f"signal {s.name!r} of message {name!r} gets no "
                    "value: map a command channel to it, or give it under "
                    f"transmit.{name}.constants",
                    s.name,
                )
        safe: dict[str, float] = {}
        for c in chans:
            safe[c.signal.name] = c.to_signal(0.0)
        for e in ens:
            safe[e.signal.name] = e.off_value
        for sig_name, value in spec.safe.items():
            self.check_value(f"{key}.safe.{sig_name}", msg, sig_name, value)
            safe[sig_name] = value
        modulo = counter_modulo(counter) if counter else 0
        return TxSpec(msg, spec.period_s, dict(spec.constants), counter, modulo, safe, chans, ens)

    def rx_spec(
        self, name: str, spec: ReceiveMessage, measurements: dict[str, ChannelSignal]
    ) -> RxSpec:
        key = f"receive.{name}"
        msg = self.message(key, name)
        for sig_name, value in spec.constants.items():
            self.check_value(f"{key}.constants.{sig_name}", msg, sig_name, value)
        counter = self.signal(f"{key}.counter", msg, spec.counter) if spec.counter else None
        chans = tuple(c for c in measurements.values() if c.message.name == name)
        modulo = counter_modulo(counter) if counter else 0
        return RxSpec(
            msg, spec.period_s, spec.timeout_s, counter, modulo, dict(spec.constants), chans
        )
