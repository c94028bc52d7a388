"""HEOL: the paper's two experiments, the estimator's wiring on (dy, du) and bad settings."""

import dataclasses
import math

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.controllers.base import ControllerError
from mfpc_casadi.core import signals
from mfpc_casadi.reproduce import experiments


@pytest.fixture(scope="module")
def cstr_heol():
    return experiments.get("cstr-heol").run()


def test_cstr_heol_holds_the_operating_point(cstr_heol):
    assert cstr_heol.status == "ok"
    out = cstr_heol.metrics().to_dict()["outputs"]
    assert out["c"]["final_abs_error"] < 1e-3
    assert out["h"]["final_abs_error"] < 1e-3
    # the nominal control is the operating point's input, constant: HEOL's correction is all feedback
    np.testing.assert_allclose(cstr_heol.series("Tc_nominal")[:-1], 300.0, rtol=1e-9)
    np.testing.assert_allclose(cstr_heol.series("F_nominal")[:-1], 0.1, rtol=1e-9)
    op = plants.cstr_operating_point()
    alpha_h = -1.0 / (math.pi * plants.CSTR_PARAMS["r"] ** 2)
    np.testing.assert_allclose(cstr_heol.series("h_alpha")[:-1], alpha_h, rtol=1e-12)
    flat = mc.FlatSystem(plants.cstr(), ["c", "h"])
    np.testing.assert_allclose(cstr_heol.series(signals.alpha("c"))[:-1], flat.homeostat_alpha(op, op)["c"], rtol=1e-9)
    assert {"c_F_est", "h_F_est", "c_missing", "h_missing", "c_ref", "h_ref"} <= set(cstr_heol.signals)


def test_cstr_heol_iae_compared_with_mfpc(cstr_heol):
    # The paper reports HEOL slightly better than MFPC on this run; measured here: better on both.
    heol = cstr_heol.metrics().to_dict()["outputs"]
    mfpc = experiments.get("cstr-mfpc").run().metrics().to_dict()["outputs"]
    assert heol["c"]["iae"] < mfpc["c"]["iae"]
    assert heol["h"]["iae"] <= mfpc["h"]["iae"]


@pytest.mark.parametrize("seed", range(5))
def test_tanks_heol_reaches_every_setpoint(seed):
    res = experiments.get("two_tanks-heol").run(seed=seed)
    assert res.status == "ok"
    finals = res.segment_final_errors("h2")
    assert len(finals) == 4
    assert max(finals) < 0.05, finals
    assert res.x.min() >= 0.0 and res.x.max() <= 10.0
    assert np.nanmin(res.u) >= 0.0
    # u* is the nominal model's input; the perturbed plant needs another one (paper Fig. "Two tanks: HEOL")
    assert np.max(np.abs(res.series("u") - res.series("u_nominal"))[:-1]) > 0.1


def test_heol_on_the_nominal_plant_follows_the_reference_with_the_nominal_input():
    flat = mc.FlatSystem(plants.two_tanks(), ["h2"], alpha={"h2": 1.0})
    heol = mc.HEOL(flat, gain=0.1, window=10.0, transition=50.0)
    res = mc.simulate(plants.two_tanks(), heol, plants.two_tanks_scenario(nabla=0.0, noise_std=0.0))
    dy = res.series("h2") - res.series("h2_ref")
    du = res.series("u") - res.series("u_nominal")
    # u* held at each interval's midpoint: only the O(Ts^3) hold error is left for the feedback
    assert np.max(np.abs(dy[:-1])) < 1e-4
    assert np.max(np.abs(du[:-1])) < 1e-4


