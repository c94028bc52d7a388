"""The forced Van der Pol oscillator: a relative-degree-2 plant whose open loop is a limit cycle.

``d2x/dt2 = mu (1 - x^2) dx/dt - x + b u``, as the first-order system ``x' = v``,
``v' = mu (1 - x^2) v - x + b u``; measured output ``x``, input ``u`` with ``|u| <= 5``.
Time is dimensionless (one unit is ``1/omega`` of the small oscillations).

The input enters the second derivative of ``x`` (relative degree 2), with the constant
high-frequency gain ``d2x/dt2 / du = b``: the true ``alpha`` of an order-2 ultra-local model
``d2y/dt2 = F + alpha u``. An order-1 model ``dy/dt = F + alpha u`` has no true ``alpha`` here
(``d(dx/dt)/du = 0``).

At ``u = 0`` the origin is unstable for ``mu > 0`` (linearization ``s^2 - mu s + 1``) and every
other trajectory is attracted to the Van der Pol limit cycle, of amplitude about 2 in ``x`` for
``mu = 1`` (2.00862, period 6.66329): a controller must stabilize the plant before it can track.
"""

from __future__ import annotations

from typing import Sequence

from mfpc_casadi.core.panels import Line, Panel, measured, reference
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.core.scenario import Scenario

#: Nominal parameters: damping ``mu`` and input gain ``b``.
VAN_DER_POL_PARAMS = {"mu": 1.0, "b": 1.0}

#: Input bounds: ``|u| <= VAN_DER_POL_U_MAX``.
VAN_DER_POL_U_MAX = 5.0

#: Default set-point schedule: 0 -> 1 -> -1 -> 0.5, one every 20 time units.
VAN_DER_POL_SCHEDULE = ((0.0, 0.0), (20.0, 1.0), (40.0, -1.0), (60.0, 0.5))


class VanDerPolError(ValueError):
    """A Van der Pol setting is not usable (the message names it)."""


def _van_der_pol_ode(x, u, p):
    return {"x": x.v, "v": p.mu * (1 - x.x**2) * x.v - x.x + p.b * u.u}


def van_der_pol(mu: float = 1.0, **params: float) -> Plant:
    """The forced Van der Pol oscillator ``d2x/dt2 = mu (1 - x^2) dx/dt - x + b u``.

    Parameters
    ----------
    mu : float
        Nonlinear damping (``mu > 0``: an unstable origin and a limit cycle at ``u = 0``).
    **params : float
        Override the nominal input gain ``b`` (default 1.0, the true ``alpha`` of an order-2 loop).

    Returns
    -------
    Plant
        States ``x, v`` (``x' = v``), input ``u`` in ``[-5, 5]``, measured output ``x``.

    Examples
    --------
    >>> from mfpc_casadi import plants
    >>> vdp = plants.van_der_pol(b=2.0)
    >>> vdp.input_gain("x", "u", {"x": 0.3, "v": -1.0}, {"u": 0.0})
    (2, 2.0)
    >>> [float(d) for d in vdp.rhs({"x": 2.0, "v": 1.0}, {"u": 1.0})]   # v, mu (1 - 4) 1 - 2 + 2 * 1
    [1.0, -3.0]
    """
    unknown = [k for k in params if k != "b"]
    if unknown:
        raise VanDerPolError(f"unknown Van der Pol parameter(s) {unknown}; give mu=... and b=...")
    p = {**VAN_DER_POL_PARAMS, **params, "mu": float(mu)}
    for name, value in p.items():
        if not (value == value and abs(value) < float("inf")):
            raise VanDerPolError(f"Van der Pol parameter {name} must be finite, got {value}")
    if p["b"] == 0.0:
        raise VanDerPolError("Van der Pol input gain b must be non-zero (b = 0 leaves u without effect)")
    return Plant(
        name="van_der_pol",
        states=["x", "v"],
        inputs=["u"],
        params=p,
        ode=_van_der_pol_ode,
        outputs=["x"],
        units={"time": "-", "x": "-", "v": "1/time", "u": "-"},
        bounds={"u": (-VAN_DER_POL_U_MAX, VAN_DER_POL_U_MAX)},
        description="forced Van der Pol oscillator, relative degree 2, limit cycle at u = 0",
    )


def van_der_pol_scenario(duration: float = 80.0, noise_std: float = 0.0,
                         setpoints: Sequence[tuple[float, float]] = VAN_DER_POL_SCHEDULE,
                         sample_time: float = 0.01, mu: float = 1.0) -> Scenario:
    """A tracking run from rest at ``x = 0``: set-points 0 -> 1 -> -1 -> 0.5, one every 20 time units.

    At rest at the origin the uncontrolled plant stays there only in exact arithmetic: the
    smallest push (noise, a first move) grows into the limit cycle, so the first, zero set-point
    already asks the controller to stabilize.

    Parameters
    ----------
    duration : float
        Length of the run (dimensionless time).
    noise_std : float
        Standard deviation of the measurement noise on ``x``.
    setpoints : sequence of (float, float)
        ``(time, value)`` changes of the set-point of ``x``.
    sample_time : float
        Measurement and control period (the oscillation period is about 6.7: 0.01 resolves it).
    mu : float
        Damping of the true plant (the controller's model is whatever it is given).

    Returns
    -------
    Scenario

    Examples
    --------
    >>> from mfpc_casadi import plants
    >>> sc = plants.van_der_pol_scenario(duration=40.0)
    >>> sc.n_samples, sc.x0, sc.setpoint_vector(plants.van_der_pol(), [0.0, 25.0]).ravel().tolist()
    (4000, {'x': 0.0, 'v': 0.0}, [0.0, 1.0])
    """
    return Scenario(
        duration=duration, sample_time=sample_time,
        x0={"x": 0.0, "v": 0.0}, u0={"u": 0.0},
        setpoints={"x": [(float(t), float(v)) for t, v in setpoints]},
        noise_std=noise_std,
        true_plant=van_der_pol(mu=mu),
        name=f"van-der-pol-mu{mu:g}-noise{noise_std:g}",
    )


def van_der_pol_panels(result, reference_output: str | None = None) -> list[Panel]:
    """The figure layout: u; x with its set-point (or a reference); the velocity v.

    Parameters
    ----------
    result : Result
        The run.
    reference_output : str, optional
        The signal of a reference ``x*`` (default: the set-point).
    """
    y_ref = reference(reference_output, "x*") if reference_output else reference("x_sp", "set-point")
    return [
        Panel(f"u ({result.units.get('u', '-')})", (Line("u", "u", "-", "tab:blue"),)),
        Panel("y = x", (measured("x"), y_ref)),
        Panel("velocity v", (Line("v", "v", "-", "tab:orange"),)),
    ]
