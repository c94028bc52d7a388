"""Johansson's quadruple tank: a 2x2 coupled plant whose zero the valve split moves across the axis.

Levels ``h1 .. h4`` (cm), pump voltages ``v1, v2`` (V), time in seconds. Pump ``i`` sends the
fraction ``gamma_i`` of its flow ``k_i v_i`` (cm^3/s) to a lower tank (``h1``, ``h2``) and the rest
to the upper tank across (``h4``, ``h3``), which drains into the lower tank below it (Eq. (1)):

``A1 h1' = -a1 sqrt(2 g h1) + a3 sqrt(2 g h3) + gamma1 k1 v1``
``A2 h2' = -a2 sqrt(2 g h2) + a4 sqrt(2 g h4) + gamma2 k2 v2``
``A3 h3' = -a3 sqrt(2 g h3) + (1 - gamma2) k2 v2``
``A4 h4' = -a4 sqrt(2 g h4) + (1 - gamma1) k1 v1``

measured ``h1, h2`` (the lower tanks). Linearized, tank ``i`` has the time constant
``T_i = (A_i / a_i) sqrt(2 h_i / g)`` (Eq. (2)); the relative gain of the diagonal pairing is
``lambda = gamma1 gamma2 / (gamma1 + gamma2 - 1)`` and the transmission zeros solve
``(1 + s T3)(1 + s T4) = (1 - gamma1)(1 - gamma2) / (gamma1 gamma2)``: both in the left half-plane
when ``gamma1 + gamma2 > 1`` (P-, minimum phase), one in the right half-plane when it is < 1
(P+, non-minimum phase).

Reference: K. H. Johansson, "The quadruple-tank process: a multivariable laboratory process with
an adjustable zero", IEEE Trans. Control Syst. Technol. 8(3):456-465, 2000. Table I:
``A1 = A3 = 28 cm^2``, ``A2 = A4 = 32 cm^2``, ``a1 = a3 = 0.071 cm^2``, ``a2 = a4 = 0.057 cm^2``,
``g = 981 cm/s^2``. Table II, P- / P+: ``v = 3.00, 3.00 / 3.15, 3.15 V``,
``k = 3.33, 3.35 / 3.14, 3.29 cm^3/(V s)``, ``gamma = 0.70, 0.60 / 0.43, 0.34``, levels
``h1..h4 = 12.4, 12.7, 1.8, 1.4 / 12.6, 13.0, 4.8, 4.9 cm``, ``T = 62, 90, 23, 30 / 63, 91, 39, 56 s``.
The table's levels were measured; the model's steady state at the table's voltages (module
constants ``OPERATING_POINTS``) is within 0.2 cm of them (``h3`` of P-: 1.63 against 1.8), which
the reference test checks. Its test: ``tests/benchmarks/test_quadruple_tank.py``.

Examples
--------
>>> point = operating_point("minimum_phase")
>>> round(point["h1"], 2), round(point["h4"], 2)
(12.26, 1.41)
>>> [round(t) for t in time_constants(point)]
[62, 91, 23, 30]
"""

from __future__ import annotations

import math

import casadi as ca

from mfpc_casadi.benchmarks.case import Benchmark
from mfpc_casadi.benchmarks.cases import register
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.core.scenario import InputBias

#: Gravity (cm/s^2), Table I.
G = 981.0
#: Tank cross-sections (cm^2), Table I.
AREAS = {"A1": 28.0, "A2": 32.0, "A3": 28.0, "A4": 32.0}
#: Outlet hole cross-sections (cm^2), Table I.
OUTLETS = {"a1": 0.071, "a2": 0.057, "a3": 0.071, "a4": 0.057}
#: Table II's two settings: pump gains, valve splits and the operating voltages.
SETTINGS = {
    "minimum_phase": {"k1": 3.33, "k2": 3.35, "gamma1": 0.70, "gamma2": 0.60, "v": (3.0, 3.0)},
    "non_minimum_phase": {"k1": 3.14, "k2": 3.29, "gamma1": 0.43, "gamma2": 0.34, "v": (3.15, 3.15)},
}


def _flow(a, h):
    # an empty tank has no outflow (not NaN from the square root of a slightly negative level)
    return a * ca.sqrt(2 * G * ca.fmax(h, 0.0))


def _ode(x, u, p):
    return {
        "h1": (-_flow(p.a1, x.h1) + _flow(p.a3, x.h3) + p.gamma1 * p.k1 * u.v1) / p.A1,
        "h2": (-_flow(p.a2, x.h2) + _flow(p.a4, x.h4) + p.gamma2 * p.k2 * u.v2) / p.A2,
        "h3": (-_flow(p.a3, x.h3) + (1 - p.gamma2) * p.k2 * u.v2) / p.A3,
        "h4": (-_flow(p.a4, x.h4) + (1 - p.gamma1) * p.k1 * u.v1) / p.A4,
    }


def quadruple_tank(setting: str = "non_minimum_phase", **params: float) -> Plant:
    """The quadruple tank of Table II's ``setting`` (``"minimum_phase"``, P-, or
    ``"non_minimum_phase"``, P+), with ``params`` overriding Table I/II's values.

    Examples
    --------
    >>> quadruple_tank("minimum_phase").params["gamma1"]
    0.7
    """
    if setting not in SETTINGS:
        raise ValueError(f"quadruple_tank setting {setting!r}: use one of {sorted(SETTINGS)}")
    s = SETTINGS[setting]
    p = {**AREAS, **OUTLETS, **{k: s[k] for k in ("k1", "k2", "gamma1", "gamma2")}, **params}
    # the pumps take 0..10 V; the lab tanks are about 20 cm high, 30 cm is a generous ceiling
    return Plant(name=f"quadruple_tank_{setting}", states=["h1", "h2", "h3", "h4"], inputs=["v1", "v2"],
                 params=p, ode=_ode, outputs=["h1", "h2"],
                 units={"time": "s", **{f"h{i}": "cm" for i in range(1, 5)}, "v1": "V", "v2": "V"},
                 bounds={**{f"h{i}": (0.0, 30.0) for i in range(1, 5)}, "v1": (0.0, 10.0), "v2": (0.0, 10.0)})


