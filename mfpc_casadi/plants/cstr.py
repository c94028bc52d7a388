"""The Pannocchia–Rawlings continuous stirred-tank reactor (paper Appendix A).

Time in minutes. States: concentration ``c`` (kmol/m^3), temperature ``T`` (K), level ``h`` (m).
Inputs: coolant temperature ``Tc`` (K) and outlet flow ``F`` (m^3/min). The inlet flow ``F0``
is a parameter: the paper's unmeasured disturbance is a +10 % step of it.
"""

from __future__ import annotations

import math

import casadi as ca

from mfpc_casadi.core.panels import Line, Panel, measured, reference
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.core.scenario import ParameterStep, Scenario
from mfpc_casadi.flatness.flat_system import FlatSystem

#: Published parameters (Pannocchia & Rawlings 2003; Rawlings, Mayne & Diehl, Example 1.11).
CSTR_PARAMS = {
    "F0": 0.1,  # inlet flow, m^3/min
    "T0": 350.0,  # inlet temperature, K
    "c0": 1.0,  # inlet concentration, kmol/m^3
    "r": 0.219,  # tank radius, m
    "k0": 7.2e10,  # pre-exponential factor, 1/min
    "EoverR": 8750.0,  # activation energy over gas constant, K
    "U": 54.94,  # heat transfer coefficient, kJ/(min m^2 K)
    "rho": 1000.0,  # density, kg/m^3
    "Cp": 0.239,  # heat capacity, kJ/(kg K)
    "dH": -5.0e4,  # heat of reaction, kJ/kmol
}

#: The paper's Appendix A prints r = Cp = 0.2149: typos. With them (c, T, h) = (0.878, 324.5,
#: 0.659) is *not* a steady state at Tc = 300 K, F = 0.1 (see tests/core/test_plant.py).
CSTR_PAPER_PRINTED_PARAMS = {**CSTR_PARAMS, "r": 0.2149, "Cp": 0.2149}

#: The operating point of the paper's experiments.
CSTR_INPUTS = {"Tc": 300.0, "F": 0.1}
CSTR_LEVEL = 0.659


def _cstr_ode(x, u, p):
    area = ca.pi * p.r**2
    rate = p.k0 * ca.exp(-p.EoverR / x.T) * x.c
    return {
        "c": p.F0 * (p.c0 - x.c) / (area * x.h) - rate,
        "T": p.F0 * (p.T0 - x.T) / (area * x.h) - p.dH / (p.rho * p.Cp) * rate
        + 2 * p.U / (p.r * p.rho * p.Cp) * (u.Tc - x.T),
        "h": (p.F0 - u.F) / area,
    }


def cstr(paper_printed_values: bool = False) -> Plant:
    """The CSTR with the published parameters (``r = 0.219``, ``Cp = 0.239``).

    Parameters
    ----------
    paper_printed_values : bool
        Use the values printed in the paper's appendix (``r = Cp = 0.2149``) instead; they are
        typos, kept to show what they change.

    Examples
    --------
    >>> from mfpc_casadi import plants
    >>> reactor = plants.cstr()
    >>> reactor.state_names, reactor.input_names
    (('c', 'T', 'h'), ('Tc', 'F'))
    """
    return Plant(
        name="cstr",
        states=["c", "T", "h"],
        inputs=["Tc", "F"],
        params=CSTR_PAPER_PRINTED_PARAMS if paper_printed_values else CSTR_PARAMS,
        ode=_cstr_ode,
        outputs=["c", "T", "h"],
        units={"time": "min", "c": "kmol/m^3", "T": "K", "h": "m", "Tc": "K", "F": "m^3/min"},
        bounds={"h": (0.0, float("inf")), "F": (0.0, float("inf"))},
        description="Pannocchia-Rawlings CSTR (paper Appendix A), time in minutes",
    )


