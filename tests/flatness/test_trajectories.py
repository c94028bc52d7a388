"""Bézier transitions, set-point references and nominal inputs from the flat maps."""

import math
import warnings

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants


def bernstein_curve(tau, s):
    """phi_s from its definition: Bézier control points 0 (s+1 times) then 1 (s+1 times)."""
    n = 2 * s + 1
    points = [0.0] * (s + 1) + [1.0] * (s + 1)
    return sum(math.comb(n, i) * tau**i * (1 - tau) ** (n - i) * points[i] for i in range(n + 1))


def test_smoothness_2_is_the_quintic():
    assert mc.flatness.bezier_coefficients(2).tolist() == [0, 0, 0, 10, -15, 6]
    ref = mc.flatness.bezier_transition(1.0, 4.0, 2.0, 7.0, smoothness=2)
    tau = np.linspace(0.0, 1.0, 101)
    t = 2.0 + 5.0 * tau
    np.testing.assert_allclose(ref(t), 1.0 + 3.0 * (10 * tau**3 - 15 * tau**4 + 6 * tau**5), rtol=0, atol=1e-14)
    np.testing.assert_allclose(ref(t, 1), 3.0 * (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / 5.0, atol=1e-14)


@pytest.mark.parametrize("s", range(0, 7))
def test_matches_the_bernstein_definition(s):
    tau = np.linspace(0.0, 1.0, 57)
    np.testing.assert_allclose(np.polynomial.polynomial.polyval(tau, mc.flatness.bezier_coefficients(s)),
                               bernstein_curve(tau, s), atol=1e-12)


@pytest.mark.parametrize("s", range(0, 7))
def test_boundary_values_and_derivatives_exact(s):
    y0, y1, t0, t1 = -2.5, 3.75, 10.0, 13.0
    ref = mc.flatness.bezier_transition(y0, y1, t0, t1, smoothness=s)
    assert ref.degree == 2 * s + 1
    assert ref(t0) == y0 and ref(t1) == y1
    for k in range(1, s + 1):
        assert ref(t0, k) == 0.0 and ref(t1, k) == 0.0
    # the first non-vanishing derivative at the ends is the (s+1)-th: the curve is C^s, not C^(s+1)
    assert ref(t0, s + 1) != 0.0 and ref(t1, s + 1) != 0.0


def test_derivatives_agree_with_finite_differences():
    ref = mc.flatness.bezier_transition(0.5, 2.0, 1.0, 4.0, smoothness=3)
    t = np.linspace(1.3, 3.7, 9)
    h = 1e-5
    for k in range(1, 6):
        fd = (ref(t + h, k - 1) - ref(t - h, k - 1)) / (2 * h)
        np.testing.assert_allclose(ref(t, k), fd, rtol=1e-6, atol=1e-8)
    assert np.all(ref(t, 2 * 3 + 2) == 0.0)  # degree 7: the 8th derivative vanishes


def test_constant_outside_and_shapes():
    ref = mc.flatness.bezier_transition(3.0, 5.0, 100.0, 150.0)
    assert ref(0.0) == 3.0 and ref(1e6) == 5.0
    assert ref(50.0, 1) == 0.0 and ref(200.0, 3) == 0.0
    assert isinstance(ref(120.0), float)
    assert ref(np.zeros((2, 3))).shape == (2, 3)
    d = ref.derivatives(np.array([90.0, 125.0, 160.0]), 2)
    assert len(d) == 3 and d[0].tolist() == [3.0, 4.0, 5.0] and d[1][0] == 0.0 and d[1][1] > 0


@pytest.mark.parametrize("bad", [dict(t1=100.0), dict(smoothness=-1), dict(smoothness=1.5), dict(y1=math.nan)])
def test_bad_transition_settings(bad):
    args = dict(y0=3.0, y1=5.0, t0=100.0, t1=150.0, smoothness=2)
    args.update(bad)
    with pytest.raises(mc.flatness.TrajectoryError):
        mc.flatness.bezier_transition(**args)


def test_setpoint_reference_through_a_schedule():
    ref = mc.flatness.setpoint_reference(plants.TWO_TANKS_SCHEDULE, transition=50.0, smoothness=2)
    assert ref.smoothness == 2 and ref.end_time == 350.0
    t = np.array([0.0, 99.0, 100.0, 125.0, 150.0, 199.0, 225.0, 250.0, 350.0, 400.0])
    np.testing.assert_allclose(ref(t), [3, 3, 3, 4, 5, 5, 3.5, 2, 6, 6], atol=1e-14)
    # it is the schedule's Bézier transitions glued together, derivatives included
    seg = mc.flatness.bezier_transition(5.0, 2.0, 200.0, 250.0)
    tt = np.linspace(200.0, 250.0, 11)
    for k in range(4):
        np.testing.assert_allclose(ref(tt, k), seg(tt, k), atol=1e-13)


def test_overlapping_transitions_superpose_and_end_at_the_last_value():
    ref = mc.flatness.setpoint_reference([(0.0, 0.0), (10.0, 1.0), (15.0, 3.0)], transition=20.0, smoothness=1)
    assert ref(100.0) == pytest.approx(3.0, abs=1e-15)
    t = np.linspace(0.0, 40.0, 401)
    np.testing.assert_allclose(ref(t), mc.flatness.bezier_transition(0, 1, 10, 30, 1)(t) + mc.flatness.bezier_transition(1, 3, 15, 35, 1)(t) - 1.0)


def test_nominal_inputs_of_the_tanks_match_the_closed_form():
    tanks = plants.two_tanks()
    flat = mc.FlatSystem(tanks, ["h2"])
    ref = mc.flatness.setpoint_reference(plants.TWO_TANKS_SCHEDULE, transition=50.0, smoothness=2)
    t = np.linspace(0.0, 400.0, 801)
    nom = mc.flatness.nominal_trajectory(flat, {"h2": ref}, t, guess={"h1": 3.0})
    p = tanks.params
    y, dy, ddy = ref.derivatives(t, 2)
    # h1* = ((s2 y' + k2 sqrt y) / k1)^2, u* = s1 h1*' + k1 sqrt(h1*)   (paper Appendix B)
    q = p["s2"] * dy + p["k2"] * np.sqrt(y)
    h1 = (q / p["k1"]) ** 2
    dh1 = 2 * q * (p["s2"] * ddy + p["k2"] * dy / (2 * np.sqrt(y))) / p["k1"] ** 2
    np.testing.assert_allclose(nom.states["h1"], h1, rtol=1e-10)
    np.testing.assert_allclose(nom.inputs["u"], p["s1"] * dh1 + p["k1"] * np.sqrt(h1), rtol=1e-10)
    assert nom.residual < 1e-10
    assert np.allclose(mc.flatness.nominal_inputs(flat, {"h2": ref}, t, guess={"h1": 3.0})["u"], nom.inputs["u"])


def test_reference_not_smooth_enough_for_the_relative_degree():
    flat = mc.FlatSystem(plants.two_tanks(), ["h2"])  # relative degree 2
    ref = mc.flatness.setpoint_reference(plants.TWO_TANKS_SCHEDULE, transition=50.0, smoothness=1)
    with pytest.raises(mc.flatness.TrajectoryError, match="'h2' has only 1 continuous derivative.*relative degree 2"):
        mc.flatness.nominal_trajectory(flat, {"h2": ref}, np.linspace(0, 400, 11))


def test_missing_or_unknown_references():
    flat = mc.FlatSystem(plants.two_tanks(), ["h2"])
    with pytest.raises(mc.flatness.TrajectoryError, match="no reference for flat output 'h2'"):
        mc.flatness.nominal_trajectory(flat, {}, [0.0])
    with pytest.raises(mc.flatness.TrajectoryError, match="not flat outputs"):
        mc.flatness.nominal_trajectory(flat, {"h2": 3.0, "h1": 1.0}, [0.0])


def test_nominal_input_outside_the_bounds_warns():
    cstr = plants.cstr()
    op = plants.cstr_operating_point()
    flat = mc.FlatSystem(cstr, ["c", "h"], guess=op)
    fast_fill = mc.flatness.bezier_transition(op["h"], 1.5, 0.0, 1.0)  # needs F < 0 (F >= 0 is a bound)
    t = np.linspace(0.0, 2.0, 21)
    with pytest.warns(mc.flatness.InputBoundsWarning, match="'F' leaves its bounds"):
        nom = mc.flatness.nominal_trajectory(flat, {"c": op["c"], "h": fast_fill}, t)
    assert nom.inputs["F"].min() < 0
    slow_fill = mc.flatness.bezier_transition(op["h"], 0.7, 0.0, 10.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        nom = mc.flatness.nominal_trajectory(flat, {"c": op["c"], "h": slow_fill}, t)
    np.testing.assert_allclose(nom.inputs["F"], cstr.params["F0"] - math.pi * cstr.params["r"] ** 2 * slow_fill(t, 1))


def test_every_reference_class_is_a_reference_and_a_number_becomes_a_constant_one():
    from mfpc_casadi.flatness.trajectories import as_reference

    refs = [mc.flatness.bezier_transition(0.0, 1.0, 0.0, 1.0), mc.flatness.setpoint_reference(3.0, transition=1.0),
            mc.flatness.ConstantReference(2.0)]
    assert all(isinstance(r, mc.flatness.Reference) for r in refs)
    assert not isinstance(lambda t: 1.0, mc.flatness.Reference)
    assert as_reference(refs[0]) is refs[0]
    const = as_reference(np.float64(2.5))
    assert const == mc.flatness.ConstantReference(2.5) and const.derivatives(1.0, 2) == [2.5, 0.0, 0.0]
    with pytest.raises(mc.flatness.TrajectoryError, match=r"must be a Reference .*got 'h2'"):
        as_reference("h2")
    with pytest.raises(mc.flatness.TrajectoryError, match="must be finite, got nan"):
        as_reference(math.nan)


def test_a_user_reference_class_drives_the_flat_maps():
    class Sine:
        """Not one of the package's classes: only derivatives(t, order) and smoothness."""

        smoothness = math.inf

        def derivatives(self, t, order):
            return [4.0 + 0.5 * np.sin(0.05 * t + k * math.pi / 2) * 0.05**k for k in range(order + 1)]

    flat = mc.FlatSystem(plants.two_tanks(), ["h2"])
    t = np.linspace(0.0, 100.0, 11)
    nom = mc.flatness.nominal_trajectory(flat, {"h2": Sine()}, t, guess={"h1": 4.0})
    y, dy, ddy = Sine().derivatives(t, 2)
    p = plants.two_tanks().params
    q = p["s2"] * dy + p["k2"] * np.sqrt(y)
    np.testing.assert_allclose(nom.states["h1"], (q / p["k1"]) ** 2, rtol=1e-10)
    with pytest.raises(mc.flatness.TrajectoryError, match="the reference of 'h2' must be a Reference"):
        mc.flatness.nominal_trajectory(flat, {"h2": lambda t: 4.0}, t)


def test_the_transition_length_is_called_transition():
    with pytest.raises(TypeError, match="duration"):
        mc.flatness.setpoint_reference([(0.0, 3.0), (10.0, 4.0)], duration=5.0)
    with pytest.raises(mc.flatness.TrajectoryError, match="transition must be a positive duration, got 0.0"):
        mc.flatness.setpoint_reference([(0.0, 3.0), (10.0, 4.0)], transition=0.0)
