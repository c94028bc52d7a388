"""All the model-free loops of a tuning together: the coupled map against the single-loop map and
a brute-force simulation, and the coupling warning on the quadruple tank, confirmed by simulation."""

import warnings

import control
import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.design.coupling import CoupledLoop, CoupledPlant, coupled_map, coupled_plant, coupled_radius
from mfpc_casadi.design.tuning import _channel_map, _law, _linear_channel
from mfpc_casadi.model_free.estimation import estimator_weights
from mfpc_casadi.benchmarks.cases.quadruple_tank import operating_point, quadruple_tank

DIAGONAL = [("h1", "v1"), ("h2", "v2")]
CROSSED = [("h1", "v2"), ("h2", "v1")]


def tune(setting, loops, **options):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", mc.design.CouplingWarning)
        return mc.tune_model_free(quadruple_tank(setting), operating_point(setting), loops, sample_time=1.0,
                                  control_period=1.0, **{"noise_std": 0.0, **options})


@pytest.mark.parametrize("plant,point,output,input_name,order,rate", [
    (plants.two_tanks(), {"h1": 3 * 0.25 / 0.36, "h2": 3.0, "u": 0.5 * 3 ** 0.5}, "h2", "u", 2, 0.3),
    (plants.cstr(), plants.cstr_operating_point(), "c", "Tc", 2, 0.2),
    (plants.cstr(), plants.cstr_operating_point(), "h", "F", 1, 0.4),
])
@pytest.mark.parametrize("n,m", [(12, 5), (4, 6), (9, 1)])
def test_one_loop_is_the_single_loop_map(plant, point, output, input_name, order, rate, n, m):
    ts = 0.1
    x, u = plant.state_vector(point), plant.input_vector(point)
    order_found, alpha = plant.input_gain(output, input_name, x, u)
    assert order_found == order
    gain, kd = _law(order, rate)
    channel = _linear_channel(plant, output, input_name, x, u, order, alpha, ts)
    a, b = plant.jacobians(x, u)
    sampled = coupled_plant(a, b[:, [plant.input_names.index(input_name)]],
                            np.eye(len(x))[[plant.state_names.index(output)]], ts)
    for ratio in (0.5, 1.0, 1.7):
        single = max(abs(np.linalg.eigvals(_channel_map(channel, order, ratio, alpha, gain, kd, n, m, ts))))
        together = coupled_radius(sampled, [CoupledLoop(order, alpha, n, gain, kd)], [ratio], m, ts)
        assert together == pytest.approx(single, rel=1e-9)


