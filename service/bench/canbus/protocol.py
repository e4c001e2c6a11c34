"""The device protocol of a bench profile (``protocol:``): what a drive needs besides its
set points, declared, resolved against the DBC, and executed as data (STYLE 1).

* ``startup`` / ``shutdown`` / ``enable``: sequences of steps. ``startup`` runs when the bench
  opens (and after a reset, and before the first enable after a safe stop), ``enable`` each
  time the bench enables the drives, ``shutdown`` at the end of a safe stop. A step is one of::

      - {hold: {INV_CMD.Enable: 0}, for_s: 0.5}          # send with these values for T s
      - {send_once: {INV_PARAM.Address: 20, INV_PARAM.Write: 1, INV_PARAM.Data: 0}}
      - {wait: INV_STATE.VsmState, equals: 5, timeout_s: 2.0}
      - {wait: INV_STATE.DcBus, within: [250, 420], timeout_s: 5.0}

  A ``wait`` that times out is a ``protocol`` fault naming the profile, the step's key, the
  signal, its value and what was expected.
* ``direction``: a channel's sign carried by a separate signal (magnitudes stay positive on the
  bus; a decoded measurement gets its sign back).
* ``polled``: receive messages the device sends only when asked (a remote frame, or a request
  message), at ``period_s``.
* ``emulated``: how the emulator plays the device's side (enable lockout, state signal, lockout
  flag, fault clear, transport latency).

This module knows no bus: :func:`run_sequence` executes resolved steps against a
:class:`ProtocolPort` (the CAN bench's is in ``protocol_runtime.py``; tests give a fake one).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

from cantools.database.can import Message, Signal
from pydantic import BaseModel, ConfigDict, Field, model_validator

from service.bench.port import BenchFault

#: how often a ``wait`` step looks at its signal
WAIT_POLL_S = 0.002


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# --------------------------------------------------------------------------- the YAML model


class HoldStep(_Model):
    """Send the periodic messages with these signal values (``MESSAGE.Signal: value``) for
    ``for_s`` seconds, then as before (an enable lockout: enable = 0 for 0.5 s)."""

    hold: dict[str, float] = Field(min_length=1)
    for_s: float = Field(gt=0, le=60.0)


class SendOnceStep(_Model):
    """Send one frame of a message that is not sent periodically (a parameter write, a fault
    clear); every signal of it gets a value here."""

    send_once: dict[str, float] = Field(min_length=1)


class WaitStep(_Model):
    """Wait until ``MESSAGE.Signal`` equals a value or lies ``within`` [lo, hi]."""

    wait: str
    equals: float | None = None
    within: tuple[float, float] | None = None
    timeout_s: float = Field(gt=0, le=600.0)

    @model_validator(mode="after")
    def _one_condition(self) -> WaitStep:
        if (self.equals is None) == (self.within is None):
            raise ValueError("a wait step takes exactly one of equals or within")
        if self.within is not None and self.within[0] > self.within[1]:
            raise ValueError(f"within [{self.within[0]}, {self.within[1]}]: lo exceeds hi")
        return self


StepModel = HoldStep | SendOnceStep | WaitStep


class DirectionModel(_Model):
    """The sign of a channel in its own signal, in the channel's message."""

    signal: str
    positive: float = 0.0
    negative: float = 1.0


class Directions(_Model):
    commands: dict[str, DirectionModel] = Field(default_factory=dict)
    measurements: dict[str, DirectionModel] = Field(default_factory=dict)


class PolledModel(_Model):
    period_s: float = Field(gt=0, le=10.0)
    #: ``remote``: a remote frame with the message's id; ``request``: the message below
    mode: Literal["remote", "request"] = "remote"
    #: the request message and its signal values (``MESSAGE.Signal: value``), mode ``request``
    request: dict[str, float] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _request_given(self) -> PolledModel:
        if (self.mode == "request") != bool(self.request):
            raise ValueError(
                "mode 'request' takes request: {MESSAGE.Signal: value, ...}; "
                "mode 'remote' takes none"
            )
        return self