def test_estimator_is_fed_alpha_times_the_applied_deviation():
    # A fast descent asks u* < 0: the applied input saturates at 0 and the estimator must see
    # u_applied - u*, weighted by the (time-varying, derived) alpha.
    tanks = plants.two_tanks()
    flat = mc.FlatSystem(tanks, ["h2"])
    heol = mc.HEOL(flat, gain=0.1, window=2.0, transition=5.0, startup="wait")
    scenario = plants.two_tanks_scenario(nabla=0.2, noise_std=0.05, schedule=[(0.0, 3.0), (20.0, 2.0)], duration=60.0)
    with pytest.warns(mc.flatness.InputBoundsWarning):
        res = mc.simulate(tanks, heol, scenario, seed=1)
    u, u_star = res.series("u")[:-1], res.series("u_nominal")[:-1]
    assert u.min() == 0.0 and u_star.min() < 0.0  # saturation happened
    alpha = res.series(signals.alpha("h2"))
    assert np.ptp(alpha[:-1]) > 0.05  # alpha varies along the reference
    dy = res.series("h2_meas") - res.series("h2_ref")
    F_offline = mc.model_free.estimate_F_offline(dy[:-1], (alpha[:-1] * (u - u_star))[:-1], alpha=1.0, sample_time=0.1, window=2.0)
    F_online = res.series(signals.F_estimate("h2"))[:-1]
    assert np.all(np.isnan(F_online[:20]))
    np.testing.assert_allclose(F_online[20:], F_offline[20:], rtol=1e-9, atol=1e-12)


def test_alpha_along_the_reference_is_the_closed_form():
    tanks = plants.two_tanks()
    p = tanks.params
    flat = mc.FlatSystem(tanks, ["h2"])  # derived alpha = k1 / (2 s1 s2 sqrt(h1))
    ref = mc.flatness.setpoint_reference([(0.0, 3.0), (20.0, 4.0)], transition=30.0)
    heol = mc.HEOL(flat, gain=0.1, window=2.0, references={"h2": ref})
    scenario = plants.two_tanks_scenario(nabla=0.0, noise_std=0.0, schedule=[(0.0, 3.0), (20.0, 4.0)], duration=60.0)
    res = mc.simulate(tanks, heol, scenario)
    t_mid = res.t[:-1] + 0.05  # u* and alpha of a hold interval are taken at its midpoint
    y, dy, _ = ref.derivatives(t_mid, 2)
    h1 = ((p["s2"] * dy + p["k2"] * np.sqrt(y)) / p["k1"]) ** 2
    np.testing.assert_allclose(res.series("h2_alpha")[:-1], p["k1"] / (2 * p["s1"] * p["s2"] * np.sqrt(h1)), rtol=1e-10)
    np.testing.assert_allclose(res.series("h2_ref")[:-1], ref(res.t[:-1]), rtol=1e-14)
    # alpha="initial" holds the start value
    held = mc.simulate(tanks, mc.HEOL(flat, gain=0.1, window=2.0, references={"h2": ref}, alpha="initial"), scenario)
    np.testing.assert_allclose(held.series("h2_alpha")[:-1], p["k1"] / (2 * math.sqrt(h1[0])), rtol=1e-12)


def test_update_play_moves_with_u_star_between_control_instants_and_hold_holds_the_input():
    tanks = plants.two_tanks()
    flat = mc.FlatSystem(tanks, ["h2"], alpha={"h2": 1.0})
    scenario = dataclasses.replace(
        plants.two_tanks_scenario(nabla=0.2, noise_std=0.0, schedule=[(0.0, 3.0), (10.0, 4.0)], duration=60.0),
        control_period=1.0)
    runs = {update: mc.simulate(tanks, mc.HEOL(flat, gain=0.1, window=2.0, transition=20.0, update=update), scenario)
            for update in ("play", "hold")}
    assert mc.HEOL(flat).update == "play"   # the default
    for update, res in runs.items():
        assert res.status == "ok"
        u = res.series("u")[:-1]
        changes = np.flatnonzero(np.diff(u) != 0) + 1
        if update == "hold":
            assert changes.size and np.all(changes % 10 == 0)       # only at the control instants
        else:
            assert np.any(changes % 10 != 0)                        # u* + du, du held: u moves with u*
            du = u - res.series("u_nominal")[:-1]
            np.testing.assert_allclose(np.diff(du)[np.arange(1, u.size) % 10 != 0], 0.0, atol=1e-12)
        # either way the level follows the reference to the end
        assert abs(res.series("h2")[-1] - 4.0) < 0.05


