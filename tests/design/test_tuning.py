"""Automatic tuning of model-free loops: ``mc.tune_model_free``.

The tunings are made from nothing but a plant, an operating point, the loop names, the sample
time and the control period (and the scenario's noise level), then simulated on the plants:
the paper's perturbed, noisy two tanks, the CSTR under its inlet-flow step, a Van der Pol
oscillator. The gain margin is tested on true plants whose input gain is scaled by 0.5, 2 and 4.

"Settled" thresholds (mean |error| over the last 5 % of every constant-set-point segment):
the tanks: the measurement noise's std, 0.1 m (the loop must filter its noise: the largest
segment's 0.026 to 0.063 m over seeds 0-4 on the paper's run, 1e-4 m without noise at 0.5x and
2x, 0.74 to 0.82 m at 4x); the Van der Pol oscillator: 1 % of its set-point span of 2, the oscillation
detector's amplitude tolerance (0 measured to 4 decimals); the CSTR: 1 % of the output's
operating value (c: 0.0041 measured at the end of the 50-min run, where the level loop alone
leaves 0.012; h: 0).
"""

import dataclasses
import functools
import math
import warnings

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.core.checks import point_vectors
from mfpc_casadi.design.coupling import zero_order_hold
from mfpc_casadi.design.tuning import MARGIN_CAP, RATE_GRID, period_map
from mfpc_casadi.model_free.estimation import estimator_weights

TANKS_NOISE = 0.1
#: Set-points near the tuned level (3 m): the tanks' alpha ~ 1/sqrt(h2) stays within 4 % of the tuned one.
TANKS_LOCAL = ((0.0, 3.0), (100.0, 3.2), (200.0, 2.8), (300.0, 3.0))
VDP_POINT = {"x": 0.0, "v": 0.0, "u": 0.0}


def zoh_column(a, b, ts):
    """One input column sampled under the zero-order hold (the tuner's ``_Channel`` fields)."""
    ad, bd = zero_order_hold(a, b[:, None], ts)
    return ad, bd[:, 0]


@functools.lru_cache(maxsize=None)
def tanks_tuning():
    tanks = plants.two_tanks()
    point = tanks.steady_state(fix={"h2": 3.0})
    return tune(tanks, point, [("h2", "u")], 0.1, 0.1, noise_std=TANKS_NOISE)


@functools.lru_cache(maxsize=None)
def cstr_tuning():
    return tune(plants.cstr(), plants.cstr_operating_point(), [("c", "Tc"), ("h", "F")], 0.1, 1.0)


@functools.lru_cache(maxsize=None)
def vdp_tuning():
    return tune(plants.van_der_pol(), VDP_POINT, [("x", "u")], 0.01, 0.01)


def tune(*args, **kw):
    """tune_model_free for a noise-free sensor unless told (the scenarios here without noise are)."""
    return mc.tune_model_free(*args, **{"noise_std": 0.0, **kw})


def tanks_with_pump_gain(b):
    """The nominal tanks with the inflow b u: d2h2/dt2 / du scaled by b."""
    def ode(x, u, p):
        q1, q2 = p.k1 * ca.sqrt(ca.fmax(x.h1, 0.0)), p.k2 * ca.sqrt(ca.fmax(x.h2, 0.0))
        return {"h1": (p.b * u.u - q1) / p.s1, "h2": (q1 - q2) / p.s2}
    base = plants.two_tanks()
    return mc.Plant("two_tanks_pump_gain", base.state_names, base.input_names, {**base.params, "b": float(b)}, ode,
                    outputs=["h2"], bounds={k: (v.lower, v.upper) for k, v in base.bounds.items()})


def cstr_with_coolant_gain(b):
    """The CSTR with the coolant acting as Tc0 + b (Tc - Tc0), Tc0 = 300 K: d2c/dt2 / dTc scaled by
    b, the operating point still a steady state (scaling U instead changes the reactor's own heat
    balance and drift too)."""
    def ode(x, u, p):
        area = ca.pi * p.r**2
        rate = p.k0 * ca.exp(-p.EoverR / x.T) * x.c
        coolant = p.Tc0 + p.b * (u.Tc - p.Tc0)
        return {"c": p.F0 * (p.c0 - x.c) / (area * x.h) - rate,
                "T": p.F0 * (p.T0 - x.T) / (area * x.h) - p.dH / (p.rho * p.Cp) * rate
                + 2 * p.U / (p.r * p.rho * p.Cp) * (coolant - x.T),
                "h": (p.F0 - u.F) / area}
    base = plants.cstr()
    return mc.Plant("cstr_coolant_gain", base.state_names, base.input_names,
                    {**base.params, "b": float(b), "Tc0": 300.0}, ode, outputs=list(base.output_names),
                    bounds={k: (v.lower, v.upper) for k, v in base.bounds.items()})


def settled(res, tol):
    """Completed (status ``ok``: no solver trouble, no chattering input), no sustained
    oscillation, every segment's final error below ``tol[y]``."""
    if res.status != "ok":
        return False
    outputs = res.metrics().outputs
    return all(outputs[y].oscillating is False and max(outputs[y].segment_final_abs_errors) < t
               for y, t in tol.items())


TOL = {"tanks": {"h2": TANKS_NOISE}, "vdp": {"x": 0.01 * 2.0}, "cstr": {"c": 0.01 * 0.8778, "h": 0.01 * 0.659}}


