"""Results that cannot flatter a bad run, faults survived, scenarios that fail loud.

One test (or a few) per numbered item of the issue; each failed on the code before it.
"""

import dataclasses
import json
import signal
import threading
import warnings

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.comparison.tables import summary_rows
from mfpc_casadi.controllers.mpc_common import InfeasibleTargetWarning
from mfpc_casadi.engine.simulate import IntegrationWarning
from mfpc_casadi.reproduce.experiments.heol import TANKS_HEOL_GAIN, TANKS_HEOL_WINDOW
from mfpc_casadi.reproduce.experiments.lmpc import tanks_lmpc
from mfpc_casadi.reproduce.experiments.mfpc import TANKS_MFPC_LOOPS
from mfpc_casadi.reproduce.experiments.nmpc import CSTR_NMPC, TANKS_CONTROL_PERIOD, TANKS_NMPC


def tanks_pi():
    return mc.PI([mc.PILoop("h2", "u", kp=0.5, ti=20.0)])


class Requests(mc.Controller):
    """Requests a fixed input from ``t_on`` on (the model's initial input before)."""

    name = "requests"

    def __init__(self, value, t_on=0.0):
        super().__init__()
        self.value, self.t_on = value, t_on

    def step(self, obs):
        return np.array([self.value]) if obs.t >= self.t_on - 1e-12 else None


# ---------------------------------------------------------------- 1. a diverged run ranks last
def test_a_run_that_diverges_early_has_no_error_figures_and_ranks_last():
    sc = plants.two_tanks_scenario(duration=100.0)
    good = mc.simulate(plants.two_tanks(), tanks_pi(), sc)
    flood = mc.simulate(plants.two_tanks(), Requests(50.0, t_on=1.0), sc)  # floods tank 1 within seconds
    assert flood.outcome.diverged and flood.outcome.diverged_at < 5.0 and good.ok
    m = flood.metrics().to_dict()
    assert m["diverged"] is True and m["outcome"]["completed"] is False
    assert m["outputs"]["h2"] == {"iae": None, "ise": None, "max_abs_error": None, "final_abs_error": None,
                                  "oscillating": None, "oscillation_amplitude": None, "oscillation_period": None}
    assert json.dumps(m)
    rows = summary_rows([flood, good])
    assert rows[0]["h2.iae"] == np.inf and rows[0]["diverged"] is True
    assert sorted(rows, key=lambda r: r["h2.iae"])[-1]["controller"] == "requests"
    # the state that left the world is a constraint violation, not 0
    assert rows[0]["max_violation"] > 10.0


