"""What a bench's signal resolution does to a point: the bound on the bias of its means.

A value quantised to steps of ``q`` is ``Q(x) = q round(x / q)``; its error ``e = Q(x) - x``
lies in ``[-q/2, q/2]``. With zero-mean noise ``n``, the mean of the quantised samples tends to
``x + E[e(x + n)]``, so however long one averages

    |bias| <= q / 2                                                       (1)

Noise comparable to the step dithers the bias away (for Gaussian noise of standard deviation
``s`` the error's Fourier series ``e(x) = sum_k (q / (pi k)) (-1)^k sin(2 pi k x / q)`` is damped
by ``exp(-2 pi^2 k^2 s^2 / q^2)``: below 1e-3 q at ``s = q / 2``), but a coarse signal at a still
operating point (0.1 A steps, 10 mA of noise) keeps all of it: the mean of a constant 0.37 A read
in 0.1 A steps is 0.40 A. The noise behind a quantised signal cannot be told from the quantised
values alone, so the point states bound (1), not an estimate. For the powers, with independent
errors of the two factors (``x = V I``, errors up to ``qV / 2`` and ``qI / 2``)

    |bias(V I)| <= |V| qI / 2 + |I| qV / 2 + qV qI / 4                   (2)

and the efficiency (``p_mech / p_elec`` or its inverse) to first order

    |bias(eta)| <= |eta| (bias(p_elec) / |p_elec| + bias(p_mech) / |p_mech|)   (3)

The point's evidence records the resolution of every channel (step, report period) with these
bounds, so that the uncertainty of a later issue can take them up.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from service.bench.port import RPM_TO_RAD_S, ChannelResolution, SampleBlock
from service.engine.measure import channel_stats
from service.jsonsafe import finite_or_none

__all__ = ["product_max_bias", "resolution_evidence"]


def product_max_bias(a: float, step_a: float, b: float, step_b: float) -> float:
    """Bound (2) on the bias of the mean of ``a x b`` from the quantisation of both factors."""
    return abs(a) * step_b / 2.0 + abs(b) * step_a / 2.0 + step_a * step_b / 4.0


def resolution_evidence(
    resolution: Mapping[str, ChannelResolution],
    block: SampleBlock,
    *,
    p_mech_w: float,
    p_elec_w: float,
    efficiency: float,
) -> dict[str, Any]:
    """The resolution of each channel with bound (1) on its mean's bias, and bounds (2), (3)
    on the powers and the efficiency of the point measured from ``block``."""
    means = {name: st.mean for name, st in channel_stats(block, resolution).items()}

    def step(name: str) -> float:
        r = resolution.get(name)
        return r.step if r is not None else 0.0

    def mean(name: str) -> float:
        return means.get(name, math.nan)

    p_elec_bias = product_max_bias(
        mean("dc_voltage_v"), step("dc_voltage_v"), mean("dc_current_a"), step("dc_current_a")
    )
    p_mech_bias = product_max_bias(
        mean("torque_nm"),
        step("torque_nm"),
        mean("speed_rpm") * RPM_TO_RAD_S,
        step("speed_rpm") * RPM_TO_RAD_S,
    )
    # eq. (3); undefined without both powers
    eta_bias = (
        abs(efficiency) * (p_elec_bias / abs(p_elec_w) + p_mech_bias / abs(p_mech_w))
        if p_elec_w and p_mech_w and math.isfinite(p_elec_w) and math.isfinite(p_mech_w)
        else math.nan
    )
    return {
        "channels": {
            name: {
                **r.to_dict(),
                "max_mean_bias": r.step / 2.0,  # eq. (1)
                "mean": finite_or_none(mean(name)),
            }
            for name, r in resolution.items()
        },
        "p_elec_max_bias_w": finite_or_none(p_elec_bias),
        "p_mech_max_bias_w": finite_or_none(p_mech_bias),
        "efficiency_max_bias": finite_or_none(eta_bias),
        "note": (
            "bounds on the bias of the means from quantisation: half a step per channel "
            "(reached by a coarse signal with little noise), eq. (1)-(3) of "
            "service/engine/resolution.py; not an uncertainty"
        ),
    }