def plant_and_scenario(name, b=None):
    """The controller's model and a scenario: the plant's own (b None) or one whose true input
    gain is scaled by b. The tanks' then stay near the tuned level, without the nabla perturbation
    and without noise: a margin is about stability, and at 2x the tuned loop's slowest mode is
    lightly damped (damping ratio 0.06 on the linearization, period 5.0 s), which the 0.1-m noise
    keeps ringing (period 5.1 s, 0.09 m; flagged as sustained in 1 run of 5 seeds)."""
    if name == "tanks":
        if b is None:
            return plants.two_tanks(), plants.two_tanks_scenario(nabla=0.2, noise_std=TANKS_NOISE)
        sc = plants.two_tanks_scenario(nabla=0.0, noise_std=0.0, schedule=TANKS_LOCAL)
        return plants.two_tanks(), dataclasses.replace(sc, true_plant=tanks_with_pump_gain(b))
    if name == "cstr":
        sc = plants.cstr_scenario()
        return plants.cstr(), sc if b is None else dataclasses.replace(sc, true_plant=cstr_with_coolant_gain(b))
    sc = plants.van_der_pol_scenario()
    return plants.van_der_pol(), sc if b is None else dataclasses.replace(sc, true_plant=plants.van_der_pol(b=b))


TUNINGS = {"tanks": tanks_tuning, "cstr": cstr_tuning, "vdp": vdp_tuning}


# ---------------------------------------------------------------- the reduced period map


def test_period_map_has_the_stability_modules_spectral_radius():
    rng = np.random.default_rng(12)
    for _ in range(60):
        order, n, m = int(rng.integers(1, 3)), int(rng.integers(3, 25)), int(rng.integers(1, 12))
        alpha, ratio = float(rng.choice([-1.0, 1.0]) * 10 ** rng.uniform(-2, 1)), float(10 ** rng.uniform(-1, 1))
        mu = 10 ** rng.uniform(-2, 0) / (m * 0.1)
        gain, kd = (mu, None) if order == 1 else (mu**2, math.sqrt(2) * mu)
        reduced = max(abs(np.linalg.eigvals(period_map(order, ratio, gain, kd, n, m, 0.1))))
        extra = {} if order == 1 else {"order": 2, "derivative_gain": kd}
        full = mc.model_free.spectral_radius(alpha, gain, n * 0.1, 0.1, m * 0.1, alpha_true=ratio * alpha, **extra)
        assert reduced == pytest.approx(full, abs=1e-9)


def test_nominal_radius_is_the_ideal_laws_and_falls_with_the_rate():
    # c = 1: the estimator is exact, the radius is the ideal sampled law's whatever the window
    # (order 1 stops short of mu Delta = 1, the deadbeat law: its radius 0 is a defective
    # eigenvalue, which rounding moves to ~1e-4)
    for order in (1, 2):
        radii = []
        for x in RATE_GRID if order == 2 else RATE_GRID[:-1]:
            mu = x / 0.5
            gain, kd = (mu, None) if order == 1 else (mu**2, math.sqrt(2) * mu)
            if order == 1:
                ideal = abs(1 - mu * 0.5)
            else:
                d = 0.5
                a = np.array([[1 - d**2 * gain / 2, d - d**2 * kd / 2], [-d * gain, 1 - d * kd]])
                ideal = max(abs(np.linalg.eigvals(a)))
            for n in (3, 12, 40):
                assert max(abs(np.linalg.eigvals(period_map(order, 1.0, gain, kd, n, 5, 0.1)))) == \
                    pytest.approx(ideal, abs=1e-9)
            radii.append(ideal)
        assert np.all(np.diff(radii) < 0)


def test_windows_within_one_period_are_the_same_loop():
    # they all see one held input: F + (c - 1) alpha u exactly, the same map's spectrum
    for order, c in ((1, 1.7), (2, 0.6), (2, 1.9)):
        gain, kd = (0.3, None) if order == 1 else (0.09, math.sqrt(2) * 0.3)
        radii = [max(abs(np.linalg.eigvals(period_map(order, c, gain, kd, n, 10, 0.1)))) for n in range(3, 11)]
        np.testing.assert_allclose(radii, radii[0], rtol=1e-9)
    # and are unstable at c = 2 however low the rate (the mode u_next ~ -(c - 1) u)
    for mu in (1e-3, 1e-2, 0.1):
        assert max(abs(np.linalg.eigvals(period_map(2, 2.0, mu**2, math.sqrt(2) * mu, 10, 10, 0.1)))) > 1.0


# ---------------------------------------------------------------- the plant's linearization


def raw_linear_loop(a, b, c, order, alpha, alpha_true_ratio, gain, kd, n, m, ts):
    """Independent: the held iP/iPD on x' = A x + ratio b u, state [x_c, y_{c-N}..y_{c-1},
    u_{c-N}..u_{c-1}], one period built by propagating the identity (as the stability module)."""
    nx = a.shape[0]
    block = np.zeros((nx + 1, nx + 1))
    block[:nx, :nx], block[:nx, nx] = a * ts, b * alpha_true_ratio * ts
    e = expm(block)
    ad, bd = e[:nx, :nx], e[:nx, nx]
    dim = nx + 2 * n
    z = np.eye(dim)
    x, yh, uh = z[:nx], z[nx:nx + n], z[nx + n:]
    w = estimator_weights(n, ts, order=order)
    yw = np.vstack([yh, c @ x])
    u = w.y_weights @ yw + alpha * (w.u_weights @ uh) + gain * yw[-1]
    if order == 2:
        u = u + kd * (w.ydot_y_weights @ yw + alpha * (w.ydot_u_weights @ uh))
    u = -u / alpha
    for _ in range(m):
        yh, uh = np.vstack([yh[1:], c @ x]), np.vstack([uh[1:], u])
        x = ad @ x + np.outer(bd, u)
    return max(abs(np.linalg.eigvals(np.vstack([x, yh, uh]))))


