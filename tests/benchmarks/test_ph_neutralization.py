"""The pH benchmark against Henson & Seborg (IEEE TCST 2(3), 1994), Table I, and hand computations.

Table I's operating point: ``q1 = 16.6``, ``q2 = 0.55``, ``q3 = 15.6 ml/s``, ``h = 14.0 cm``,
``Wa4 = -4.32e-4 M``, ``Wb4 = 5.28e-4 M``, ``pH = 7.0``. At a steady state the tank's invariants are
the flow-weighted means of the inlets' and ``Cv sqrt(h)`` is the total inflow; the pH is the root of
the titration equation, found here by bisection (scipy), independently of the model's CasADi
expressions. The static gain ``d pH / d q3`` is 0.50 pH/(ml/s) at pH 7 and 2.9 at pH 8.2, the
weakly buffered middle between pK1 = 6.35 and pK2 = 10.25: about six times larger.
"""

import math

import control
import numpy as np
import pytest
from scipy.optimize import brentq

import mfpc_casadi as mc
from mfpc_casadi.benchmarks import cases
from mfpc_casadi.benchmarks.cases.ph_neutralization import KAPPA, PARAMS, steady_state_at

P = PARAMS


def titration_root(wa, wb, pk1=6.35, pk2=10.25):
    """The pH that solves Henson & Seborg's titration equation (bisection)."""
    def g(ph):
        return wa + 10 ** (ph - 14) - 10 ** (-ph) + wb * (1 + 2 * 10 ** (ph - pk2)) / (1 + 10 ** (pk1 - ph) + 10 ** (ph - pk2))
    return brentq(g, 0.0, 14.0, xtol=1e-13)


def hand_steady_state(q3):
    """The steady state at the base flow ``q3``, from the balances in closed form."""
    flows = [(P["q1"], P["Wa1"], P["Wb1"]), (P["q2"], P["Wa2"], P["Wb2"]), (q3, P["Wa3"], P["Wb3"])]
    total = sum(q for q, _, _ in flows)
    wa = sum(q * a for q, a, _ in flows) / total
    wb = sum(q * b for q, _, b in flows) / total
    return {"Wa4": wa, "Wb4": wb, "h": (total / P["Cv"]) ** 2, "pH": titration_root(wa, wb)}


@pytest.fixture(scope="module")
def bench():
    return cases.get("ph_neutralization")


def test_the_operating_point_is_table_i(bench):
    op = bench.operating_point
    hand = hand_steady_state(op["q3"])
    for k, v in hand.items():
        assert op[k] == pytest.approx(v, rel=1e-7, abs=1e-12)
    assert op["pH"] == 7.0  # Table I
    assert op["Wa4"] == pytest.approx(-4.32e-4, abs=5e-7)  # Table I
    assert op["Wb4"] == pytest.approx(5.28e-4, abs=5e-7)  # Table I
    assert op["h"] == pytest.approx(14.0, abs=0.05)  # Table I (13.97)
    assert op["q3"] == pytest.approx(15.6, abs=0.06)  # Table I prints 15.6; pH 7 needs 15.5497
    # Table I's rounded invariants are on the titration curve at its pH
    assert titration_root(-4.32e-4, 5.28e-4) == pytest.approx(7.0, abs=0.005)


def test_the_ph_state_stays_the_titration_root_along_an_open_loop_run(bench):
    op = bench.operating_point
    plant = bench.plant()
    scenario = mc.Scenario(duration=600.0, sample_time=1.0, x0={k: op[k] for k in plant.state_names},
                           u0={"q3": op["q3"]}, setpoints={},
                           disturbances=[mc.InputBias("q3", 20.0, 2.0), mc.ParameterStep("q2", 300.0, 0.8)])
    run = mc.simulate(plant, mc.ConstantInput(), scenario)
    assert run.status == "ok"
    ph, wa, wb = run.series("pH"), run.series("Wa4"), run.series("Wb4")
    assert ph.max() > 8.5  # the run crosses the steep part of the curve
    roots = np.array([titration_root(a, b) for a, b in zip(wa, wb)])
    assert np.max(np.abs(ph - roots)) < 1e-6


def test_the_static_gain_swings_between_ph_7_and_8(bench):
    plant = bench.plant()

    def gain(ph, dq=1e-4):
        point = steady_state_at(ph)
        guess = {k: point[k] for k in plant.state_names}
        up, down = (plant.steady_state(u={"q3": point["q3"] + s * dq}, guess=guess) for s in (1, -1))
        found = (up["pH"] - down["pH"]) / (2 * dq)
        hand = (hand_steady_state(point["q3"] + dq)["pH"] - hand_steady_state(point["q3"] - dq)["pH"]) / (2 * dq)
        assert found == pytest.approx(hand, rel=1e-5)
        lin = plant.linearize(point, point)
        assert control.dcgain(control.ss(lin.A, lin.B, lin.C, lin.D)) == pytest.approx(hand, rel=1e-5)
        return hand

    at_7, at_8 = gain(7.0), gain(8.2)
    assert at_8 / at_7 > 5.0


def test_the_linearization_has_the_hand_poles(bench):
    op = bench.operating_point
    lin = bench.plant().linearize(op, op)
    total = P["q1"] + P["q2"] + op["q3"]
    mixing = -total / (P["A"] * op["h"])  # twice: Wa4 and Wb4
    level = -P["Cv"] / (2 * P["A"] * math.sqrt(op["h"]))
    found = np.sort(control.poles(control.ss(lin.A, lin.B, lin.C, lin.D)).real)
    np.testing.assert_allclose(found, np.sort([mixing, mixing, level, -KAPPA]), rtol=1e-8)
