"""Nonlinear MPC (collocation + IPOPT) on the paper's two plants: the full-model reference.

``cstr-nmpc``: horizon 20 control periods of 1 min, Radau degree 3, offset-free with input
disturbance on F and output disturbances on c and T (n_d = n_y = 3; an output disturbance on
the integrating level h would not be detectable). ``cstr-nmpc-no-disturbance-model``: the same
without it; the unmeasured inlet-flow step leaves an offset (the textbook result).
``cstr-nmpc-multistage``: ``cstr-nmpc`` with a scenario tree on the heat of reaction (0.8, 1 and
1.2 times the model's dH, robust horizon 1; :mod:`mfpc_casadi.controllers.multistage`).
``two_tanks-nmpc``: the nominal model (``two_tanks()``) controls the nabla = 0.2, noisy tanks.
``cstr-nmpc-rti``, ``two_tanks-nmpc-rti``: the same NMPCs solved by real-time iteration
(:mod:`mfpc_casadi.controllers.rti`), with the fewest SQP iterations per step whose IAE is within
5 % of the IPOPT NMPC's on every output.
"""

from __future__ import annotations

import dataclasses

from mfpc_casadi import plants
from mfpc_casadi.controllers.mpc_common import DisturbanceModel
from mfpc_casadi.controllers.nmpc import NMPC, NMPCSettings
from mfpc_casadi.reproduce.experiments import Experiment, register

#: CSTR tuning. Weights scaled by the size of a tolerable deviation (c, h: 0.01; Tc: 10 K;
#: F: 0.1 m^3/min). The EKF trusts the noise-free measurements (std 1e-3 on c and h, 1e-2 K)
#: and lets the disturbances walk by 1e-3 (1e-2 for the one on T) per 0.1-min sample.
#: No set-point preview, as for every shipped MPC: the model-free controllers it is compared with
#: see only the present set-point (the CSTR's set-points are constant, so the run is the same).
CSTR_NMPC = NMPCSettings(
    n_horizon=20, Q=[1e4, 0.0, 1e4], R=[1e-2, 1e2], scheme="radau", degree=3,
    disturbance_model=DisturbanceModel(inputs=("F",), outputs=("c", "T")),
    process_noise_std=[1e-4, 1e-2, 1e-4], disturbance_noise_std=[1e-3, 1e-3, 1e-2],
    measurement_noise_std=[1e-3, 1e-2, 1e-3], preview=False,
)

#: Two-tank tuning (time in s). Control period 1 s (not the 0.1-s sampling): the tanks' time
#: constants are 5-7 s, so 1 s resolves them, and a 400-s run then takes 400 IPOPT solves
#: (~2 s) instead of 4000 (~15 s). Horizon 30 s. The EKF runs at the 0.1-s sampling with the
#: scenario's noise (std 0.1) and a wide initial spread (0.1), since the true tanks start off
#: their equilibrium (the run starts at the nominal steady state). A minimum inflow of
#: 0.02 m^3/s: with u = 0 during the 5 -> 2 m step the true tank 1 (k1 20 % higher than the
#: model's) runs dry, and the engine's fixed-step RK4 then overshoots h1 to about -2.5e-6 (the
#: sqrt outflow has an infinite slope at 0). The disturbance model is chosen automatically (an
#: input disturbance on u).
#: No set-point preview: the model-free controllers it is compared with see only the present
#: set-point, and with preview the NMPC leaves each set-point ~5 s before the step.
#: A lower bound of 0.05 m on the *predicted* h1: a plan that empties tank 1 puts the collocation
#: points on the square root's infinite slope at 0, and IPOPT stops with Invalid_Number_Detected.
#: Without it, a model whose tank 1 drains faster than the nominal one (nabla = -0.3, or the
#: fitted grey-box model) failed 29-100 of 400 solves in the 5 -> 2 m step (IAE 372 instead of
#: 151 at nabla = -0.3); at nabla = 0.2 the run is unchanged.
TANKS_NMPC = NMPCSettings(
    n_horizon=30, Q=1.0, R=1.0, disturbance_model="auto", preview=False,
    process_noise_std=1e-3, disturbance_noise_std=1e-3, measurement_noise_std=0.1, initial_std=0.1,
    input_bounds={"u": (0.02, float("inf"))}, state_bounds={"h1": (0.05, float("inf"))},
)

#: The two-tank NMPC's control period, s.
TANKS_CONTROL_PERIOD = 1.0


#: SQP iterations per step of ``cstr-nmpc-rti``: the fewest whose IAE is within 5 % of
#: ``cstr-nmpc``'s on every output (seed 0; IAE ratio RTI / IPOPT, c and h):
#:
#: ========== ======= =======
#: iterations   c       h
#: ========== ======= =======
#: 1          1.051   0.953
#: 2          1.013   0.953
#: 3          1.013   0.953
#: ========== ======= =======
#:
#: One iteration lags after the abrupt inlet-flow step (the linearization point is the plan made
#: before it); the level does better than IPOPT's collocation by a hair (the multiple-shooting
#: cost weighs the interval ends, collocation its Radau points).
CSTR_RTI_ITERATIONS = 2

