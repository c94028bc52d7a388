"""The paper's two cascaded tanks (Appendix B; Schoukens et al.'s benchmark): the template of a case.

A case module defines the plant (here :func:`mfpc_casadi.plants.two_tanks`, elsewhere in the module
itself), its published operating point, and registers one :class:`Benchmark` per setting. Its
reference test is ``tests/benchmarks/test_two_tanks.py``.

Reference: M. Join, E. Delaleau, M. Fliess, "Model-free predictive control: introductory
algebraic calculations, and a comparison with HEOL and ANNs" (2025), Appendix B: ``s1 = s2 = 1``,
``k1 = 0.6``, ``k2 = 0.5``; at a steady state ``u = k2 sqrt(h2)`` and ``h1 = (k2 / k1)^2 h2``.
"""

from __future__ import annotations

from mfpc_casadi import plants
from mfpc_casadi.benchmarks.case import Benchmark
from mfpc_casadi.benchmarks.cases import register
from mfpc_casadi.core.scenario import InputBias

#: The operating point: h2 = 3 m (the paper's first set-point).
OPERATING_POINT = {"h1": 3.0 * (0.5 / 0.6) ** 2, "h2": 3.0, "u": 0.5 * 3.0 ** 0.5}

register(Benchmark(
    name="two_tanks",
    title="Two tanks (paper)",
    reference="Join, Delaleau & Fliess 2025, Appendix B (the paper's two tanks)",
    model=plants.two_tanks,
    operating_point=OPERATING_POINT,
    loops=[("h2", "u")],
    setpoints={"h2": [(0.0, 3.0), (60.0, 5.0), (160.0, 2.0)]},
    duration=240.0, quick_duration=120.0, sample_time=0.1, control_period=1.0,
    disturbance=InputBias("u", 200.0, -0.1),
    noise_std={"h2": 0.02},
    # the paper's perturbation nabla: k1 (1 + nabla), k2 (1 - nabla)
    mismatch={"nabla +0.2": {"k1": 1.2, "k2": 0.8}, "nabla -0.2": {"k1": 0.8, "k2": 1.2}},
    flat_outputs=["h2"],
    what_it_tests="a square-root nonlinearity whose gain doubles between the low and the high levels",
))
