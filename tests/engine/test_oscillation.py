"""The sustained-oscillation detector (mfpc_casadi.engine.oscillation), its metrics, warnings and table columns.

Calibration: a pure sine and an open-loop Van der Pol limit cycle are flagged, and so is the ±5
bang-bang limit cycle of an order-1 iP (alpha = 1, gain 5) on the relative-degree-2 Van der Pol
plant; a decaying oscillation, a slow drift, noise (white or through a lightly damped loop) and
the paper's noisy two-tank MFPC and its CSTR MFPC are not.
"""

import functools
import math
import timeit
import warnings

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi.engine.batch import simulate_batch
from mfpc_casadi.engine.oscillation import (SAMPLES_PER_CYCLE, Oscillation, OscillationError, OscillationSettings,
                                            OscillationWarning, detect_oscillation, final_window, oscillation_message,
                                            oscillation_scale)
from mfpc_casadi.plants.van_der_pol import van_der_pol, van_der_pol_scenario
from mfpc_casadi.reproduce import experiments

T = np.arange(0.0, 60.0 + 1e-9, 0.01)


def lightly_damped_noise(zeta: float, seed: int, n: int = 3000, dt: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """White noise through ``x'' + 2 zeta x' + x = w`` (semi-implicit Euler): a stable loop's jitter."""
    rng = np.random.default_rng(seed)
    w = rng.standard_normal(n) / math.sqrt(dt)
    x, v, out = 0.0, 0.0, np.zeros(n)
    for k in range(1, n):
        v += (w[k] - 2 * zeta * v - x) * dt
        x += v * dt
        out[k] = x
    return np.arange(n) * dt, out


# ------------------------------------------------------------------------------ the detector


def test_a_sine_is_flagged_with_its_amplitude_period_and_cycle_count():
    A, P = 0.8, 12.0
    osc = detect_oscillation(T, 0.3 + A * np.sin(2 * np.pi * T / P + 0.4))
    assert osc.oscillating
    # the crossings are zeros of the sampled sine found by linear interpolation: error O(Ts^3)
    assert osc.period == pytest.approx(P, rel=1e-6)
    # the peaks are sampled: each is within A (1 - cos(pi Ts / P)) of A (60 s hold 5 whole
    # periods, so the mean is the sine's offset to rounding)
    assert A * math.cos(math.pi * 0.01 / P) - 1e-9 <= osc.amplitude <= A + 1e-9
    assert osc.cycles == 4  # 10 crossings of the mean in 5 periods at phase 0.4: 9 half-cycles
    assert osc.period_cv < 1e-6 and osc.decay_ratio == pytest.approx(1.0, abs=1e-6)


def test_an_asymmetric_cycle_is_regular_in_full_periods():
    # a pulse train 30 % up, 70 % down: the half-periods alternate 3.6 and 8.4, the periods are 12
    e = np.where((np.arange(T.size) % 1200) < 360, 1.0, -0.5)
    osc = detect_oscillation(T, e)
    # each crossing is interpolated between the same two levels: the periods are exact
    assert osc.oscillating and osc.period == pytest.approx(12.0, abs=1e-9) and osc.period_cv < 1e-9
    # half the peak-to-peak of a pulse from -0.5 to 1 (its peaks are the levels themselves)
    assert osc.amplitude == pytest.approx(0.75, abs=1e-12)


def test_a_decaying_oscillation_and_a_growing_one():
    decaying = detect_oscillation(T, np.exp(-T / 15.0) * np.sin(2 * np.pi * T / 5.0))
    # regular and long enough: rejected for its decay alone (cycles below the band are not counted)
    assert decaying.cycles >= 3 and decaying.period_cv < 0.01 and decaying.amplitude > 0.1
    assert not decaying.oscillating and decaying.decay_ratio < 1 - OscillationSettings().max_decay
    # the cycles span about 30 s: the last third's amplitude is ~ exp(-20 / 15) = 0.26 of the first's
    assert 0.1 < decaying.decay_ratio < 0.5
    growing = detect_oscillation(T, (1 + T / 60.0) * np.sin(2 * np.pi * T / 5.0))
    assert growing.oscillating and growing.decay_ratio > 1.0


def test_a_slow_drift_is_not_an_oscillation():
    for e in (2.0 * np.exp(-T / 20.0), 0.05 * T, 0.1 * np.cumsum(np.random.default_rng(3).standard_normal(T.size))):
        osc = detect_oscillation(T, e)
        assert osc is not None and not osc.oscillating


@pytest.mark.parametrize("zeta", [0.3, 0.1, 0.05])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_through_a_stable_lightly_damped_loop_is_not_flagged(zeta, seed):
    t, x = lightly_damped_noise(zeta, seed)
    osc = detect_oscillation(t, x, scale=float(np.std(x)))
    assert osc.cycles >= 20  # it crosses its mean all the time ...
    assert not osc.oscillating and osc.period_cv > OscillationSettings().max_period_cv  # ... at random


def test_white_noise_is_not_flagged_and_hysteresis_keeps_noise_from_breaking_a_cycle():
    rng = np.random.default_rng(0)
    assert not detect_oscillation(T, 0.05 * rng.standard_normal(T.size)).oscillating
    e = np.sin(2 * np.pi * T / 6.0) + 0.05 * rng.standard_normal(T.size)
    clean = detect_oscillation(T, np.sin(2 * np.pi * T / 6.0))
    noisy = detect_oscillation(T, e)
    assert noisy.oscillating and noisy.cycles == clean.cycles
    # a crossing moves by noise / slope = 0.05 / (2 pi / 6) = 0.048 (std): a period by 0.068, the
    # median of 17 by ~0.02; 0.06 is three of those
    assert noisy.period == pytest.approx(6.0, abs=0.06)
    # without a band, the noise near each zero adds crossings and the periods become irregular
    bare = detect_oscillation(T, e, settings=OscillationSettings(hysteresis=1e-6))
    assert bare.cycles > 3 * clean.cycles and not bare.oscillating


def test_the_thresholds():
    e = 0.005 * np.sin(2 * np.pi * T / 6.0)
    assert not detect_oscillation(T, e).oscillating  # 0.5 % of a unit scale: negligible
    assert detect_oscillation(T, e, scale=0.1).oscillating  # 5 % of 0.1
    few = T[T <= 3.5 * 6.0]  # 6 crossings: 2.5 periods between the first and the last
    assert detect_oscillation(few, np.sin(2 * np.pi * few / 6.0)).cycles == 2
    assert not detect_oscillation(few, np.sin(2 * np.pi * few / 6.0)).oscillating
    two = OscillationSettings(min_cycles=2)
    assert detect_oscillation(few, np.sin(2 * np.pi * few / 6.0), settings=two).oscillating
    assert not detect_oscillation(T, np.full(T.size, 0.3)).oscillating  # constant: no band to trigger on


def test_too_short_or_not_finite_gives_none():
    n = SAMPLES_PER_CYCLE * OscillationSettings().min_cycles
    assert detect_oscillation(T[:n], np.sin(T[:n])) is None
    assert detect_oscillation(T[: n + 1], np.sin(T[: n + 1])) is not None
    e = np.sin(T)
    e[100] = np.nan
    assert detect_oscillation(T, e) is None


@pytest.mark.parametrize("call,match", [
    (lambda: detect_oscillation(T, T[:-1]), "shapes"),
    (lambda: detect_oscillation(T[::-1], T), "increasing"),
    (lambda: detect_oscillation(T, T, scale=0.0), "scale"),
    (lambda: OscillationSettings(min_cycles=1), "min_cycles"),
    (lambda: OscillationSettings(hysteresis=1.0), "hysteresis"),
    (lambda: OscillationSettings(max_decay=0.0), "max_decay"),
    (lambda: OscillationSettings(max_period_cv=-1.0), "max_period_cv"),
    (lambda: OscillationSettings(amplitude_tol=math.inf), "amplitude_tol"),
])
def test_bad_settings_and_signals_are_named(call, match):
    with pytest.raises(OscillationError, match=match):
        call()


def test_it_is_cheap_enough_to_run_after_every_run():
    t = np.linspace(0.0, 100.0, 10_001)
    e = np.sin(t) + 0.1 * np.random.default_rng(0).standard_normal(t.size)
    best = min(timeit.repeat(lambda: detect_oscillation(t, e), number=20, repeat=5)) / 20
    assert best < 5e-3  # about 0.3 ms here; a loop over samples would take ~50 ms


def test_final_window_and_scale():
    t = np.arange(0.0, 100.0 + 1e-9, 0.5)
    sp = np.where(t < 40.0, 1.0, 2.0)
    assert t[final_window(t, sp)] == pytest.approx(60.0)  # 40 + 60 / 3
    assert t[final_window(t, sp, events=[70.0])] == pytest.approx(80.0)  # from the event: 70 + 30 / 3
    assert t[final_window(t, sp, events=[20.0, 200.0])] == pytest.approx(60.0)  # outside the segment or the run
    assert t[final_window(t, np.ones_like(t))] == pytest.approx(33.5)  # one segment: skip its first third
    assert oscillation_scale(sp, sp) == 1.0
    assert oscillation_scale(np.ones(3), [0.0, 0.2], bounds=(0.0, 10.0)) == 10.0
    assert oscillation_scale(np.full(3, -0.5), [0.0, 0.2], bounds=(0.0, math.inf)) == 0.5
    assert oscillation_scale(np.zeros(3), [0.0, 0.0]) == 1.0


def test_message_names_what_oscillates_and_what_to_change():
    osc = Oscillation(oscillating=True, amplitude=0.8, period=12.0, cycles=4)
    text = oscillation_message("iP", "two_tanks", "h2", osc, "s", {"u": 0.63})
    assert text.startswith("iP on two_tanks: h2 ends in a sustained oscillation (amplitude 0.8, period 12 s; "
                           "u saturated 63% of the run)")
    assert "lower the gain" in text and "order-2" in text and "relative degree of 2" in text


# ------------------------------------------------------------------------------ on runs


def bad_ip() -> mc.IntelligentP:
    """An order-1 iP on the relative-degree-2 Van der Pol plant, alpha = 1, gain 5: a ±5 bang-bang limit cycle."""
    return mc.IntelligentP([mc.IPLoop("x", "u", alpha=1.0, window=0.1, gain=5.0)])


def short_vdp(duration: float = 20.0) -> mc.Scenario:
    return van_der_pol_scenario(duration=duration, setpoints=((0.0, 1.0),))


def test_the_bang_bang_limit_cycle_of_an_order_1_ip_on_van_der_pol_is_flagged_and_warned():
    with pytest.warns(OscillationWarning, match=r"iP on van_der_pol: x ends in a sustained oscillation "
                                                r"\(amplitude 0\.9\d*, period 2\.\d+; u saturated \d+% of the run\)"):
        res = mc.simulate(van_der_pol(), bad_ip(), short_vdp())
    assert res.status == "ok"
    u = res.u[:-1, 0]
    assert np.mean(np.abs(u) == 5.0) > 0.6  # bang-bang: at a bound most of the time
    m = res.metrics()
    x = m.outputs["x"]
    assert x.oscillating is True and x.oscillation_amplitude > 0.5 and 2.0 < x.oscillation_period < 4.0
    # the amplitude is half the peak-to-peak of the error over the final part, by definition
    k = final_window(res.t, res.setpoints[:, 0])
    assert x.oscillation_amplitude == pytest.approx(np.ptp(res.errors[k:, 0]) / 2, rel=0.05)
    assert m.to_dict()["outputs"]["x"]["oscillating"] is True
    flat = m.flat()
    assert flat["x.oscillating"] is True and flat["x.oscillation_amplitude"] == x.oscillation_amplitude
    assert flat["u.saturation_fraction"] > 0.5
    with warnings.catch_warnings():
        warnings.simplefilter("error", OscillationWarning)
        mc.simulate(van_der_pol(), bad_ip(), short_vdp(), oscillation_warning=False)


def test_the_batched_engine_warns_once_per_run_and_simulate_many_through_simulate():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        runs = simulate_batch(van_der_pol(), bad_ip, short_vdp(), seeds=[0, 1])
        many = mc.simulate_many(van_der_pol(), bad_ip, [short_vdp()] * 2)
    found = [w for w in caught if issubclass(w.category, OscillationWarning)]
    assert len(found) == 4 and all(w.filename == __file__ for w in found)  # they point at the calls
    assert [r.metrics().outputs["x"].oscillating for r in runs + many] == [True] * 4
    with warnings.catch_warnings():
        warnings.simplefilter("error", OscillationWarning)
        simulate_batch(van_der_pol(), bad_ip, short_vdp(), seeds=[0, 1], oscillation_warning=False)
        mc.simulate_many(van_der_pol(), bad_ip, [short_vdp()], oscillation_warning=False)


def test_the_noisy_two_tank_mfpc_and_the_cstr_mfpc_are_not_flagged():
    exp = experiments.get("two_tanks-mfpc")
    model, _, scenario = exp.build()
    with warnings.catch_warnings():
        warnings.simplefilter("error", OscillationWarning)
        runs = simulate_batch(model, lambda: exp.build()[1], scenario, seeds=[0, 1, 2, 3])
        cstr = experiments.get("cstr-mfpc").run()
    assert scenario.noise_std > 0 and all(r.status == "ok" for r in runs)
    for res in runs:
        osc = res.oscillations()["h2"]
        assert osc.oscillating is False and res.metrics().outputs["h2"].oscillating is False
    assert {y: m.oscillating for y, m in cstr.metrics().outputs.items()} == {"c": False, "h": False}


def test_a_run_that_diverged_or_is_too_short_to_tell_has_none():
    unstable = mc.Plant("unstable", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": x.x + u.u})
    sc = mc.Scenario(duration=30.0, sample_time=0.1, x0={"x": 1.0}, u0={"u": 0.0}, setpoints={"x": 0.0})
    res = mc.simulate(unstable, mc.ConstantInput(), sc)
    assert res.outcome.diverged and res.oscillations() == {"x": None}
    m = res.metrics().outputs["x"]
    assert (m.oscillating, m.oscillation_amplitude, m.oscillation_period) == (None, None, None)
    assert res.metrics().flat()["x.oscillating"] is None
    late = mc.Scenario(duration=10.0, sample_time=0.1, x0={"x": 0.0}, u0={"u": 0.0},
                       setpoints={"x": [(0.0, 0.0), (8.0, 1.0)]})  # 20 samples after the last step
    stable = mc.Plant("stable", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": -x.x + u.u})
    assert mc.simulate(stable, mc.ConstantInput(), late).metrics().outputs["x"].oscillating is None


def test_compare_warns_once_and_its_tables_show_oscillation_and_saturation():
    controllers = {"iP": bad_ip, "u = 0": functools.partial(mc.ConstantInput, {"u": 0.0})}
    scenarios = {"step": short_vdp(), "rest": van_der_pol_scenario(duration=20.0, setpoints=((0.0, 0.0),))}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cmp = mc.compare(van_der_pol(), controllers, scenarios, seeds=3, progress=False)
    found = [w for w in caught if issubclass(w.category, OscillationWarning)]
    assert len(found) == 1 and found[0].filename == __file__
    assert str(found[0].message).startswith("compare on van_der_pol: 3 of 12 runs end in a sustained "
                                            "oscillation of x (iP: 3)")
    t = cmp.table
    flagged = t.set_index(["controller", "scenario"])["x.oscillating"]
    # the iP's step ends in its limit cycle; at rest at the (unstable) origin nothing moves, and
    # u = 0 leaves the plant at rest: a constant error, no oscillation
    assert flagged.loc[("iP", "step")].tolist() == [True] * 3
    assert flagged.loc[("iP", "rest")].tolist() == [False] * 3
    assert flagged.loc[("u = 0", "step")].tolist() == [False] * 3
    s = cmp.summary()
    assert list(s.columns[:7]) == ["controller", "scenario", "knowledge", "runs", "diverged", "failed",
                                   "x.oscillating"]
    assert s["x.oscillating"].tolist() == [3, 0, 0, 0]
    sat = t.groupby(["controller", "scenario"], sort=False)["u.saturation_fraction"]
    assert s["u.saturation_fraction.mean"].tolist() == pytest.approx(sat.mean().tolist())
    assert s["u.saturation_fraction.worst"].tolist() == pytest.approx(sat.max().tolist())
    md = cmp.to_markdown(by=("controller",), columns=["x.iae"])
    assert s["u.chattering"].tolist() == [0, 0, 0, 0]  # a limit cycle switches every 1.5 time units: no chattering
    assert md.splitlines()[0].startswith("| controller | knowledge | runs | diverged | failed | x.oscillating "
                                         "| u.chattering | x.iae.mean |")
    assert "u.saturation_fraction.worst" in md.splitlines()[0]
    assert "x.oscillating" not in cmp.summary(diagnostics=False)


def test_the_open_loop_van_der_pol_limit_cycle_is_flagged():
    sc = mc.Scenario(duration=60.0, sample_time=0.01, x0={"x": 0.1, "v": 0.0}, u0={"u": 0.0}, setpoints={"x": 0.0})
    with pytest.warns(OscillationWarning, match="amplitude 2.01, period 6.66"):
        res = mc.simulate(van_der_pol(), mc.ConstantInput(), sc)
    # the Van der Pol limit cycle of mu = 1: amplitude 2.00862, period 6.66329 (the literature's values)
    osc = detect_oscillation(res.t[res.t >= 20.0], res.x[res.t >= 20.0, 0], scale=1.0)
    assert osc.oscillating
    assert osc.amplitude == pytest.approx(2.00862, abs=2e-3) and osc.period == pytest.approx(6.66329, abs=2e-3)