def test_channel_map_has_the_raw_windows_spectral_radius():
    import mfpc_casadi.design.tuning as tuning_module

    rng = np.random.default_rng(3)
    stiff = np.diag([-1000.0, -1.0, -0.2]) + np.triu(rng.normal(size=(3, 3)), 1)
    for trial in range(24):
        a = stiff if trial % 6 == 0 else rng.normal(size=(3, 3)) - 1.5 * np.eye(3)
        b, c = rng.normal(size=3), rng.normal(size=3)
        order, alpha = 1, float(c @ b)
        if trial % 2:  # relative degree 2: c b = 0
            c = c - (c @ b) / (b @ b) * b
            order, alpha = 2, float(c @ a @ b)
        n, m, ratio = int(rng.choice([3, 7, 12, 25])), int(rng.choice([1, 3, 10])), float(10 ** rng.uniform(-0.5, 0.5))
        mu = 10 ** rng.uniform(-1.5, 0) / (m * 0.1)
        gain, kd = (mu, None) if order == 1 else (mu**2, math.sqrt(2) * mu)
        channel = tuning_module._Channel(a, b, c, *zoh_column(a, b, 0.1))
        reduced = max(abs(np.linalg.eigvals(tuning_module._channel_map(channel, order, ratio, alpha, gain, kd, n,
                                                                       m, 0.1))))
        raw = raw_linear_loop(a, b, c, order, alpha, ratio, gain, kd, n, m, 0.1)
        assert reduced == pytest.approx(raw, rel=1e-8, abs=1e-10)


@pytest.mark.parametrize("name", ["tanks", "vdp"])
def test_plant_margin_is_a_margin_on_the_linearization(name):
    # both plants' linearizations are minimal (2 states, reached by u, seen in y)
    lp, tuning = TUNINGS[name]().loops[0], TUNINGS[name]()
    plant = plants.two_tanks() if name == "tanks" else plants.van_der_pol()
    point = plant.steady_state(fix={"h2": 3.0}) if name == "tanks" else VDP_POINT
    A, B = plant.jacobians(point, point)
    c = np.eye(2)[plant.state_names.index(lp.output)]
    n, m = round(lp.window / tuning.sample_time), round(tuning.control_period / tuning.sample_time)

    def rho(ratio):
        return raw_linear_loop(A, B[:, 0], c, lp.order, lp.alpha, ratio, lp.gain, lp.derivative_gain, n, m,
                               tuning.sample_time)

    assert rho(1.0) == pytest.approx(lp.plant_radius, abs=1e-8)
    assert rho(lp.plant_margin) < 1.0 and rho(1.0 / lp.plant_margin) < 1.0
    assert max(rho(lp.plant_margin * 1.01), rho(1.0 / (lp.plant_margin * 1.01))) >= 1.0
    assert lp.plant_margin >= tuning.requested_margin


def test_minimal_channel_of_the_cstr_keeps_the_transfer_function():
    # c <- Tc: the level does not depend on Tc (uncontrollable from it), so 2 of the 3 states remain
    import mfpc_casadi.design.tuning as tuning_module

    reactor, point = plants.cstr(), plants.cstr_operating_point()
    A, B = reactor.jacobians(point, point)
    x, u = point_vectors(reactor, point)
    _, alpha = reactor.input_gain("c", "Tc", point, point)
    channel = tuning_module._linear_channel(reactor, "c", "Tc", x, u, 2, alpha, 0.1)
    assert channel.a.shape == (2, 2)
    for s in (0.05j, 0.5j, 2.0 + 1.0j, -3.0):
        full = (np.eye(3)[0] @ np.linalg.solve(s * np.eye(3) - A, B[:, 0]))
        minimal = channel.c @ np.linalg.solve(s * np.eye(2) - channel.a, channel.b)
        assert minimal == pytest.approx(full, rel=1e-9)


# ---------------------------------------------------------------- the proposals


def test_proposals_follow_the_plants():
    (h2,) = tanks_tuning().loops
    tanks = plants.two_tanks()
    point = tanks.steady_state(fix={"h2": 3.0})
    p = tanks.params
    assert h2.order == 2 and h2.alpha == pytest.approx(p["k1"] / (2 * p["s1"] * p["s2"] * math.sqrt(point["h1"])))
    c, h = cstr_tuning().loops
    assert (c.order, h.order) == (2, 1)
    assert h.alpha == pytest.approx(-1 / (math.pi * plants.CSTR_PARAMS["r"] ** 2))
    assert c.window > 1.0 and h.window > 1.0  # a margin of 2 needs windows beyond the 1-min period
    (x,) = vdp_tuning().loops
    assert (x.order, x.alpha) == (2, 1.0)
    for lp in (h2, c, x):  # the iPD of rate mu and the MFPC with the same first move
        assert (lp.gain, lp.derivative_gain) == pytest.approx((lp.rate**2, math.sqrt(2) * lp.rate))
        assert mc.model_free.mfpc_pd_gains(lp.alpha, math.inf, lp.q, 1.0) == pytest.approx((lp.gain, lp.derivative_gain))
    assert mc.model_free.mfpc_gain(h.alpha, math.inf, h.q, 1.0) == pytest.approx(h.gain)


