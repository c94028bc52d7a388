"""Closed-loop engine, scenarios, results and the PI/constant baselines."""

import dataclasses
import json
from concurrent.futures import ProcessPoolExecutor
from functools import partial

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants


def tanks_pi():
    return mc.PI([mc.PILoop("h2", "u", kp=0.3, ti=15.0)])


def test_constant_input_run_matches_direct_integration():
    cstr = plants.cstr()
    sc = plants.cstr_scenario(duration=5.0, disturbance_time=1.0)
    res = mc.simulate(cstr, mc.ConstantInput(), sc)
    # Integrate by hand with CVODES, F0 stepping at t = 1.
    x = cstr.state_vector(sc.x0)
    u = cstr.input_vector(sc.u0)
    for k in range(sc.n_samples):
        p = {"F0": 0.11} if k * 0.1 >= 1.0 - 1e-12 else None
        x = cstr.integrate(x, u, 0.1, p=p, method="cvodes")
    np.testing.assert_allclose(res.x[-1], x, atol=1e-8)
    assert res.t[-1] == pytest.approx(5.0) and res.x.shape == (51, 3)
    # before the step the reactor sits at its steady state
    assert np.max(np.abs(res.x[:10] - res.x[0])) < 1e-9


def test_engine_saturates_inputs_and_reports_state_violations():
    tanks = plants.two_tanks()
    sc = mc.Scenario(duration=8.0, sample_time=0.1, x0={"h1": 9.0, "h2": 9.0}, u0={"u": 0.5},
                     setpoints={"h2": 9.0})
    res = mc.simulate(tanks, mc.ConstantInput({"u": -1.0}), sc)
    assert np.all(res.u >= 0.0) and res.series("u")[0] == 0.0
    flood = mc.simulate(tanks, mc.ConstantInput({"u": 3.0}), sc)
    m = flood.metrics().to_dict()
    # the levels rise above their bound of 10: the violation is the largest overshoot of a true level
    assert flood.x[:, 0].max() > 10
    assert m["constraints"]["max_violation"] == pytest.approx(flood.x.max() - 10, rel=1e-12)
    # the request u = -1 is applied as 0: no state left its bounds, but the request did, by 1
    c = res.metrics().to_dict()["constraints"]
    assert c["max_state_violation"] == 0.0 and c["max_input_request_violation"] == 1.0 and c["max_violation"] == 1.0
    assert res.metrics().to_dict()["inputs"]["u"]["saturation_fraction"] == 1.0
    assert flood.metrics().to_dict()["inputs"]["u"]["saturation_fraction"] == 0.0


def test_tanks_pi_stays_feasible_and_tracks():
    res = mc.simulate(plants.two_tanks(), tanks_pi(), plants.two_tanks_scenario())
    m = res.metrics().to_dict()
    assert res.status == "ok"
    assert m["inputs"]["u"]["min"] >= 0.0
    assert m["states"]["h1"]["max"] <= 10 and m["states"]["h2"]["min"] >= 0
    assert m["outputs"]["h2"]["final_abs_error"] < 0.05
    assert m["timing"]["steps"] == 4000


def test_metrics_are_computed_on_true_outputs_not_noisy_ones():
    sc = plants.two_tanks_scenario(nabla=0.0, noise_std=0.5, duration=20.0)
    res = mc.simulate(plants.two_tanks(), mc.ConstantInput(), sc, seed=3)
    # open loop at the nominal steady state: the true output never moves
    assert res.metrics().to_dict()["outputs"]["h2"]["max_abs_error"] < 1e-9
    assert np.std(res.y_meas[:, 0] - res.y_true[:, 0]) == pytest.approx(0.5, rel=0.1)


def test_metrics_json_keys_and_final_error_definition():
    res = mc.simulate(plants.cstr(), mc.ConstantInput(), plants.cstr_scenario())
    m = json.loads(json.dumps(res.metrics().to_dict()))
    assert set(m) >= {"experiment", "plant", "controller", "outputs", "inputs", "states", "constraints", "timing"}
    assert set(m["outputs"]["c"]) == {"iae", "ise", "max_abs_error", "final_abs_error", "oscillating",
                                      "oscillation_amplitude", "oscillation_period"}
    assert set(m["inputs"]["Tc"]) == {"min", "max", "total_variation", "saturation_fraction", "chattering",
                                      "chattering_fraction"}
    assert m["inputs"]["Tc"]["chattering"] is False and m["inputs"]["Tc"]["chattering_fraction"] == 0.0  # held
    e = np.abs(res.y_true[:, 2] - res.setpoints[:, 2])
    tail = int(round(0.05 * e.size))
    assert m["outputs"]["h"]["final_abs_error"] == pytest.approx(np.mean(e[-tail:]))
    assert m["outputs"]["h"]["iae"] == pytest.approx(np.trapezoid(e, res.t))
    # the constant controller computes an input once; the 499 holds are not timed
    assert m["timing"]["steps"] == 1


