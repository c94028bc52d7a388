r"""A grey-box model of the Cascaded Tanks benchmark (real data: :func:`mfpc_casadi.learning.data.cascaded_tanks`).

A pump (voltage :math:`u`, 0..10 V) fills an upper tank that drains through an orifice into a
lower tank, whose level sensor (V) is the only measurement and saturates at 10 V; either tank
can overflow. Both levels are in volts of the lower tank's sensor: the flow out of the upper tank
is the flow into the lower one, which fixes the upper level's otherwise unidentifiable scale
(only :math:`h_2` is measured). With :math:`\operatorname{sp}_s(z) = \max(z, 0) + s \log(1 +
e^{-|z|/s})` (a smooth ReLU that cannot overflow) and :math:`\sqrt[\sim]{h} = \sqrt{\operatorname{sp}_
{\varepsilon}(h)}`, :math:`\varepsilon = 10^{-3}` (a square root smooth at 0):

.. math::

    q_{in} = k_p\, \operatorname{sp}_{0.1}(u - u_{dead}), \qquad
    q_1 = k_1 \sqrt[\sim]{h_1} + k_{1,lin}\, h_1, \qquad
    o_1 = c_1\, \operatorname{sp}_{0.1}(h_1 - h_{1,max}), \qquad
    o_2 = c_2\, \operatorname{sp}_{0.1}(h_2 - h_{2,max}),

    \dot h_1 = q_{in} - q_1 - o_1, \qquad \dot h_2 = q_1 + o_1 - k_2 \sqrt[\sim]{h_2} - o_2, \qquad
    y = h_2 - \operatorname{sp}_{0.05}(h_2 - 10)

(the upper tank's spill :math:`o_1` falls into the lower tank; the lower tank's :math:`o_2` is
lost; :math:`y` is a smooth ``min(h2, 10)``). The model comes as a ladder of levels, each
adding terms (and the parameters they need) to the previous one:

============== ======================================================== =========================
level          adds                                                     parameters
============== ======================================================== =========================
``saturation`` Torricelli outflows, pump gain, the sensor's saturation  ``k1, k2, kp``
``overflow``   the upper tank's overflow into the lower one             ``h1_max, c1``
``deadzone``   the pump's dead zone and the lower tank's cap            ``u_dead, h2_max, c2``
``full``       a linear term in the upper tank's outflow                ``k1_lin``
============== ======================================================== =========================

:func:`fit_cascaded_tanks` climbs the ladder on the estimation record, each fit warm-started from
the previous one (cold starts of the richer models land in worse minima). The overflow rates are
bounded by :data:`CASCADED_TANKS_BOUNDS` so that one RK4 step of 4 s stays stable
(``c * 4 s < 2.78``).

Examples
--------
>>> from mfpc_casadi.plants.cascaded_tanks import cascaded_tanks_model
>>> model = cascaded_tanks_model("overflow")
>>> model.param_names
('k1', 'k2', 'kp', 'h1_max', 'c1')
"""

from __future__ import annotations

from typing import Mapping, Sequence

import casadi as ca

from mfpc_casadi.core.plant import Plant
from mfpc_casadi.learning.data import CASCADED_TANKS_SENSOR_MAX
from mfpc_casadi.learning.dataset import Dataset
from mfpc_casadi.learning.grey_box import GreyBoxFit, GreyBoxModel

#: The model's levels, from the simplest; each adds :data:`CASCADED_TANKS_LEVEL_PARAMS` of its own.
CASCADED_TANKS_LEVELS = ("saturation", "overflow", "deadzone", "full")

#: The parameters each level adds to the previous one.
CASCADED_TANKS_LEVEL_PARAMS = {
    "saturation": ("k1", "k2", "kp"),
    "overflow": ("h1_max", "c1"),
    "deadzone": ("u_dead", "h2_max", "c2"),
    "full": ("k1_lin",),
}

#: Starting values from the physics (levels in V, u in V): about 5 V in both tanks at u = 3.2 V
#: with time constants of ~90 s; the added terms start (nearly) inactive.
CASCADED_TANKS_START = {"k1": 0.05, "k2": 0.05, "kp": 0.035, "h1_max": 10.0, "c1": 0.3,
                        "u_dead": 0.0, "h2_max": 11.0, "c2": 0.3, "k1_lin": 0.0}

