"""P21 on the host (``full`` decoupling over CAN): the exact ZOH of eq. (12) against the
closed-form step response, its bumpless start and its fade in a safe stop; profiles that cannot
realise ``full`` say what they lack."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from service.bench.canbus.decoupler import P21, P21Params
from service.bench.canbus.profile import ProfileError, builtin_profile, load_profile

PARAMS = P21Params(j_m=0.042, b_m=0.003, j_dn=0.055, b_d=0.5)  # a fast pole: 0.11 s


def _step_response(p: P21Params, u: float, t: np.ndarray) -> np.ndarray:
    """P21 = (J_M s + B_M)/(J_DN s + B_D) applied to a step of u at t = 0 from rest, eq. (12):
    u [B_M/B_D + (J_M/J_DN - B_M/B_D) exp(-B_D t / J_DN)]."""
    dc = p.b_m / p.b_d
    return u * (dc + (p.j_m / p.j_dn - dc) * np.exp(-p.b_d / p.j_dn * t))


def test_p21_is_the_exact_step_response_at_irregular_passes() -> None:
    p21 = P21(PARAMS)
    assert p21.step(0.0, 0.0) == 0.0  # started at rest
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.001, 0.006, 200))  # transmit passes, a send_now in between
    got = np.array([p21.step(float(tk), 10.0) for tk in t])
    # the first pass with 10 N m holds it from t[0] on: the response from there
    np.testing.assert_allclose(got, _step_response(PARAMS, 10.0, t - t[0]), rtol=1e-12)


def test_two_steps_superpose() -> None:
    p21 = P21(PARAMS)
    p21.step(0.0, 0.0)
    t = np.arange(1, 101) * 0.005
    got = [p21.step(float(tk), 4.0 if tk < 0.2 else -6.0) for tk in t]
    t1 = t[0]
    t2 = t[np.argmax(t >= 0.2)]
    want = _step_response(PARAMS, 4.0, t - t1) + np.where(
        t >= t2, _step_response(PARAMS, -10.0, np.maximum(t - t2, 0.0)), 0.0
    )
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_bumpless_start_is_the_steady_state_of_the_regulator_output() -> None:
    """As the simulator's _start_p21: x = mu_c2 / B_D, the output P21(0) mu_c2 and no
    transient after."""
    p21 = P21(PARAMS)
    first = p21.step(1.0, 8.0)
    assert first == pytest.approx(8.0 * PARAMS.b_m / PARAMS.b_d, rel=1e-12)
    assert p21.step(1.5, 8.0) == pytest.approx(first, rel=1e-12)


def test_safe_stop_fades_the_contribution_and_the_next_start_is_bumpless() -> None:
    p21 = P21(PARAMS)
    p21.step(0.0, 0.0)
    out = p21.step(0.005, 20.0)  # feed-through J_M/J_DN * 20
    assert out == pytest.approx(20.0 * PARAMS.j_m / PARAMS.j_dn)
    assert p21.fade(0.015, 200.0) == pytest.approx(out - 2.0)
    assert p21.fade(0.2, 200.0) == 0.0 and not p21.running
    assert p21.step(0.3, 5.0) == pytest.approx(5.0 * PARAMS.b_m / PARAMS.b_d)
    p21.reset()
    assert p21.output_nm == 0.0 and not p21.running


def test_the_shipped_default_can_do_full() -> None:
    p = load_profile("drivebench-default")
    assert p.decoupling_missing("full") == []
    assert "dyno_regulator_nm" in p.measurements
    assert p.p21 == P21Params(0.042, 0.003, 0.055, 0.005)


def _without(tmp_path: Path, *, channel: bool, params: bool) -> Path:
    src = builtin_profile("drivebench-default")
    data = yaml.safe_load(src.read_text())
    data["dbc"] = str(src.parent / data["dbc"])
    if not channel:
        del data["measurements"]["dyno_regulator_nm"]
        del data["receive"]["DB_DYNO_STAT"]
    if not params:
        del data["decoupling"]
    path = tmp_path / "bench.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize(
    ("channel", "params", "named"),
    [
        (False, True, ["measurements.dyno_regulator_nm"]),
        (True, False, ["decoupling:"]),
        (False, False, ["measurements.dyno_regulator_nm", "decoupling:"]),
    ],
)
def test_a_profile_that_lacks_a_part_of_p21_names_it(
    tmp_path: Path, channel: bool, params: bool, named: list[str]
) -> None:
    p = load_profile(_without(tmp_path, channel=channel, params=params))
    missing = p.decoupling_missing("full")
    assert len(missing) == len(named)
    assert all(m.startswith(n) for m, n in zip(missing, named, strict=True))
    assert p.decoupling_missing("p12") == []
    assert any("decoupling 'full' is refused" in w for w in p.warnings)


def test_p21_params_are_checked_at_load(tmp_path: Path) -> None:
    path = _without(tmp_path, channel=True, params=True)
    data = yaml.safe_load(path.read_text())
    data["decoupling"]["b_d"] = 0.0
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ProfileError) as err:
        load_profile(path)
    assert err.value.key == "decoupling.b_d"