def test_segment_final_errors_follow_the_setpoint_changes():
    res = mc.simulate(plants.two_tanks(), tanks_pi(), plants.two_tanks_scenario())
    finals = res.segment_final_errors("h2")
    assert len(finals) == 4
    # the third segment (set-point 2 on [200, 300)) by hand: its last 5 % = 50 samples before t = 300
    e = np.abs(res.y_true[2950:3000, 0] - 2.0)
    assert finals[2] == pytest.approx(e.mean(), rel=1e-12)
    assert res.metrics().to_dict()["segments"]["h2"]["final_abs_error"] == pytest.approx(finals)
    with pytest.raises(ValueError, match="no set-point"):
        mc.simulate(plants.cstr(), mc.ConstantInput(), plants.cstr_scenario(duration=1.0)).segment_final_errors("T")


def test_hold_between_control_updates():
    res = mc.simulate(plants.cstr(), mc.PI([mc.PILoop("c", "Tc", -40, 1.0), mc.PILoop("h", "F", -0.08, 3.0)]),
                      plants.cstr_scenario(duration=20.0))
    tc = res.series("Tc")[:-1].reshape(-1, 10)
    assert np.all(tc == tc[:, :1])  # constant within each 1-min period
    assert res.metrics().to_dict()["timing"]["steps"] == 20


def test_input_bias_disturbance_shifts_the_applied_input():
    tanks = plants.two_tanks()
    op = tanks.steady_state(fix={"h2": 3.0}, guess={"h1": 2.0, "u": 1.0})
    base = dict(duration=10.0, sample_time=0.1, x0={"h1": op["h1"], "h2": op["h2"]}, u0={"u": op["u"]})
    biased = mc.simulate(tanks, mc.ConstantInput(), mc.Scenario(**base, disturbances=[mc.InputBias("u", 2.0, 0.2)]))
    nominal = mc.simulate(tanks, mc.ConstantInput(), mc.Scenario(**base))
    assert np.allclose(biased.x[:21], nominal.x[:21]) and biased.x[-1, 0] > nominal.x[-1, 0] + 0.1


