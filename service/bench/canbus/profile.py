"""Bench profiles: which DBC signal carries which bench channel, and how the bus is timed.

A profile is a YAML file validated by pydantic (``extra="forbid"``, so a misspelt key is an
error), merged with the file it ``include``s (``include.py``) and then *resolved* against its DBC
files, loaded into one database (``dbcs.py``; a frame id or name in two files is an error):
every message and signal name must exist, every signal of a transmitted message must get a value
(a command channel, a constant or the rolling counter), the unit a profile states for a signal
must be the unit the DBC gives it, a signal of a multiplexed message names its page (``mux``),
every period is given or is the DBC's cycle time, and each of the measured channels a drive
may lack is mapped or declared ``unavailable``. All of this happens in :func:`load_profile`,
before anything is sent; every error names the profile file (or the included file), the key and
the name that did not resolve (:class:`ProfileError`). What is allowed but worth knowing (a
channel unavailable, keys of an included file that are not used) is in ``Profile.warnings``.

Conversion convention, one for both directions (see ``docs/can.md``)::

    channel value = signal value * scale + offset

so a torque command carried as a q-axis current through a torque constant of 0.13 N m/A has
``scale: 0.13`` and ``unit: A``; a speed measured in rad/s has ``scale: 9.549296585513721``.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from cantools.database.can import Database, Message, Signal
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from service.bench.canbus.dbcs import DbcError, Dbcs, load_dbcs, signal_range
from service.bench.canbus.decoupler import P21Params
from service.bench.canbus.include import IncludeError, expand, read_yaml
from service.bench.canbus.protocol import (
    DeviceProtocol,
    ProtocolModel,
    fed_signals,
    resolve_protocol,
)
from service.bench.port import BenchError, Ratings
from service.bench.sensors import CalibrationPolicy, SensorSpec, parse_sensor_specs

__all__ = ["ProfileError", "load_profile", "signal_range"]

#: Command channels a profile may map. ``dyno_torque_ff_nm`` is optional (P12 decoupler).
COMMAND_CHANNELS: tuple[str, ...] = ("drive_torque_nm", "speed_rpm", "dyno_torque_ff_nm")
REQUIRED_COMMANDS: tuple[str, ...] = ("drive_torque_nm", "speed_rpm")
#: Measured channels (bench channel names, units in the names). ``drive_state``, the fault
#: words and ``dyno_regulator_nm`` (the dynamometer's speed regulator output ``mu_c2``, which
#: ``full`` decoupling needs: P21 acts on it, eq. 12) are optional; the four of
#: ``MAY_BE_UNAVAILABLE`` are mapped or declared unavailable.
MEASURED_CHANNELS: tuple[str, ...] = (
    "speed_rpm",
    "torque_nm",
    "dc_voltage_v",
    "dc_current_a",
    "winding_temp_c",
    "housing_temp_c",
    "drive_state",
    "dyno_regulator_nm",
)
OPTIONAL_MEASUREMENTS: frozenset[str] = frozenset(
    {"drive_state", "fault_code", "dyno_regulator_nm"}
)
#: measured channels a drive may not have (``measurements.unavailable``); speed and shaft
#: torque it must have (the limits, the safe stop and every point need them)
UnavailableChannel = Literal["dc_voltage_v", "dc_current_a", "winding_temp_c", "housing_temp_c"]
MAY_BE_UNAVAILABLE: tuple[str, ...] = (
    "dc_voltage_v",
    "dc_current_a",
    "winding_temp_c",
    "housing_temp_c",
)
#: what a bench without the channel loses (the warning ``load_profile`` gives)
UNAVAILABLE_EFFECT: dict[str, str] = {
    "dc_voltage_v": "no electrical power: every point's p_elec_w and efficiency are NaN",
    "dc_current_a": "no electrical power: every point's p_elec_w and efficiency are NaN",
    "winding_temp_c": "the winding temperature (max_winding_temp_c) is not supervised",
    "housing_temp_c": "the housing temperature (max_housing_temp_c) is not supervised",
}

PROFILES_DIR = Path(__file__).resolve().parent / "profiles"


def fault_channel(i: int) -> str:
    """The channel of the ``i``-th fault word (0-based): ``fault_code``, ``fault_code_2``..."""
    return "fault_code" if i == 0 else f"fault_code_{i + 1}"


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
    #: for a signal of a multiplexed message: the multiplexer value of the page carrying it
    mux: int | None = Field(None, ge=0)

    @field_validator("scale")
    @classmethod
    def _scale_nonzero(cls, v: float) -> float:
        if v == 0 or not math.isfinite(v):
            raise ValueError(f"scale must be finite and non-zero, got {v}")
        return v


class FaultWordRef(SignalRef):
    """A fault word of the drive: non-zero latches ``drive_fault``; ``bits`` names its bits
    (bit 0 = least significant) for the fault's message and the run's events."""

    bits: dict[int, str] = Field(default_factory=dict)

    @field_validator("bits")
    @classmethod
    def _bits_non_negative(cls, v: dict[int, str]) -> dict[int, str]:
        bad = sorted(b for b in v if b < 0)
        if bad:
            raise ValueError(f"bit numbers start at 0, got {bad}")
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
    #: channels this bench does not measure: read() gives NaN, the engine knows (first, so
    #: that naming speed_rpm or torque_nm here is the error reported)
    unavailable: list[UnavailableChannel] = Field(default_factory=list)
    speed_rpm: SignalRef
    torque_nm: SignalRef
    #: each of these four is mapped, or listed under ``unavailable`` (never silently missing)
    dc_voltage_v: SignalRef | None = None
    dc_current_a: SignalRef | None = None
    winding_temp_c: SignalRef | None = None
    housing_temp_c: SignalRef | None = None
    drive_state: SignalRef | None = None
    #: the dynamometer's speed regulator output ``mu_c2`` (its torque reference before the
    #: feed-forward): ``full`` decoupling computes P21 from it on the host
    dyno_regulator_nm: SignalRef | None = None
    #: the drive's fault words (one, or a list): any non-zero latches ``drive_fault``
    fault_code: list[FaultWordRef] = Field(default_factory=list)

    @field_validator("fault_code", mode="before")
    @classmethod
    def _one_or_many(cls, v: Any) -> Any:
        if v is None:
            return []
        return [v] if isinstance(v, dict) else v

    @field_validator("unavailable", mode="before")
    @classmethod
    def _one_name_or_many(cls, v: Any) -> Any:
        return [v] if isinstance(v, str) else v


class TransmitMessage(_Model):
    #: default: the DBC's cycle time of the message (``GenMsgCycleTime``)
    period_s: float | None = Field(None, gt=0, le=1.0)
    #: signals sent with a fixed value (control words, mode requests)
    constants: dict[str, float] = Field(default_factory=dict)
    #: rolling counter signal, incremented per frame modulo its range
    counter: str | None = None
    #: values sent after a safe stop and while stopped (default: 0 / enable off_value)
    safe: dict[str, float] = Field(default_factory=dict)


class ReceiveMessage(_Model):
    #: the device's transmit period (used by the emulator; must be below the timeout);
    #: default: the DBC's cycle time of the message (``GenMsgCycleTime``)
    period_s: float | None = Field(None, gt=0, le=10.0)
    #: no frame for this long (also before the first one) -> stale-data fault
    timeout_s: float = Field(gt=0, le=30.0)
    #: rolling counter the device sends; gaps are counted as lost frames
    counter: str | None = None
    #: values the emulator puts in signals no channel maps
    constants: dict[str, float] = Field(default_factory=dict)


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


class Decoupling(_Model):
    """The decoupler's estimates of the test bed's mechanics for P21, eq. (12):
    ``P21 = (J_M s + B_M) / (J_DN s + B_D)``; with ``measurements.dyno_regulator_nm`` they make
    ``full`` decoupling possible over CAN."""

    j_m: float = Field(gt=0, allow_inf_nan=False)  # drive motor inertia J_M, kg m^2
    b_m: float = Field(ge=0, allow_inf_nan=False)  # drive motor damping B_M, N m s/rad
    j_dn: float = Field(gt=0, allow_inf_nan=False)  # J_D + J_N (dyno + transducer), kg m^2
    b_d: float = Field(gt=0, allow_inf_nan=False)  # dynamometer damping B_D, N m s/rad


class ProfileModel(_Model):
    name: str
    description: str = ""
    #: one DBC file or a list, relative to the profile (one database; no clashes)
    dbc: list[str] = Field(min_length=1)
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
    #: P21's parameters (``full`` decoupling over CAN, with ``measurements.dyno_regulator_nm``)
    decoupling: Decoupling | None = None
    #: the declared error bounds of the sensors, per channel (``service.bench.sensors``): the
    #: points' uncertainty takes them up; without them it lacks the sensor terms (a warning)
    sensors: dict[str, SensorSpec] = Field(default_factory=dict)
    #: a run on the bench while a registered sensor is past its calibration due date: refused,
    #: or allowed with a recorded deviation
    calibration_policy: CalibrationPolicy = "refuse"

    @field_validator("sensors")
    @classmethod
    def _sensor_channels(cls, v: dict[str, SensorSpec]) -> dict[str, SensorSpec]:
        parse_sensor_specs(v, where="sensors")  # the channels: ValueError names the bad one
        return v

    @field_validator("dbc", mode="before")
    @classmethod
    def _one_or_many_dbc(cls, v: Any) -> Any:
        return [v] if isinstance(v, str) else v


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
    #: the multiplexer value of the page that carries the signal (None: not multiplexed)
    mux: int | None = None

    def to_signal(self, channel_value: float) -> float:
        """Channel value -> signal value, clamped to the signal's range."""
        v = (channel_value - self.offset) / self.scale
        return min(max(v, self.signal_min), self.signal_max)

    def to_channel(self, signal_value: float) -> float:
        return signal_value * self.scale + self.offset


