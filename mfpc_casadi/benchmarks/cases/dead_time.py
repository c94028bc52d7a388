"""A lag-dominated plant with a long apparent dead time: Åström & Hägglund's ``1/(s + 1)^8``.

A chain of eight equal first-order lags of time constant ``tau`` and static gain ``K``::

    x1' = (K u - x1) / tau,   x_i' = (x_{i-1} - x_i) / tau  (i = 2..8),   y = x8

so ``Y(s) / U(s) = K / (tau s + 1)^8``. Time is in units of the nominal ``tau = 1``; ``u`` is a
valve opening in ``[0, 1]`` and ``y`` the process value in the same normalized unit (``K = 1``).

Reference: K. J. Åström, T. Hägglund, "Benchmark systems for PID control", IFAC Workshop on
Digital Control: Past, Present and Future of PID Control (PID'00), Terrassa, 2000, the family
``P(s) = 1/(s + 1)^n``, here ``n = 8``; also K. J. Åström, T. Hägglund, *Advanced PID Control*,
ISA, 2006, Chapter 7. The numbers of its reference test are derived by hand, not read from those
texts here (their printed ultimate gain and period could not be checked): the phase of
``(j w + 1)^-8`` is ``-pi`` at ``w_u = tan(pi / 8) = 0.4142``, so ``T_u = 2 pi / w_u = 15.17`` and
``K_u = (1 + w_u^2)^4 = 1.884``; the unit step response is the Erlang-8 distribution function,
``y(t) = P(8, t / tau)``, with 63.2 % reached at ``t = 8.64 tau`` (the ``1 - 1/e`` quantile).

What it tests: a response that shows almost nothing for the first three time constants (the
tangent at the inflection point, ``t = 7 tau``, meets ``y = 0`` at ``t = 4.31 tau``: the apparent
dead time is half of the 63 % time): a controller that acts on the latest measurement alone (an ultra-local model of
order 1 estimated over a short window) sees no effect of its input when it needs it.
"""

from __future__ import annotations

from mfpc_casadi.benchmarks.case import Benchmark
from mfpc_casadi.benchmarks.cases import register
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.core.scenario import InputBias

#: The number of lags (Åström & Hägglund's ``n``).
LAG_CHAIN_ORDER = 8

#: Static gain and time constant of each lag (Åström & Hägglund: 1 and 1).
LAG_CHAIN_PARAMS = {"K": 1.0, "tau": 1.0}

#: The state names, upstream first; the last is the measured output.
LAG_CHAIN_STATES = tuple(f"x{i}" for i in range(1, LAG_CHAIN_ORDER + 1))


def _lag_chain_ode(x, u, p):
    upstream = [p.K * u.u] + [x[s] for s in LAG_CHAIN_STATES[:-1]]
    return {s: (inflow - x[s]) / p.tau for s, inflow in zip(LAG_CHAIN_STATES, upstream)}


def lag_chain() -> Plant:
    """Eight equal lags ``K / (tau s + 1)^8`` (module docstring); output ``x8``, input ``u`` in ``[0, 1]``.

    Examples
    --------
    >>> from mfpc_casadi.benchmarks.cases.dead_time import lag_chain
    >>> plant = lag_chain()
    >>> plant.steady_state(u={"u": 0.25})["x8"]
    0.25
    """
    return Plant(
        name="lag_chain",
        states=LAG_CHAIN_STATES,
        inputs=["u"],
        params=LAG_CHAIN_PARAMS,
        ode=_lag_chain_ode,
        outputs=[LAG_CHAIN_STATES[-1]],
        units={"time": "tau", "u": "-", **{s: "-" for s in LAG_CHAIN_STATES}},
        bounds={"u": (0.0, 1.0)},
        description="Åström-Hägglund benchmark 1/(s+1)^8: eight lags, a long apparent dead time",
    )


#: Mid-range: the valve half open, every lag at its steady value.
OPERATING_POINT = {**{s: 0.5 for s in LAG_CHAIN_STATES}, "u": 0.5}

register(Benchmark(
    name="lag_chain",
    title="Eight-lag chain 1/(s+1)^8",
    reference="Åström & Hägglund, Benchmark systems for PID control, PID'00, 2000 (1/(s+1)^n, n = 8)",
    model=lag_chain,
    operating_point=OPERATING_POINT,
    loops=[("x8", "u")],
    # steps of 20 % and 30 % of the range, each given about five 63 % times to settle
    setpoints={"x8": [(0.0, 0.5), (5.0, 0.7), (50.0, 0.4)]},
    duration=100.0, quick_duration=60.0, sample_time=0.1, control_period=0.5,
    # a load: the valve delivers 10 % of its range less from t = 75
    disturbance=InputBias("u", 75.0, -0.1),
    noise_std={"x8": 0.005},
    mismatch={"tau -20 %": {"tau": 0.8}, "tau +20 %": {"tau": 1.2}},
    # FlatSystem builds x8 (relative degree 8 = the order: the chain is flat); the flat map gives the
    # nominal input exactly, u* = (tau d/dt + 1)^8 y* / K, so HEOL's feedforward is meaningful, while its
    # homeostat loop acts through the whole chain.
    flat_outputs=["x8"],
    what_it_tests="a lag-dominated response with a long apparent dead time, load rejection through it",
))