class StateModel(_Model):
    """The device's state signal and the codes the emulator reports in it."""

    signal: str
    locked: float
    ready: float
    running: float
    fault: float


class EmulatedModel(_Model):
    #: the emulated drive refuses to enable until it saw enable = off for this long
    #: (at power-up, and again after a fault)
    enable_lockout_s: float = Field(0.0, ge=0, le=60.0)
    state: StateModel | None = None
    #: a signal the emulator sets to 1 while the enable lockout holds, else 0
    lockout: str | None = None
    #: a frame with these values (``MESSAGE.Signal: value``) clears an injected fault
    fault_clear: dict[str, float] = Field(default_factory=dict)
    #: transport latency, each way: commands act this long after they arrive, measurements
    #: reach the bus this long after they were computed
    latency_s: float = Field(0.0, ge=0, le=1.0)


class ProtocolModel(_Model):
    startup: list[StepModel] = Field(default_factory=list)
    shutdown: list[StepModel] = Field(default_factory=list)
    enable: list[StepModel] = Field(default_factory=list)
    direction: Directions = Directions()
    polled: dict[str, PolledModel] = Field(default_factory=dict)
    emulated: EmulatedModel = EmulatedModel.model_validate({})


# --------------------------------------------------------------------------- resolved form


@dataclass(frozen=True)
class Hold:
    key: str
    message: str
    values: dict[str, float]
    for_s: float


@dataclass(frozen=True)
class SendOnce:
    key: str
    message: Message
    values: dict[str, float]


@dataclass(frozen=True)
class WaitUntil:
    key: str
    message: str
    signal: Signal
    lo: float
    hi: float
    timeout_s: float
    #: what was asked for, as written ("equals 5 (VSM_READY)", "within [250, 420]")
    expected: str

    def holds(self, value: float) -> bool:
        return self.lo <= value <= self.hi


Step = Hold | SendOnce | WaitUntil


@dataclass(frozen=True)
class Direction:
    channel: str
    message: str
    #: the signal carrying the sign
    signal: str
    positive: float
    negative: float

    def sign_value(self, value: float) -> float:
        return self.negative if value < 0 else self.positive

    def is_negative(self, signal_value: float) -> bool:
        return abs(signal_value - self.negative) < 1e-9


@dataclass(frozen=True)
class Poll:
    message: Message
    period_s: float
    #: ``None``: a remote frame with the message's id
    request: Message | None
    request_values: dict[str, float]


@dataclass(frozen=True)
class SignalRefR:
    message: Message
    signal: Signal

    @property
    def name(self) -> str:
        return f"{self.message.name}.{self.signal.name}"


@dataclass(frozen=True)
class Emulated:
    enable_lockout_s: float
    state: SignalRefR | None
    codes: dict[str, float]
    lockout: SignalRefR | None
    fault_clear: SendOnce | None
    latency_s: float


@dataclass(frozen=True)
class DeviceProtocol:
    startup: tuple[Step, ...] = ()
    shutdown: tuple[Step, ...] = ()
    enable: tuple[Step, ...] = ()
    command_directions: tuple[Direction, ...] = ()
    measurement_directions: tuple[Direction, ...] = ()
    polled: tuple[Poll, ...] = ()
    emulated: Emulated | None = None
    #: the receive messages whose raw signals the wait steps look at
    watched: frozenset[str] = field(default_factory=frozenset)

    def directions(
        self, message: str, side: Literal["commands", "measurements"]
    ) -> tuple[Direction, ...]:
        pool = self.command_directions if side == "commands" else self.measurement_directions
        return tuple(d for d in pool if d.message == message)

    @property
    def polled_names(self) -> frozenset[str]:
        return frozenset(p.message.name for p in self.polled)


# --------------------------------------------------------------------------- resolution


