"""The Van de Vusse CSTR (Chen, Kremling & Allgöwer 1995; Engell & Klatt): input multiplicity.

Reactions ``A -> B -> C`` and ``2 A -> D`` in a jacketed CSTR; time in hours, concentrations in
mol/l, temperatures in °C, ``k_i = k_i0 exp(-E_i / (theta + 273.15))`` (``E_i`` is ``E_i / R``, K)::

    cA'     = F/V (cA0 - cA) - k1 cA - k3 cA^2
    cB'     = -F/V cB + k1 cA - k2 cB
    theta'  = F/V (theta0 - theta) + kw AR / (rho cp VR) (thetaK - theta)
              - (k1 cA dH_AB + k2 cB dH_BC + k3 cA^2 dH_AD) / (rho cp)
    thetaK' = (QK + kw AR (theta - thetaK)) / (mK cpK)

Inputs: the dilution rate ``FV`` = F/V (1/h) and the heat ``QK`` (kJ/h) removed from the jacket
(negative: cooling); measured outputs ``cB`` and ``theta``.

Reference: H. Chen, A. Kremling, F. Allgöwer, "Nonlinear predictive control of a benchmark CSTR",
Proc. 3rd European Control Conference, Rome, 1995, Table 1 (the parameters below; the same as
S. Engell, K.-U. Klatt, "Nonlinear control of a non-minimum-phase CSTR", ACC 1993, and as
do-mpc's ``examples/CSTR/template_model.py``, which uses other units for the inputs) and the
operating point ``cA = 2.14 mol/l``, ``cB = 1.09 mol/l``, ``theta = 114.2 °C``,
``thetaK = 112.9 °C`` at ``F/V = 14.19 1/h``, ``QK = -1113.5 kJ/h``; the input ranges
``3 <= F/V <= 35 1/h``, ``-9000 <= QK <= 0 kJ/h`` are the constraints of their NMPC problem.
Chen et al. do not print a linearization; the reference test checks the steady state to the
printed digits and the linearization against python-control and finite differences of the
steady-state map.

What it tests: the yield of ``B`` has a maximum in ``F/V`` near the operating point (at fixed
``theta = 114.2 °C`` the maximum, ``cB = 1.0906 mol/l``, is at ``F/V = 14.74 1/h``), so the
static gain of ``cB`` with respect to ``F/V`` changes sign there: a set-point of ``cB`` above the maximum is unreachable, one below it
has two steady states, and a controller that assumes one gain sign is wrong on one side. On the
low-``F/V`` branch, the operating point's included, ``cB <- F/V`` is non-minimum phase (Engell &
Klatt's title): more dilution first lowers ``cB`` (the instantaneous gain is ``-cB``) and raises it
only later (the static gain is ``+1.3e-3 mol h / l``); the linearization has a right-half-plane
zero at ``1.29 1/h`` (``1.30 1/h`` for the 2 x 2 plant), which is gone on the high-``F/V`` branch.
"""

from __future__ import annotations

import casadi as ca

from mfpc_casadi.benchmarks.case import Benchmark
from mfpc_casadi.benchmarks.cases import register
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.core.scenario import ParameterStep

#: Chen, Kremling & Allgöwer (1995), Table 1.
VAN_DE_VUSSE_PARAMS = {
    "k10": 1.287e12,  # A -> B pre-exponential factor, 1/h
    "k20": 1.287e12,  # B -> C pre-exponential factor, 1/h
    "k30": 9.043e9,  # 2 A -> D pre-exponential factor, l/(mol h)
    "E1": 9758.3,  # activation energies over R, K
    "E2": 9758.3,
    "E3": 8560.0,
    "dH_AB": 4.2,  # heats of reaction, kJ/mol (negative: exothermic)
    "dH_BC": -11.0,
    "dH_AD": -41.85,
    "rho": 0.9342,  # density, kg/l
    "cp": 3.01,  # heat capacity, kJ/(kg K)
    "kw": 4032.0,  # jacket heat-transfer coefficient, kJ/(h m^2 K)
    "AR": 0.215,  # jacket area, m^2
    "VR": 10.0,  # reactor volume, l
    "mK": 5.0,  # coolant mass, kg
    "cpK": 2.0,  # coolant heat capacity, kJ/(kg K)
    "cA0": 5.1,  # feed concentration of A, mol/l
    "theta0": 104.9,  # feed temperature, °C
}

#: The published inputs of the operating point (Chen et al. 1995).
VAN_DE_VUSSE_INPUTS = {"FV": 14.19, "QK": -1113.5}


def _rates(theta, p):
    T = theta + 273.15
    return p.k10 * ca.exp(-p.E1 / T), p.k20 * ca.exp(-p.E2 / T), p.k30 * ca.exp(-p.E3 / T)