def quadruple_tank_mp() -> Plant:
    """The minimum-phase setting P- (the benchmark ``quadruple_tank_mp``)."""
    return quadruple_tank("minimum_phase")


def quadruple_tank_nmp() -> Plant:
    """The non-minimum-phase setting P+ (the benchmark ``quadruple_tank_nmp``)."""
    return quadruple_tank("non_minimum_phase")


def operating_point(setting: str = "non_minimum_phase", v=None) -> dict[str, float]:
    """The steady state at the pump voltages ``v`` (default Table II's), in closed form: each tank's
    outflow ``a_i sqrt(2 g h_i)`` equals its inflow."""
    s = SETTINGS[setting]
    v1, v2 = s["v"] if v is None else v
    g1, g2, k1, k2 = s["gamma1"], s["gamma2"], s["k1"], s["k2"]

    def level(outflow, a):
        return (outflow / a) ** 2 / (2 * G)

    q3, q4 = (1 - g2) * k2 * v2, (1 - g1) * k1 * v1
    return {"h1": level(g1 * k1 * v1 + q3, OUTLETS["a1"]), "h2": level(g2 * k2 * v2 + q4, OUTLETS["a2"]),
            "h3": level(q3, OUTLETS["a3"]), "h4": level(q4, OUTLETS["a4"]), "v1": v1, "v2": v2}


def time_constants(point: dict[str, float]) -> list[float]:
    """``T_i = (A_i / a_i) sqrt(2 h_i / g)`` (s), Eq. (2), at the levels of ``point``."""
    return [AREAS[f"A{i}"] / OUTLETS[f"a{i}"] * math.sqrt(2 * point[f"h{i}"] / G) for i in range(1, 5)]


#: The model's steady states at Table II's voltages, per setting.
OPERATING_POINTS = {setting: operating_point(setting) for setting in SETTINGS}

_NOT_FLAT = ("h1 and h2 have relative degree 1 each (2 of 4 states): the upper tanks h3, h4 are their zero "
             "dynamics (with the transmission zeros as poles), so the plant is not flat in the measured levels")
# the valve split is the P-/P+ knob: a 10 % error in it moves the zero and the RGA; the outlets
# (scale, a clogged hole) change every time constant and gain
_MISMATCH = {"gamma -10 %": {"gamma1": 0.9, "gamma2": 0.9}, "gamma +10 %": {"gamma1": 1.1, "gamma2": 1.1},
             "a1, a2 -10 %": {"a1": 0.9, "a2": 0.9}}
_NOISE = {"h1": 0.05, "h2": 0.05}  # cm: a pressure level sensor's noise
_REFERENCE = "Johansson, IEEE TCST 8(3):456-465, 2000, Tables I and II ({})"

_MP = OPERATING_POINTS["minimum_phase"]
register(Benchmark(
    name="quadruple_tank_mp",
    title="Quadruple tank, minimum phase (P-)",
    reference=_REFERENCE.format("P-"),
    model=quadruple_tank_mp,
    operating_point=_MP,
    # lambda_11 = 1.4 (Table II's gammas): the diagonal pairing, each lower tank on the pump that
    # fills it most (gamma_i > 0.5)
    loops=[("h1", "v1"), ("h2", "v2")],
    # Johansson's experiments step one level by a few cm while the other is held
    setpoints={"h1": [(0.0, _MP["h1"]), (50.0, _MP["h1"] + 2.0)], "h2": [(0.0, _MP["h2"]), (600.0, _MP["h2"] + 2.0)]},
    duration=1200.0, quick_duration=500.0, sample_time=1.0, control_period=5.0,
    disturbance=InputBias("v1", 900.0, -0.3),  # pump 1 delivers 10 % less than asked (wear)
    noise_std=_NOISE,
    mismatch=_MISMATCH,
    not_flat=_NOT_FLAT,
    what_it_tests="a coupled 2x2 plant with a favourable pairing (lambda = 1.4) and square-root level "
                  "nonlinearities: decentralized control should do well",
))

_NMP = OPERATING_POINTS["non_minimum_phase"]
register(Benchmark(
    name="quadruple_tank_nmp",
    title="Quadruple tank, non-minimum phase (P+)",
    reference=_REFERENCE.format("P+"),
    model=quadruple_tank_nmp,
    operating_point=_NMP,
    # lambda_11 = -0.64 < 0 (Table II's gammas): the diagonal pairing would close a loop whose
    # gain changes sign when the other loop closes, so a practitioner pairs off-diagonal, each lower
    # tank on the pump that fills the upper tank above it (lambda = 1.64)
    loops=[("h1", "v2"), ("h2", "v1")],
    # the right half-plane zero (about 0.013 1/s) limits the bandwidth: slower steps than P-
    setpoints={"h1": [(0.0, _NMP["h1"]), (100.0, _NMP["h1"] + 2.0)],
               "h2": [(0.0, _NMP["h2"]), (1000.0, _NMP["h2"] + 2.0)]},
    duration=2000.0, quick_duration=900.0, sample_time=1.0, control_period=10.0,
    disturbance=InputBias("v1", 1500.0, -0.3),
    noise_std=_NOISE,
    mismatch=_MISMATCH,
    not_flat=_NOT_FLAT,
    what_it_tests="a multivariable right half-plane zero: any pairing is slow, and the valve split's "
                  "mismatch moves the zero",
))
