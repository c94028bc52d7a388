"""The forced Van der Pol oscillator (the package's :func:`mfpc_casadi.plants.van_der_pol`), from its unstable origin.

``x' = v``, ``v' = mu (1 - x^2) v - x + b u`` with ``mu = 1``, ``b = 1``, ``|u| <= 5``; measured
output ``x``; time is dimensionless. The set-points are the values of the package's schedule
(:data:`mfpc_casadi.plants.van_der_pol.VAN_DER_POL_SCHEDULE`: 0 -> 1 -> -1 -> 0.5), one every 15
instead of 20 (a tuned loop settles in a few time units) to keep the run at 300 control moves.

Reference: B. van der Pol, "On relaxation-oscillations", Phil. Mag. 2 (1926) 978-992, the
unforced equation; the limit cycle of ``mu = 1`` has period 6.6633 and amplitude 2.0086 in ``x``
(e.g. the tables of M. Urabe, "Periodic solutions of van der Pol's equation with damping
coefficient lambda = 0 ~ 10", IRE Trans. Circuit Theory 7, 1960; the digits are the brief's and
the package's docstring's, recomputed by simulation in the reference test). At ``u = 0`` the
origin is the only steady state, with eigenvalues ``(mu +- sqrt(mu^2 - 4)) / 2`` (unstable for
``mu > 0``).

What it tests: a controller must first stabilize an unstable focus (every open-loop trajectory
goes to the limit cycle) and then track set-points through the nonlinear damping, with the input
bounded and ``mu`` off by half.
"""

from __future__ import annotations

from mfpc_casadi import plants
from mfpc_casadi.benchmarks.case import Benchmark
from mfpc_casadi.benchmarks.cases import register
from mfpc_casadi.core.scenario import InputBias

#: The unstable origin at rest (the only steady state at u = 0).
OPERATING_POINT = {"x": 0.0, "v": 0.0, "u": 0.0}

register(Benchmark(
    name="van_der_pol",
    title="Van der Pol oscillator",
    reference="van der Pol, Phil. Mag. 2, 1926; limit cycle of mu = 1: period 6.6633, amplitude 2.0086",
    model=plants.van_der_pol,
    operating_point=OPERATING_POINT,
    loops=[("x", "u")],
    setpoints={"x": [(0.0, 0.0), (15.0, 1.0), (30.0, -1.0), (45.0, 0.5)]},
    # 31 control moves per small-oscillation period 2 pi: design.tune_model_free finds no stable
    # model-free loop at a control period of 0.4 (sample time 0.05), it does at 0.2
    duration=60.0, quick_duration=30.0, sample_time=0.02, control_period=0.2,
    # a constant force of 10 % of the input range on the last set-point
    disturbance=InputBias("u", 52.0, 0.5),
    noise_std={"x": 0.01},
    mismatch={"mu -50 %": {"mu": 0.5}, "mu +50 %": {"mu": 1.5}},
    flat_outputs=["x"],
    what_it_tests="stabilizing an unstable focus inside a limit cycle, then tracking through nonlinear damping",
))
