"""PI baselines on the paper's two plants: what a practitioner would try first.

This module is the template for new experiments: a ``build`` function returning
``(model, controller, scenario)`` and one :func:`~mfpc_casadi.reproduce.experiments.register` call per experiment.
"""

from __future__ import annotations

from mfpc_casadi import plants
from mfpc_casadi.controllers.pi import PI, PILoop
from mfpc_casadi.reproduce.experiments import Experiment, register


def build_cstr_pi():
    """Two PI loops, c <- Tc and h <- F, tuned by hand for the 1-min control period."""
    controller = PI([PILoop("c", "Tc", kp=-40.0, ti=1.0), PILoop("h", "F", kp=-0.08, ti=3.0)])
    return plants.cstr(), controller, plants.cstr_scenario()


def build_tanks_pi():
    """One PI loop h2 <- u on the perturbed (nabla = 0.2), noisy tanks."""
    controller = PI([PILoop("h2", "u", kp=0.3, ti=15.0)])
    return plants.two_tanks(), controller, plants.two_tanks_scenario(nabla=0.2, noise_std=0.1)


register(Experiment(
    name="cstr-pi", plant=plants.cstr(), build=build_cstr_pi, panels=plants.cstr_panels,
    description="CSTR, unmeasured +10 % inlet-flow step at 10 min, two PI loops (baseline)",
    title="Chemical reactor: PI",
))
register(Experiment(
    name="two_tanks-pi", plant=plants.two_tanks(), build=build_tanks_pi, panels=plants.two_tanks_panels,
    description="two tanks, nabla = 0.2, noise std 0.1, set-points 3-5-2-6, one PI loop (baseline)",
    title="Two tanks: PI",
))