@pytest.mark.parametrize("name", ["tanks", "cstr", "vdp"])
def test_predicted_margin_is_a_margin(name):
    tuning = TUNINGS[name]()
    for lp in tuning.loops:
        extra = {} if lp.order == 1 else {"order": 2, "derivative_gain": lp.derivative_gain}

        def rho(ratio):
            return mc.model_free.spectral_radius(lp.alpha, lp.gain, lp.window, tuning.sample_time, tuning.control_period,
                                      alpha_true=ratio * lp.alpha, **extra)

        assert lp.margin >= tuning.requested_margin
        for ratio in np.geomspace(1.0 / lp.margin, lp.margin, 11):
            assert rho(ratio) < 1.0
        assert lp.margin < MARGIN_CAP
        assert max(rho(lp.margin * 1.01), rho(1.0 / (lp.margin * 1.01))) >= 1.0
        assert lp.radius == pytest.approx(rho(1.0), abs=1e-9)
        assert lp.settling_time == pytest.approx(mc.model_free.settling_time(lp.radius, tuning.control_period))


def raw_noisy_loop_input_std(a, b, c, order, alpha, gain, kd, n, m, ts, sigma, rng, chains=4000, periods=None):
    """Independent: the held iP/iPD on x' = A x + b u, white measurement noise of ``sigma`` on every
    sample, ``chains`` runs side by side from rest, sample by sample; the input's std across the
    runs at the last period (independent draws of the stationary input once the start is forgotten)."""
    nx = a.shape[0]
    block = np.zeros((nx + 1, nx + 1))
    block[:nx, :nx], block[:nx, nx] = a * ts, b * ts
    e = expm(block)
    ad, bd = e[:nx, :nx], e[:nx, nx]
    w = estimator_weights(n, ts, order=order)
    x = np.zeros((chains, nx))
    ys, us = np.zeros((chains, n + 1)), np.zeros((chains, n))  # the window, oldest first
    u = np.zeros(chains)
    for k in range(periods * m):
        if k % m == 0:
            val = ys @ w.y_weights + alpha * (us @ w.u_weights) + gain * ys[:, -1]
            if order == 2:
                val += kd * (ys @ w.ydot_y_weights + alpha * (us @ w.ydot_u_weights))
            u = -val / alpha
        us = np.column_stack([us[:, 1:], u])
        x = x @ ad.T + np.outer(u, bd)
        ys = np.column_stack([ys[:, 1:], x @ c + sigma * rng.normal(size=chains)])
    return float(np.std(u))


def test_closed_loop_input_noise_is_the_raw_loops_monte_carlo():
    # the Lyapunov figure against 4000 independent runs of the raw sampled loop: the std of a std
    # from 4000 draws is 1.1 %, so 5 % is 4.4 of them (measured: within 2 %); the open-loop FIR
    # figure is not the closed loop's (it misses the feedback through the inputs' weights)
    import mfpc_casadi.design.tuning as tuning_module

    rng = np.random.default_rng(19)
    misses = []
    cases = ((1, 6, 1, 0.3), (1, 12, 5, 0.5), (1, 3, 7, 0.5), (2, 6, 1, 0.2), (2, 8, 3, 0.3), (2, 3, 7, 0.5))
    for order, n, m, x in cases:  # windows longer and shorter than the period
        a = np.array([[-0.5, 1.0], [-1.0, -0.8]]) if order == 1 else np.array([[0.0, 1.0], [-1.0, 1.0]])
        b, c = (np.array([1.0, 0.5]), np.array([1.0, 0.0])) if order == 1 else (np.array([0.0, 1.0]), np.eye(2)[0])
        alpha = float(c @ b) if order == 1 else float(c @ a @ b)
        mu = x / (m * 0.1)
        gain, kd = (mu, None) if order == 1 else (mu**2, math.sqrt(2) * mu)
        channel = tuning_module._Channel(a, b, c, *zoh_column(a, b, 0.1))
        loop = tuning_module._Loop("y", "u", order, alpha, 0.1, m, 2.0, channel)
        rho = max(abs(np.linalg.eigvals(tuning_module._channel_map(channel, order, 1.0, alpha, gain, kd, n, m, 0.1))))
        assert rho < 0.91  # forgets its start within 100 periods
        predicted = tuning_module._closed_loop_input_std(loop, mu, n, 0.01)
        periods = int(math.log(1e-4) / math.log(rho)) + 2  # the start forgotten: rho^periods < 1e-4
        simulated = raw_noisy_loop_input_std(a, b, c, order, alpha, gain, kd, n, m, 0.1, 0.01, rng, periods=periods)
        assert simulated == pytest.approx(predicted, rel=0.05)
        misses.append(abs(0.01 * tuning_module._NoiseGains(order, n, 0.1)(gain, kd, alpha) / predicted - 1))
    assert max(misses) > 0.5  # measured: 3 % to 58 % below the closed loop's


