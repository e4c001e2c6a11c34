"""The simulated test bed: the seed paper's drive/dynamometer model with P-norm decoupling,
losses and a two-node thermal network, simulated block-wise much faster than real time.

Physics only (numpy/scipy). Public API::

    from sim import SimParams, ParamError, Simulator, SimBlock, true_efficiency, steady_state
"""

from sim.model import SimBlock, Simulator
from sim.params import ParamError, SimParams
from sim.steady import SteadyState, steady_state, true_efficiency

__all__ = [
    "ParamError",
    "SimBlock",
    "SimParams",
    "Simulator",
    "SteadyState",
    "steady_state",
    "true_efficiency",
]