def test_divergence_is_reported_not_hidden():
    # dx/dt = x^2 from x = 1 escapes to infinity at t = 1: the run stops there and says so.
    blowup = mc.Plant("blowup", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": x.x**2 + u.u})
    res = mc.simulate(blowup, mc.ConstantInput(), mc.Scenario(duration=2.0, sample_time=0.01, x0={"x": 1.0}, u0={"u": 0.0}))
    assert res.status.startswith("diverged at t = 1.0") or res.status.startswith("diverged at t = 0.9")
    assert np.isnan(res.x[-1, 0]) and np.isnan(res.u[-1, 0])
    assert json.dumps(res.metrics().to_dict())  # still valid JSON


def test_simulate_many_in_order_and_with_a_process_pool():
    scenarios = [plants.two_tanks_scenario(duration=20.0)] * 3
    seq = mc.simulate_many(plants.two_tanks(), tanks_pi, scenarios, seeds=[0, 1, 2])
    with ProcessPoolExecutor(max_workers=2) as pool:
        par = mc.simulate_many(plants.two_tanks(), partial(mc.PI, [mc.PILoop("h2", "u", 0.3, 15.0)]),
                               scenarios, seeds=[0, 1, 2], executor=pool)
    for a, b in zip(seq, par):
        np.testing.assert_allclose(a.y_meas, b.y_meas)
    assert not np.allclose(seq[0].y_meas, seq[1].y_meas)  # different noise seeds


def test_result_export(tmp_path):
    res = mc.simulate(plants.two_tanks(), tanks_pi(), plants.two_tanks_scenario(duration=5.0))
    path = res.to_csv(tmp_path / "run.csv")
    header = path.read_text().splitlines()[0].split(",")
    assert header[:4] == ["t", "h1", "h2", "u"] and "h2_sp" in header
    w = res.window(1.0, 2.0)
    assert w.t[0] == pytest.approx(1.0) and w.t[-1] == pytest.approx(2.0)
    import matplotlib
    matplotlib.use("Agg")
    fig = res.plot()
    assert len([a for a in fig.axes if a.get_visible()]) == 3


# ------------------------------------------------------------------ bad input
def test_bad_scenarios_are_clear_errors():
    base = dict(duration=10.0, x0={"h1": 1.0, "h2": 1.0}, u0={"u": 0.5})
    with pytest.raises(mc.ScenarioError, match="sample_time must be a positive"):
        mc.Scenario(sample_time=-0.1, **base)
    with pytest.raises(mc.ScenarioError, match="sample_time must be a positive"):
        mc.Scenario(sample_time=0.0, **base)
    with pytest.raises(mc.ScenarioError, match="not a whole multiple"):
        mc.Scenario(sample_time=0.1, control_period=0.25, **base)
    sc = mc.Scenario(sample_time=0.1, setpoints={"h1": 2.0}, **base)
    with pytest.raises(mc.ScenarioError, match="not a measured output"):
        mc.simulate(plants.two_tanks(), mc.ConstantInput(), sc)
    sc = mc.Scenario(sample_time=0.1, duration=10.0, x0={"h1": float("nan"), "h2": 1.0}, u0={"u": 0.5})
    with pytest.raises(mc.PlantError, match="not finite"):
        mc.simulate(plants.two_tanks(), mc.ConstantInput(), sc)


def test_controller_pairing_errors_name_the_missing_signal():
    with pytest.raises(mc.ControllerError, match="no measured output 'x'"):
        mc.simulate(plants.two_tanks(), mc.PI([mc.PILoop("x", "u", 1.0, 1.0)]), plants.two_tanks_scenario(duration=1.0))
    with pytest.raises(mc.ControllerError, match="no input 'q'"):
        mc.simulate(plants.two_tanks(), mc.PI([mc.PILoop("h2", "q", 1.0, 1.0)]), plants.two_tanks_scenario(duration=1.0))


def test_non_finite_controller_output_is_an_error():
    class Broken(mc.Controller):
        name = "broken"

        def step(self, obs):
            return np.array([np.nan])

    with pytest.raises(mc.SimulationError, match="non-finite input"):
        mc.simulate(plants.two_tanks(), Broken(), plants.two_tanks_scenario(duration=1.0))


def test_to_dataframe_has_the_csv_columns():
    pd = pytest.importorskip("pandas")
    res = mc.simulate(plants.two_tanks(), tanks_pi(), plants.two_tanks_scenario(duration=2.0))
    df = res.to_dataframe()
    assert isinstance(df, pd.DataFrame) and list(df.columns) == list(res.columns())
    assert len(df) == res.t.size


def test_rk4_engine_agrees_with_cvodes_engine():
    sc_rk4 = plants.cstr_scenario(duration=20.0)
    sc_cv = dataclasses.replace(plants.cstr_scenario(duration=20.0), integrator="cvodes")
    pi = lambda: mc.PI([mc.PILoop("c", "Tc", -40, 1.0), mc.PILoop("h", "F", -0.08, 3.0)])  # noqa: E731
    a = mc.simulate(plants.cstr(), pi(), sc_rk4)
    b = mc.simulate(plants.cstr(), pi(), sc_cv)
    np.testing.assert_allclose(a.x, b.x, atol=1e-7)


def test_saturate_is_np_clip_bit_for_bit_with_ties_signed_zeros_and_nan():
    from mfpc_casadi.engine.run import saturate

    rng = np.random.default_rng(3)
    lo, hi = np.array([0.0, -1.0, -np.inf]), np.array([1.0, 0.0, np.inf])
    cases = [rng.uniform(-2, 2, 3) for _ in range(200)]
    cases += [np.array([0.0, 0.0, 5.0]), np.array([-0.0, -0.0, -0.0]), np.array([1.0, -1.0, np.nan])]
    for u in cases:
        got, want = saturate(u, lo, hi), np.clip(u, lo, hi)
        assert np.array_equal(got, want, equal_nan=True)
        assert np.array_equal(np.signbit(got), np.signbit(want))  # a tie gives the bound, as np.clip
    for n in (1, 4, 8, 33):  # numpy's vectorized loops too
        for u, lower, upper in ((np.full(n, -0.0), np.zeros(n), np.ones(n)), (np.zeros(n), -np.ones(n), np.full(n, -0.0))):
            assert np.array_equal(np.signbit(saturate(u, lower, upper)), np.signbit(np.clip(u, lower, upper)))


def test_buffered_step_is_the_plain_casadi_call_bit_for_bit():
    from mfpc_casadi.engine.run import BufferedStep

    tanks = plants.two_tanks()
    f = tanks.stepper(0.1, "rk4", 10)
    step = BufferedStep(f, 2, 1, len(tanks.param_names))
    rng = np.random.default_rng(0)
    for _ in range(50):
        x, u, p = rng.uniform(0, 8, 2), rng.uniform(0, 2, 1), tanks.param_vector() * rng.uniform(0.5, 1.5)
        assert np.array_equal(step(x, u, p), np.asarray(f(x, u, p)).reshape(-1))
    out = step(np.array([3.0, 3.0]), np.array([0.9]), tanks.param_vector())
    again = step(np.array([1.0, 1.0]), np.array([0.1]), tanks.param_vector())
    assert not np.array_equal(out, again)  # each call returns its own array, not the buffer


def test_only_finite_float_vectors_of_the_right_size_skip_the_command_checks():
    from mfpc_casadi.engine.run import usable_command

    assert usable_command(np.array([0.5, 1e308]), 2)
    for bad in (np.array([0.5, np.inf]), np.array([np.nan, 0.0]), np.array([1, 2]), np.array([[0.5, 1.0]]),
                np.array([0.5]), [0.5, 1.0], np.array([0.5, 1.0], dtype=np.float32)):
        assert not usable_command(bad, 2)
