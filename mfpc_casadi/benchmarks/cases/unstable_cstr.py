"""The dimensionless exothermic CSTR of Uppal, Ray & Poore, run at its open-loop unstable steady state.

A first-order irreversible exothermic reaction in a cooled CSTR, in dimensionless form::

    x1' = -x1 + Da (1 - x1) exp(x2 / (1 + x2 / gamma))
    x2' = -x2 + B Da (1 - x1) exp(x2 / (1 + x2 / gamma)) - beta (x2 - u)

``x1`` is the conversion, ``x2`` the dimensionless reactor temperature, ``u`` the dimensionless
coolant (jacket) temperature and time is in residence times. Only the temperature ``x2`` is
measured, as on a plant (a thermocouple; the conversion needs an analyser).

Reference: A. Uppal, W. H. Ray, A. B. Poore, "On the dynamic behavior of continuous stirred tank
reactors", Chem. Eng. Sci. 29 (1974) 967-985; B. W. Bequette, *Process Control: Modeling, Design
and Simulation*, Prentice Hall, 2003, its CSTR module (chapter and table not checked here): ``Da = 0.072``,
``gamma = 20``, ``B = 8``, ``beta = 0.3``; at ``u = 0`` three steady states, ``(x1, x2) =
(0.1440, 0.8860)`` (stable), ``(0.4472, 2.7517)`` (unstable) and ``(0.7646, 4.7050)`` (stable).
These digits are the lead's recollection of Bequette's table, not read from the book here; the
reference test derives them by hand: at a steady state ``x1 = (1 + beta) x2 / B`` (the two
balances combined), which leaves one scalar equation in ``x2`` with three roots.

What it tests: operation at the middle steady state, a saddle (eigenvalues about ``+0.49`` and
``-0.84``): the open loop runs away to the low or the high state, the static gain from ``u`` to
``x2`` there is negative (-1.31) although the instantaneous effect is positive, so a controller
must stabilize before it can track.
"""

from __future__ import annotations

import casadi as ca

from mfpc_casadi.benchmarks.case import Benchmark
from mfpc_casadi.benchmarks.cases import register
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.core.scenario import InputBias

#: Uppal, Ray & Poore (1974); Bequette (2003).
UNSTABLE_CSTR_PARAMS = {"Da": 0.072, "gamma": 20.0, "B": 8.0, "beta": 0.3}


def _unstable_cstr_ode(x, u, p):
    rate = p.Da * (1 - x.x1) * ca.exp(x.x2 / (1 + x.x2 / p.gamma))
    return {"x1": -x.x1 + rate, "x2": -x.x2 + p.B * rate - p.beta * (x.x2 - u.u)}


def unstable_cstr() -> Plant:
    """The dimensionless exothermic CSTR (module docstring); measured output ``x2``.

    Examples
    --------
    >>> from mfpc_casadi.benchmarks.cases.unstable_cstr import unstable_cstr
    >>> ss = unstable_cstr().steady_state(u={"u": 0.0}, guess={"x1": 0.45, "x2": 2.75})
    >>> round(ss["x1"], 4), round(ss["x2"], 4)
    (0.4472, 2.7517)
    """
    return Plant(
        name="unstable_cstr",
        states=["x1", "x2"],
        inputs=["u"],
        params=UNSTABLE_CSTR_PARAMS,
        ode=_unstable_cstr_ode,
        outputs=["x2"],
        units={"time": "-", "x1": "-", "x2": "-", "u": "-"},
        # the coolant temperature within +-2 (about +-35 K at a 350 K feed with gamma = 20)
        bounds={"u": (-2.0, 2.0), "x1": (0.0, 1.0)},
        description="exothermic CSTR (Uppal, Ray & Poore 1974) at its unstable middle steady state",
    )


#: The middle (unstable) steady state at u = 0, exact.
OPERATING_POINT = unstable_cstr().steady_state(u={"u": 0.0}, guess={"x1": 0.45, "x2": 2.75})

register(Benchmark(
    name="unstable_cstr",
    title="Open-loop unstable CSTR",
    reference="Uppal, Ray & Poore, Chem. Eng. Sci. 29, 1974; Bequette, Process Control (2003), the CSTR module",
    model=unstable_cstr,
    operating_point=OPERATING_POINT,
    # one measured output, one input: the temperature by the coolant
    loops=[("x2", "u")],
    # +-0.25 in x2 (about +-4 K): close enough to the middle state for its saddle to dominate
    setpoints={"x2": [(0.0, OPERATING_POINT["x2"]), (5.0, 3.0), (25.0, 2.5)]},
    duration=50.0, quick_duration=30.0, sample_time=0.05, control_period=0.25,
    disturbance=InputBias("u", 40.0, 0.1),
    noise_std={"x2": 0.01},
    mismatch={"Da -10 %": {"Da": 0.9}, "Da +10 %": {"Da": 1.1}, "B -10 %": {"B": 0.9}, "B +10 %": {"B": 1.1}},
    # The task controls the measured temperature; the flat output is the unmeasured conversion x1.
    not_flat="x2 has relative degree 1 in 2 states (x1, the conversion, is the flat output, of degree 2, "
             "and is not measured): the zero dynamics of x1 make x2 not flat",
    what_it_tests="an open-loop unstable operating point (a saddle between two stable steady states) "
                  "with a negative static gain and a positive instantaneous one",
))
