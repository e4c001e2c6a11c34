"""The simulated test bed: the seed paper's drive/dynamometer model with P-norm decoupling,
losses and a two-node thermal network, simulated block-wise much faster than real time.

Physics only (numpy/scipy). Public API::

    from sim import SimParams, ParamError, Simulator, SimBlock, true_efficiency, steady_state

Names are imported on first use (PEP 562), so ``import sim.efficiency`` or ``sim.params`` does
not load the simulator (and scipy) as a side effect.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sim.efficiency import efficiency
    from sim.model import SimBlock, Simulator
    from sim.params import ParamError, SimParams
    from sim.steady import SteadyState, steady_state, true_efficiency

_WHERE = {
    "ParamError": "sim.params",
    "SimParams": "sim.params",
    "SimBlock": "sim.model",
    "Simulator": "sim.model",
    "SteadyState": "sim.steady",
    "steady_state": "sim.steady",
    "true_efficiency": "sim.steady",
    "efficiency": "sim.efficiency",
}

__all__ = [
    "ParamError",
    "SimBlock",
    "SimParams",
    "Simulator",
    "SteadyState",
    "efficiency",
    "steady_state",
    "true_efficiency",
]


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'sim' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value