#: Bounds of the fits (rates below 0.6 1/s keep one RK4 step of 4 s stable).
CASCADED_TANKS_BOUNDS = {"k1": (0.0, 1.0), "k2": (1e-4, 1.0), "kp": (1e-4, 1.0), "h1_max": (2.0, 30.0),
                         "c1": (0.0, 0.6), "u_dead": (-2.0, 2.0), "h2_max": (5.0, 30.0), "c2": (0.0, 0.6),
                         "k1_lin": (-0.05, 0.05)}

#: Smoothing widths: the square root at 0, the sensor's saturation, overflows and dead zone (V).
SQRT_EPS = 1e-3
SENSOR_WIDTH = 0.05
OVERFLOW_WIDTH = 0.1

#: IPOPT iterations allowed to each fit of the ladder.
CASCADED_TANKS_MAX_ITER = 500


def softplus(z, width: float):
    """``max(z, 0) + width * log(1 + exp(-|z| / width))``: a smooth ReLU, exact for large ``|z|``."""
    return ca.fmax(z, 0) + width * ca.log1p(ca.exp(-ca.fabs(z) / width))


def smooth_sqrt(h):
    """``sqrt(softplus(h, SQRT_EPS) + SQRT_EPS**2)``: a square root with finite derivatives at and
    below 0 (the floor keeps the root off 0 where the softplus underflows, ``h < -0.75``)."""
    return ca.sqrt(softplus(h, SQRT_EPS) + SQRT_EPS**2)


def _cascaded_tanks_ode(x, u, p):
    names = set(p)
    q_in = p.kp * (softplus(u.u - p.u_dead, OVERFLOW_WIDTH) if "u_dead" in names else u.u)
    q1 = p.k1 * smooth_sqrt(x.h1) + (p.k1_lin * x.h1 if "k1_lin" in names else 0.0)
    o1 = p.c1 * softplus(x.h1 - p.h1_max, OVERFLOW_WIDTH) if "h1_max" in names else 0.0
    o2 = p.c2 * softplus(x.h2 - p.h2_max, OVERFLOW_WIDTH) if "h2_max" in names else 0.0
    return {"h1": q_in - q1 - o1, "h2": q1 + o1 - p.k2 * smooth_sqrt(x.h2) - o2}


def cascaded_tanks_measurement(x, p) -> dict:
    """The level sensor: ``y = h2 - softplus(h2 - 10, 0.05)``, a smooth ``min(h2, 10 V)``.

    Use it as ``measurement=`` of :class:`mfpc_casadi.learning.grey_box.GreyBoxModel` (without
    it, a cold start converges to nonsense: saturated samples pull the level down).

    Parameters
    ----------
    x, p : namespaces
        The plant's state and parameter symbols (``x.h2``).
    """
    return {"h2": x.h2 - softplus(x.h2 - CASCADED_TANKS_SENSOR_MAX, SENSOR_WIDTH)}


def cascaded_tanks_params(level: str = "full") -> tuple[str, ...]:
    """The parameters of a level of the ladder (its own and those of the levels below it).

    Parameters
    ----------
    level : str
        One of :data:`CASCADED_TANKS_LEVELS`.
    """
    if level not in CASCADED_TANKS_LEVELS:
        raise ValueError(f"unknown cascaded-tanks model level {level!r}; levels: {list(CASCADED_TANKS_LEVELS)}")
    upto = CASCADED_TANKS_LEVELS[: CASCADED_TANKS_LEVELS.index(level) + 1]
    return tuple(name for lv in upto for name in CASCADED_TANKS_LEVEL_PARAMS[lv])


