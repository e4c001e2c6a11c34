"""The engine's side of an ``identify`` step: run its excitation on a bench, fit, apply.

The excitation is data (``sequences.steps.Identify.segments``, designed by
``sequences.identification``); here each command is sent at its bench time, reading blocks
through the runner (so the supervisor sees every one). The fit is ``service.engine.identify``;
``apply_to_decoupler`` sets the decoupler's estimates of a bench that has the
``features.DecouplerTuning`` feature.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from sequences.steps import Identify
from service.bench.features import DecouplerTuning
from service.bench.port import KEEP, Bench, CommandUpdate, SampleBlock, Setpoint
from service.engine.identify import IdentificationError, excitation_from, identify

__all__ = [
    "IdentificationError",
    "apply_to_decoupler",
    "fit",
    "run_excitation",
    "summary",
    "trace_columns",
]

#: bench time left out of the ringing fit after a torque step: the torque loops' own response
RINGING_SKIP_S = 0.006
#: the span over which the fit's residuals are taken as correlated (Newey-West bandwidth): one
#: period of the default excitation (torque square wave 0.6 s; speed triangle 0.4 s)
CORRELATION_SPAN_S = 0.6
#: trace columns are means over this many samples
TRACE_DECIMATION = 10


@dataclass(frozen=True)
class ExcitationRun:
    block: SampleBlock
    ringing_times_s: tuple[float, ...]
    torque_step_times_s: tuple[float, ...]


def fit_segments(t_s: np.ndarray, step_times_s: tuple[float, ...], guard_s: float) -> np.ndarray:
    """Stretch label of each sample for the inertia fit: -1 within ``guard_s`` after a torque
    step (the torque loops' response and the shaft's ringing, which the rigid balances do not
    describe and whose kinks the sampled integrals do not resolve), else the index of the
    stretch between steps."""
    label = np.searchsorted(np.asarray(step_times_s), t_s, side="left").astype(np.int64)
    for t0 in step_times_s:
        label[(t_s > t0) & (t_s <= t0 + guard_s)] = -1
    return label


def run_excitation(
    step: Identify,
    bench: Bench,
    blocks: Callable[[float, float], Iterator[SampleBlock]],
    block_s: float,
) -> ExcitationRun:
    """Send each segment's commands at its time (from now), read until the excitation ends."""
    t0 = bench.time_s
    read: list[SampleBlock] = []
    ringing: list[float] = []
    torque_steps: list[float] = []
    for seg in step.segments:
        wait = t0 + seg.at_s - bench.time_s
        if wait > 1e-9:
            read.extend(blocks(wait, block_s))
        bench.command(
            CommandUpdate(
                speed_rpm=KEEP
                if seg.speed_rpm is None
                else Setpoint.of(seg.speed_rpm, seg.speed_ramp_rpm_per_s),
                drive_torque_nm=KEEP if seg.torque_nm is None else Setpoint.step(seg.torque_nm),
            )
        )
        if seg.ringing:
            ringing.append(bench.time_s)
        if seg.torque_nm is not None:
            torque_steps.append(bench.time_s)
    rest = t0 + step.duration_s - bench.time_s
    if rest > 1e-9:
        read.extend(blocks(rest, block_s))
    return ExcitationRun(SampleBlock.concat(read), tuple(ringing), tuple(torque_steps))


def fit(step: Identify, run: ExcitationRun) -> dict[str, Any]:
    """The ``identified`` record of the excitation's samples."""
    b = run.block
    if len(b) < 10:
        raise IdentificationError(f"{len(b)} samples recorded: too few to fit")
    dt = float(np.median(np.diff(b.t_s)))
    for ch in ("speed_rpm", "torque_nm"):
        if ch not in b.channels or not np.all(np.isfinite(b.channels[ch])):
            raise IdentificationError(f"channel {ch} is missing or not finite in the excitation")
    segment = fit_segments(b.t_s, run.torque_step_times_s, step.guard_s)
    ex = excitation_from(b.channels, b.t_s, segment, run.ringing_times_s)
    out = identify(
        ex,
        block=max(2, round(step.block_s / dt)),
        ringing_span_s=step.ringing_span_s,
        ringing_skip_s=RINGING_SKIP_S,
        correlation_span_s=CORRELATION_SPAN_S,
    )
    out["duration_s"] = step.duration_s
    out["block_s"] = step.block_s  # the residuals' averaging block (engine.plausibility)
    return out


def trace_columns(run: ExcitationRun) -> dict[str, list[float]]:
    """The excitation's channels as means over ``TRACE_DECIMATION`` samples."""
    b = run.block
    m = len(b) // TRACE_DECIMATION
    cols: dict[str, list[float]] = {}

    def mean(v: np.ndarray) -> list[float]:
        out: list[float] = v[: m * TRACE_DECIMATION].reshape(m, -1).mean(axis=1).tolist()
        return out

    cols["t_s"] = mean(b.t_s - (b.t_s[0] if len(b) else 0.0))
    for name in (
        "speed_rpm",
        "speed_cmd_rpm",
        "torque_nm",
        "drive_torque_cmd_nm",
        "drive_torque_nm",
        "dyno_torque_nm",
    ):
        if name in b.channels:
            cols[name] = mean(b.channels[name])
    return cols


def _fmt(r: dict[str, Any], key: str, scale: float = 1.0) -> str:
    lo, hi = r[f"{key}_ci95"]
    return f"{key} = {r[key] * scale:.4g} [{lo * scale:.4g}, {hi * scale:.4g}]"


def summary(r: dict[str, Any]) -> str:
    """One line: the identified values with their 95 % intervals."""
    parts = [_fmt(r, k) for k in ("j_m", "j_dn", "b_m", "b_d") if math.isfinite(r[k])]
    if "resonance_hz" in r:
        parts.append(_fmt(r, "resonance_hz"))
    return "identified " + ", ".join(parts) + f"; residual {r['residual_nm']:.3g} N m"


def decoupler_estimates(identified: dict[str, Any]) -> dict[str, float]:
    """(j_m, b_m, j_dn, b_d) for P21 (eq. 12) from an ``identified`` record; a negative damping
    estimate (within its interval of zero) is taken as zero, B_D must be positive (it is P21's
    pole)."""
    values = {k: float(identified[k]) for k in ("j_m", "b_m", "j_dn", "b_d")}
    bad = [k for k, v in values.items() if not math.isfinite(v)]
    if bad:
        raise IdentificationError(f"{', '.join(bad)} not identified (no dynamometer torque)")
    for k in ("j_m", "j_dn"):
        if values[k] <= 0:
            raise IdentificationError(f"{k} = {values[k]:.4g} kg m^2: an inertia must be > 0")
    values["b_m"] = max(values["b_m"], 0.0)
    if values["b_d"] <= 0:
        raise IdentificationError(
            f"b_d = {values['b_d']:.4g} N m s/rad: P21's pole needs B_D > 0 (eq. 12)"
        )
    return values


def apply_to_decoupler(bench: Bench, identified: dict[str, Any]) -> dict[str, float]:
    """Set the bench's decoupler estimates from ``identified``; returns what was applied."""
    if not isinstance(bench, DecouplerTuning):
        raise IdentificationError(
            f"bench {bench.name} cannot set its decoupler's estimates (no DecouplerTuning)"
        )
    v = decoupler_estimates(identified)
    bench.set_decoupler_estimates(v["j_m"], v["b_m"], v["j_dn"], v["b_d"])
    return v