def test_input_noise_is_the_closed_loops_and_the_simulated_one():
    tuning = tanks_tuning()
    (lp,) = tuning.loops
    n = round(lp.window / 0.1)
    w = estimator_weights(n, 0.1, order=2)
    g = w.y_weights + lp.derivative_gain * w.ydot_y_weights
    g[-1] += lp.gain
    open_loop = TANKS_NOISE * np.linalg.norm(g) / lp.alpha
    assert lp.input_noise == pytest.approx(0.93 * open_loop, rel=0.01)  # the loop feeds part of it back
    u_op = plants.two_tanks().steady_state(fix={"h2": 3.0})["u"]
    assert lp.input_noise <= u_op / (3 * 2.0)  # default: 3 std within the headroom left at a gain error of 2
    # the prediction against the nonlinear tanks at rest (3 m): 0.97 to 1.04 of it over seeds 0-2
    sc = dataclasses.replace(plants.two_tanks_scenario(nabla=0.0, noise_std=TANKS_NOISE, schedule=((0.0, 3.0),)),
                             duration=300.0)
    res = mc.simulate(plants.two_tanks(), mc.IntelligentP(tuning.ip_loops()), sc)
    assert np.std(res.series("u")[1000:]) == pytest.approx(lp.input_noise, rel=0.1)
    strict = tune(plants.two_tanks(), plants.two_tanks().steady_state(fix={"h2": 3.0}), [("h2", "u")], 0.1, 0.1,
                  noise_std=TANKS_NOISE, input_noise=0.05).loops[0]
    assert strict.input_noise <= 0.05 and strict.rate < lp.rate
    # without the linearization the prediction is the open-loop FIR figure
    point = plants.two_tanks().steady_state(fix={"h2": 3.0})
    (ultra,) = tune(plants.two_tanks(), point, [("h2", "u")], 0.1, 0.1, noise_std=TANKS_NOISE,
                    check_linearization=False).loops
    w = estimator_weights(round(ultra.window / 0.1), 0.1, order=2)
    g = w.y_weights + ultra.derivative_gain * w.ydot_y_weights
    g[-1] += ultra.gain
    assert ultra.input_noise == pytest.approx(TANKS_NOISE * np.linalg.norm(g) / ultra.alpha, rel=1e-12)
    assert "input std 0.119" in tuning.table()


VDP_NOISE = 0.002  # the noisy Van der Pol: |u| <= 5, 0.01-s sampling


def vdp_noisy_run(tuning, seed=0):
    plant = plants.van_der_pol()
    res = mc.simulate(plant, mc.MFPC(tuning.mfpc_loops()), plants.van_der_pol_scenario(noise_std=VDP_NOISE),
                      seed=seed, oscillation_warning=False)
    m = res.metrics()
    return res, m.outputs["x"], m.inputs["u"]


def test_noise_aware_tuning_of_a_noisy_van_der_pol():
    # Tuned for a noise-free sensor, a 3-sample window whose input sat at +-5 for 85 % of this run
    # (IAE 10.8, final errors 0.07-0.22). Told the noise: a 40-sample window, the input's std
    # predicted 0.121 (the default limit 0.2) and 0.115 simulated before the first step;
    # saturated 2.5 % of the run (at the set-point steps), IAE 2.66 against 2.82 and 2.90 for
    # hand-chosen input noises of 0.1 and 0.3
    (lp,) = (tuning := tune(plants.van_der_pol(), VDP_POINT, [("x", "u")], 0.01, 0.01, noise_std=VDP_NOISE)).loops
    assert lp.input_noise <= 0.02 * 2 * plants.VAN_DER_POL_U_MAX  # the default: 2 % of the input's span
    res, x, u = vdp_noisy_run(tuning)
    at_rest = res.series("u")[500:2000]  # t in [5, 20): the zero set-point, the start forgotten
    assert np.std(at_rest) == pytest.approx(lp.input_noise, rel=0.3)
    assert res.status == "ok" and u.saturation_fraction < 0.05 and not x.oscillating and not u.chattering
    assert max(x.segment_final_abs_errors) < 0.01
    for hand in (0.1, 0.3):
        by_hand = tune(plants.van_der_pol(), VDP_POINT, [("x", "u")], 0.01, 0.01, noise_std=VDP_NOISE,
                       input_noise=hand)
        assert x.iae <= vdp_noisy_run(by_hand)[1].iae


def valve_tank():
    """A plant of the tests' own: a tank filled through a valve (opening u in [0, 1]) and drained
    through an orifice, h' = (q u - k sqrt(h)) / S, the level measured (relative degree 1)."""
    return mc.Plant("valve_tank", ["h"], ["u"], {"q": 2.0, "k": 0.8, "S": 1.5},
                    ode=lambda x, u, p: {"h": (p.q * u.u - p.k * ca.sqrt(ca.fmax(x.h, 0.0))) / p.S},
                    outputs=["h"], bounds={"u": (0.0, 1.0), "h": (0.0, 4.0)})


def test_noise_aware_tuning_of_a_valve_tank():
    # noise 0.02 m: the default limit is 2 % of the valve's span, 0.02 (the headroom rule allows
    # 0.082); a 15-interval window, input std 0.0184 predicted, 0.0189 simulated; IAE 2.24
    # against 2.97, 2.45, 2.96 for hand-chosen input noises of 0.01, 0.05, 0.1, and 3.30 (input
    # std 0.136) for the noise-free sensor's 2-interval window
    plant = valve_tank()
    point = plant.steady_state(fix={"h": 1.5})
    sc = mc.Scenario(duration=200.0, sample_time=0.1, x0={"h": 1.5}, u0={"u": point["u"]},
                     setpoints={"h": [(0.0, 1.5), (50.0, 1.8), (100.0, 1.3), (150.0, 1.5)]}, noise_std=0.02)

    def run(**kw):
        tuning = tune(plant, point, [("h", "u")], 0.1, 0.1, **kw)
        res = mc.simulate(plant, mc.IntelligentP(tuning.ip_loops()), sc, oscillation_warning=False)
        return tuning.loops[0], res, res.metrics()

    lp, res, m = run(noise_std=0.02)
    assert lp.order == 1 and lp.input_noise <= 0.02
    assert np.std(res.series("u")[100:500]) == pytest.approx(lp.input_noise, rel=0.3)  # t in [10, 50)
    assert res.status == "ok" and m.inputs["u"].saturation_fraction < 0.01 and not m.outputs["h"].oscillating
    assert not m.inputs["u"].chattering
    for hand in (0.01, 0.05, 0.1):
        assert m.outputs["h"].iae <= run(noise_std=0.02, input_noise=hand)[2].outputs["h"].iae
    assert m.outputs["h"].iae < run(noise_std=0.0)[2].outputs["h"].iae