class Resolver(Protocol):
    """What ``profile._Resolver`` offers: lookups whose errors name file, key and name."""

    def message(self, key: str, name: str) -> Message: ...

    def signal(self, key: str, message: Message, name: str) -> Signal: ...

    def check_value(self, key: str, msg: Message, name: str, value: float) -> Signal: ...

    def fail(self, key: str, message: str, name: str | None = None) -> Exception: ...


def fed_signals(
    model: ProtocolModel | None, command_messages: Mapping[str, str]
) -> dict[str, set[str]]:
    """Signals of transmitted messages the protocol gives a value (the direction signals of
    command channels), by message name: ``profile`` counts them as fed when it checks that
    every signal of a transmitted message gets a value."""
    out: dict[str, set[str]] = {}
    if model is not None:
        for ch, d in model.direction.commands.items():
            if ch in command_messages:
                out.setdefault(command_messages[ch], set()).add(d.signal)
    return out


def describe(signal: Signal, value: float) -> str:
    """``5 (VSM_READY)`` where the DBC names the value, else ``5``."""
    text = f"{value:g}"
    choices: Mapping[int, object] = signal.choices or {}
    if float(value).is_integer() and int(value) in choices:
        text += f" ({choices[int(value)]})"
    return text


class _ProtocolResolver:
    def __init__(
        self,
        r: Resolver,
        model: ProtocolModel,
        command_messages: Mapping[str, Message],
        measurement_messages: Mapping[str, Message],
        command_signals: frozenset[str],
        tx: frozenset[str],
        rx: frozenset[str],
    ) -> None:
        self.r = r
        self.model = model
        self.cmd_msgs = command_messages
        self.meas_msgs = measurement_messages
        self.command_signals = command_signals
        self.tx = tx
        self.rx = rx
        self.watched: set[str] = set()

    def ref(self, key: str, dotted: str) -> SignalRefR:
        msg_name, dot, sig_name = dotted.partition(".")
        if not dot or not sig_name:
            raise self.r.fail(key, f"{dotted!r}: give a signal as MESSAGE.Signal", dotted)
        msg = self.r.message(key, msg_name)
        return SignalRefR(msg, self.r.signal(key, msg, sig_name))

    def values(self, key: str, values: Mapping[str, float]) -> tuple[Message, dict[str, float]]:
        """``MESSAGE.Signal: value`` pairs of one message, each within its signal's range."""
        msg: Message | None = None
        out: dict[str, float] = {}
        for dotted, value in values.items():
            ref = self.ref(f"{key}.{dotted}", dotted)
            if msg is not None and ref.message.name != msg.name:
                raise self.r.fail(
                    f"{key}.{dotted}",
                    f"one step sets signals of one message: {dotted!r} is not in {msg.name!r}",
                    dotted,
                )
            msg = ref.message
            self.r.check_value(f"{key}.{dotted}", msg, ref.signal.name, value)
            out[ref.signal.name] = value
        assert msg is not None  # min_length=1 / checked by the caller
        return msg, out

    def one_shot(self, key: str, values: Mapping[str, float]) -> SendOnce:
        msg, vals = self.values(key, values)
        if msg.name in self.tx:
            raise self.r.fail(
                key,
                f"message {msg.name!r} is sent periodically (listed under transmit): set its "
                "signals for a while with a hold step instead",
                msg.name,
            )
        missing = [s.name for s in msg.signals if s.name not in vals]
        if missing:
            raise self.r.fail(
                key,
                f"signal(s) {', '.join(missing)} of message {msg.name!r} get no value: a frame "
                "sent once carries every signal, give each of them here",
                missing[0],
            )
        return SendOnce(key, msg, vals)

    def step(self, key: str, step: StepModel) -> Step:
        if isinstance(step, HoldStep):
            msg, vals = self.values(f"{key}.hold", step.hold)
            if msg.name not in self.tx:
                raise self.r.fail(
                    f"{key}.hold",
                    f"message {msg.name!r} is not listed under transmit: a hold changes "
                    "what the periodic frames carry (for a one-shot frame use send_once)",
                    msg.name,
                )
            for name in vals:
                if f"{msg.name}.{name}" in self.command_signals:
                    raise self.r.fail(
                        f"{key}.hold.{msg.name}.{name}",
                        f"{msg.name}.{name} carries a command channel; the bench sets it, "
                        "not the protocol",
                        name,
                    )
            return Hold(key, msg.name, vals, step.for_s)
        if isinstance(step, SendOnceStep):
            return self.one_shot(f"{key}.send_once", step.send_once)
        ref = self.ref(f"{key}.wait", step.wait)
        if ref.message.name not in self.rx:
            raise self.r.fail(
                f"{key}.wait",
                f"message {ref.message.name!r} is not listed under receive: a wait needs its "
                "frames (give its period_s and timeout_s there)",
                ref.message.name,
            )
        self.watched.add(ref.message.name)
        if step.equals is not None:
            v = step.equals
            self.r.check_value(f"{key}.equals", ref.message, ref.signal.name, v)
            tol = 1e-9 if ref.signal.is_float else abs(float(ref.signal.scale)) / 2
            return WaitUntil(
                key,
                ref.message.name,
                ref.signal,
                v - tol,
                v + tol,
                step.timeout_s,
                f"equals {describe(ref.signal, v)}",
            )
        assert step.within is not None
        lo, hi = step.within
        return WaitUntil(
            key, ref.message.name, ref.signal, lo, hi, step.timeout_s, f"within [{lo:g}, {hi:g}]"
        )

    def direction(
        self, key: str, channel: str, d: DirectionModel, msgs: Mapping[str, Message]
    ) -> Direction:
        if channel not in msgs:
            raise self.r.fail(
                key, f"channel {channel!r} is not mapped (mapped: {', '.join(msgs)})", channel
            )
        msg = msgs[channel]
        sig = self.r.signal(f"{key}.signal", msg, d.signal)
        for what in ("positive", "negative"):
            self.r.check_value(f"{key}.{what}", msg, sig.name, getattr(d, what))
        if d.positive == d.negative:
            raise self.r.fail(key, f"positive and negative are both {d.positive:g}", d.signal)
        return Direction(channel, msg.name, sig.name, d.positive, d.negative)

    def resolve(self) -> DeviceProtocol:
        m = self.model
        seqs = {
            phase: tuple(self.step(f"protocol.{phase}.{i}", s) for i, s in enumerate(steps))
            for phase, steps in (
                ("startup", m.startup),
                ("shutdown", m.shutdown),
                ("enable", m.enable),
            )
        }
        cdir = tuple(
            self.direction(f"protocol.direction.commands.{ch}", ch, d, self.cmd_msgs)
            for ch, d in m.direction.commands.items()
        )
        mdir = tuple(
            self.direction(f"protocol.direction.measurements.{ch}", ch, d, self.meas_msgs)
            for ch, d in m.direction.measurements.items()
        )
        polls = []
        for name, p in m.polled.items():
            key = f"protocol.polled.{name}"
            msg = self.r.message(key, name)
            if name not in self.rx:
                raise self.r.fail(key, f"message {name!r} is not listed under receive", name)
            req = self.one_shot(f"{key}.request", p.request) if p.request else None
            polls.append(
                Poll(msg, p.period_s, req.message if req else None, req.values if req else {})
            )
        e = m.emulated
        state = self.ref("protocol.emulated.state.signal", e.state.signal) if e.state else None
        codes = {}
        if e.state is not None and state is not None:
            for what in ("locked", "ready", "running", "fault"):
                v = getattr(e.state, what)
                self.r.check_value(
                    f"protocol.emulated.state.{what}", state.message, state.signal.name, v
                )
                codes[what] = v
        lockout = self.ref("protocol.emulated.lockout", e.lockout) if e.lockout else None
        clear = None
        if e.fault_clear:
            msg, vals = self.values("protocol.emulated.fault_clear", e.fault_clear)
            clear = SendOnce("protocol.emulated.fault_clear", msg, vals)
        emulated = Emulated(e.enable_lockout_s, state, codes, lockout, clear, e.latency_s)
        return DeviceProtocol(
            seqs["startup"],
            seqs["shutdown"],
            seqs["enable"],
            cdir,
            mdir,
            tuple(polls),
            emulated,
            frozenset(self.watched),
        )