def brute_force_periods(a, b, c, loops, ratios, m, ts, history, x_first, periods):
    """The sampled loop run sample by sample, each law from its raw window; returns the coupled
    state ``[x_{c-N}, held inputs]`` at every control instant."""
    sysd = control.c2d(control.ss(a, b * (np.asarray(ratios) / [lp.alpha for lp in loops]), c, 0), ts, "zoh")
    ad, bd = np.asarray(sysd.A), np.asarray(sysd.B)
    n = max(lp.n for lp in loops)
    p = -(-n // m)
    w_per_sample = [list(np.repeat(h[::-1], m)[-n:]) for h in history]  # held w over the last n intervals
    xs = [x_first]
    for k in range(n):
        xs.append(ad @ xs[-1] + bd @ np.array([w[k] for w in w_per_sample]))
    held = [list(h) for h in history]  # newest first
    states = []
    for _ in range(periods):
        states.append(np.concatenate([xs[-1 - n], *[np.array(h[:p]) for h in held]]))
        new = []
        for j, lp in enumerate(loops):
            wts = estimator_weights(lp.n, ts, order=lp.order)
            y = np.array([c[j] @ xk for xk in xs[-1 - lp.n:]])
            uw = np.array(w_per_sample[j][-lp.n:])
            law = -(wts.y_weights @ y + wts.u_weights @ uw + lp.gain * y[-1])
            if lp.order == 2:
                law -= lp.derivative_gain * (wts.ydot_y_weights @ y + wts.ydot_u_weights @ uw)
            new.append(law)
        for j in range(len(loops)):
            held[j].insert(0, new[j])
        for _ in range(m):
            for j in range(len(loops)):
                w_per_sample[j].append(new[j])
            xs.append(ad @ xs[-1] + bd @ np.array(new))
    return states


@pytest.mark.parametrize("m", [3, 8])  # windows longer than the period, and shorter (the new input acts)
def test_the_coupled_map_follows_a_brute_force_simulation(m):
    plant, point = quadruple_tank(), operating_point()
    a, b = plant.jacobians(point, point)
    c = np.eye(4)[:2]
    loops = [CoupledLoop(1, 0.048, 5, 0.05, None), CoupledLoop(2, 0.035, 7, 0.002, 0.06)]
    ratios, ts = [1.6, 0.7], 1.0
    rng = np.random.default_rng(1)
    history = [rng.normal(size=-(-7 // m)) for _ in loops]  # P = ceil(N / M) held periods each
    states = brute_force_periods(a, b, c, loops, ratios, m, ts, history, rng.normal(size=4), periods=30)
    sysd = control.c2d(control.ss(a, b, c, 0), ts, "zoh")
    full = CoupledPlant(a, b, c, np.asarray(sysd.A), np.asarray(sysd.B))
    phi = coupled_map(full, loops, ratios, m, ts)
    for now, nxt in zip(states, states[1:]):
        np.testing.assert_allclose(phi @ now, nxt, rtol=1e-9, atol=1e-9 * np.abs(nxt).max())
    # the minimal realization has the same radius (the tank is reachable and observable)
    assert coupled_radius(coupled_plant(a, b, c, ts), loops, ratios, m, ts) == pytest.approx(
        max(abs(np.linalg.eigvals(phi))), rel=1e-9)


def test_negative_relative_gain_warns_before_any_run():
    plant, point = quadruple_tank(), operating_point()
    with pytest.warns(mc.design.CouplingWarning) as caught:
        tuning = mc.tune_model_free(plant, point, DIAGONAL, sample_time=1.0, control_period=1.0, noise_std=0.0)
    message = str(caught[0].message)
    for part in ("h1<-v1, h2<-v2", "lambda(h1<-v1) = -0.636", "Niederlinski index -1.57", "pair h1<-v2, h2<-v1",
                 "model-based", "but not together"):
        assert part in message
    assert all(lp.plant_margin >= 2.0 for lp in tuning.loops)  # each loop alone passes
    assert tuning.coupled_radius > 1.0 and tuning.coupled_margin == 0.0
    assert "all loops together on the linearization: unstable at the nominal gains" in tuning.table()
    with pytest.raises(mc.design.TuningError, match="Niederlinski index -1.57"):
        mc.tune_model_free(plant, point, DIAGONAL, sample_time=1.0, control_period=1.0, noise_std=0.0,
                           strict=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error", mc.design.CouplingWarning)
        sound = mc.tune_model_free(quadruple_tank("minimum_phase"), operating_point("minimum_phase"), DIAGONAL,
                                   sample_time=1.0, control_period=1.0, noise_std=0.0, strict=True)
    assert sound.coupled_worst_radius < 1.0 and sound.coupled_margin >= 2.0
    assert sound.interaction.relative_gains == pytest.approx([1.4, 1.4], abs=1e-3)


def run(setting, loops, tuning, duration, step=0.5, point=None):
    plant, point = quadruple_tank(setting), point or operating_point(setting)
    scenario = mc.Scenario(duration=duration, sample_time=1.0, x0={s: point[s] for s in plant.state_names},
                           u0={u: point[u] for u in plant.input_names},
                           setpoints={"h1": [(0.0, point["h1"]), (20.0, point["h1"] + step)], "h2": point["h2"]})
    return mc.simulate(plant, mc.IntelligentP(tuning.ip_loops("steady")), scenario, oscillation_warning=False)


def test_the_runs_fail_as_predicted():
    good = run("minimum_phase", DIAGONAL, tune("minimum_phase", DIAGONAL), 1500.0).metrics()
    assert max(good.outputs[y].final_abs_error for y in ("h1", "h2")) < 0.01
    bad = run("non_minimum_phase", DIAGONAL, tune("non_minimum_phase", DIAGONAL), 1500.0).metrics()
    assert bad.outputs["h2"].final_abs_error > 10.0 and bad.inputs["v2"].saturation_fraction > 0.5


def test_the_growth_rate_is_the_coupled_radius():
    """A 0.01-cm step: the nonlinear loop's deviation grows by the predicted radius per period."""
    tuning = tune("non_minimum_phase", DIAGONAL)
    point = operating_point()
    result = run("non_minimum_phase", DIAGONAL, tuning, 400.0, step=0.01)
    t, x = np.asarray(result.t), np.asarray(result.x)
    deviation = np.linalg.norm(x - [point[s] for s in ("h1", "h2", "h3", "h4")], axis=1)
    late = (t >= 200) & (t <= 400)
    growth = np.exp(np.polyfit(t[late], np.log(deviation[late]), 1)[0])  # per second = per period
    assert growth - 1 == pytest.approx(tuning.coupled_radius - 1, rel=0.05)


def test_stable_alone_unstable_together_with_positive_relative_gains():
    """The crossed pairing has lambda = 1.64 and NI = 0.61, yet its order-2 loops fail together."""
    tuning = tune("non_minimum_phase", CROSSED)
    assert not tuning.interaction.problems
    assert all(lp.plant_margin >= 2.0 for lp in tuning.loops) and tuning.coupled_radius > 1.0
    with pytest.raises(mc.design.TuningError, match="stable one by one on the plant's linearization .* but not together"):
        tune("non_minimum_phase", CROSSED, strict=True)
    together = run("non_minimum_phase", CROSSED, tuning, 300.0).metrics()
    assert min(together.outputs[y].final_abs_error for y in ("h1", "h2")) > 5.0
    # each loop alone (the other pump held) holds its level: the single-loop checks were right
    plant, point = quadruple_tank(), operating_point()
    for lp in tuning.loops:
        scenario = mc.Scenario(duration=600.0, sample_time=1.0, x0={s: point[s] for s in plant.state_names},
                               u0={u: point[u] for u in plant.input_names},
                               setpoints={lp.output: [(0.0, point[lp.output]), (20.0, point[lp.output] + 0.5)]})
        alone = mc.simulate(plant, mc.IntelligentP([lp.ip_loop("steady")]), scenario, oscillation_warning=False)
        assert alone.metrics().outputs[lp.output].final_abs_error < 0.01


class NoRuns:
    """An executor that refuses every run: what is said before any run is all there is."""

    def submit(self, *args, **kwargs):
        raise RuntimeError("no run may start")


def study(setting, duration=1500.0):
    plant, point = quadruple_tank(setting), operating_point(setting)
    tuning = tune(setting, DIAGONAL)
    scenario = mc.Scenario(duration=duration, sample_time=1.0, x0={s: point[s] for s in plant.state_names},
                           u0={u: point[u] for u in plant.input_names}, name="step",
                           setpoints={"h1": [(0.0, point["h1"]), (20.0, point["h1"] + 0.5)], "h2": point["h2"]})
    controllers = {"iP": lambda: mc.IntelligentP(tuning.ip_loops("steady")),
                   "PI-h1": lambda: mc.PI([mc.PILoop("h1", "v1", kp=1.0, ti=60.0)]),  # one loop: not analysed
                   "PI": lambda: mc.PI([mc.PILoop("h1", "v1", kp=1.0, ti=60.0),
                                        mc.PILoop("h2", "v2", kp=1.0, ti=90.0)])}
    return plant, controllers, {"step": scenario}


def test_compare_warns_before_any_run_and_the_runs_fail_as_predicted():
    plant, controllers, scenarios = study("non_minimum_phase")
    with pytest.warns(mc.design.CouplingWarning, match=r"iP, PI pair h1<-v1, h2<-v2 with lambda\(h1<-v1\) = -0.636") as caught:
        with pytest.raises(RuntimeError, match="no run may start"):
            mc.compare(plant, controllers, scenarios, executor=NoRuns())
    assert len([w for w in caught if w.category is mc.design.CouplingWarning]) == 1
    with pytest.warns(mc.design.CouplingWarning):
        cmp = mc.compare(plant, controllers, scenarios)
    assert "interaction of the loops h1<-v1, h2<-v2 (iP, PI) at the initial point of scenario 'step'" in cmp.interaction
    assert "Niederlinski index: -1.573" in cmp.interaction
    for name in ("iP", "PI"):  # as predicted: the decentralized loops do not hold h2
        assert cmp.table[cmp.table["controller"] == name].iloc[0]["h2.final_abs_error"] > 10.0
    with warnings.catch_warnings():
        warnings.simplefilter("error", mc.design.CouplingWarning)
        plant, controllers, scenarios = study("minimum_phase")
        sound = mc.compare(plant, controllers, scenarios)
    assert "lambda = 1.4" in sound.interaction
    ip = sound.table[sound.table["controller"] == "iP"].iloc[0]
    assert max(ip["h1.final_abs_error"], ip["h2.final_abs_error"]) < 0.01


def test_the_cli_prints_the_interaction_once(tmp_path, capsys):
    from mfpc_casadi.cli import main

    path = tmp_path / "quad_study.py"  # a user's study file (the checkout is on the path)
    path.write_text("from tests.design.test_coupling import study as _study\n\n\ndef study():\n"
                    "    return _study('non_minimum_phase', duration=100.0)\n")
    with pytest.warns(mc.design.CouplingWarning):
        assert main(["compare", str(path), "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    assert err.count("interaction of the loops h1<-v1, h2<-v2 (iP, PI)") == 1 and "suggested pairing: h1<-v2" in err