def test_without_noise_std_the_tuner_says_what_it_assumed():
    with pytest.warns(mc.design.NoiseAssumptionWarning, match=r"0\.001 on 'x' \(0\.1% of max\(\|x\|, 1\) = 1\).*noise_std="):
        assumed = mc.tune_model_free(plants.van_der_pol(), VDP_POINT, [("x", "u")], 0.01, 0.01)
    assert assumed == tune(plants.van_der_pol(), VDP_POINT, [("x", "u")], 0.01, 0.01, noise_std=0.001)
    tanks = plants.two_tanks()
    with pytest.warns(mc.design.NoiseAssumptionWarning, match=r"0\.01 on 'h2' \(0\.1% of its bound range \[0, 10\]\)"):
        mc.tune_model_free(tanks, tanks.steady_state(fix={"h2": 3.0}), [("h2", "u")], 0.1, 0.1)
    # the assumption keeps the issue's run out of saturation (a noise-free sensor's tuning: 85 %)
    res, x, u = vdp_noisy_run(assumed)
    assert u.saturation_fraction < 0.1 and max(x.segment_final_abs_errors) < 0.01
    naive = tune(plants.van_der_pol(), VDP_POINT, [("x", "u")], 0.01, 0.01, noise_std=0.0)
    assert vdp_noisy_run(naive)[2].saturation_fraction > 0.5


def test_setpoint_step_headroom_keeps_the_van_der_pol_out_of_a_limit_cycle():
    (lp,) = vdp_tuning().loops
    assert lp.gain * 0.1 / lp.alpha <= plants.VAN_DER_POL_U_MAX  # default step 0.1 max(|x|, 1)
    loose = tune(plants.van_der_pol(), VDP_POINT, [("x", "u")], 0.01, 0.01, setpoint_step=0.01).loops[0]
    assert loose.gain > 5 * lp.gain
    # the linear margin holds, but the ten-fold gain saturates |u| <= 5 into a limit cycle
    plant, sc = plant_and_scenario("vdp")
    res = mc.simulate(plant, mc.IntelligentP([loose.ip_loop()]), sc, oscillation_warning=False)
    assert res.status == "ok" and res.metrics().outputs["x"].oscillating


# ---------------------------------------------------------------- simulations


@pytest.mark.parametrize("name", ["tanks", "cstr", "vdp"])
@pytest.mark.parametrize("controller", ["ip", "mfpc"])
def test_tuned_loops_control_the_plants(name, controller):
    tuning = TUNINGS[name]()
    plant, sc = plant_and_scenario(name)
    ctrl = mc.IntelligentP(tuning.ip_loops()) if controller == "ip" else mc.MFPC(tuning.mfpc_loops())
    res = mc.simulate(plant, ctrl, sc)
    assert settled(res, TOL[name]), res.metrics().outputs


#: Found by the chattering flag: at 2x the coolant gain the CSTR's c loop completes with its
#: outputs within 1 % but Tc alternating at every control instant, the moves growing from 0.17 to
#: 1.4 K over the 50-min run (to 7.8 K by 80 min). Not a gap in the linear check at the tuned point
#: (there, at 2x, the period-2 eigenvalue is -0.987 on the linearization, margin 2.04, and a step
#: too small to move the point decays by 0.9875 per period in simulation): the +10 % inlet-flow
#: step itself moves the reactor (T 324.5 -> 325.6 K at the new steady state, 326-327 K in the
#: transient) and the Arrhenius slope raises alpha by 9 % (up to 24 % in the transient), so the
#: true ratio is 2.18 to 2.5, beyond the margin: radius 1.057 on the linearization at the new
#: steady state, 1.05 to 1.07 per period simulated (the test below). The tuning checks the margin
#: at its operating point only; until it accounts for the points a disturbance moves the plant to,
#: this case fails, and says so. (Even at the tuned point the 2x loop would not count as settled
#: here: its alternation decays by 0.987 per period, 2 % in 294 min, and the chattering flag counts
#: it.)
CSTR_2X_CHATTERS = pytest.mark.xfail(strict=True, reason="the inlet-flow step raises the CSTR's alpha by 9-24 %: "
                                     "2x the coolant gain is 2.18-2.5x there, beyond the margin")


@pytest.mark.parametrize("name, b", [pytest.param(n, b, marks=CSTR_2X_CHATTERS) if (n, b) == ("cstr", 2.0) else (n, b)
                                     for n in ("tanks", "cstr", "vdp") for b in (0.5, 2.0, 4.0)])
