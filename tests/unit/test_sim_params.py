"""Simulator parameters: defaults, overrides from mappings and files, clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sim import ParamError, SimParams, Simulator


def test_defaults_follow_table_1_and_round_trip_through_json(tmp_path: Path) -> None:
    p = SimParams()
    assert (p.j_m, p.j_d, p.j_n, p.b_m, p.b_d, p.t_max_nm) == (
        0.042,
        0.042,
        0.013,
        0.003,
        0.005,
        52.0,
    )
    f = tmp_path / "p.json"
    f.write_text(json.dumps(p.to_dict()))
    assert SimParams.load(f) == p


def test_yaml_output_loads_back(tmp_path: Path) -> None:
    p = SimParams.from_mapping({"kp": 3.0, "dec_j_m": 0.05})
    f = tmp_path / "p.yaml"
    f.write_text(p.to_yaml())
    assert SimParams.load(f) == p


def test_a_yaml_subset_overrides_only_its_keys(tmp_path: Path) -> None:
    f = tmp_path / "bench.yaml"
    f.write_text("# lighter motor\nj_m: 0.02\ntau_d_s: 0.002\n")
    p = SimParams.load(f)
    assert p.j_m == 0.02 and p.tau_d_s == 0.002 and p.j_d == 0.042


@pytest.mark.parametrize(
    ("values", "name"),
    [
        ({"j_m": -0.1}, "j_m"),
        ({"tau_m_s": 0.0}, "tau_m_s"),
        ({"j_mm": 0.1}, "j_mm"),
        ({"kp": "fast"}, "kp"),
        ({"b_d": float("nan")}, "b_d"),
        ({"dec_j_m": 0.0}, "dec_j_m"),
    ],
)
def test_bad_parameters_raise_an_error_naming_the_parameter(values: dict, name: str) -> None:
    with pytest.raises(ParamError) as err:
        SimParams.from_mapping(values)
    assert err.value.name == name
    assert name in str(err.value) and "must be" in str(err.value)


def test_a_broken_file_names_the_file(tmp_path: Path) -> None:
    f = tmp_path / "bad.json"
    f.write_text("{not json")
    with pytest.raises(ParamError, match=r"bad\.json"):
        SimParams.load(f)


def test_decoupler_estimates_default_to_the_plant_and_can_differ() -> None:
    assert SimParams().decoupler_estimates() == (0.042, 0.003, 0.055, 0.005)
    wrong = SimParams.from_mapping({"dec_j_m": 0.084})
    assert wrong.decoupler_estimates()[0] == 0.084 and wrong.j_m == 0.042


def test_simulator_rejects_bad_inputs() -> None:
    sim = Simulator(SimParams())
    with pytest.raises(ValueError, match="decoupling"):
        sim.set_inputs(decoupling="half")
    with pytest.raises(ValueError, match="torque_ramp_nm_per_s"):
        sim.set_inputs(torque_ramp_nm_per_s=-1.0)
    with pytest.raises(ValueError, match="dt_s"):
        Simulator(SimParams(), dt_s=0.0)
