"""The chattering flag: the detector on inputs whose counts are known by hand, an over-tuned loop
(flagged, warned, in the status, the metrics and a study's counts) and loops that are not."""

import math
import warnings

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.reproduce import experiments

BOUNDS = (-5.0, 5.0)

#: The order-2 loop tune_model_free proposes for the Van der Pol plant when it is told nothing of
#: the noise: a 3-sample window, K_P 42 (mu^4 = q alpha^2 / r = 1778).
OVER_TUNED = mc.MFPCLoop("x", "u", alpha=1.0, window=0.03, order=2, horizon=math.inf, q=1778.0, r=1.0)


def vdp_scenario(noise_std, duration=20.0):
    return plants.van_der_pol_scenario(duration=duration, noise_std=noise_std)


# ------------------------------------------------------------------------- the detector


def test_bang_bang_between_the_bounds_every_sample_is_flagged_with_the_hand_count():
    u = np.where(np.arange(400) % 2 == 0, 5.0, -5.0)
    ch = mc.engine.detect_chattering(u, BOUNDS)
    # 399 moves of 10 (the whole span), each but the first turns the previous one back
    assert ch.chattering and ch.samples_per_period == 1 and ch.control_instants == 399
    assert ch.reversals == 398 and ch.fraction == pytest.approx(398 / 399, abs=1e-15)
    assert ch.span == 10.0 and ch.min_move == 2.5


def test_a_square_wave_of_two_samples_a_side_counts_per_move():
    u = np.tile([5.0, 5.0, -5.0, -5.0], 100)  # 400 samples, a switch every 2 samples
    ch = mc.engine.detect_chattering(u, BOUNDS)
    assert ch.samples_per_period == 2 and ch.control_instants == 399 // 2
    assert ch.reversals == 198 and ch.fraction == pytest.approx(198 / 199, abs=1e-15) and ch.chattering


def test_a_held_input_is_judged_per_control_move_not_per_sample():
    flips = np.where(np.arange(50) % 2 == 0, 1.0, -1.0)
    every_sample = mc.engine.detect_chattering(flips)
    held = mc.engine.detect_chattering(np.repeat(flips, 10))  # the same moves, held 10 samples each
    assert held.samples_per_period == 10 and held.control_instants == every_sample.control_instants == 49
    assert held.fraction == every_sample.fraction == pytest.approx(48 / 49) and held.chattering


def test_steps_and_small_noise_are_not_chattering():
    rng = np.random.default_rng(1)
    steps = np.repeat([0.0, 2.0, 1.0, 3.0, -1.0], 200)  # one large reversal (3 -> -1): not a pattern
    ch = mc.engine.detect_chattering(steps, BOUNDS)
    assert not ch.chattering and ch.reversals == 1 and ch.samples_per_period == 200, ch
    # against its reach above its one bound (3) 2 -> 1 and 1 -> 3 turn back by a quarter too: 3 of
    # the 4 instants (a held schedule moves every 200 samples), and 3 reversals are not a pattern
    ch = mc.engine.detect_chattering(steps, (0.0, math.inf))
    assert ch.span == 3.0 and ch.reversals == 3 and ch.control_instants == 4 and not ch.chattering
    for u, bounds in ((steps + 0.01 * rng.standard_normal(steps.size), None),  # judged against its own range
                      (1.0 + 0.5 * rng.standard_normal(4000), BOUNDS)):       # noise std 5 % of the span
        ch = mc.engine.detect_chattering(u, bounds)
        assert not ch.chattering and ch.fraction < 0.01 and ch.samples_per_period == 1, (bounds, ch)
    assert mc.engine.detect_chattering(np.full(100, 2.0)) == mc.engine.Chattering(
        chattering=False, fraction=0.0, reversals=0, control_instants=99, samples_per_period=1, span=0.0, min_move=0.0)


def test_white_noise_crosses_the_line_near_a_sixth_of_the_span():
    rng = np.random.default_rng(0)
    # two-sided white noise: P(a move of N(0, 2 s^2) exceeds 2.5 and turns back), about 0.7 at s = 1
    low = mc.engine.detect_chattering(1.0 * rng.standard_normal(4000), BOUNDS)   # std a tenth of the span
    high = mc.engine.detect_chattering(2.5 * rng.standard_normal(4000), BOUNDS)  # a quarter
    assert not low.chattering and 0.03 < low.fraction < 0.12
    assert high.chattering and high.fraction > 0.3


