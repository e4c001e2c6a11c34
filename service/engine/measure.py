"""Turning sample blocks into a point's numbers: window statistics, powers, efficiency, and
step-response metrics. Whole-array numpy, no state."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from service.bench.port import RPM_TO_RAD_S, SampleBlock, efficiency
from service.engine.records import ChannelStats


def channel_stats(block: SampleBlock, channels: Iterable[str]) -> dict[str, ChannelStats]:
    """Mean, standard deviation (n - 1), min, max and n of each channel over the values that
    arrived in the block (``SampleBlock.fresh_values``: a CAN channel's frames, not its copies
    held onto the 1 ms grid), so ``n`` is the number of real samples."""
    out: dict[str, ChannelStats] = {}
    for name in channels:
        if name not in block.channels:
            continue
        v = block.fresh_values(name)
        v = v[np.isfinite(v)]
        if v.size == 0:
            continue
        out[name] = ChannelStats(
            mean=float(v.mean()),
            std=float(v.std(ddof=1)) if v.size > 1 else 0.0,
            min=float(v.min()),
            max=float(v.max()),
            n=int(v.size),
        )
    return out


def powers(block: SampleBlock) -> tuple[float, float, float]:
    """Mean mechanical power ``p_mech_w = torque_nm * omega``, mean electrical power
    ``p_elec_w = dc_voltage_v * dc_current_a`` (DESIGN.md), and the efficiency by the one rule
    (``sim.efficiency``, through the port): motoring p_mech / p_elec, generating p_elec / p_mech,
    NaN below the power floor or where the signs disagree."""
    ch = block.channels
    p_mech = _product_mean(block, "torque_nm", "speed_rpm") * RPM_TO_RAD_S
    if "dc_voltage_v" in ch and "dc_current_a" in ch:
        p_elec = _product_mean(block, "dc_voltage_v", "dc_current_a")
    else:
        p_elec = math.nan
    return p_mech, p_elec, efficiency(p_mech, p_elec)


def _product_mean(block: SampleBlock, a: str, b: str) -> float:
    """Mean of ``a x b`` over the samples where either arrived (the other one held): for two
    signals of one message, over its frames; on the simulator, over every sample."""
    mask = block.fresh_mask(a) | block.fresh_mask(b)
    product = block.channels[a][mask] * block.channels[b][mask]
    product = product[np.isfinite(product)]
    return float(product.mean()) if product.size else math.nan


def step_metrics(
    t_s: np.ndarray, values: np.ndarray, t_step_s: float, band: float, unit: str
) -> dict[str, Any]:
    """Metrics of the answer of ``values`` (in ``unit``: ``rpm`` or ``nm``) to a step at
    ``t_step_s``; every key carries its unit.

    ``peak_to_peak_<unit>``: max - min after the step (the paper's Fig. 7 figure of merit);
    ``regulation_time_s``: time from the step until the signal last leaves the band of +-``band``
    around its final value (mean of the last 20 % of the capture); 0 if it never leaves it.
    """
    after = t_s >= t_step_s
    tt, vv = t_s[after], values[after]
    if vv.size < 5:
        return {
            f"peak_to_peak_{unit}": math.nan,
            "regulation_time_s": math.nan,
            f"final_{unit}": math.nan,
            f"band_{unit}": band,
        }
    tail = vv[int(0.8 * vv.size) :]
    final = float(np.mean(tail))
    outside = np.abs(vv - final) > band
    if outside.any():
        last = int(np.flatnonzero(outside)[-1])
        reg = float(tt[min(last + 1, tt.size - 1)] - t_step_s)
    else:
        reg = 0.0
    pre = values[~after]
    return {
        f"peak_to_peak_{unit}": float(vv.max() - vv.min()),
        f"max_deviation_{unit}": float(np.max(np.abs(vv - (pre.mean() if pre.size else final)))),
        "regulation_time_s": reg,
        f"final_{unit}": final,
        f"band_{unit}": band,
        "settled_within_capture": bool(not outside[-max(1, vv.size // 10) :].any()),
    }
