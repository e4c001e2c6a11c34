"""Parameters of the simulated test bed: one frozen dataclass, defaults from the issue / Table 1.

Mechanics follow the seed paper's Table 1 (inertia 0.042/0.042 kg m^2, transducer 0.013 kg m^2,
damping 0.003/0.005 N m s/rad, peak torque 52/52 N m). Every field carries its constraint in its
metadata; ``validate`` checks them all and raises :class:`ParamError` naming the field, the value
and the constraint.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any


class ParamError(ValueError):
    """A simulator parameter is unknown, of the wrong type or outside its range."""

    def __init__(self, name: str, value: object, constraint: str) -> None:
        super().__init__(f"parameter {name!r} = {value!r} is invalid: must be {constraint}")
        self.name = name
        self.value = value
        self.constraint = constraint


def _p(default: float | None, constraint: str, doc: str) -> Any:
    return field(default=default, metadata={"constraint": constraint, "doc": doc})


# constraint keywords: "> 0", ">= 0", "finite"
@dataclass(frozen=True)
class SimParams:
    """All parameters of the plant, its controllers, losses, heat and sensors (SI units)."""

    # --- mechanics, eqs. (1)-(2): rigid shaft, couplings lumped into the dynamometer side
    j_m: float = _p(0.042, "> 0", "drive motor inertia J_M, kg m^2")
    j_d: float = _p(0.042, "> 0", "dynamometer inertia J_D, kg m^2")
    j_n: float = _p(0.013, ">= 0", "transducer + couplings inertia J_N, kg m^2")
    b_m: float = _p(0.003, ">= 0", "drive motor viscous damping B_M, N m s/rad")
    b_d: float = _p(0.005, "> 0", "dynamometer viscous damping B_D, N m s/rad")
    # --- torque loops G_M, G_D (Fig. 3): first-order lag, optional transport delay, limit
    tau_m_s: float = _p(0.001, "> 0", "drive torque loop G_M time constant, s")
    tau_d_s: float = _p(0.004, "> 0", "dynamometer torque loop G_D time constant, s")
    delay_m_s: float = _p(0.0, ">= 0", "drive torque loop transport delay, s")
    delay_d_s: float = _p(0.0, ">= 0", "dynamometer torque loop transport delay, s")
    t_max_nm: float = _p(52.0, "> 0", "drive motor torque limit (both directions), N m")
    t_max_d_nm: float = _p(52.0, "> 0", "dynamometer torque limit (both directions), N m")
    # --- realism: loop sensing, delays, compliant shaft (issue 11; every one off by default)
    # the speed the PI sees: sampled every loop_sample_s (0 = the continuous loop of eqs. 1-12),
    # from encoder counts per loop sample or the true speed, plus noise, through a first-order
    # filter; the delays above act on the whole torque reference (PI output and P12's -mu_c1)
    loop_sample_s: float = _p(
        0.0, ">= 0", "sample time of the speed loop G_DR and the decoupler (0 = continuous), s"
    )
    speed_meas_tau_s: float = _p(
        0.0, ">= 0", "first-order filter of the loop's speed measurement (0 = none), s"
    )
    encoder_counts_per_rev: float = _p(
        0.0, ">= 0", "encoder counts per rev; loop speed from counts per loop sample (0 = exact)"
    )
    speed_meas_noise_rpm: float = _p(
        0.0, ">= 0", "Gaussian noise of the loop's speed measurement per loop sample, rpm"
    )
    # two-mass shaft, eqs. (1)-(2) with T'' = k (theta_M - theta_D) + d (omega_M - omega_D):
    # J_M on the drive side, J_DN = J_D + J_N (transducer + couplings, eq. 2) on the dynamometer's
    shaft_stiffness_nm_per_rad: float | None = _p(
        None, "> 0 or null", "shaft (couplings + transducer) stiffness k, null = rigid, N m/rad"
    )
    shaft_damping_nm_s_per_rad: float = _p(
        0.0, ">= 0", "shaft damping d (compliant shaft only), N m s/rad"
    )
    t_aw_after_decoupler_s: float | None = _p(
        None,
        "> 0 or null",
        "back-calculation of the PI from the dyno's limit after the decoupler, null = off, s",
    )
    # --- dynamometer speed regulator G_DR: PI with output limit and back-calculation anti-windup
    kp: float = _p(2.0, "> 0", "PI proportional gain, N m s/rad")
    ki: float = _p(40.0, "> 0", "PI integral gain, N m/rad")
    pi_limit_nm: float = _p(52.0, "> 0", "PI output limit (both directions), N m")
    t_aw_s: float = _p(0.01, "> 0", "anti-windup tracking time constant (back-calculation), s")
    # --- decoupler estimates, eq. (12); None = equal to the plant's value
    dec_j_m: float | None = _p(None, "> 0 or null", "decoupler's estimate of J_M, kg m^2")
    dec_b_m: float | None = _p(None, ">= 0 or null", "decoupler's estimate of B_M, N m s/rad")
    dec_j_dn: float | None = _p(None, "> 0 or null", "decoupler's estimate of J_D + J_N, kg m^2")
    dec_b_d: float | None = _p(None, "> 0 or null", "decoupler's estimate of B_D, N m s/rad")
    # --- losses of drive motor + inverter
    k_cu: float = _p(0.22, ">= 0", "copper loss coefficient at 20 C, W/(N m)^2")
    alpha_cu: float = _p(0.00393, ">= 0", "copper resistance temperature coefficient, 1/K")
    k_h: float = _p(0.30, ">= 0", "hysteresis loss coefficient, W s/rad")
    k_e: float = _p(0.0020, ">= 0", "eddy-current loss coefficient, W s^2/rad^2")
    p_0_w: float = _p(30.0, ">= 0", "constant (inverter, auxiliaries) loss, W")
    v_dc_v: float = _p(400.0, "> 0", "DC bus voltage, V")
    # --- heat: two-node network winding / housing
    c_w: float = _p(3000.0, "> 0", "winding heat capacity, J/K")
    r_wh: float = _p(0.05, "> 0", "winding-to-housing thermal resistance, K/W")
    c_h: float = _p(30000.0, "> 0", "housing heat capacity, J/K")
    r_ha: float = _p(0.08, "> 0", "housing-to-ambient thermal resistance, K/W")
    t_amb_c: float = _p(25.0, "finite", "ambient temperature, C")
    thermal_dt_s: float = _p(1.0, "> 0", "step of the thermal network (exact ZOH per step), s")
    # --- sensors: Gaussian noise standard deviation per sample and optional quantisation step
    noise_speed_rpm: float = _p(0.5, ">= 0", "speed noise, rpm")
    noise_torque_nm: float = _p(0.05, ">= 0", "torque noise (shaft, drive, dyno), N m")
    noise_voltage_v: float = _p(0.05, ">= 0", "DC voltage noise, V")
    noise_current_a: float = _p(0.01, ">= 0", "DC current noise, A")
    noise_temp_c: float = _p(0.1, ">= 0", "temperature noise, K")
    q_speed_rpm: float = _p(0.0, ">= 0", "speed quantisation step (0 = off), rpm")
    q_torque_nm: float = _p(0.0, ">= 0", "torque quantisation step (0 = off), N m")
    q_voltage_v: float = _p(0.0, ">= 0", "voltage quantisation step (0 = off), V")
    q_current_a: float = _p(0.0, ">= 0", "current quantisation step (0 = off), A")
    q_temp_c: float = _p(0.0, ">= 0", "temperature quantisation step (0 = off), K")

    def __post_init__(self) -> None:
        self.validate()

    # ----------------------------------------------------------------- derived quantities
    @property
    def j_total(self) -> float:
        """J = J_M + J_D + J_N (rigid shaft)."""
        return self.j_m + self.j_d + self.j_n

    @property
    def j_dn(self) -> float:
        """J_DN = J_D + J_N, eq. (2)."""
        return self.j_d + self.j_n

    @property
    def b_total(self) -> float:
        return self.b_m + self.b_d

    def decoupler_estimates(self) -> tuple[float, float, float, float]:
        """(J_M, B_M, J_DN, B_D) as the decoupler believes them, eq. (12)."""
        return (
            self.j_m if self.dec_j_m is None else self.dec_j_m,
            self.b_m if self.dec_b_m is None else self.dec_b_m,
            self.j_dn if self.dec_j_dn is None else self.dec_j_dn,
            self.b_d if self.dec_b_d is None else self.dec_b_d,
        )

    # ----------------------------------------------------------------- validation, I/O
    def validate(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            constraint: str = f.metadata["constraint"]
            if value is None and constraint.endswith("or null"):
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ParamError(f.name, value, f"a number ({constraint})")
            v = float(value)
            if not math.isfinite(v):
                raise ParamError(f.name, value, f"finite ({constraint})")
            if constraint.startswith("> 0") and not v > 0:
                raise ParamError(f.name, value, constraint)
            if constraint.startswith(">= 0") and not v >= 0:
                raise ParamError(f.name, value, constraint)
        # the PI output limit must not exceed what the dynamometer can apply (else it winds up)
        if self.pi_limit_nm > self.t_max_d_nm:
            raise ParamError("pi_limit_nm", self.pi_limit_nm, f"<= t_max_d_nm ({self.t_max_d_nm})")
        counts = self.encoder_counts_per_rev
        if counts != int(counts):
            raise ParamError("encoder_counts_per_rev", counts, "a whole number of counts")
        if counts > 0 and self.loop_sample_s == 0:
            raise ParamError(
                "encoder_counts_per_rev", counts, "0 unless loop_sample_s > 0 (counts per sample)"
            )
        if self.loop_sample_s > 0:  # the sampled back-calculation xi -= (h/t_aw) xi is stable
            for name in ("t_aw_s", "t_aw_after_decoupler_s"):
                t_aw = getattr(self, name)
                if t_aw is not None and t_aw < self.loop_sample_s / 2:
                    raise ParamError(name, t_aw, f">= loop_sample_s / 2 ({self.loop_sample_s / 2})")
        if self.shaft_stiffness_nm_per_rad is None and self.shaft_damping_nm_s_per_rad > 0:
            raise ParamError(
                "shaft_damping_nm_s_per_rad",
                self.shaft_damping_nm_s_per_rad,
                "0 on a rigid shaft (shaft_stiffness_nm_per_rad null)",
            )

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], base: SimParams | None = None) -> SimParams:
        """Defaults (or ``base``) overridden by ``values``; unknown keys raise ParamError."""
        known = {f.name for f in fields(cls)}
        if not isinstance(values, Mapping):
            raise ParamError("<params>", values, "a mapping of parameter names to numbers")
        for key in values:
            if key not in known:
                names = ", ".join(sorted(known))
                raise ParamError(str(key), values[key], f"a known parameter ({names})")
        clean: dict[str, Any] = {}
        for key, value in values.items():
            if isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            clean[str(key)] = value
        return replace(base or cls(), **clean)

    @classmethod
    def load(cls, path: str | Path) -> SimParams:
        """Read a JSON or YAML file holding any subset of the parameters."""
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise ParamError("<params file>", str(p), f"a readable file ({exc.strerror})") from exc
        data: Any
        if p.suffix.lower() == ".json":
            try:
                data = json.loads(text)
            except json.JSONDecodeError as exc:
                raise ParamError("<params file>", str(p), f"valid JSON ({exc})") from exc
        else:
            import yaml  # PyYAML: a project dependency; only needed for YAML files

            try:
                data = yaml.safe_load(text)
            except yaml.YAMLError as exc:
                raise ParamError("<params file>", str(p), f"valid YAML/JSON ({exc})") from exc
        if data is None:
            data = {}
        return cls.from_mapping(data)

    def to_dict(self) -> dict[str, float | None]:
        return dict(asdict(self))

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    def to_yaml(self) -> str:
        """The parameters as YAML, one ``name: value`` line each, in declaration order."""
        import yaml  # PyYAML: a project dependency; only needed here and for YAML files

        text: str = yaml.safe_dump(self.to_dict(), sort_keys=False)
        return text

    @classmethod
    def describe(cls) -> dict[str, str]:
        """Field name -> 'doc (constraint)'."""
        return {f.name: f"{f.metadata['doc']} ({f.metadata['constraint']})" for f in fields(cls)}
