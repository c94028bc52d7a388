"""Excitation signals (bounds, dwell, spectra) and data collection against independent runs of the engine."""

import dataclasses

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.learning.excitation import (PRBS_TAPS, Dithered, Excitation, ExcitationError, PlayedInput, collect,
                                             maximum_length_sequence, multisine, prbs, random_steps)


def run_lengths(x):
    """Lengths of the runs of equal consecutive values."""
    change = np.flatnonzero(np.diff(x) != 0) + 1
    edges = np.concatenate([[0], change, [len(x)]])
    return np.diff(edges)


# ---------------------------------------------------------------------- generators
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_steps_stay_in_bounds_and_respect_dwell(seed):
    lower, upper = {"Tc": 290.0, "F": 0.08}, {"Tc": 310.0, "F": 0.12}
    ex = random_steps(300.0, 0.5, lower, upper, dwell=(2.0, 5.0), seed=seed)
    assert ex.u.shape == (600, 2) and ex.input_names == ("Tc", "F") and ex.kind == "random_steps"
    assert ex.seed == seed and ex.duration == 300.0
    for j, name in enumerate(ex.input_names):
        assert lower[name] <= ex.u[:, j].min() and ex.u[:, j].max() <= upper[name]
        runs = run_lengths(ex.u[:, j])
        assert runs[:-1].min() >= 4 and runs.max() <= 10  # 2 s to 5 s at 0.5 s; the last run may be cut
        assert len(set(np.round(ex.u[:, j], 12))) > 20  # many distinct levels
    assert not np.array_equal(ex.u, random_steps(300.0, 0.5, lower, upper, dwell=(2.0, 5.0), seed=seed + 10).u)
    np.testing.assert_array_equal(ex.u, random_steps(300.0, 0.5, lower, upper, dwell=(2.0, 5.0), seed=seed).u)


def test_random_steps_with_dwell_between_samples_rounds_inward():
    ex = random_steps(100.0, 1.0, 0.0, 1.0, dwell=(2.5, 3.5), seed=4)
    assert set(run_lengths(ex.u[:, 0])[:-1]) == {3}


@pytest.mark.parametrize("seed", [0, 5])
def test_prbs_two_levels_switching_at_multiples_of_dwell(seed):
    ex = prbs(400.0, 0.5, [0.2, -1.0], [0.8, 1.0], dwell=2.0, seed=seed, input_names=["u", "v"])
    assert ex.u.shape == (800, 2) and ex.kind == "prbs"
    for j, (lo, hi) in enumerate([(0.2, 0.8), (-1.0, 1.0)]):
        assert set(ex.u[:, j].tolist()) == {lo, hi}
        switches = np.flatnonzero(np.diff(ex.u[:, j]) != 0) + 1
        assert np.all(switches % 4 == 0)  # dwell 2.0 = 4 samples
        assert abs(np.mean(ex.u[:, j] == hi) - 0.5) < 0.1  # a maximum-length sequence is balanced
    assert not np.array_equal(ex.u[:, 0] == 0.8, ex.u[:, 1] == 1.0)  # shifted copies, not the same


def test_prbs_over_a_full_period_is_the_maximum_length_sequence():
    ex = prbs(31 * 3.0, 1.0, 0.0, 1.0, dwell=3.0, seed=0)  # 31 clock periods: m = 5, one full period
    bits = ex.u[::3, 0].astype(bool)
    seq = maximum_length_sequence(5)
    assert bits.sum() == 16 and any(np.array_equal(bits, np.roll(seq, -s)) for s in range(31))


@pytest.mark.parametrize("m", sorted(PRBS_TAPS))
def test_the_tap_table_gives_maximal_periods(m):
    a = maximum_length_sequence(m)
    n = a.size
    assert n == 2 ** m - 1 and a.sum() == 2 ** (m - 1)
    ext = np.concatenate([a, a[:m - 1]]).astype(np.int64)
    states = sum(ext[i:i + n] << i for i in range(m))
    assert np.unique(states).size == n  # every non-zero register state once: the period is maximal


def test_multisine_in_bounds_with_energy_only_at_its_frequencies():
    ex = multisine(200.0, 0.5, {"u": 1.0}, {"u": 3.0}, band=(0.05, 0.3), seed=3)
    u = ex.u[:, 0]
    assert u.min() == pytest.approx(1.0, abs=1e-12) and u.max() == pytest.approx(3.0, abs=1e-12)
    spectrum = np.abs(np.fft.rfft(u - u.mean()))
    f = np.fft.rfftfreq(u.size, d=0.5)
    inside = (f >= 0.05 - 1e-9) & (f <= 0.3 + 1e-9)
    assert spectrum[inside].min() > 1e-3 * spectrum.max()  # equal amplitudes: no bin of the band is empty
    assert spectrum[~inside].max() < 1e-9 * spectrum.max()


def test_multisine_given_frequencies_and_phases_per_input():
    ex = multisine(100.0, 1.0, [0.0, 0.0], [1.0, 1.0], frequencies=[0.02, 0.05], seed=1)
    assert ex.input_names == ("u1", "u2") and ex.u.shape == (100, 2)
    assert not np.allclose(ex.u[:, 0], ex.u[:, 1])  # independent random phases
    assert ex.u.min() >= 0.0 and ex.u.max() <= 1.0


