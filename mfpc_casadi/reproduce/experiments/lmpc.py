"""Linearized MPC (python-control model, CasADi QP) on the paper's two plants: the model-based reference.

``cstr-lmpc`` is the textbook offset-free design of Pannocchia & Rawlings (2003) and Rawlings,
Mayne & Diehl (Example 1.11): three integrating disturbances (an input disturbance on the outlet
flow F, output disturbances on c and T) estimated by a steady-state Kalman filter.
``cstr-lmpc-no-disturbance-model`` drops them, and the unmeasured inlet-flow step then leaves a
steady offset (the textbook result). ``two_tanks-lmpc`` linearizes the *nominal* tanks at h2 = 4 and
controls the perturbed (nabla = 0.2), noisy true plant over set-points 2-6.
"""

from __future__ import annotations

import math

import numpy as np

from mfpc_casadi import plants
from mfpc_casadi.controllers.linear_mpc import LinearMPC
from mfpc_casadi.controllers.mpc_common import DisturbanceModel
from mfpc_casadi.reproduce.experiments import Experiment, register

#: The Pannocchia-Rawlings n_d = 3 model: F input disturbance, c and T output disturbances.
CSTR_DISTURBANCES = DisturbanceModel(inputs=("F",), outputs=("c", "T"))

#: Operating level of the tanks' linearization (the middle of the 2-6 set-point range).
TANKS_LINEARIZATION_LEVEL = 4.0


def cstr_lmpc(disturbance_model: DisturbanceModel | None = CSTR_DISTURBANCES, n_horizon: int = 10,
              **fields) -> LinearMPC:
    """LinearMPC for the CSTR at the paper's operating point, 1-min ZOH model.

    Weights are the inverse squared operating values (each deviation counts relative to its
    size, as in Rawlings, Mayne & Diehl); the LQR terminal cost makes the 10-min horizon act
    like an infinite one whenever no bound is active. The scenario's measurements are
    noise-free, so the Kalman filter trusts them (std 1e-2) and lets the disturbances move
    fast (increment std 1: the F disturbance is identified within a few control periods; with
    0.1 the level's IAE is 3x larger). ``fields`` override LinearMPCSettings fields.
    """
    op = plants.cstr_operating_point()
    x_op = np.array([op[s] for s in ("c", "T", "h")])
    u_op = np.array([op[u] for u in ("Tc", "F")])
    # The three outputs c, T, h are the three states: Q weighs them relative to their size.
    settings = dict(n_horizon=n_horizon, Q=1.0 / x_op**2, R=1.0 / u_op**2, disturbance_model=disturbance_model,
                    process_noise_std=1e-2, disturbance_noise_std=1.0, measurement_noise_std=1e-2, preview=False)
    return LinearMPC(op, **{**settings, **fields})


def build_cstr_lmpc():
    """Offset-free LinearMPC (n_d = 3) under the unmeasured +10 % inlet-flow step."""
    return plants.cstr(), cstr_lmpc(), plants.cstr_scenario()


def build_cstr_lmpc_no_disturbance_model():
    """The same LinearMPC without a disturbance model: the inlet-flow step leaves an offset."""
    return plants.cstr(), cstr_lmpc(disturbance_model=None), plants.cstr_scenario()


def tanks_lmpc(level: float = TANKS_LINEARIZATION_LEVEL, n_horizon: int = 30) -> LinearMPC:
    """LinearMPC for the two tanks, linearized (nominal model) at ``h2 = level``.

    An output disturbance on h2 absorbs both the nabla = 0.2 mismatch and the linearization
    error away from ``level``. The Kalman filter assumes the scenario's noise (std 0.1 on h2);
    small process/disturbance noise (std sqrt(1e-5), 3.2e-3) keeps the noise out of the input.
    Horizon 30 samples (3 s) with the LQR terminal weight; Q = 1 on the output h2, R = 1. No
    set-point preview (the model-free controllers see only the present set-point). An input
    disturbance on u instead (same noise, seed 0) tracks a little faster (h2 IAE 45 vs 52) but
    passes twice the noise to the input (total variation 49 vs 26) and ends noisier (0.030 vs
    0.018).
    """
    nominal = plants.two_tanks()
    op = nominal.steady_state(fix={"h2": level}, guess={"h1": level, "u": 1.0})
    return LinearMPC(op, n_horizon=n_horizon, Q=1.0, R=1.0, disturbance_model=DisturbanceModel(outputs=("h2",)),
                     process_noise_std=math.sqrt(1e-5), disturbance_noise_std=math.sqrt(1e-5),
                     measurement_noise_std=0.1, preview=False)


def build_tanks_lmpc():
    """The nominal model at h2 = 4 controls the nabla = 0.2, noisy tanks over set-points 3-5-2-6."""
    return plants.two_tanks(), tanks_lmpc(), plants.two_tanks_scenario(nabla=0.2, noise_std=0.1)


register(Experiment(
    name="cstr-lmpc", plant=plants.cstr(), build=build_cstr_lmpc, panels=plants.cstr_panels,
    description="CSTR, unmeasured +10 % inlet-flow step, offset-free linear MPC (n_d = 3, Kalman filter)",
    title="Chemical reactor: linear MPC (offset-free)",
))
register(Experiment(
    name="cstr-lmpc-no-disturbance-model", plant=plants.cstr(), build=build_cstr_lmpc_no_disturbance_model,
    panels=plants.cstr_panels, in_comparison=False,
    description="CSTR, linear MPC without a disturbance model: the inlet-flow step leaves an offset",
    title="Chemical reactor: linear MPC without disturbance model",
))
register(Experiment(
    name="two_tanks-lmpc", plant=plants.two_tanks(), build=build_tanks_lmpc, panels=plants.two_tanks_panels,
    description="two tanks, nabla = 0.2, noise std 0.1, linear MPC on the nominal model at h2 = 4",
    title="Two tanks: linear MPC (linearized at h2 = 4)",
))
