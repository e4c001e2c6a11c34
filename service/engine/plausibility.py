"""Online plausibility: every measured point against the bench's calibration (an ``identify``
result), a warning when the bench has drifted from it.

At a steady point the drive side's balance, eq. (1) with d omega / dt = 0, predicts the shaft
torque from the command and the speed::

    T_sh = T_M - B_M omega - C_M sign(omega) - d_M        (T_M: the commanded drive torque)

The residual ``r = T_sh(measured) - T_sh(predicted)`` is compared with a threshold set from the
calibration's own residual: its fit residual (RMS per ``block_s`` row) scaled to the point's
measuring window, ``residual_m_nm sqrt(block_s / measure_s)``, times ``SIGMAS``, plus the
prediction's own 95 % uncertainty (``|omega| hw(B_M) + hw(C_M)``). Beyond it, the warning names
the residual and the suspect parameter: a residual that grows with speed is friction, so it is
stated as the viscous damping it implies (``B_M' = B_M - r / omega``: "friction up 40 %"), with the
constant offset that would explain it instead.

Points in full decoupling are not judged (P21 adds to the drive torque: the command is not T_M),
nor points that were not steady, step responses (a transient) and identify points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from service.engine.records import PointRecord

RPM_TO_RAD_S = 2.0 * math.pi / 60.0
#: how many of the calibration's (window-scaled) residuals a point may be off before it warns
SIGMAS = 6.0
#: the calibration's fit block when its record does not say (the identify step's default)
DEFAULT_BLOCK_S = 0.02


@dataclass(frozen=True)
class Verdict:
    residual_nm: float
    threshold_nm: float
    predicted_nm: float
    measured_nm: float
    b_m_implied: float
    suspect: str

    @property
    def drifted(self) -> bool:
        return abs(self.residual_nm) > self.threshold_nm

    def message(self, label: str) -> str:
        return (
            f"plausibility warning: {label}: shaft torque {self.measured_nm:.3f} N m, the "
            f"calibration predicts {self.predicted_nm:.3f} N m (residual {self.residual_nm:+.3f}, "
            f"threshold {self.threshold_nm:.3f} N m): {self.suspect}"
        )

    def data(self) -> dict[str, Any]:
        return {
            "residual_nm": self.residual_nm,
            "threshold_nm": self.threshold_nm,
            "predicted_nm": self.predicted_nm,
            "measured_nm": self.measured_nm,
            "b_m_implied": self.b_m_implied,
            "suspect": self.suspect,
        }


class Plausibility:
    """Judges points against one calibration (``identified`` record, ``calibration`` its
    version for the messages)."""

    def __init__(self, identified: dict[str, Any], calibration: int | None = None) -> None:
        self.identified = identified
        self.calibration = calibration
        self._b_m = float(identified["b_m"])
        self._c_m = float(identified.get("coulomb_m_nm", 0.0))
        self._d_m = float(identified.get("offset_m_nm", 0.0))
        self._hw_b = _half_width(identified, "b_m")
        self._hw_c = _half_width(identified, "coulomb_m_nm")
        self._residual = float(identified.get("residual_m_nm", identified["residual_nm"]))
        self._block_s = float(identified.get("block_s", DEFAULT_BLOCK_S))

    def judge(self, point: PointRecord, decoupling: str) -> Verdict | None:
        """The verdict on a steady point (None: not judged)."""
        if decoupling == "full" or not point.steady or point.kind in ("identify", "step"):
            return None
        t_cmd = point.torque_target_nm
        speed = point.mean("speed_rpm")
        measured = point.mean("torque_nm")
        if t_cmd is None or not (math.isfinite(speed) and math.isfinite(measured)):
            return None
        if not (point.measure_s > 0):
            return None
        omega = speed * RPM_TO_RAD_S
        sign = 0.0 if omega == 0 else math.copysign(1.0, omega)
        # eq. (1) at steady state: T_sh = T_M - B_M omega - C_M sign(omega) - d_M
        predicted = t_cmd - self._b_m * omega - self._c_m * sign - self._d_m
        residual = measured - predicted
        threshold = (
            SIGMAS * self._residual * math.sqrt(self._block_s / point.measure_s)
            + abs(omega) * self._hw_b
            + self._hw_c
        )
        implied = self._b_m - residual / omega if abs(omega) > 1.0 else math.nan
        if math.isfinite(implied) and self._b_m > 0:
            change = 100.0 * (implied / self._b_m - 1.0)
            suspect = (
                f"friction {'up' if change > 0 else 'down'} {abs(change):.0f} % "
                f"(B_M {implied:.4g} instead of {self._b_m:.4g} N m s/rad), or a shaft-torque "
                f"offset of {residual:+.3f} N m"
            )
        else:
            suspect = f"a shaft-torque offset of {residual:+.3f} N m"
        return Verdict(residual, threshold, predicted, measured, implied, suspect)


def _half_width(identified: dict[str, Any], key: str) -> float:
    ci = identified.get(f"{key}_ci95")
    if not ci or len(ci) != 2 or ci[0] is None or ci[1] is None:
        return 0.0
    return 0.5 * abs(float(ci[1]) - float(ci[0]))