def test_seed_none_is_drawn_and_recorded():
    ex = random_steps(10.0, 1.0, 0.0, 1.0, dwell=(1.0, 2.0))
    again = random_steps(10.0, 1.0, 0.0, 1.0, dwell=(1.0, 2.0), seed=ex.seed)
    np.testing.assert_array_equal(ex.u, again.u)


@pytest.mark.parametrize("call, match", [
    (lambda: random_steps(10.0, 1.0, 1.0, 1.0, dwell=(1, 2)), "lower 1 must be < upper 1"),
    (lambda: random_steps(10.0, 1.0, 2.0, 1.0, dwell=(1, 2)), "lower 2 must be < upper 1"),
    (lambda: random_steps(10.0, 1.0, 0.0, np.inf, dwell=(1, 2)), "bounds must be finite"),
    (lambda: random_steps(10.0, 1.0, 0.0, np.nan, dwell=(1, 2)), "bounds must be finite"),
    (lambda: random_steps(-10.0, 1.0, 0.0, 1.0, dwell=(1, 2)), "duration must be a finite number > 0"),
    (lambda: random_steps(10.0, 0.0, 0.0, 1.0, dwell=(1, 2)), "sample_time must be a finite number > 0"),
    (lambda: random_steps(10.5, 1.0, 0.0, 1.0, dwell=(1, 2)), "not a whole multiple of the sample time 1"),
    (lambda: random_steps(10.0, 1.0, 0.0, 1.0, dwell=(2.2, 2.8)), "holds no whole number of samples"),
    (lambda: random_steps(10.0, 1.0, 0.0, 1.0, dwell=2.0), "dwell must be a \\(shortest, longest\\) pair"),
    (lambda: random_steps(10.0, 1.0, [0.0, 0.0], [1.0, 1.0, 1.0], dwell=(1, 2)), "bounds must be numbers"),
    (lambda: random_steps(10.0, 1.0, {"a": 0.0}, {"b": 1.0}, dwell=(1, 2)), "name different inputs"),
    (lambda: random_steps(10.0, 1.0, [0, 0], [1, 1], dwell=(1, 2), input_names=["u"]), "need as many distinct"),
    (lambda: random_steps(10.0, 1.0, 0.0, 1.0, dwell=(1, 2), seed=-1), "seed must be a non-negative integer"),
    (lambda: prbs(10.0, 1.0, 0.0, 1.0, dwell=1.5), "dwell = 1.5 is not a whole multiple"),
    (lambda: prbs(10.0, 1.0, 0.0, 1.0, dwell=5.0), "at least 3 clock periods"),
    (lambda: multisine(10.0, 1.0, 0.0, 1.0, frequencies=[0.6]), "must lie in \\(0, 0.5\\)"),
    (lambda: multisine(10.0, 1.0, 0.0, 1.0), "give the frequencies"),
    (lambda: multisine(10.0, 1.0, 0.0, 1.0, band=(0.01, 0.05)), "holds no frequency of the record's grid"),
    (lambda: multisine(10.0, 1.0, 0.0, 1.0, frequencies=[]), "got none"),
    (lambda: Excitation(u=[[np.nan]], sample_time=1.0, input_names=["u"], kind="x"), "must be finite"),
    (lambda: Excitation(u=np.ones((3, 2)), sample_time=1.0, input_names=["u"], kind="x"), "as many distinct names"),
])
def test_bad_settings_are_clear_errors(call, match):
    with pytest.raises(ExcitationError, match=match):
        call()


# ---------------------------------------------------------------------- collection
class _Replay(mc.Controller):
    """An independent open-loop controller: returns row k of a table (test-only)."""

    name = "replay"

    def __init__(self, table):
        super().__init__()
        self.table = np.asarray(table, dtype=float)

    def step(self, obs):
        return self.table[obs.k]


def test_open_loop_collect_plays_exactly_and_matches_an_independent_run():
    plant, scenario = plants.two_tanks(), plants.two_tanks_scenario(noise_std=0.05)
    ex = random_steps(30.0, 0.1, 0.2, 1.0, dwell=(1.0, 3.0), seed=11)
    data = collect(plant, ex, scenario, seed=3)
    assert len(data) == 300 and data.input_names == ("u",) and data.output_names == ("h2",)
    np.testing.assert_array_equal(data.u, ex.u)
    reference = mc.simulate(plant, _Replay(ex.u), dataclasses.replace(scenario, duration=30.0), seed=3)
    np.testing.assert_array_equal(data.y, reference.y_meas[:-1])
    assert data.source == "simulated: two_tanks, random_steps excitation (seed 11), open loop, noise seed 3"
    noisy = data.y - reference.y_true[:-1]
    assert 0.03 < noisy.std() < 0.07  # the measured (noisy) outputs, not the true ones


