"""The tuning families: each hand tuning is inside its space and builds the shipped experiment's controller."""

import dataclasses

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.reproduce import experiments, families
from mfpc_casadi.comparison.families import SPAN
from mfpc_casadi.reproduce.robustness import cstr_controllers, tanks_controllers

SHORT = {"cstr": plants.cstr_scenario(duration=15.0),
         "two_tanks": dataclasses.replace(plants.two_tanks_scenario(nabla=0.2, noise_std=0.1), duration=60.0)}
SHIPPED = {"cstr": cstr_controllers, "two_tanks": tanks_controllers}
PLANT = {"cstr": plants.cstr, "two_tanks": plants.two_tanks}
CASES = [(p, f) for p in ("cstr", "two_tanks") for f in families.families(p)]


@pytest.mark.parametrize("plant,family", CASES)
def test_hand_tuning_is_inside_its_space(plant, family):
    fam = families.families(plant)[family]
    assert set(fam.hand) == set(fam.space)
    for name, value in fam.hand.items():
        dim = fam.space[name]
        if isinstance(dim, list):
            assert value in dim, name
        else:
            low, high, _ = dim
            assert low < value < high, name


@pytest.mark.parametrize("plant,family", CASES)
def test_hand_tuning_builds_the_shipped_controller(plant, family):
    """The same inputs, sample for sample, as the robustness study's controller of that family."""
    fam = families.families(plant)[family]
    scenario = SHORT[plant]
    ours = mc.simulate(PLANT[plant](), fam.factory()(), scenario)
    shipped = mc.simulate(PLANT[plant](), SHIPPED[plant]()[family](), scenario)
    np.testing.assert_array_equal(ours.u, shipped.u)


def test_unknown_plant_names_the_known_ones():
    with pytest.raises(KeyError, match="cstr"):
        families.families("van_der_pol")


@pytest.mark.parametrize("plant,family", CASES)
def test_every_space_follows_the_same_rule(plant, family):
    """A factor SPAN either side of the hand value (log) for every continuous parameter; half and
    twice the hand horizon: no family gets a wider or narrower search than another."""
    fam = families.families(plant)[family]
    for name, dim in fam.space.items():
        hand = fam.hand[name]
        if isinstance(dim, list):
            assert dim == [hand // 2, hand, 2 * hand]
        elif name.endswith("_samples"):
            assert dim == (round(hand / SPAN), round(hand * SPAN), "log")
        else:
            assert dim == pytest.approx((hand / SPAN, hand * SPAN, "log"))
