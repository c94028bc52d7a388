"""The paper's CSTR (Appendix A; Pannocchia & Rawlings 2003): concentration and level, two inputs.

Reference: G. Pannocchia, J. B. Rawlings, "Disturbance models for offset-free model-predictive
control", AIChE J. 49(2), 2003; J. B. Rawlings, D. Q. Mayne, M. M. Diehl, *Model Predictive
Control*, 2nd ed., Example 1.11: at ``Tc = 300 K``, ``F = 0.1 m^3/min`` the steady state is
``c = 0.878 kmol/m^3``, ``T = 324.5 K``, ``h = 0.659 m``. Its test is ``tests/benchmarks/test_cstr.py``.
"""

from __future__ import annotations

from mfpc_casadi import plants
from mfpc_casadi.benchmarks.case import Benchmark
from mfpc_casadi.benchmarks.cases import register
from mfpc_casadi.core.scenario import ParameterStep

#: The published operating point (the exact steady state at Tc = 300 K, F = 0.1, h = 0.659).
OPERATING_POINT = plants.cstr_operating_point()

register(Benchmark(
    name="cstr",
    title="CSTR (paper)",
    reference="Pannocchia & Rawlings, AIChE J. 49(2), 2003; Rawlings, Mayne & Diehl, MPC, Example 1.11",
    model=plants.cstr,
    operating_point=OPERATING_POINT,
    loops=[("c", "Tc"), ("h", "F")],
    setpoints={"c": [(0.0, OPERATING_POINT["c"]), (5.0, OPERATING_POINT["c"] - 0.02)],
               "h": [(0.0, OPERATING_POINT["h"])]},
    duration=40.0, quick_duration=25.0, sample_time=0.1, control_period=1.0,
    disturbance=ParameterStep("F0", 15.0, 0.11),
    noise_std={"c": 1e-3, "T": 0.1, "h": 1e-3},
    mismatch={"k0, dH -20 %": {"k0": 0.8, "dH": 0.8}, "k0, dH +20 %": {"k0": 1.2, "dH": 1.2}},
    flat_outputs=["c", "h"],
    what_it_tests="an exothermic reaction whose concentration answers the coolant with relative degree 2, "
                  "an integrating level, and an unmeasured inlet-flow step",
))