def test_open_loop_holds_the_inputs_the_excitation_does_not_name():
    plant, scenario = plants.cstr(), plants.cstr_scenario(duration=2.0)
    ex = prbs(2.0, scenario.sample_time, {"Tc": 298.0}, {"Tc": 302.0}, dwell=4 * scenario.sample_time, seed=0)
    data = collect(plant, ex, scenario, seed=0)
    np.testing.assert_array_equal(data.u[:, plant.input_names.index("Tc")], ex.u[:, 0])
    assert np.all(data.u[:, plant.input_names.index("F")] == scenario.u0["F"])


def test_played_input_plays_every_sample_even_with_a_longer_control_period():
    plant = plants.two_tanks()
    scenario = plants.two_tanks_scenario(duration=2.0, control_period=0.5)
    ex = random_steps(2.0, 0.1, 0.2, 1.0, dwell=(0.1, 0.2), seed=1)
    np.testing.assert_array_equal(collect(plant, ex, scenario, seed=0).u, ex.u)


def test_dither_adds_to_the_controller_which_does_not_integrate_it():
    plant, scenario = plants.two_tanks(), plants.two_tanks_scenario(duration=20.0, control_period=0.1)
    dither = prbs(20.0, 0.1, -0.05, 0.05, dwell=0.5, seed=2)
    kp, ti = 0.5, 20.0
    ctrl = Dithered(mc.PI([mc.PILoop("h2", "u", kp=kp, ti=ti)]), dither)
    res = mc.simulate(plant, ctrl, dataclasses.replace(scenario), seed=4)
    np.testing.assert_array_equal(res.signals["u_dither"][:-1], dither.u[:, 0])
    # The PI, recomputed from the measurements alone: its command is the input minus the dither.
    e = res.setpoints[:-1, 0] - res.y_meas[:-1, 0]
    command = np.empty(200)
    previous_u, previous_e = scenario.u0["u"], e[0]
    for k in range(200):
        command[k] = previous_u + kp * (e[k] - previous_e) + kp * 0.1 / ti * e[k]
        previous_u, previous_e = command[k], e[k]
    assert res.u_requested[:-1].min() > 0  # no saturation in this run
    np.testing.assert_allclose(res.u[:-1, 0] - dither.u[:, 0], command, rtol=0, atol=1e-12)
    data = collect(plant, dither, scenario, controller=mc.PI([mc.PILoop("h2", "u", kp=kp, ti=ti)]), seed=4)
    np.testing.assert_array_equal(data.u, res.u[:-1])
    assert data.source.endswith("closed loop with PI, noise seed 4")


def test_dither_around_a_constant_input_is_u0_plus_dither():
    plant, scenario = plants.two_tanks(), plants.two_tanks_scenario(duration=5.0)
    dither = multisine(5.0, 0.1, -0.1, 0.1, band=(0.2, 2.0), seed=0)
    data = collect(plant, dither, scenario, controller=mc.ConstantInput(), seed=0)
    np.testing.assert_allclose(data.u[:, 0], scenario.u0["u"] + dither.u[:, 0], rtol=0, atol=1e-15)


def test_collect_sets_the_run_length_from_the_excitation():
    plant = plants.two_tanks()
    ex = random_steps(3.0, 0.1, 0.2, 1.0, dwell=(0.5, 1.0), seed=0)
    for duration in (1.0, 400.0):
        assert len(collect(plant, ex, plants.two_tanks_scenario(duration=duration), seed=0)) == 30


def test_collect_errors_name_the_problem():
    plant, scenario = plants.two_tanks(), plants.two_tanks_scenario(duration=2.0)
    with pytest.raises(ExcitationError, match="sample time 0.5 differs from the scenario's 0.1"):
        collect(plant, random_steps(2.0, 0.5, 0.2, 1.0, dwell=(0.5, 1.0), seed=0), scenario)
    with pytest.raises(ExcitationError, match="no input 'v'"):
        collect(plant, random_steps(2.0, 0.1, 0.2, 1.0, dwell=(0.5, 1.0), seed=0, input_names=["v"]), scenario)
    with pytest.raises(ExcitationError, match="outside the plant's bounds \\[0, inf\\]"):
        collect(plant, random_steps(2.0, 0.1, -1.0, 1.0, dwell=(0.5, 1.0), seed=0), scenario)
    with pytest.raises(ExcitationError, match="needs an Excitation"):
        collect(plant, np.ones((20, 1)), scenario)
    blow_up = mc.Plant("unstable", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": 5.0 * x.x + u.u})
    sc = mc.Scenario(duration=1.0, sample_time=0.5, x0={"x": 1.0}, u0={"u": 0.0})
    with pytest.raises(ExcitationError, match="did not complete: diverged"):
        collect(blow_up, random_steps(20.0, 0.5, 0.0, 1.0, dwell=(0.5, 1.0), seed=0), sc, seed=0)
    with pytest.raises(ExcitationError, match="asks for sample 2"):
        mc.simulate(plant, PlayedInput(Excitation(u=[0.5, 0.5], sample_time=0.1, input_names=["u"], kind="x")),
                    plants.two_tanks_scenario(duration=0.5))