def test_gain_margin_holds_in_simulation_and_4x_agrees_with_the_check(name, b):
    tuning = TUNINGS[name]()
    lp = tuning.loops[0]  # the tanks' h2, the CSTR's c (the coolant scaled), the oscillator's x
    plant, sc = plant_and_scenario(name, b)
    res = mc.simulate(plant, mc.IntelligentP(tuning.ip_loops(), check_stability=False), sc,
                      oscillation_warning=False, chattering_warning=False)
    verdict = mc.check_loop(f"{lp.output}<-{lp.input}", lp.alpha, lp.gain, lp.window, tuning.sample_time,
                            tuning.control_period, alpha_true=b * lp.alpha, order=lp.order,
                            derivative_gain=lp.derivative_gain)
    if b < 4.0:
        assert verdict.stable
    assert settled(res, TOL[name]) == verdict.stable, (b, str(verdict), res.status, res.metrics().outputs)


def cstr_2x_run(b, inlet_flow_step, duration=50.0):
    plant, sc = plant_and_scenario("cstr", b)
    sc = dataclasses.replace(sc, duration=duration, disturbances=plants.cstr_scenario(
        inlet_flow_step=inlet_flow_step).disturbances)
    return mc.simulate(plant, mc.IntelligentP(cstr_tuning().ip_loops(), check_stability=False), sc,
                       oscillation_warning=False, chattering_warning=False)


def alternation_factor(res, first: int, last: int) -> float:
    """Tc's period-2 part (its second difference over the control instants, 1 min = 10 samples
    apart) fitted as geometric from minute ``first`` to ``last``: its factor per period."""
    tc = res.series("Tc")[::10]
    part = np.abs(tc[2:] - 2 * tc[1:-1] + tc[:-2])
    k = np.arange(first, last)
    return float(np.exp(np.polyfit(k, np.log(part[k]), 1)[0]))


def cstr_c_map_radius(b, inlet_flow):
    """The tuned c loop's radius on the linearization of the CSTR with coolant gain ``b`` at its
    steady state under ``inlet_flow`` (c and h at the set-points), and that plant's
    ``alpha_true / alpha`` there."""
    import mfpc_casadi.design.tuning as tuning_module

    c, op = cstr_tuning().loops[0], plants.cstr_operating_point()
    reactor = cstr_with_coolant_gain(b).with_params(F0=inlet_flow)
    ss = reactor.steady_state(u={"F": inlet_flow}, fix={"c": op["c"], "h": op["h"]},
                              guess={"T": op["T"], "Tc": op["Tc"]})
    x, u = point_vectors(reactor, ss)
    alpha = reactor.input_gain("c", "Tc", x, u)[1]
    channel = tuning_module._linear_channel(reactor, "c", "Tc", x, u, 2, alpha, 0.1)
    phi = tuning_module._channel_map(channel, 2, 1.0, c.alpha, c.gain, c.derivative_gain, round(c.window / 0.1), 10,
                                     0.1)
    top = max(np.linalg.eigvals(phi), key=abs)
    return abs(top), top, alpha / c.alpha


def test_the_cstrs_2x_failure_is_the_inlet_flow_step_moving_alpha():
    nominal_flow, c = plants.CSTR_PARAMS["F0"], cstr_tuning().loops[0]
    # a step too small to move the point: the simulated alternation is the mode of the map there
    for b in (2.0, 2.2):
        rho, top, ratio = cstr_c_map_radius(b, nominal_flow * 1.001)
        assert ratio == pytest.approx(b, rel=2e-3) and top.real < 0
        assert alternation_factor(cstr_2x_run(b, 0.001, 120.0), 30, 110) == pytest.approx(rho, abs=2e-4)
    assert cstr_c_map_radius(2.0, nominal_flow)[0] < 1.0  # stable where tuned, as the margin 2.04 says
    # the paper's +10 % step: the new steady state's alpha puts 2x beyond the margin; the run grows so
    # (1.066 against 1.057: it sits hotter than that steady state, alpha higher still)
    rho, top, ratio = cstr_c_map_radius(2.0, nominal_flow * 1.1)
    assert ratio > 2.0 * 1.05 and ratio > c.plant_margin and top.real < -1.0
    assert alternation_factor(cstr_2x_run(2.0, 0.10), 20, 48) == pytest.approx(rho, abs=0.015)


def test_without_the_linearization_the_cstr_margin_fails_as_the_linearization_says():
    # The ultra-local check alone passes a faster concentration loop (margin 2.07 on its model);
    # the reactor's thermal mode (-1.06 +- 0.54 i /min), as fast as the 1-min hold, is lumped into F
    # and the linearized loop is unstable at 2x: so is the simulation (it diverges after the step)
    reactor, point = plants.cstr(), plants.cstr_operating_point()
    fast = tune(reactor, point, [("c", "Tc"), ("h", "F")], 0.1, 1.0, check_linearization=False)
    c = fast.loops[0]
    assert c.margin >= 2.0 and c.plant_margin is None and c.rate > cstr_tuning().loops[0].rate
    import mfpc_casadi.design.tuning as tuning_module

    x, u = point_vectors(reactor, point)
    channel = tuning_module._linear_channel(reactor, "c", "Tc", x, u, 2, c.alpha, 0.1)
    loop = tuning_module._Loop("c", "Tc", 2, c.alpha, 0.1, 10, 2.0, channel)
    assert tuning_module._radii(loop, c.rate, round(c.window / 0.1), [2.0], plant=True)[0] > 1.0
    plant, sc = plant_and_scenario("cstr", 2.0)
    res = mc.simulate(plant, mc.IntelligentP(fast.ip_loops(), check_stability=False), sc, oscillation_warning=False)
    assert res.status.startswith("diverged")