def cascaded_tanks_model(level: str = "full", **params: float) -> Plant:
    """The grey-box Cascaded Tanks plant at one level of the ladder.

    States ``h1`` (upper tank) and ``h2`` (lower tank), in volts of the lower tank's sensor;
    input ``u`` (pump, V); output ``h2`` (read through :func:`cascaded_tanks_measurement`).
    Time in seconds.

    Parameters
    ----------
    level : str
        One of :data:`CASCADED_TANKS_LEVELS` (default ``"full"``).
    **params
        Values overriding :data:`CASCADED_TANKS_START`; names the level does not have are
        ignored, so a fit of a lower level can warm-start a higher one.

    Examples
    --------
    >>> from mfpc_casadi.plants.cascaded_tanks import cascaded_tanks_model
    >>> model = cascaded_tanks_model("saturation", k1=0.04, h1_max=9.0)
    >>> model.params
    {'k1': 0.04, 'k2': 0.05, 'kp': 0.035}
    """
    names = cascaded_tanks_params(level)
    unknown = [k for k in params if k not in CASCADED_TANKS_START]
    if unknown:
        raise ValueError(f"unknown cascaded-tanks parameter(s) {unknown}; known: {list(CASCADED_TANKS_START)}")
    values = {k: float(params.get(k, CASCADED_TANKS_START[k])) for k in names}
    return Plant(
        name=f"cascaded_tanks_{level}", states=["h1", "h2"], inputs=["u"], params=values, ode=_cascaded_tanks_ode,
        outputs=["h2"], units={"time": "s", "h1": "V", "h2": "V", "u": "V"},
        bounds={"h1": (0.0, float("inf")), "h2": (0.0, float("inf")), "u": (0.0, 10.0)},
        description=f"grey-box Cascaded Tanks benchmark model, level {level!r}, time in seconds",
    )


def fit_cascaded_tanks_ladder(estimation: Dataset, levels: Sequence[str] = CASCADED_TANKS_LEVELS,
                              solver_options: Mapping | None = None, cache: bool = False) -> dict[str, GreyBoxFit]:
    """Fit the levels in turn on the estimation record, each warm-started from the previous fit.

    Only ``estimation`` is read (never the validation record). Each level fits all its
    parameters and the initial state, starting from the previous level's values and initial
    state (the new parameters from :data:`CASCADED_TANKS_START`).

    Parameters
    ----------
    estimation : Dataset
        Input ``u``, output ``h2``, 4-s samples (the benchmark's estimation record).
    levels : sequence of str
        The levels to climb, in order (default: all of :data:`CASCADED_TANKS_LEVELS`).
    solver_options : mapping, optional
        IPOPT options of every fit (default: ``max_iter`` = :data:`CASCADED_TANKS_MAX_ITER`).
    cache : bool
        Keep every level's fit in the fit cache (:mod:`mfpc_casadi.learning.cache`).

    Returns
    -------
    dict
        Level -> :class:`~mfpc_casadi.learning.grey_box.GreyBoxFit`, in climbing order.
    """
    options = {"max_iter": CASCADED_TANKS_MAX_ITER, **dict(solver_options or {})}
    fits, values, x0 = {}, {}, None
    for level in levels:
        names = cascaded_tanks_params(level)
        model = GreyBoxModel(cascaded_tanks_model(level, **values), names,
                             bounds={k: CASCADED_TANKS_BOUNDS[k] for k in names},
                             measurement=cascaded_tanks_measurement, solver_options=options)
        fit = model.fit(estimation, x0=x0, cache=cache)
        fits[level], values, x0 = fit, dict(fit.values), dict(fit.x0)
    return fits


def fit_cascaded_tanks(estimation: Dataset, levels: Sequence[str] = CASCADED_TANKS_LEVELS,
                       solver_options: Mapping | None = None, cache: bool = False) -> GreyBoxFit:
    """The grey-box model fitted on the estimation record by climbing the ladder: the last fit.

    Parameters
    ----------
    estimation : Dataset
        The benchmark's estimation record (the validation record must never be passed).
    levels : sequence of str
        The levels to climb (default: all; the last is returned).
    solver_options : mapping, optional
        IPOPT options of every fit.
    cache : bool
        Keep every level's fit in the fit cache (:mod:`mfpc_casadi.learning.cache`).

    Returns
    -------
    GreyBoxFit
        The last level's fit; ``result.validate(validation)`` scores it after a 50-sample warm-up.
    """
    fits = fit_cascaded_tanks_ladder(estimation, levels, solver_options, cache)
    if not fits:
        raise ValueError("levels is empty: name at least one of " + ", ".join(CASCADED_TANKS_LEVELS))
    return fits[list(fits)[-1]]