@dataclass(frozen=True)
class FaultWord:
    """A fault word: its channel (``fault_code``, ``fault_code_2``, ...) and its bit names."""

    channel: ChannelSignal
    bits: dict[int, str]

    @property
    def name(self) -> str:
        return f"{self.channel.message.name}.{self.channel.signal.name}"

    def set_bits(self, value: float) -> list[str]:
        """The names of the bits set in ``value`` (``bit N`` for a bit the profile names not)."""
        word = round(value) & ((1 << self.channel.signal.length) - 1)
        return [
            self.bits.get(b, f"bit {b}") for b in range(self.channel.signal.length) if word >> b & 1
        ]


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
    #: the period is the DBC's cycle time (the profile gives none)
    period_from_dbc: bool = False


@dataclass(frozen=True)
class RxSpec:
    message: Message
    period_s: float
    timeout_s: float
    counter: Signal | None
    counter_modulo: int
    constants: dict[str, float]
    channels: tuple[ChannelSignal, ...]
    period_from_dbc: bool = False
    #: a multiplexed message: its pages (multiplexer values) that carry mapped channels, each
    #: supervised on its own (``period_s``, ``timeout_s`` per page)
    pages: tuple[int, ...] = ()

    @property
    def live_keys(self) -> tuple[str, ...]:
        """What the supervision watches: the message, or each of its pages."""
        name = self.message.name
        return tuple(page_key(name, p) for p in self.pages) if self.pages else (name,)