# ---------------------------------------------------------------- bad requests


def chain_plant():
    return mc.Plant("chain", ["x1", "x2", "x3"], ["u"], {},
                    ode=lambda x, u, p: {"x1": x.x2, "x2": x.x3, "x3": -x.x1 + u.u}, outputs=["x1"])


def unreached_plant():
    return mc.Plant("unreached", ["x1", "x2"], ["u"], {},
                    ode=lambda x, u, p: {"x1": -x.x1 + u.u, "x2": -x.x2}, outputs=["x1", "x2"])


@pytest.mark.parametrize("request_, match", [
    ((chain_plant(), ({"x1": 0.0, "x2": 0.0, "x3": 0.0}, {"u": 0.0}), [("x1", "u")]), "relative degree 3"),
    ((unreached_plant(), ({"x1": 0.0, "x2": 0.0}, {"u": 0.0}), [("x2", "u")]), "'u' has no effect on 'x2'"),
    ((plants.two_tanks(), ({"h1": 2.0, "h2": 3.0}, {"u": 0.8}), [("h1", "u")]), "not a measured output"),
    ((plants.two_tanks(), ({"h1": 2.0, "h2": 3.0}, {"u": 0.8}), [("h2", "pump")]), "not an input"),
    ((plants.cstr(), plants.cstr_operating_point(), [("c", "Tc"), ("h", "Tc")]), r"\['Tc'\] appear in more than one"),
    ((plants.two_tanks(), ({"h1": 2.0, "h2": 3.0}, {"u": 0.8}), []), "loops is empty"),
    ((plants.two_tanks(), ({"h1": 2.0, "h2": 3.0}, {"u": 0.8}), ["h2"]), "an .output, input. pair"),
    ((plants.two_tanks(), {"h2": 3.0, "u": 0.8}, [("h2", "u")]), r"lacks \['h1'\]"),
    ((plants.two_tanks(), ({"h1": 0.0, "h2": 0.0}, {"u": 0.0}), [("h2", "u")]), "no effect"),
])
def test_bad_requests_are_refused_clearly(request_, match):
    plant, point, loops = request_
    with pytest.raises(mc.design.TuningError, match=match):
        tune(plant, point, loops, 0.1, 0.1)


@pytest.mark.parametrize("kw, match", [
    ({"margin": 1.0}, "margin must be a finite number > 1"),
    ({"margin": 0.5}, "margin must be"),
    ({"margin": math.nan}, "margin must be"),
    ({"margin": math.inf}, "margin must be"),
    ({"margin": True}, "margin must be"),
    ({"noise_std": -0.1}, "noise_std must be"),
    ({"noise_std": math.nan}, "noise_std must be"),
    ({"noise_std": 0.1, "input_noise": 0.0}, "input_noise of 'u' must be a positive"),
    ({"setpoint_step": -1.0}, "setpoint_step of 'h2' must be a positive"),
    ({"control_period": 0.25}, "not a whole multiple of sample_time"),
])
def test_bad_settings_are_refused_clearly(kw, match):
    tanks = plants.two_tanks()
    args = {"sample_time": 0.1, "control_period": 0.1, **kw}
    with pytest.raises(mc.design.TuningError, match=match):
        tune(tanks, tanks.steady_state(fix={"h2": 3.0}), [("h2", "u")], **args)


def test_a_point_that_is_not_steady_is_warned_as_linearize_warns():
    cstr = plants.cstr()
    op = dict(plants.cstr_operating_point())
    with warnings.catch_warnings():  # the steady point: silent
        warnings.simplefilter("error", mc.core.NotSteadyStateWarning)
        mc.tune_model_free(cstr, op, {"h": "F"}, sample_time=0.1, control_period=1.0, noise_std=0.0)
    op["T"] += 5.0  # the same inputs with a hotter reactor: it drifts
    # the faster reaction eats c: the largest drift relative to max(1, |x|) is dc/dt (dT/dt / T is smaller)
    drift = cstr.rhs(cstr.state_vector(op), cstr.input_vector(op))[cstr.state_names.index("c")]
    assert drift < -0.01
    with pytest.warns(mc.core.NotSteadyStateWarning, match=rf"tuning model-free loops of plant 'cstr' at a point that "
                                                      rf"is not a steady state: dc/dt = {drift:.3g}"):
        mc.tune_model_free(cstr, op, {"h": "F"}, sample_time=0.1, control_period=1.0, noise_std=0.0)


def test_unreachable_margin_and_singular_point_say_what_to_change():
    with pytest.raises(mc.design.TuningError, match=r"no scanned window and rate .* \[1/4, 4\].*accept a smaller margin"):
        tune(plants.van_der_pol(), VDP_POINT, [("x", "u")], 0.01, 0.01, margin=4.0)
    tanks = plants.two_tanks()
    empty = ({"h1": 1.0, "h2": 0.0}, {"u": 0.6})   # tank 2 empty, filling: not a steady state either
    with pytest.raises(mc.design.TuningError, match="Jacobian is not finite .* check_linearization=False"), \
            pytest.warns(mc.core.NotSteadyStateWarning, match="dh2/dt = 0.6"):
        tune(tanks, empty, [("h2", "u")], 0.1, 0.1)
    # without the linearization the same point tunes (the ultra-local model needs only alpha)
    with pytest.warns(mc.core.NotSteadyStateWarning, match="dh2/dt = 0.6"):
        assert tune(tanks, empty, [("h2", "u")], 0.1, 0.1, check_linearization=False).loops[0].plant_margin is None