def test_heol_retired_names_are_errors():
    flat = mc.FlatSystem(plants.two_tanks(), ["h2"])
    with pytest.raises(ControllerError, match=r"unknown HEOL setting\(s\) \['hold'\] \(renamed: hold -> update"):
        mc.HEOL(flat, hold="input")
    with pytest.raises(ControllerError, match=r"unknown update 'deviation'; use one of \('play', 'hold'\)"):
        mc.HEOL(flat, update="deviation")
    with pytest.raises(ControllerError, match=r"unknown startup 'hold'; use one of \('wait', 'steady'\)"):
        mc.HEOL(flat, startup="hold")
    with pytest.raises(ControllerError, match="HEOL reference of 'h2' must be a Reference"):
        mc.HEOL(flat, references={"h2": lambda t: 3.0})


@pytest.mark.parametrize("kwargs,match", [
    (dict(gain=0.0), "gain K must be positive"),
    (dict(gain={"c": 1.0}), r"HEOL gain misses \['h'\]"),
    (dict(window={"c": 1.0, "h": 1.0, "T": 1.0}), r"HEOL window given for \['T'\]"),
    (dict(smoothness=1), "smoothness 1 is below the relative degree"),
    (dict(alpha="sometimes"), "unknown alpha mode"),
    (dict(alpha={"c": 0.0, "h": 1.0}), "HEOL loop c: alpha must be finite and non-zero, got 0.0"),
    (dict(references={"c": 0.9}), "one per flat output"),
    (dict(transition=-1.0), "positive duration"),
])
def test_bad_settings(kwargs, match):
    flat = mc.FlatSystem(plants.cstr(), ["c", "h"], guess=plants.cstr_operating_point())
    with pytest.raises(ControllerError, match=match):
        mc.HEOL(flat, **kwargs)


def test_a_flat_output_that_is_not_measured():
    tanks = plants.two_tanks()
    flat = mc.FlatSystem(tanks, {"twice_h2": 2 * tanks.x.h2})
    with pytest.raises(ControllerError, match="no measured output 'twice_h2'"):
        mc.simulate(tanks, mc.HEOL(flat, gain=0.1, window=2.0), plants.two_tanks_scenario(duration=1.0))


def test_flat_system_of_another_plant():
    flat = mc.FlatSystem(plants.two_tanks(), ["h2"])
    with pytest.raises(ControllerError, match="flat system is of plant 'two_tanks'"):
        mc.simulate(plants.cstr(), mc.HEOL(flat, gain=1.0, window=1.0), plants.cstr_scenario(duration=1.0))


def test_initial_alpha_is_each_runs_own():
    """alpha="initial" holds the value at the start of *this* run: a controller reused for a run
    with other set-points takes that run's alpha (it kept the first run's, and its input was
    2.9 K off a fresh controller's)."""
    flat = plants.cstr_flat_system()
    sc = dataclasses.replace(plants.cstr_scenario(), duration=5.0)
    reused = mc.HEOL(flat, gain=1.0, window=1.0, alpha="initial")
    mc.simulate(plants.cstr(), reused, sc)
    other = dataclasses.replace(sc, setpoints={"c": 0.8, "h": 0.7})
    again = mc.simulate(plants.cstr(), reused, other)
    fresh = mc.simulate(plants.cstr(), mc.HEOL(flat, gain=1.0, window=1.0, alpha="initial"), other)
    first_alpha = reused.flat.homeostat_alpha(sc.x0, sc.u0)["c"]
    assert again.signals[signals.alpha("c")][0] == fresh.signals[signals.alpha("c")][0] != pytest.approx(first_alpha)
    assert np.array_equal(again.u, fresh.u)