def test_a_noisy_input_holding_a_level_above_its_one_bound_is_not_chattering():
    # the pump of a PI at the tanks' set-point: its 10-s range (0.22) is its noise; judged against
    # its range alone a quarter of its instants would count, against its reach above u >= 0 none
    res = mc.simulate(plants.two_tanks(), mc.PI([mc.PILoop("h2", "u", kp=0.5, ti=20.0)]),
                      plants.two_tanks_scenario(duration=10.0, nabla=0.0))
    u = res.u[:-1, 0]
    assert np.ptp(u) < 0.3 < 0.9 < u.max()
    assert mc.engine.detect_chattering(u).fraction > 0.25                     # no bounds: the range is noise
    ch = res.chattering()["u"]
    assert ch.span == u.max() and ch.reversals == 0 and res.status == "ok"


def test_a_slow_limit_cycle_switching_at_irregular_samples_is_not_chattering():
    rng = np.random.default_rng(2)
    edges = np.cumsum(rng.integers(120, 180, 30))
    u = np.where(np.searchsorted(edges, np.arange(edges[-1]), side="right") % 2 == 0, -5.0, 5.0)
    ch = mc.engine.detect_chattering(u, BOUNDS)
    assert ch.samples_per_period == 1 and ch.reversals == 28 and not ch.chattering and ch.fraction < 0.01


def test_the_detector_refuses_bad_settings_and_says_nothing_on_a_broken_signal():
    for bad in ({"move_size": 0.0}, {"move_size": 1.5}, {"max_fraction": 1.0}, {"min_reversals": 0},
                {"min_reversals": True}):
        with pytest.raises(mc.engine.ChatteringError, match=next(iter(bad))):
            mc.engine.ChatteringSettings(**bad)
    with pytest.raises(mc.engine.ChatteringError, match="1-D"):
        mc.engine.detect_chattering(np.zeros((3, 2)))
    assert mc.engine.detect_chattering([1.0, np.nan, 2.0]) is None and mc.engine.detect_chattering([1.0]) is None
    few = np.array([5.0, -5.0, 5.0, -5.0])  # 2 reversals of 3 instants: not a pattern yet
    assert not mc.engine.detect_chattering(few, BOUNDS).chattering
    assert mc.engine.detect_chattering(few, BOUNDS, mc.engine.ChatteringSettings(min_reversals=2)).chattering


# ------------------------------------------------------------------------- closed loops


@pytest.fixture(scope="module")
def over_tuned():
    with pytest.warns(mc.engine.ChatteringWarning, match=r"MFPC on van_der_pol: input u chatters \(5\d% of its 1999"):
        return mc.simulate(plants.van_der_pol(), mc.MFPC([OVER_TUNED]), vdp_scenario(0.002))


def test_an_over_tuned_loop_on_a_noisy_sensor_is_flagged_in_status_and_metrics(over_tuned):
    res = over_tuned
    assert res.status == "ok, input chattering: u" and res.ok  # it completed: a flag, not a failure
    m = res.metrics()
    assert m.inputs["u"].chattering is True and 0.4 < m.inputs["u"].chattering_fraction < 0.7
    assert m.inputs["u"].saturation_fraction > 0.5  # at +-5 most of the time
    row = m.flat()
    assert row["u.chattering"] is True and row["u.chattering_fraction"] == m.inputs["u"].chattering_fraction
    assert m.to_dict()["inputs"]["u"]["chattering"] is True and m.status == res.status
    # by hand: the large reversals of the applied input, per sample (this loop moves every sample)
    d = np.diff(res.u[:-1, 0])
    d = d[d != 0]
    turns = np.sum((np.sign(d[1:]) != np.sign(d[:-1])) & (np.abs(d[1:]) >= 2.5))
    assert m.inputs["u"].chattering_fraction == pytest.approx(turns / (res.t.size - 2), rel=1e-12)


def test_the_same_loop_on_a_clean_sensor_does_not_chatter():
    with warnings.catch_warnings():
        warnings.simplefilter("error", mc.engine.ChatteringWarning)
        res = mc.simulate(plants.van_der_pol(), mc.MFPC([OVER_TUNED]), vdp_scenario(0.0))
    assert res.status == "ok" and res.metrics().inputs["u"].chattering is False