def resolve_protocol(
    r: Resolver,
    model: ProtocolModel,
    *,
    command_messages: Mapping[str, Message],
    measurement_messages: Mapping[str, Message],
    command_signals: frozenset[str],
    tx: frozenset[str],
    rx: frozenset[str],
) -> DeviceProtocol:
    """Resolve ``protocol:`` against the DBC; errors name the file, key and name (``r``)."""
    return _ProtocolResolver(
        r, model, command_messages, measurement_messages, command_signals, tx, rx
    ).resolve()


# --------------------------------------------------------------------------- execution


class ProtocolFault(BenchFault):
    """A protocol step failed: ``limit`` is ``protocol``, ``key`` the step, ``value`` what the
    signal showed (``None``: never received)."""

    def __init__(self, message: str, *, key: str, value: float | None, t_s: float | None):
        super().__init__("protocol", message, value=value, t_s=t_s)
        self.key = key


class ProtocolPort(Protocol):
    """What the steps act on: a bench's bus and clock (or a test's fake)."""

    def now_s(self) -> float: ...

    def pause(self, seconds: float) -> None:
        """Let ``seconds`` pass (raise a latched fault, if one is latched meanwhile)."""

    def hold(self, message: str, values: Mapping[str, float] | None) -> None:
        """The periodic frames of ``message`` carry ``values`` (``None``: as before)."""

    def send_once(self, message: Message, values: Mapping[str, float]) -> None: ...

    def signal(self, message: str, signal: str) -> float | None:
        """The newest value received (``None``: none yet)."""


