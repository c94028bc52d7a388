"""The two cascaded tanks (paper Appendix B; Schoukens et al. benchmark). Time in seconds.

``s1 dh1/dt = u - k1 sqrt(h1)``, ``s2 dh2/dt = k1 sqrt(h1) - k2 sqrt(h2)``, measured ``y = h2``.
"""

from __future__ import annotations

from typing import Sequence

import casadi as ca

from mfpc_casadi.core.panels import Line, Panel, reference
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.core.scenario import Scenario
from mfpc_casadi.flatness.flat_system import FlatSystem

TWO_TANKS_PARAMS = {"s1": 1.0, "s2": 1.0, "k1": 0.6, "k2": 0.5}

#: Default set-point schedule (the paper does not print one): 3 -> 5 -> 2 -> 6 every 100 s.
TWO_TANKS_SCHEDULE = ((0.0, 3.0), (100.0, 5.0), (200.0, 2.0), (300.0, 6.0))


def _sqrt0(h):
    # Levels can touch 0 numerically; the outflow of an empty tank is 0, not NaN.
    return ca.sqrt(ca.fmax(h, 0.0))


def _two_tanks_ode(x, u, p):
    return {
        "h1": (u.u - p.k1 * _sqrt0(x.h1)) / p.s1,
        "h2": (p.k1 * _sqrt0(x.h1) - p.k2 * _sqrt0(x.h2)) / p.s2,
    }


def two_tanks(nabla: float = 0.0, **params: float) -> Plant:
    """The two-tank plant; ``nabla`` perturbs it into the paper's "true" plant.

    Parameters
    ----------
    nabla : float
        Relative uncertainty: the plant uses ``k1 (1 + nabla)`` and ``k2 (1 - nabla)``.
        ``two_tanks(nabla=0.2)`` is the paper's perturbed plant; controllers keep ``two_tanks()``.
    **params
        Override nominal ``s1, s2, k1, k2`` (before ``nabla`` is applied).

    Examples
    --------
    >>> from mfpc_casadi import plants
    >>> plants.two_tanks(nabla=0.2).params["k1"]
    0.72
    """
    unknown = [k for k in params if k not in TWO_TANKS_PARAMS]
    if unknown:
        raise ValueError(f"unknown two-tank parameter(s) {unknown}; known: {list(TWO_TANKS_PARAMS)}")
    if not -1.0 < nabla < 1.0:
        raise ValueError(f"nabla must lie in (-1, 1), got {nabla}")
    p = {**TWO_TANKS_PARAMS, **params}
    p["k1"] = p["k1"] * (1 + nabla)
    p["k2"] = p["k2"] * (1 - nabla)
    return Plant(
        name="two_tanks",
        states=["h1", "h2"],
        inputs=["u"],
        params=p,
        ode=_two_tanks_ode,
        outputs=["h2"],
        units={"time": "s", "h1": "m", "h2": "m", "u": "m^3/s"},
        bounds={"h1": (0.0, 10.0), "h2": (0.0, 10.0), "u": (0.0, float("inf"))},
        description="two cascaded tanks (paper Appendix B), time in seconds",
    )


def two_tanks_scenario(
    nabla: float = 0.2,
    noise_std: float = 0.1,
    schedule: Sequence[tuple[float, float]] = TWO_TANKS_SCHEDULE,
    duration: float = 400.0,
    control_period: float = 0.1,
) -> Scenario:
    """The paper's two-tank run: 400 s, 0.1 s sampling, noisy h2, the true plant perturbed by ``nabla``.

    The run starts at the *nominal* steady state of the first set-point, so with ``nabla != 0``
    the true plant starts off its equilibrium. ``control_period`` (a multiple of the 0.1-s
    sampling; the NMPC experiment uses 1 s) is the time between control moves.

    Parameters
    ----------
    nabla : float
        The true plant's perturbation (:func:`two_tanks`): ``k1 (1 + nabla)``, ``k2 (1 - nabla)``.
    noise_std : float
        Standard deviation of the noise on the measured ``h2``, m.
    schedule : sequence of (time, set-point)
        The ``h2`` set-points (default the paper's, :data:`TWO_TANKS_SCHEDULE`).
    duration : float
        Length of the run, s.
    control_period : float
        Time between control moves, s.
    """
    nominal = two_tanks()
    first = float(schedule[0][1])
    op = nominal.steady_state(fix={"h2": first}, guess={"h1": first, "u": 1.0})
    return Scenario(
        duration=duration, sample_time=0.1, control_period=control_period,
        x0={"h1": op["h1"], "h2": op["h2"]}, u0={"u": op["u"]},
        setpoints={"h2": list(schedule)},
        noise_std=noise_std,
        true_plant=two_tanks(nabla=nabla),
        name=f"two-tanks-nabla{nabla:g}-noise{noise_std:g}",
    )


#: The flat output of the tanks (relative degree 2 in u).
TWO_TANKS_FLAT_OUTPUTS = ("h2",)


def two_tanks_flat_system() -> FlatSystem:
    """The nominal tanks' flat output h2 with the paper's homeostat ``alpha = 1/s2``."""
    model = two_tanks()
    return FlatSystem(model, list(TWO_TANKS_FLAT_OUTPUTS), alpha={"h2": 1 / model.p.s2})


def two_tanks_panels(result, nominal_input: str | None = None, reference_output: str | None = None) -> list[Panel]:
    """The paper's figure layout: u (with u* if given); set-point or reference y* and y; h1 and h2.

    Parameters
    ----------
    result : Result
        The run.
    nominal_input : str, optional
        The signal of the nominal input ``u*`` (HEOL).
    reference_output : str, optional
        The signal of the reference ``y*`` (default: the set-point).
    """
    u_lines = [Line("u", "u", "-", "tab:blue")]
    if nominal_input:
        u_lines.append(reference(nominal_input, "u*"))
    y_ref = reference(reference_output, "y*") if reference_output else reference("h2_sp", "set-point")
    return [
        Panel("u", tuple(u_lines)),
        Panel("y = h2", (Line("h2", "y", "-", "black"), y_ref)),
        Panel("tank levels", (Line("h1", "h1", "-", "tab:blue"), Line("h2", "h2", "-", "tab:orange"))),
    ]
