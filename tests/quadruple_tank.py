"""Johansson's quadruple tank (IEEE TCST 8(3), 2000), a 2x2 coupled plant of the tests' own.

Levels ``h1 .. h4`` (cm), pump voltages ``v1, v2`` (V), time in seconds. Pump ``i`` sends the
fraction ``gamma_i`` of its flow ``k_i v_i`` to a lower tank (``h1``, ``h2``) and the rest to the
upper tank across (``h4``, ``h3``), which drains into the lower tank below it:

``A1 h1' = -a1 sqrt(2 g h1) + a3 sqrt(2 g h3) + gamma1 k1 v1``
``A2 h2' = -a2 sqrt(2 g h2) + a4 sqrt(2 g h4) + gamma2 k2 v2``
``A3 h3' = -a3 sqrt(2 g h3) + (1 - gamma2) k2 v2``
``A4 h4' = -a4 sqrt(2 g h4) + (1 - gamma1) k1 v1``

measured ``h1, h2``. Setting ``"minimum_phase"`` (P-: gamma 0.70, 0.60) and
``"non_minimum_phase"`` (P+: gamma 0.43, 0.34, lambda_11 = -0.64), the paper's Table I/II.
"""

from __future__ import annotations

import math

import casadi as ca

import mfpc_casadi as mc

G = 981.0  # cm/s^2
AREAS = {"A1": 28.0, "A2": 32.0, "A3": 28.0, "A4": 32.0}
OUTLETS = {"a1": 0.071, "a2": 0.057, "a3": 0.071, "a4": 0.057}
SETTINGS = {
    "minimum_phase": {"k1": 3.33, "k2": 3.35, "gamma1": 0.70, "gamma2": 0.60, "v": (3.0, 3.0)},
    "non_minimum_phase": {"k1": 3.14, "k2": 3.29, "gamma1": 0.43, "gamma2": 0.34, "v": (3.15, 3.15)},
}


def _flow(p, a, h):
    # an empty tank has no outflow (not NaN from the square root of a slightly negative level)
    return a * ca.sqrt(2 * G * ca.fmax(h, 0.0))


def _ode(x, u, p):
    return {
        "h1": (-_flow(p, p.a1, x.h1) + _flow(p, p.a3, x.h3) + p.gamma1 * p.k1 * u.v1) / p.A1,
        "h2": (-_flow(p, p.a2, x.h2) + _flow(p, p.a4, x.h4) + p.gamma2 * p.k2 * u.v2) / p.A2,
        "h3": (-_flow(p, p.a3, x.h3) + (1 - p.gamma2) * p.k2 * u.v2) / p.A3,
        "h4": (-_flow(p, p.a4, x.h4) + (1 - p.gamma1) * p.k1 * u.v1) / p.A4,
    }


def quadruple_tank(setting: str = "non_minimum_phase", **params: float) -> mc.Plant:
    s = SETTINGS[setting]
    p = {**AREAS, **OUTLETS, **{k: s[k] for k in ("k1", "k2", "gamma1", "gamma2")}, **params}
    return mc.Plant(name=f"quadruple_tank_{setting}", states=["h1", "h2", "h3", "h4"], inputs=["v1", "v2"],
                    params=p, ode=_ode, outputs=["h1", "h2"],
                    units={"time": "s", **{f"h{i}": "cm" for i in range(1, 5)}, "v1": "V", "v2": "V"},
                    bounds={**{f"h{i}": (0.0, 30.0) for i in range(1, 5)}, "v1": (0.0, 10.0), "v2": (0.0, 10.0)})


def operating_point(setting: str = "non_minimum_phase", v=None) -> dict[str, float]:
    """The steady state at the pump voltages ``v``, in closed form (levels from the outflows)."""
    s = SETTINGS[setting]
    v1, v2 = s["v"] if v is None else v
    g1, g2, k1, k2 = s["gamma1"], s["gamma2"], s["k1"], s["k2"]

    def level(outflow, a):  # a sqrt(2 g h) = outflow
        return (outflow / a) ** 2 / (2 * G)

    q3, q4 = (1 - g2) * k2 * v2, (1 - g1) * k1 * v1
    return {"h1": level(g1 * k1 * v1 + q3, OUTLETS["a1"]), "h2": level(g2 * k2 * v2 + q4, OUTLETS["a2"]),
            "h3": level(q3, OUTLETS["a3"]), "h4": level(q4, OUTLETS["a4"]), "v1": v1, "v2": v2}


def time_constants(point: dict[str, float]) -> list[float]:
    """``T_i = (A_i / a_i) sqrt(2 h_i / g)``, the paper's Eq. (2)."""
    return [AREAS[f"A{i}"] / OUTLETS[f"a{i}"] * math.sqrt(2 * point[f"h{i}"] / G) for i in range(1, 5)]