def test_solver_trouble_and_chattering_both_show(over_tuned):
    import dataclasses

    signals = dict(over_tuned.signals, solver_success=np.r_[0.0, np.ones(over_tuned.t.size - 1)])
    res = dataclasses.replace(over_tuned, signals=signals)
    assert res.status == f"ok with solver trouble: 1 of {res.t.size} solves failed; input chattering: u"


def test_a_run_that_did_not_complete_has_no_verdict(over_tuned):
    cut = over_tuned.window(0.0, 10.0)
    broken = __import__("dataclasses").replace(cut, outcome=mc.Outcome(diverged_at=10.0, reason="x", end_time=10.0))
    assert broken.chattering() == {"u": None}
    assert broken.metrics().inputs["u"].chattering is None and broken.metrics().inputs["u"].chattering_fraction is None


def test_the_batch_engine_flags_the_same_runs(over_tuned):
    with pytest.warns(mc.engine.ChatteringWarning):
        runs = mc.simulate_batch(plants.van_der_pol(), lambda: mc.MFPC([OVER_TUNED]),
                                 [vdp_scenario(0.002), vdp_scenario(0.0)], seeds=[0, 0])
    assert runs[0].status == over_tuned.status and runs[1].status == "ok"
    assert runs[0].metrics().inputs["u"] == over_tuned.metrics().inputs["u"]
    with warnings.catch_warnings():
        warnings.simplefilter("error", mc.engine.ChatteringWarning)
        mc.simulate_batch(plants.van_der_pol(), lambda: mc.MFPC([OVER_TUNED]), [vdp_scenario(0.002, 2.0)],
                          seeds=[0], chattering_warning=False)


def test_compare_warns_once_and_counts_the_chattering_runs():
    controllers = {"over-tuned": lambda: mc.MFPC([OVER_TUNED]),
                   "order 1": lambda: mc.IntelligentP([mc.IPLoop("x", "u", alpha=1.0, window=0.5, gain=1.0)])}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cmp = mc.compare(plants.van_der_pol(), controllers, {"noisy": vdp_scenario(0.002, 10.0)}, seeds=[0, 1],
                         progress=False)
    chat = [w for w in caught if issubclass(w.category, mc.engine.ChatteringWarning)]
    assert len(chat) == 1, [str(w.message) for w in caught]
    assert "2 of 4 runs complete with input u chattering (over-tuned: 2)" in str(chat[0].message)
    assert cmp.chattering_columns() == ["u.chattering"]
    summary = cmp.summary().set_index("controller")
    assert summary.loc["over-tuned", "u.chattering"] == 2 and summary.loc["order 1", "u.chattering"] == 0
    assert "u.chattering" in cmp.to_markdown()


# ------------------------------------------------------------------------- shipped experiments

#: Shipped experiments whose own tests assert a status of "ok" (which a chattering input would
#: change) or ``inputs[u].chattering is False``: tests/reproduce/test_mfpc_experiments.py,
#: test_mfpc2_experiments.py, test_heol.py, test_nmpc.py, test_linear_mpc.py,
#: test_learned_experiments.py, test_multistage.py. The paper-literal CSTR diverges (no verdict).
#: Every other experiment, including any added later, is run here.
COVERED_ELSEWHERE = {
    "cstr-mfpc", "two_tanks-mfpc", "two_tanks-ip", "cstr-mfpc2", "two_tanks-mfpc2", "two_tanks-mfpc2-constrained",
    "van_der_pol-ip-order1", "van_der_pol-mfpc-tuned", "cstr-heol", "two_tanks-heol", "cstr-nmpc",
    "cstr-nmpc-no-disturbance-model", "two_tanks-nmpc", "cstr-lmpc", "cstr-lmpc-no-disturbance-model",
    "two_tanks-lmpc", "two_tanks-nn-nmpc", "cstr-mfpc-paper-literal", "cstr-nmpc-multistage",
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(set(experiments.names()) - COVERED_ELSEWHERE))
def test_no_shipped_experiment_chatters(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error", mc.engine.ChatteringWarning)
        res = experiments.run(name)
    assert res.status == "ok"
    assert all(m.chattering is False and m.chattering_fraction < 0.05 for m in res.metrics().inputs.values())


def test_the_covered_list_names_real_experiments():
    assert COVERED_ELSEWHERE <= set(experiments.names())
