"""P21 of the paper's P-norm decoupler, computed on the host for ``full`` decoupling over CAN.

The dynamometer reports its speed regulator's output ``mu_c2`` (the measured channel
``dyno_regulator_nm``); the transmit thread runs P21 on the newest value received and adds its
output to the drive torque command, as the simulator does (``sim/plant.py``)::

    mu1 = mu_c1 + P21 mu_c2        eq. (9), the drive torque command
    P21 = (J_M s + B_M) / (J_DN s + B_D)                               eq. (12)
        = J_M/J_DN + (B_M - B_D J_M/J_DN) / (J_DN s + B_D)

as a state ``x`` (the simulator's ``x_p21``)::

    J_DN dx/dt = mu_c2 - B_D x,    P21 mu_c2 = (J_M/J_DN) mu_c2 + (B_M - B_D J_M/J_DN) x

Discretisation: exact zero-order hold. The host holds the regulator output it used at one
transmit pass until the next (that is what it has: the newest frame), so over a pass of length
``h`` the input *is* constant and the ZOH solution is exact, not an approximation::

    x+ = e^(-a h) x + (1 - e^(-a h)) / B_D * mu_c2,   a = B_D / J_DN

``h`` is the time since the previous pass (the transmit period; shorter when a new set point
sends at once). Tustin would be exact for no input the host sees. Bumpless start, as the
simulator's ``_start_p21``: the state starts at the steady state of the regulator output in
force (``x = mu_c2 / B_D``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from service.bench.commands import Setpoint, toward


@dataclass(frozen=True)
class P21Params:
    """The decoupler's estimates of the test bed's mechanics, eq. (12) (profile
    ``decoupling:``)."""

    j_m: float  # drive motor inertia J_M, kg m^2
    b_m: float  # drive motor damping B_M, N m s/rad
    j_dn: float  # dynamometer + transducer inertia J_DN = J_D + J_N, kg m^2 (eq. 2)
    b_d: float  # dynamometer damping B_D, N m s/rad

    @property
    def feedthrough(self) -> float:
        """P21 at high frequency, J_M / J_DN."""
        return self.j_m / self.j_dn

    @property
    def state_gain(self) -> float:
        """The output's coefficient of the state, B_M - B_D J_M / J_DN."""
        return self.b_m - self.b_d * self.j_m / self.j_dn


class P21:
    """The lead-lag P21 on the host. Not thread-safe: the transmit thread owns it (under the
    bench's lock)."""

    def __init__(self, params: P21Params) -> None:
        self.params = params
        self._x: float | None = None  # None: not running
        self._u = 0.0  # the regulator output held since the last pass
        self._t = 0.0
        self.output_nm = 0.0

    @property
    def running(self) -> bool:
        return self._x is not None

    def step(self, now: float, mu_c2: float) -> float:
        """The P21 contribution at monotonic time ``now`` for the newest regulator output
        ``mu_c2``; starts bumplessly if not running."""
        p = self.params
        if self._x is None:
            self._x = mu_c2 / p.b_d  # bumpless start: the steady state of mu_c2
        else:
            h = max(0.0, now - self._t)
            decay = math.exp(-p.b_d / p.j_dn * h)
            # exact ZOH over h of J_DN dx/dt = u - B_D x with u held (eq. 12)
            self._x = decay * self._x + (1.0 - decay) / p.b_d * self._u
        self._t = now
        self._u = mu_c2
        self.output_nm = p.feedthrough * mu_c2 + p.state_gain * self._x
        return self.output_nm

    def retune(self, params: P21Params) -> None:
        """New estimates (an identification applied). A running P21 restarts bumplessly at the
        steady state of the regulator output it holds (``x = mu_c2 / B_D``, as at a start): its
        state means ``mu_c2 / (J_DN s + B_D)`` of the estimates in use."""
        self.params = params
        if self._x is not None:
            self._x = self._u / params.b_d

    def fade(self, now: float, ramp_nm_per_s: float) -> float:
        """Safe stop: P21 stops (its state is reset) and its last output ramps to zero at the
        safe-stop torque ramp, as the torque command does."""
        dt = max(0.0, now - self._t)
        self._x = None
        self._t = now
        self.output_nm = toward(self.output_nm, Setpoint(0.0, ramp_nm_per_s), dt)
        return self.output_nm

    def reset(self) -> None:
        """Off: no contribution; the next :meth:`step` starts bumplessly."""
        self._x = None
        self.output_nm = 0.0
