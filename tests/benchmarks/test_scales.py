"""The starting facts of the suite's families against independent computations (python-control,
the step response's area)."""

import control
import numpy as np
import pytest
from scipy.integrate import trapezoid

from mfpc_casadi.benchmarks import cases
from mfpc_casadi.benchmarks.scales import loop_scales, output_scale, static_gain_and_time


def _area_time(A, b, c):
    """The residence time as the area between the unit step response and its final value, over K."""
    sys = control.ss(A, b.reshape(-1, 1), c.reshape(1, -1), 0.0)
    t = np.linspace(0.0, 400.0, 400001)
    _, y = control.step_response(sys, t)
    K = control.dcgain(sys)
    return float(K), float(trapezoid(1.0 - y / K, t))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_static_gain_and_time_match_python_control_and_the_step_response(seed):
    rng = np.random.default_rng(seed)
    poles = -rng.uniform(0.2, 2.0, 3)
    A = np.diag(poles) + np.triu(rng.normal(size=(3, 3)), 1)
    b, c = rng.normal(size=3), rng.normal(size=3)
    K, T = static_gain_and_time(A, b, c)
    K_ref, T_ref = _area_time(A, b, c)
    assert K == pytest.approx(K_ref, rel=1e-6)
    assert T == pytest.approx(abs(T_ref), rel=1e-3)


def test_a_chain_of_lags_has_the_residence_time_of_its_order():
    n = 8
    A = -np.eye(n) + np.diag(np.ones(n - 1), -1)
    b, c = np.eye(n)[0], np.eye(n)[-1]
    assert static_gain_and_time(A, b, c) == pytest.approx((1.0, 8.0), rel=1e-6)


def test_an_integrating_channel_has_no_static_gain():
    A = np.array([[0.0, 0.0], [0.0, -1.0]])
    assert static_gain_and_time(A, np.array([1.0, 1.0]), np.array([1.0, 0.0])) == (None, None)


def test_a_mode_at_zero_the_channel_does_not_see_leaves_its_gain():
    # the CSTR's level integrates, but the coolant does not reach it: c <- Tc has a static gain
    scale = loop_scales(cases.get("cstr"))
    assert scale["c"].static_gain is not None and scale["c"].static_gain < 0
    assert scale["h"].static_gain is None
    assert scale["h"].alpha1 == pytest.approx(scale["h"].high_frequency_gain)   # order 1: alpha is exact


def test_the_two_tanks_facts_are_the_hand_formulas():
    s = loop_scales(cases.get("two_tanks"))["h2"]
    h1, h2 = (0.5 / 0.6) ** 2 * 3.0, 3.0
    assert s.order == 2
    assert s.static_gain == pytest.approx(2 * np.sqrt(h2) / 0.5, rel=1e-6)
    assert s.time_scale == pytest.approx(2 * np.sqrt(h1) / 0.6 + 2 * np.sqrt(h2) / 0.5, rel=1e-6)
    assert s.alpha2 == pytest.approx(s.high_frequency_gain)
    assert s.alpha1 == pytest.approx(s.static_gain / s.time_scale)


def test_output_scales_are_set_point_spans_or_magnitudes():
    bench = cases.get("cstr")
    assert output_scale(bench, "c") == pytest.approx(0.02)
    assert output_scale(bench, "h") == pytest.approx(bench.operating_point["h"])   # regulated: its magnitude
    assert output_scale(bench, "T") == pytest.approx(bench.operating_point["T"])   # not controlled


def test_the_sign_follows_the_high_frequency_gain_flipped_by_right_half_plane_zeros():
    unstable = loop_scales(cases.get("unstable_cstr"))["x2"]
    assert unstable.static_gain < 0 < unstable.high_frequency_gain    # an unstable pole flips K
    assert unstable.rhp_zeros == 0 and unstable.sign == 1.0             # the loop must follow g
    vdv = loop_scales(cases.get("van_de_vusse"))["cB"]
    assert vdv.high_frequency_gain < 0 < vdv.static_gain                # a right half-plane zero flips K
    assert vdv.rhp_zeros == 1 and vdv.sign == 1.0                       # integral action follows K
    for name in ("two_tanks", "cstr", "quadruple_tank_mp", "quadruple_tank_nmp", "lag_chain"):
        for s in loop_scales(cases.get(name)).values():
            assert s.rhp_zeros == 0 and s.sign == np.sign(s.high_frequency_gain)