def test_outcome_and_status_text():
    blowup = mc.Plant("blowup", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": x.x**2 + u.u})
    res = mc.simulate(blowup, mc.ConstantInput(), mc.Scenario(duration=2.0, sample_time=0.01, x0={"x": 1.0},
                                                              u0={"u": 0.0}))
    assert res.outcome.diverged and 0.95 <= res.outcome.diverged_at <= 1.01  # escape at t = 1, within a sample
    assert res.status.startswith(f"diverged at t = {res.outcome.diverged_at:g}: state x = ")
    assert res.outcome.end_time == res.outcome.diverged_at


# ---------------------------------------------------------------- 2. requested inputs
def test_requested_input_is_logged_and_its_saturation_counted():
    sc = plants.two_tanks_scenario(duration=20.0)
    res = mc.simulate(plants.two_tanks(), Requests(-0.5, t_on=10.0), sc)
    u, req = res.series("u"), res.series("u_requested")
    assert np.all(u[100:-1] == 0.0) and np.all(req[100:-1] == -0.5)
    m = res.metrics().to_dict()
    assert m["inputs"]["u"]["saturation_fraction"] == pytest.approx(0.5)
    assert m["constraints"]["max_input_request_violation"] == 0.5 == m["constraints"]["max_violation"]
    assert "u_requested" in res.columns()


# ---------------------------------------------------------------- 3. solver health
@pytest.mark.parametrize("make", [
    lambda: mc.NMPC(dataclasses.replace(CSTR_NMPC, n_horizon=5)),
    lambda: mc.LinearMPC(plants.cstr_operating_point(), n_horizon=5, Q=[1e2, 1e-2, 1e2], R=[1e-4, 1e2],
                         disturbance_model=mc.DisturbanceModel(inputs=("F",), outputs=("c", "T"))),
])
def test_both_mpcs_record_the_same_solver_signals_and_metrics(make):
    res = mc.simulate(plants.cstr(), make(), plants.cstr_scenario(duration=3.0))
    for name in mc.core.signals.SOLVER_HEALTH:
        v = res.signals[name]
        assert np.all(np.isfinite(v[:-1:10])) and np.all(np.isnan(v[1:-1][np.arange(1, 30) % 10 != 0]))
    assert res.metrics().to_dict()["solver"] == {"solves": 3, "failures": 0, "fallbacks": 0, "target_failures": 0}
    assert summary_rows([res])[0]["solver.failures"] == 0


# ---------------------------------------------------------------- 4. infeasible NMPC targets
@pytest.mark.parametrize("setpoint", [-1.0, 12.0])
def test_nmpc_without_a_feasible_target_warns_and_counts(setpoint):
    sc = dataclasses.replace(plants.two_tanks_scenario(nabla=0.0, noise_std=0.0, control_period=TANKS_CONTROL_PERIOD), duration=5.0, setpoints={"h2": setpoint})
    with pytest.warns(InfeasibleTargetWarning, match="no feasible steady-state target"):
        res = mc.simulate(plants.two_tanks(), mc.NMPC(TANKS_NMPC), sc)
    health = res.solver_health()
    assert health.target_failures == health.solves == 5 and not res.ok
    assert "5 target failures" in res.status and res.metrics().to_dict()["solver"]["target_failures"] == 5


def test_linear_mpc_counts_infeasible_targets_too():
    sc = dataclasses.replace(plants.two_tanks_scenario(duration=2.0), setpoints={"h2": 12.0})
    with pytest.warns(InfeasibleTargetWarning):
        res = mc.simulate(plants.two_tanks(), tanks_lmpc(), sc)
    assert res.solver_health().target_failures == 20


# ---------------------------------------------------------------- 5. divergence limit
def pressure_vessel():
    """A vessel in Pa: a slow leak around 2e8 Pa (states far above the old absolute 1e8 limit)."""
    return mc.Plant("vessel", ["P"], ["q"], {"k": 1e-3}, ode=lambda x, u, p: {"P": -p.k * x.P + u.q},
                    units={"P": "Pa", "time": "s"})


def test_large_units_are_not_divergence_and_the_limit_is_settable():
    sc = mc.Scenario(duration=5.0, sample_time=0.1, x0={"P": 2e8}, u0={"q": 2e5})
    res = mc.simulate(pressure_vessel(), mc.ConstantInput(), sc)
    assert res.ok and np.isclose(res.x[-1, 0], 2e8)
    pumped = mc.simulate(pressure_vessel(), mc.ConstantInput({"q": 1e9}),
                         dataclasses.replace(sc, divergence_limit={"P": 3e8}))
    assert pumped.outcome.diverged and "[-3e+08, 3e+08]" in pumped.outcome.reason
    with pytest.raises(mc.ScenarioError, match="divergence_limit"):
        dataclasses.replace(sc, divergence_limit=-1.0)


# ---------------------------------------------------------------- 6. partial results on failure
class NaNAt(mc.Controller):
    name = "nan-at"

    def __init__(self, t_bad):
        super().__init__()
        self.t_bad = t_bad

    def step(self, obs):
        return np.array([np.nan if obs.t >= self.t_bad - 1e-9 else 0.9])


def test_a_run_that_fails_late_keeps_its_samples():
    sc = plants.two_tanks_scenario(duration=400.0)
    with pytest.raises(mc.SimulationError, match="non-finite input") as info:
        mc.simulate(plants.two_tanks(), NaNAt(399.9), sc)
    partial = info.value.result
    assert partial.outcome.failed_at == pytest.approx(399.9)
    assert np.all(np.isfinite(partial.x[:4000])) and np.all(np.isfinite(partial.u[:3999]))
    recorded = mc.simulate(plants.two_tanks(), NaNAt(399.9), sc, on_error="record")
    assert recorded.outcome.failed and recorded.metrics().to_dict()["failed"] is True
    assert recorded.metrics().to_dict()["outputs"]["h2"]["iae"] is None
    np.testing.assert_array_equal(recorded.x[:4000], partial.x[:4000])


def test_a_controller_exception_carries_the_partial_result():
    class Raises(NaNAt):
        def step(self, obs):
            if obs.t >= self.t_bad - 1e-9:
                raise ZeroDivisionError("bug in my controller")
            return np.array([0.9])

    with pytest.raises(ZeroDivisionError) as info:
        mc.simulate(plants.two_tanks(), Raises(5.0), plants.two_tanks_scenario(duration=10.0))
    assert info.value.result.outcome.failed_at == pytest.approx(5.0)
    assert "bug in my controller" in info.value.result.outcome.reason


# ---------------------------------------------------------------- 7. seed recorded
def test_the_seed_is_recorded_even_when_drawn():
    sc = plants.two_tanks_scenario(duration=5.0, noise_std=0.1)
    drawn = mc.simulate(plants.two_tanks(), tanks_pi(), sc, seed=None)
    assert isinstance(drawn.seed, int) and drawn.metrics().to_dict()["seed"] == drawn.seed
    again = mc.simulate(plants.two_tanks(), tanks_pi(), sc, seed=drawn.seed)
    np.testing.assert_array_equal(drawn.y_meas, again.y_meas)
    assert mc.simulate(plants.two_tanks(), tanks_pi(), sc, seed=3).seed == 3


@pytest.mark.parametrize("seed", [-1, 1.5, "0", True])
def test_bad_seeds_are_clear_errors(seed):
    with pytest.raises(mc.ScenarioError, match="seed must be a non-negative integer"):
        mc.simulate(plants.two_tanks(), tanks_pi(), plants.two_tanks_scenario(duration=1.0), seed=seed)


# ---------------------------------------------------------------- 9. sensor outliers
class Outlier(mc.Controller):
    """Feeds ``inner`` one corrupted measurement (``value`` at sample ``k_bad``)."""

    def __init__(self, inner, k_bad, value=1e6):
        super().__init__()
        self.inner, self.k_bad, self.value = inner, k_bad, value
        self.name = inner.name

    def _reset(self, setup):
        self.inner.reset(setup)

    def step(self, obs):
        if obs.k == self.k_bad:
            obs = dataclasses.replace(obs, y=np.full_like(obs.y, self.value))
        command = self.inner.step(obs)
        self.signals = self.inner.signals
        return command


@pytest.mark.parametrize("make,scenario", [
    (lambda: mc.MFPC(TANKS_MFPC_LOOPS), lambda: plants.two_tanks_scenario(duration=60.0)),
    (lambda: mc.IntelligentP([mc.IPLoop("h2", "u", alpha=5.0, gain=0.2, window=3.0)]),
     lambda: plants.two_tanks_scenario(duration=60.0)),
    (lambda: mc.HEOL(plants.two_tanks_flat_system(), gain=TANKS_HEOL_GAIN, window=TANKS_HEOL_WINDOW, transition=20.0),
     lambda: plants.two_tanks_scenario(duration=60.0)),
    (lambda: mc.NMPC(TANKS_NMPC), lambda: dataclasses.replace(plants.two_tanks_scenario(nabla=0.0, noise_std=0.0, control_period=TANKS_CONTROL_PERIOD),
                                                              duration=60.0)),
    (lambda: tanks_lmpc(), lambda: plants.two_tanks_scenario(duration=60.0)),
], ids=["MFPC", "iP", "HEOL", "NMPC", "LinearMPC"])
def test_one_wild_measurement_is_a_dropout_for_every_estimating_controller(make, scenario):
    sc = scenario()
    clean = mc.simulate(plants.two_tanks(), make(), sc)
    faulty = mc.simulate(plants.two_tanks(), Outlier(make(), k_bad=300), sc)
    assert faulty.ok and np.nanmax(faulty.x) < 10.0
    assert faulty.metrics().to_dict()["dropouts"] == {"h2": 1} and clean.metrics().to_dict()["dropouts"] == {"h2": 0}
    # one skipped sample barely changes the run
    assert np.max(np.abs(faulty.x - clean.x)) < 0.05


# ---------------------------------------------------------------- 10. integration
def stiff():
    return mc.Plant("stiff", ["x"], ["u"], {"lam": 1000.0}, ode=lambda x, u, p: {"x": -p.lam * x.x + u.u})


def test_a_stable_stiff_plant_is_integrated_not_declared_diverged():
    sc = mc.Scenario(duration=1.0, sample_time=0.1, x0={"x": 1.0}, u0={"u": 1000.0})
    res = mc.simulate(stiff(), mc.ConstantInput(), sc)
    assert res.ok and res.integration == "cvodes"
    np.testing.assert_allclose(res.x[:, 0], 1.0, rtol=1e-8)  # x = 1 is the equilibrium of u = 1000
    # |lambda| = 70: 35 substeps (70 * 0.1 / 0.2); the 10 of before (|lambda| h = 0.7) are 1e-2 wrong
    exact = np.exp(-70.0 * sc.times)
    moderate = mc.simulate(stiff().with_params(lam=70.0), mc.ConstantInput({"u": 0.0}), sc)
    assert moderate.integration == "rk4, 35 substeps"
    with pytest.warns(IntegrationWarning):
        coarse = mc.simulate(stiff().with_params(lam=70.0), mc.ConstantInput({"u": 0.0}),
                             dataclasses.replace(sc, substeps=10))
    assert abs(moderate.x[1, 0] / exact[1] - 1) < 2e-4 and abs(coarse.x[1, 0] / exact[1] - 1) > 1e-2


def test_a_fixed_step_too_coarse_for_the_plant_warns():
    sc = mc.Scenario(duration=1.0, sample_time=0.1, x0={"x": 1.0}, u0={"u": 0.0}, substeps=10)
    with pytest.warns(IntegrationWarning, match="substeps >= 35"):
        mc.simulate(stiff().with_params(lam=70.0), mc.ConstantInput(), sc)


def test_a_cvodes_failure_ends_the_run_with_its_reason():
    blowup = mc.Plant("blowup", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": x.x**2 + u.u})
    sc = mc.Scenario(duration=2.0, sample_time=0.1, x0={"x": 1.0}, u0={"u": 0.0}, integrator="cvodes")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = mc.simulate(blowup, mc.ConstantInput(), sc)
    assert res.outcome.diverged and 0.9 <= res.outcome.diverged_at <= 1.0
    assert "integrator (cvodes) failed" in res.status or "state x" in res.status


# ---------------------------------------------------------------- 11. Ctrl-C
class InterruptSoon(Outlier):
    """Sends SIGINT to the main thread ``delay`` seconds after the run's first sample."""

    def __init__(self, inner, delay):
        super().__init__(inner, k_bad=-1)
        self.delay = delay

    def step(self, obs):
        if obs.k == 0:
            self.timer = threading.Timer(self.delay, signal.pthread_kill, (threading.main_thread().ident, signal.SIGINT))
            self.timer.start()
        return super().step(obs)


def test_ctrl_c_during_nmpc_always_stops_and_is_never_a_fallback():
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        pytest.skip("SIGINT is handled by the test runner here")
    for delay in np.linspace(0.01, 0.4, 9):
        nmpc = mc.NMPC(CSTR_NMPC)
        ctrl = InterruptSoon(nmpc, delay)
        try:
            with pytest.raises(KeyboardInterrupt) as info:
                mc.simulate(plants.cstr(), ctrl, plants.cstr_scenario(duration=2000.0))
        finally:
            ctrl.timer.cancel()
        assert all(entry["success"] for entry in nmpc.solver_log), "an interrupt became a failed solve"
        assert info.value.result.outcome.reason == "interrupted"


# ---------------------------------------------------------------- 14. scenarios
def test_scenarios_are_immutable():
    sc = plants.two_tanks_scenario(duration=10.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.noise_std = 0.2
    with pytest.raises(TypeError, match="read-only"):
        sc.setpoints["h2"] = 4.0
    with pytest.raises(TypeError, match="read-only"):
        sc.x0["h1"] = 0.0
    changed = dataclasses.replace(sc, noise_std=0.2)
    assert changed.noise_std == 0.2 and sc.noise_std == 0.1
    import pickle

    assert pickle.loads(pickle.dumps(sc)).x0 == sc.x0


@pytest.mark.parametrize("changes,match", [
    ({"disturbances": [mc.ParameterStep("k1", float("nan"), 0.5)]}, "finite"),
    ({"disturbances": [mc.InputBias("u", 5.0, 0.1), mc.InputBias("u", 2.0, 0.1)]}, "time order"),
    ({"setpoints": {"h2": [(0.0, 3.0), (float("nan"), 4.0)]}}, "finite"),
    ({"setpoints": {"h2": [(10.0, 3.0), (5.0, 4.0)]}}, "increase"),
    ({"substeps": 2.5}, "substeps"),
])
def test_bad_scenario_times_are_clear_errors(changes, match):
    base = plants.two_tanks_scenario(duration=10.0)
    with pytest.raises(mc.ScenarioError, match=match):
        dataclasses.replace(base, **changes)


def test_a_setpoint_callable_returning_nan_is_an_error():
    sc = dataclasses.replace(plants.two_tanks_scenario(duration=10.0),
                             setpoints={"h2": lambda t: 3.0 if t < 5 else float("nan")})
    with pytest.raises(mc.ScenarioError, match="not finite at t = 5"):
        mc.simulate(plants.two_tanks(), tanks_pi(), sc)


# ---------------------------------------------------------------- 20. figures
def test_plots_have_units_bounds_events_and_mark_a_divergence():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = dataclasses.replace(plants.two_tanks_scenario(duration=40.0), disturbances=[mc.InputBias("u", 10.0, 0.2)])
    res = mc.simulate(plants.two_tanks(), Requests(40.0, t_on=20.0), sc)
    assert res.outcome.diverged
    # every series ends at the same instant
    last = [np.flatnonzero(np.isfinite(res.series(s)))[-1] for s in ("h1", "h2", "u", "u_requested")]
    assert len(set(last)) == 1
    fig = res.plot()
    ax_h2 = fig.axes[0]
    assert ax_h2.get_ylabel() == "m" and fig.axes[1].get_ylabel() == "m^3/s"
    vertical = [ln.get_xdata()[0] for ln in ax_h2.get_lines() if len(set(ln.get_xdata())) == 1]
    assert 10.0 in vertical and res.outcome.diverged_at in vertical  # the event and the divergence
    assert "diverged at t" in fig._suptitle.get_text()
    plt.close(fig)
    heol = mc.simulate(plants.two_tanks(), mc.HEOL(plants.two_tanks_flat_system(), gain=0.1, window=10.0, transition=20.0),
                       plants.two_tanks_scenario(duration=40.0))
    fig = heol.plot()
    labels = [ln.get_label() for ln in fig.axes[0].get_lines()] + [ln.get_label() for ln in fig.axes[1].get_lines()]
    assert "reference" in labels and "nominal" in labels
    plt.close(fig)


# ---------------------------------------------------------------- 8. wrong sign of alpha
def test_a_loop_with_the_wrong_sign_warns_and_ends_as_diverged():
    wrong = mc.MFPC([mc.MFPCLoop("h2", "u", alpha=-5.0, horizon=5.0, window=3.0, q=1e-4)])
    with pytest.warns(mc.model_free.UnstableLoopWarning, match=r"alpha = -5 has the opposite sign .* dh2''/du = 0\.2"):
        res = mc.simulate(plants.two_tanks(), wrong, plants.two_tanks_scenario())
    assert res.outcome.diverged and ("h1" in res.outcome.reason or "h2" in res.outcome.reason)
    assert np.nanmax(res.x) <= 20.0 + 5.0  # stopped once a level left 0..10 m by more than 10 m
    assert res.metrics().to_dict()["outputs"]["h2"]["iae"] is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the right sign: no warning
        mc.simulate(plants.two_tanks(), mc.MFPC(TANKS_MFPC_LOOPS), plants.two_tanks_scenario(duration=10.0))


def test_input_gain_matches_finite_differences():
    tanks = plants.two_tanks()
    x, u = {"h1": 2.0, "h2": 3.0}, {"u": 0.8}
    order, gain = tanks.input_gain("h2", "u", x, u)

    def h2_accel(uu):  # d2h2/dt2 = (k1 / (2 sqrt(h1)) dh1/dt - k2 / (2 sqrt(h2)) dh2/dt) / s2
        xdot = tanks.rhs(x, {"u": uu})
        p = tanks.params
        return (p["k1"] / (2 * np.sqrt(x["h1"])) * xdot[0] - p["k2"] / (2 * np.sqrt(x["h2"])) * xdot[1]) / p["s2"]

    assert order == 2 and gain == pytest.approx((h2_accel(0.8 + 1e-6) - h2_accel(0.8 - 1e-6)) / 2e-6, rel=1e-7)
    assert tanks.input_gain("h1", "u", x, u) == (1, pytest.approx(1.0))