def _van_de_vusse_ode(x, u, p):
    k1, k2, k3 = _rates(x.theta, p)
    heat = (k1 * x.cA * p.dH_AB + k2 * x.cB * p.dH_BC + k3 * x.cA**2 * p.dH_AD) / (p.rho * p.cp)
    return {
        "cA": u.FV * (p.cA0 - x.cA) - k1 * x.cA - k3 * x.cA**2,
        "cB": -u.FV * x.cB + k1 * x.cA - k2 * x.cB,
        "theta": u.FV * (p.theta0 - x.theta) + p.kw * p.AR / (p.rho * p.cp * p.VR) * (x.thetaK - x.theta) - heat,
        "thetaK": (u.QK + p.kw * p.AR * (x.theta - x.thetaK)) / (p.mK * p.cpK),
    }


def van_de_vusse() -> Plant:
    """The Van de Vusse reactor with Chen et al.'s parameters (module docstring).

    Examples
    --------
    >>> from mfpc_casadi.benchmarks.cases.van_de_vusse import VAN_DE_VUSSE_INPUTS, van_de_vusse
    >>> plant = van_de_vusse()
    >>> ss = plant.steady_state(u=VAN_DE_VUSSE_INPUTS, guess={"cA": 2, "cB": 1, "theta": 110, "thetaK": 110})
    >>> [round(ss[k], 2) for k in ("cA", "cB")], [round(ss[k], 1) for k in ("theta", "thetaK")]
    ([2.14, 1.09], [114.2, 112.9])
    """
    return Plant(
        name="van_de_vusse",
        states=["cA", "cB", "theta", "thetaK"],
        inputs=["FV", "QK"],
        params=VAN_DE_VUSSE_PARAMS,
        ode=_van_de_vusse_ode,
        outputs=["cB", "theta"],
        units={"time": "h", "cA": "mol/l", "cB": "mol/l", "theta": "degC", "thetaK": "degC",
               "FV": "1/h", "QK": "kJ/h"},
        bounds={"FV": (3.0, 35.0), "QK": (-9000.0, 0.0), "cA": (0.0, 5.1), "cB": (0.0, 5.1),
                "theta": (0.0, 200.0), "thetaK": (0.0, 200.0)},
        description="Van de Vusse CSTR (Chen et al. 1995): the yield of B peaks in F/V",
    )


#: The published operating point, as the exact steady state at the published inputs.
OPERATING_POINT = van_de_vusse().steady_state(
    u=VAN_DE_VUSSE_INPUTS, guess={"cA": 2.14, "cB": 1.09, "theta": 114.2, "thetaK": 112.9})

register(Benchmark(
    name="van_de_vusse",
    title="Van de Vusse CSTR",
    reference="Chen, Kremling & Allgöwer, ECC 1995, Table 1 and the operating point; Engell & Klatt, ACC 1993",
    model=van_de_vusse,
    operating_point=OPERATING_POINT,
    # cB <- F/V, theta <- QK: the RGA at the operating point is diagonal to 1e-3
    # (tests/benchmarks/test_van_de_vusse.py): the heat drives the temperature, the residence time the yield.
    loops=[("cB", "FV"), ("theta", "QK")],
    # cB 1.09 -> 1.00 (a lower yield has two steady states: F/V = 7.82 and 27.78 1/h at 114.2 °C),
    # then theta 114.2 -> 110 °C; both of the size of Klatt & Engell's set-point changes.
    setpoints={"cB": [(0.0, OPERATING_POINT["cB"]), (0.1, 1.0)],
               "theta": [(0.0, OPERATING_POINT["theta"]), (0.5, 110.0)]},
    duration=1.2, quick_duration=0.6, sample_time=0.001, control_period=0.005,
    # A feed 5 K warmer: more heat to remove. (A feed-concentration drop to 4.5 mol/l, the low end of
    # do-mpc's range, would lower the largest yield below the set-point 1.0: the task would be infeasible;
    # a 5 K colder feed would need heating, QK > 0, at 114.2 °C.)
    disturbance=ParameterStep("theta0", 0.8, 109.9),
    noise_std={"cB": 0.005, "theta": 0.1},
    mismatch={"k10, k20 -10 %": {"k10": 0.9, "k20": 0.9}, "k10, k20 +10 %": {"k10": 1.1, "k20": 1.1},
              "dH_AD -20 %": {"dH_AD": 0.8}},
    not_flat="cB and theta both have relative degree 1 and are driven by F/V alone (QK reaches theta through "
             "thetaK, degree 2): the decoupling matrix is singular, FlatSystem refuses (cB, theta)",
    what_it_tests="input multiplicity and a right-half-plane zero: the static gain of the yield cB w.r.t. F/V "
                  "changes sign next to the operating point, and is opposite to its instantaneous gain there",
))