@dataclass(frozen=True)
class Context:
    bench: str
    profile: str


def _hold(step: Hold, port: ProtocolPort, ctx: Context) -> None:
    port.hold(step.message, step.values)
    try:
        port.pause(step.for_s)
    finally:
        port.hold(step.message, None)


def _send_once(step: SendOnce, port: ProtocolPort, ctx: Context) -> None:
    try:
        port.send_once(step.message, step.values)
    except ProtocolFault as exc:  # the port's says what failed, this says which step
        raise ProtocolFault(
            f"{ctx.profile}: {step.key}: {exc}", key=step.key, value=None, t_s=exc.t_s
        ) from exc


def _wait(step: WaitUntil, port: ProtocolPort, ctx: Context) -> None:
    deadline = port.now_s() + step.timeout_s
    while True:
        value = port.signal(step.message, step.signal.name)
        if value is not None and step.holds(value):
            return
        if port.now_s() >= deadline:
            break
        port.pause(WAIT_POLL_S)
    seen = "was never received" if value is None else f"is {describe(step.signal, value)}"
    raise ProtocolFault(
        f"bench {ctx.bench}: {ctx.profile}: {step.key}: {step.message}.{step.signal.name} "
        f"{seen} after {step.timeout_s:g} s (timeout_s); expected {step.expected}",
        key=step.key,
        value=value,
        t_s=None,
    )


#: one handler per step type (STYLE 1: the steps are data, this table executes them)
HANDLERS: dict[type, Callable[[Any, ProtocolPort, Context], None]] = {
    Hold: _hold,
    SendOnce: _send_once,
    WaitUntil: _wait,
}


def run_sequence(steps: tuple[Step, ...], port: ProtocolPort, *, bench: str, profile: str) -> None:
    """Execute ``steps`` in order; a failing wait raises :class:`ProtocolFault`."""
    ctx = Context(bench, profile)
    for step in steps:
        HANDLERS[type(step)](step, port, ctx)


def sequence_bound_s(steps: tuple[Step, ...]) -> float:
    """How long ``steps`` may take at most."""
    total = 0.0
    for s in steps:
        total += s.for_s if isinstance(s, Hold) else s.timeout_s if isinstance(s, WaitUntil) else 0
    return total + 0.1 * len(steps)