#: SQP iterations per step of ``two_tanks-nmpc-rti`` (same rule; IAE ratio on h2: 1 iteration
#: 0.998, 2: 1.000, 3: 1.000, 4: 1.000): the set-point steps are smooth enough for one.
TANKS_RTI_ITERATIONS = 1


def build_cstr_nmpc():
    """Offset-free NMPC on the nominal CSTR model against the unmeasured F0 step."""
    return plants.cstr(), NMPC(CSTR_NMPC), plants.cstr_scenario()


def build_cstr_nmpc_no_disturbance_model():
    """The same NMPC without the disturbance model (nominal EKF and targets)."""
    settings = dataclasses.replace(CSTR_NMPC, disturbance_model=None)
    return plants.cstr(), NMPC(settings), plants.cstr_scenario()


#: The heat of reaction's values in ``cstr-nmpc-multistage``'s scenario tree: the model's, +-20 %.
CSTR_DH_TREE = {"dH": [plants.CSTR_PARAMS["dH"] * f for f in (0.8, 1.0, 1.2)]}


def build_cstr_nmpc_multistage():
    """The CSTR NMPC with a scenario tree on dH (robust horizon 1): multi-stage robust NMPC."""
    return plants.cstr(), NMPC(dataclasses.replace(CSTR_NMPC, uncertainty=CSTR_DH_TREE)), plants.cstr_scenario()


def build_tanks_nmpc():
    """The nominal tank model (nabla = 0) in the NMPC, the nabla = 0.2 tanks in the simulation."""
    return plants.two_tanks(), NMPC(TANKS_NMPC), plants.two_tanks_scenario(control_period=TANKS_CONTROL_PERIOD)


def build_cstr_nmpc_rti():
    """``cstr-nmpc``'s NMPC (weights, horizon, estimator, scenario) solved by real-time iteration."""
    settings = dataclasses.replace(CSTR_NMPC, method="rti", max_iterations=CSTR_RTI_ITERATIONS)
    return plants.cstr(), NMPC(settings), plants.cstr_scenario()


def build_tanks_nmpc_rti():
    """``two_tanks-nmpc``'s NMPC solved by real-time iteration."""
    settings = dataclasses.replace(TANKS_NMPC, method="rti", max_iterations=TANKS_RTI_ITERATIONS)
    return plants.two_tanks(), NMPC(settings), plants.two_tanks_scenario(control_period=TANKS_CONTROL_PERIOD)


register(Experiment(
    name="cstr-nmpc", plant=plants.cstr(), build=build_cstr_nmpc, panels=plants.cstr_panels,
    description="CSTR, unmeasured +10 % inlet-flow step, offset-free NMPC (Radau 3, horizon 20 min, EKF, n_d = 3)",
    title="Chemical reactor: nonlinear MPC (offset-free)",
))
register(Experiment(
    name="cstr-nmpc-no-disturbance-model", plant=plants.cstr(), build=build_cstr_nmpc_no_disturbance_model,
    panels=plants.cstr_panels, in_comparison=False,
    description="CSTR, NMPC without a disturbance model: the inlet-flow step leaves an offset",
    title="Chemical reactor: nonlinear MPC without disturbance model",
))
register(Experiment(
    name="cstr-nmpc-multistage", plant=plants.cstr(), build=build_cstr_nmpc_multistage,
    panels=plants.cstr_panels, in_comparison=False,
    description="CSTR, the offset-free NMPC with a scenario tree on the heat of reaction (0.8, 1, 1.2 x dH)",
    title="Chemical reactor: multi-stage robust NMPC",
))
register(Experiment(
    name="two_tanks-nmpc", plant=plants.two_tanks(), build=build_tanks_nmpc, panels=plants.two_tanks_panels,
    description="two tanks, nabla = 0.2, noise std 0.1, NMPC on the nominal model (1-s control period)",
    title="Two tanks: nonlinear MPC (nominal model)",
))
register(Experiment(
    name="cstr-nmpc-rti", plant=plants.cstr(), build=build_cstr_nmpc_rti, panels=plants.cstr_panels,
    description="CSTR, the offset-free cstr-nmpc solved by real-time iteration (2 Gauss-Newton SQP "
                "iterations per step on multiple shooting, compiled QP data, qrqp)",
    title="Chemical reactor: real-time-iteration NMPC (offset-free)",
))
register(Experiment(
    name="two_tanks-nmpc-rti", plant=plants.two_tanks(), build=build_tanks_nmpc_rti, panels=plants.two_tanks_panels,
    description="two tanks, two_tanks-nmpc solved by real-time iteration (1 Gauss-Newton SQP iteration per step)",
    title="Two tanks: real-time-iteration NMPC (nominal model)",
))