def page_key(message: str, page: int | None) -> str:
    """The name a message (``page`` None) or one page of a multiplexed one is supervised by:
    ``INV_STAT``, ``INV_STAT[2]``."""
    return message if page is None else f"{message}[{page}]"


def watched(profile: Profile) -> dict[str, float]:
    """Every supervised receive message or page, with its timeout."""
    return {key: spec.timeout_s for spec in profile.rx.values() for key in spec.live_keys}


@dataclass(frozen=True)
class Profile:
    """A profile resolved against its DBC files: what codec, backend and emulator work from."""

    path: Path
    model: ProfileModel
    db: Database
    commands: dict[str, ChannelSignal]
    enables: tuple[EnableSignal, ...]
    #: measured channels, the fault words' included (``fault_code``, ``fault_code_2``, ...)
    measurements: dict[str, ChannelSignal]
    tx: dict[str, TxSpec]
    rx: dict[str, RxSpec]
    fault_words: tuple[FaultWord, ...] = ()
    #: measured channels the bench does not have (``measurements.unavailable``): NaN
    unavailable: frozenset[str] = frozenset()
    dbc_paths: tuple[Path, ...] = ()
    #: what is allowed but worth knowing (``drivebench can check`` prints them)
    warnings: tuple[str, ...] = field(default=())
    #: ``protocol:`` resolved (empty sequences where the profile has none)
    protocol: DeviceProtocol = field(default_factory=DeviceProtocol)

    @property
    def name(self) -> str:
        return self.model.name

    @property
    def p21(self) -> P21Params | None:
        """P21's parameters (``decoupling:``), ``None`` where the profile gives none."""
        d = self.model.decoupling
        return None if d is None else P21Params(d.j_m, d.b_m, d.j_dn, d.b_d)

    def decoupling_missing(self, mode: str) -> list[str]:
        """What the profile lacks for decoupling ``mode`` (empty: it can be realised)."""
        missing: list[str] = []
        if mode in ("p12", "full") and "dyno_torque_ff_nm" not in self.commands:
            missing.append("commands.dyno_torque_ff_nm (the dynamometer torque feed-forward, P12)")
        if mode == "full":
            if "dyno_regulator_nm" not in self.measurements:
                missing.append(
                    "measurements.dyno_regulator_nm (the dynamometer's speed regulator output "
                    "mu_c2, which P21 acts on)"
                )
            if self.model.decoupling is None:
                missing.append("decoupling: {j_m, b_m, j_dn, b_d} (P21's parameters, eq. 12)")
        return missing

    @property
    def ratings(self) -> Ratings:
        return self.model.ratings

    @property
    def dbc_path(self) -> Path:
        """The first DBC file."""
        return self.dbc_paths[0]

    def snapshot(self) -> dict[str, object]:
        """The profile as stored with a run: its settings and the DBC files it was resolved
        with."""
        return {
            "path": str(self.path),
            "dbc_files": [
                {"path": str(p), "text": p.read_text(encoding="utf-8", errors="replace")}
                for p in self.dbc_paths
            ],
            "profile": self.model.model_dump(mode="json"),
            "unavailable": sorted(self.unavailable),
            #: decoupling mode -> what the profile lacks for it (modes it can realise absent)
            "decoupling_missing": {
                mode: missing
                for mode in ("p12", "full")
                if (missing := self.decoupling_missing(mode))
            },
        }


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
    """Load a profile YAML file (with its ``include``), validate it and resolve it against
    its DBC files."""
    path = Path(path)
    if not path.is_file() and not path.suffix and (PROFILES_DIR / f"{path}.yaml").is_file():
        path = PROFILES_DIR / f"{path}.yaml"
    path = path.resolve()
    if not path.is_file():
        shipped = sorted(p.stem for p in PROFILES_DIR.glob("*.yaml"))
        raise ProfileError(
            path,
            "file",
            f"cannot read the profile (no such file); give a profile file or the name "
            f"of a shipped profile: {', '.join(shipped)}",
        )
    try:
        raw, origin, warnings = expand(path, read_yaml(path))
    except IncludeError as exc:
        raise ProfileError(exc.file, exc.key, str(exc), name=exc.key) from exc
    try:
        model = ProfileModel.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(p) for p in err["loc"]) or "(top level)"
        more = f" (and {exc.error_count() - 1} more errors)" if exc.error_count() > 1 else ""
        value = f" (got {err['input']!r})" if "input" in err and _short(err["input"]) else ""
        raise ProfileError(path, key, f"{err['msg']}{value}{more}", name=key) from exc
    return _Resolver(path, model, origin, warnings).resolve()