def cstr_operating_point(plant: Plant | None = None) -> dict[str, float]:
    """The exact steady state at ``Tc = 300 K``, ``F = 0.1``, ``h = 0.659`` (states and inputs).

    Parameters
    ----------
    plant : Plant, optional
        The CSTR whose steady state it is (default :func:`cstr`, the paper's parameters).

    Examples
    --------
    >>> op = cstr_operating_point()
    >>> round(op["c"], 4), op["Tc"], op["F"]
    (0.8778, 300.0, 0.1)
    """
    plant = plant or cstr()
    return plant.steady_state(u=CSTR_INPUTS, fix={"h": CSTR_LEVEL}, guess={"c": 0.88, "T": 324.5})


def cstr_scenario(duration: float = 50.0, disturbance_time: float = 10.0, inlet_flow_step: float = 0.10) -> Scenario:
    """The paper's CSTR run: hold c and h at the operating point under an unmeasured F0 step.

    50 min, measurements every 0.1 min, control updates every 1 min, the inlet flow ``F0``
    steps by ``inlet_flow_step`` (relative, +10 %) at ``disturbance_time``.

    Parameters
    ----------
    duration : float
        Length of the run, min.
    disturbance_time : float
        When ``F0`` steps, min.
    inlet_flow_step : float
        The step, relative to the nominal ``F0`` (0.10 is +10 %).
    """
    op = cstr_operating_point()
    x0 = {k: op[k] for k in ("c", "T", "h")}
    return Scenario(
        duration=duration, sample_time=0.1, control_period=1.0,
        x0=x0, u0=dict(CSTR_INPUTS),
        setpoints={"c": x0["c"], "h": x0["h"]},
        disturbances=[ParameterStep("F0", disturbance_time, CSTR_PARAMS["F0"] * (1 + inlet_flow_step))],
        name="cstr-inlet-flow-step",
    )


#: The CSTR's flat outputs (relative degrees 2 and 1), paired with (Tc, F).
CSTR_FLAT_OUTPUTS = ("c", "h")


def cstr_flat_system() -> FlatSystem:
    """The CSTR's flat outputs (c, h), Newton solves started at the operating point."""
    return FlatSystem(cstr(), list(CSTR_FLAT_OUTPUTS), guess=cstr_operating_point())


def cstr_true_alpha() -> dict[str, float]:
    """The true ``d(dh/dt)/dF = -1/(pi r^2)`` of the level loop (``c`` has relative degree 2 in
    ``Tc``: its first-order ultra-local model has no true alpha, so it is checked with its own).

    The CSTR experiments pass it to their controllers, so the stability warning at ``reset``
    accounts for the level loop's gain error (``-5`` vs ``-6.64``)."""
    r = cstr().params["r"]
    return {"h": -1.0 / (math.pi * r**2)}


def cstr_panels(result, nominal: dict[str, str] | None = None, references: dict[str, str] | None = None) -> list[Panel]:
    """The paper's figure layout: Tc, F (with nominal controls if given); c, T, h with their
    set-points or references.

    Parameters
    ----------
    result : Result
        The run.
    nominal : mapping, optional
        Input -> the signal holding its nominal value (HEOL's u*).
    references : mapping, optional
        Output -> a reference-trajectory signal (default: the set-point).
    """
    nominal = nominal or {}
    references = references or {}

    def input_panel(u):
        lines = [Line(u, u, "-", "tab:blue")]
        if u in nominal:
            lines.append(reference(nominal[u], "nominal control"))
        return Panel(f"{u} ({result.units.get(u, '')})", tuple(lines))

    def output_panel(y):
        ref = references.get(y, f"{y}_sp")
        label = "reference trajectory" if y in references else "set-point"
        return Panel(f"{y} ({result.units.get(y, '')})", (measured(y), reference(ref, label)))

    return [input_panel("Tc"), input_panel("F"), output_panel("c"),
            Panel(f"T ({result.units.get('T', '')})", (measured("T"),)), output_panel("h")]
