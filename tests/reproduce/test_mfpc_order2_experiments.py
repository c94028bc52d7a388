"""The experiments of model-free control beyond the paper: the order-2 MFPC on the paper's tanks, constrained MFPC, the Van der Pol
limit cycle and its fix. Five noise seeds per claim, run in one batch where the controller allows."""

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.reproduce import experiments

SEEDS = [0, 1, 2, 3, 4]


def runs(name, seeds=SEEDS):
    """The experiment's runs for ``seeds`` (batched when its controller can be)."""
    exp = experiments.get(name)
    model, controller, scenario = exp.build()
    if mc.engine.batch.supports_batch(controller):
        return mc.simulate_batch(model, lambda: exp.build()[1], [scenario] * len(seeds), seeds=seeds)
    return [mc.simulate(model, exp.build()[1], scenario, seed=s) for s in seeds]


@pytest.fixture(scope="module")
def order1():
    return runs("two_tanks-mfpc")


@pytest.fixture(scope="module")
def order2():
    return runs("two_tanks-mfpc2")


def test_order_two_mfpc_beats_order_one_by_30_percent_on_the_paper_tanks(order1, order2):
    for one, two in zip(order1, order2):
        assert one.ok and two.ok and one.seed == two.seed
        m1, m2 = one.metrics(), two.metrics()
        assert m2.outputs["h2"].iae <= 0.7 * m1.outputs["h2"].iae
        # every set-point segment ends within 0.05 m; levels stay in the tanks; the pump never sucks
        assert max(m2.outputs["h2"].segment_final_abs_errors) <= 0.05
        for level in ("h1", "h2"):
            assert 0.0 <= m2.states[level].min and m2.states[level].max <= 10.0
        assert m2.inputs["u"].min >= 0.0
        assert m2.outputs["h2"].oscillating is False
        # a busy pump (the derivative term passes the noise on), not a chattering one
        assert m2.inputs["u"].chattering is False and m2.inputs["u"].chattering_fraction < 0.01


def test_constrained_order_two_mfpc_is_not_worse_than_clipping(order2):
    constrained = runs("two_tanks-mfpc2-constrained", SEEDS[:2])
    for clipped, inside in zip(order2, constrained):
        assert inside.ok and inside.seed == clipped.seed
        # the order-2 plan asks for u < 0 after each set-point drop: the bound is active
        assert clipped.metrics().inputs["u"].saturation_fraction > 0.0
        assert inside.metrics().outputs["h2"].iae <= clipped.metrics().outputs["h2"].iae
        assert inside.status == "ok" and inside.metrics().inputs["u"].chattering is False


def test_the_van_der_pol_limit_cycle_is_flagged_and_the_tuned_loop_fixes_it():
    with pytest.warns(mc.engine.OscillationWarning, match="x ends in a sustained oscillation"):
        cycle = experiments.run("van_der_pol-ip-order1")
    m = cycle.metrics()
    assert cycle.status == "ok" and m.outputs["x"].oscillating is True
    assert m.inputs["u"].saturation_fraction > 0.3  # bang-bang between -5 and 5
    # a limit cycle of period 3 (300 samples), not chattering: a few reversals per cycle
    assert m.inputs["u"].chattering is False and m.inputs["u"].chattering_fraction < 0.01
    fixed = experiments.run("van_der_pol-mfpc-tuned").metrics()
    assert fixed.ok and fixed.outputs["x"].oscillating is False and fixed.status == "ok"
    assert fixed.inputs["u"].chattering is False
    assert max(fixed.outputs["x"].segment_final_abs_errors) < 1e-3
    assert fixed.outputs["x"].iae < 0.2 * m.outputs["x"].iae


def test_an_order_two_concentration_loop_halves_the_cstr_error():
    one = experiments.run("cstr-mfpc").metrics()
    two = experiments.run("cstr-mfpc2").metrics()
    assert one.ok and two.ok
    assert two.outputs["c"].iae <= 0.5 * one.outputs["c"].iae
    assert two.outputs["c"].final_abs_error < 1e-4 and two.outputs["h"].final_abs_error < 1e-6
    # Tc rings for six control periods after the step (6 of 49 instants), then settles: not chattering
    assert two.status == "ok" and two.inputs["Tc"].chattering is False
    assert 0.1 < two.inputs["Tc"].chattering_fraction < 0.15