def _short(value: object) -> bool:
    return isinstance(value, str | int | float) and len(repr(value)) <= 60


class _Resolver:
    def __init__(
        self, path: Path, model: ProfileModel, origin: dict[str, Path], warnings: list[str]
    ) -> None:
        self.path = path
        self.model = model
        self.origin = origin
        self.warnings = list(warnings)
        paths = [(path.parent / d).resolve() for d in model.dbc]
        try:
            self.dbcs: Dbcs = load_dbcs(paths)
        except DbcError as exc:
            raise ProfileError(path, "dbc", str(exc), name=exc.path.name) from exc
        self.db: Database = self.dbcs.db

    def fail(self, key: str, message: str, name: str | None = None) -> ProfileError:
        """The error at ``key``, naming the included file where the entry came from one."""
        parts = key.split(".")
        for n in range(len(parts), 0, -1):
            inc = self.origin.get(".".join(parts[:n]))
            if inc is not None:
                return ProfileError(inc, key, f"{message} (included by {self.path})", name=name)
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
                f"message {name!r} is not in {self.dbcs.names()}{self._hint(name, names)}",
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
            f"{self.dbcs.file_of(message.name)}{self._hint(name, names)}",
            name,
        )

    def _multiplexer(self, key: str, msg: Message) -> Signal | None:
        """The message's multiplexer signal (None: not multiplexed); nested multiplexing is
        refused."""
        muxers = [s for s in msg.signals if s.is_multiplexer]
        if not muxers:
            return None
        if len(muxers) > 1 or any(m.multiplexer_ids is not None for m in muxers):
            raise self.fail(
                key,
                f"message {msg.name!r} of {self.dbcs.file_of(msg.name)} has nested "
                f"multiplexers ({', '.join(m.name for m in muxers)}): not supported",
                msg.name,
            )
        return muxers[0]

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
        muxer = self._multiplexer(f"{key}.message", msg)
        if sig.is_multiplexer:
            raise self.fail(
                f"{key}.signal",
                f"signal {msg.name}.{sig.name} is the message's multiplexer (the page number), "
                "not a value: map a signal of one of its pages, with mux: PAGE",
                ref.signal,
            )
        if sig.multiplexer_ids is None and ref.mux is not None:
            raise self.fail(
                f"{key}.mux",
                f"mux {ref.mux}: signal {msg.name}.{sig.name} is not multiplexed; drop mux",
                ref.signal,
            )
        if sig.multiplexer_ids is not None and ref.mux not in sig.multiplexer_ids:
            pages = ", ".join(str(i) for i in sig.multiplexer_ids)
            got = "no mux" if ref.mux is None else f"mux {ref.mux}"
            assert muxer is not None
            raise self.fail(
                f"{key}.mux",
                f"{got}: signal {msg.name}.{sig.name} is sent on the page(s) {pages} of "
                f"multiplexer {muxer.name}; give mux: one of them",
                ref.signal,
            )
        lo, hi = signal_range(sig)
        return ChannelSignal(channel, msg, sig, ref.scale, ref.offset, lo, hi, ref.mux)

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

    def period(
        self, key: str, msg: Message, given: float | None, upper: float
    ) -> tuple[float, bool]:
        """The profile's period, else the DBC's cycle time (``GenMsgCycleTime``)."""
        if given is not None:
            return given, False
        cycle_ms = msg.cycle_time
        if not cycle_ms:
            raise self.fail(
                f"{key}.period_s",
                f"no period_s given, and {self.dbcs.file_of(msg.name)} gives message "
                f"{msg.name!r} no cycle time (GenMsgCycleTime): give period_s",
                msg.name,
            )
        period_s = float(cycle_ms) / 1e3
        if period_s > upper:
            raise self.fail(
                f"{key}.period_s",
                f"the DBC's cycle time of {msg.name!r}, {cycle_ms} ms, exceeds the limit "
                f"{upper:g} s: give period_s",
                msg.name,
            )
        return period_s, True

    def measurements(self) -> tuple[dict[str, ChannelSignal], tuple[FaultWord, ...]]:
        m = self.model.measurements
        unavailable = set(m.unavailable)
        measurements: dict[str, ChannelSignal] = {}
        for ch in MEASURED_CHANNELS:
            ref = getattr(m, ch)
            if ref is not None and ch in unavailable:
                raise self.fail(
                    "measurements.unavailable",
                    f"channel {ch!r} is listed as unavailable and mapped to "
                    f"{ref.message}.{ref.signal}: do one or the other",
                    ch,
                )
            if ref is None and ch in MAY_BE_UNAVAILABLE and ch not in unavailable:
                raise self.fail(
                    f"measurements.{ch}",
                    f"channel {ch!r} is not mapped: give its signal, or list it under "
                    "measurements.unavailable if this bench does not measure it",
                    ch,
                )
            if ref is not None:
                measurements[ch] = self.channel(f"measurements.{ch}", ch, ref)
        for ch in sorted(unavailable):
            self.warnings.append(f"{self.path}: {ch} unavailable: {UNAVAILABLE_EFFECT[ch]}")
        words: list[FaultWord] = []
        seen: set[tuple[str, str]] = set()
        for i, wref in enumerate(m.fault_code):
            key = f"measurements.fault_code.{i}"
            cs = self.channel(key, fault_channel(i), wref)
            if (cs.message.name, cs.signal.name) in seen:
                raise self.fail(key, f"fault word {wref.message}.{wref.signal} is listed twice")
            seen.add((cs.message.name, cs.signal.name))
            if cs.signal.is_float:
                raise self.fail(
                    f"{key}.signal",
                    f"fault word {cs.message.name}.{cs.signal.name} is a float signal: a fault "
                    "word is an integer of bits",
                    wref.signal,
                )
            for bit in wref.bits:
                if bit >= cs.signal.length:
                    raise self.fail(
                        f"{key}.bits.{bit}",
                        f"bit {bit} of fault word {cs.message.name}.{cs.signal.name}: the "
                        f"signal has {cs.signal.length} bits (0-{cs.signal.length - 1})",
                        str(bit),
                    )
            measurements[cs.channel] = cs
            words.append(FaultWord(cs, dict(wref.bits)))
        return measurements, tuple(words)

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
            for fld in ("on_value", "off_value"):
                self.check_value(f"{key}.{fld}", msg, e.signal, getattr(e, fld))
            enables.append(EnableSignal(msg, sig, e.on_value, e.off_value))
        measurements, fault_words = self.measurements()
        if not m.sensors:
            self.warnings.append(
                f"{self.path}: sensors: none declared: the points' uncertainty covers the signal "
                "resolution and the window scatter only (declare the sensors' offset, gain, "
                "drift or accuracy class per channel)"
            )
        if not fault_words:
            self.warnings.append(
                f"{self.path}: measurements.fault_code: no fault word mapped: a fault the drive "
                "reports is not seen (only its effects: stale data, limits)"
            )
        if "dyno_torque_ff_nm" not in commands:
            self.warnings.append(
                f"{self.path}: commands.dyno_torque_ff_nm: not mapped: decoupling 'p12' and "
                "'full' are refused on this bench"
            )
        else:
            lacks = [
                what
                for what, has in (
                    ("measurements.dyno_regulator_nm", "dyno_regulator_nm" in measurements),
                    ("decoupling: (P21's j_m, b_m, j_dn, b_d)", m.decoupling is not None),
                )
                if not has
            ]
            if lacks:
                self.warnings.append(
                    f"{self.path}: no {' and no '.join(lacks)}: decoupling 'full' is refused "
                    "on this bench (P21 needs both)"
                )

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
                key = (
                    f"measurements.fault_code.{[w.channel.channel for w in fault_words].index(ch)}"
                    if ch.startswith("fault_code")
                    else f"measurements.{ch}"
                )
                raise self.fail(
                    f"{key}.message",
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
            self.path,
            m,
            self.db,
            commands,
            tuple(enables),
            measurements,
            tx,
            rx,
            fault_words=fault_words,
            unavailable=frozenset(m.measurements.unavailable),
            dbc_paths=self.dbcs.paths,
            warnings=tuple(self.warnings),
            protocol=protocol,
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
        if self._multiplexer(key, msg) is not None:
            raise self.fail(
                key,
                f"message {name!r} of {self.dbcs.file_of(name)} is multiplexed: multiplexed "
                "messages can be received, not sent",
                name,
            )
        period_s, from_dbc = self.period(key, msg, spec.period_s, 1.0)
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
        return TxSpec(
            msg, period_s, dict(spec.constants), counter, modulo, safe, chans, ens, from_dbc
        )

    def rx_spec(
        self, name: str, spec: ReceiveMessage, measurements: dict[str, ChannelSignal]
    ) -> RxSpec:
        key = f"receive.{name}"
        msg = self.message(key, name)
        period_s, from_dbc = self.period(key, msg, spec.period_s, 10.0)
        if spec.timeout_s <= period_s:
            source = "the DBC's cycle time" if from_dbc else "period_s"
            raise self.fail(
                key,
                f"timeout_s ({spec.timeout_s}) must exceed the period ({period_s}, {source})",
                name,
            )
        muxer = self._multiplexer(key, msg)
        for sig_name, value in spec.constants.items():
            self.check_value(f"{key}.constants.{sig_name}", msg, sig_name, value)
        counter = self.signal(f"{key}.counter", msg, spec.counter) if spec.counter else None
        if counter is not None and (counter.multiplexer_ids is not None or counter.is_multiplexer):
            raise self.fail(
                f"{key}.counter",
                f"counter {counter.name!r} of {name!r} is multiplexed: a rolling counter must "
                "be in every frame",
                counter.name,
            )
        chans = tuple(c for c in measurements.values() if c.message.name == name)
        pages: tuple[int, ...] = ()
        if muxer is not None:
            used = {c.mux for c in chans if c.mux is not None}
            ids = sorted({i for s in msg.signals for i in (s.multiplexer_ids or [])})
            pages = tuple(sorted(used)) if used else tuple(ids[:1])
        modulo = counter_modulo(counter) if counter else 0
        return RxSpec(
            msg,
            period_s,
            spec.timeout_s,
            counter,
            modulo,
            dict(spec.constants),
            chans,
            from_dbc,
            pages,
        )
