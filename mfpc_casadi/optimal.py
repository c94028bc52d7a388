"""Optimal control of the ultra-local model in closed form (paper §2.2).

With ``F = a`` constant on the horizon, ``dy/dt = a + alpha u``, and the criterion
``J = int_0^H q (y - y_sp)^2 + r u^2 dt`` with ``y(0) = y0``, ``y(H) = y_sp``, the Euler–Lagrange
equation is ``y'' = lambda^2 (y - y_sp)`` with ``lambda = |alpha| sqrt(q / r)``, so

``y*(t) = y_sp + (y0 - y_sp) sinh(lambda (H - t)) / sinh(lambda H)``,
``u*(t) = (dy*/dt - a) / alpha``.

At ``t = 0`` this is exactly an intelligent proportional controller with gain
``K = lambda coth(lambda H)``: ``u*(0) = -(a + K (y0 - y_sp)) / alpha``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .checks import check_alpha


class OptimalControlError(ValueError):
    """An optimal-control problem setting is not usable."""


@dataclass(frozen=True)
class UltraLocalTrajectory:
    """Optimal trajectory of the ultra-local OCP (closed form or numerical).

    Parameters
    ----------
    y0 : float
        Output at the start of the horizon.
    setpoint : float
        ``y_sp``, reached at the end of the horizon.
    a : float
        ``F`` frozen over the horizon.
    alpha : float
        The ultra-local model's ``alpha``.
    horizon : float
        ``H`` (time).
    q : float
        Weight of ``(y - y_sp)^2``.
    r : float
        Weight of ``u^2``.
    u0 : float
        The first optimal input ``u*(0)`` (what a receding-horizon MFPC applies).
    gain : float
        The equivalent iP gain ``K`` with ``u*(0) = -(a + K (y0 - y_sp)) / alpha``.
    method : str
        ``"closed-form"`` or the numerical method that produced it.
    y_func : callable
        ``y*(t)`` on arrays of ``t`` (use the method ``y``).
    ydot_func : callable
        ``dy*/dt(t)`` on arrays of ``t`` (use the methods ``ydot``, ``u``).
    info : dict
        Solver details for numerical solutions (status, iterations, mesh).
    """

    y0: float
    setpoint: float
    a: float
    alpha: float
    horizon: float
    q: float
    r: float
    u0: float
    gain: float
    method: str
    y_func: Callable[[np.ndarray], np.ndarray] = field(repr=False)
    ydot_func: Callable[[np.ndarray], np.ndarray] = field(repr=False)
    info: dict = field(default_factory=dict)

    def y(self, t):
        """Optimal output ``y*(t)``, for ``0 <= t <= horizon`` (a float for a scalar ``t``)."""
        return _scalar_or_array(self.y_func, t)

    def ydot(self, t):
        """Its derivative ``dy*/dt`` (a float for a scalar ``t``)."""
        return _scalar_or_array(self.ydot_func, t)

    def u(self, t):
        """Optimal input ``u*(t) = (dy*/dt - a) / alpha``."""
        return (self.ydot(t) - self.a) / self.alpha


def _scalar_or_array(f, t):
    t = np.asarray(t, dtype=float)
    out = f(t)
    return float(out) if t.ndim == 0 else out


def check_ultra_local_problem(alpha: float, horizon: float, q: float, r: float) -> None:
    """An :class:`OptimalControlError` naming the bad value unless the problem is well posed.

    Parameters
    ----------
    alpha : float
        Finite and non-zero.
    horizon : float
        Positive (``inf`` allowed).
    q : float
        Finite and ``>= 0``.
    r : float
        Finite and ``> 0``; ``lambda = |alpha| sqrt(q / r)`` must not overflow.
    """
    check_alpha(alpha, error=OptimalControlError)
    if not horizon > 0 or math.isnan(horizon):
        raise OptimalControlError(f"horizon must be positive (or inf), got {horizon}")
    if not (math.isfinite(q) and q >= 0):
        raise OptimalControlError(f"q must be finite and >= 0, got {q}")
    if not (math.isfinite(r) and r > 0):
        raise OptimalControlError(f"r must be finite and > 0, got {r}")
    _decay_rate(alpha, q, r)


def _decay_rate(alpha: float, q: float, r: float) -> float:
    """``lambda = |alpha| sqrt(q / r)``; an :class:`OptimalControlError` when it overflows."""
    lam = abs(alpha) * math.sqrt(q / r)
    if not math.isfinite(lam):
        raise OptimalControlError(
            f"lambda = |alpha| sqrt(q / r) overflows for alpha {alpha}, q {q}, r {r}: only the ratio q / r "
            f"matters, rescale q and r (or the units of y and u)"
        )
    return lam


def mfpc_gain(alpha: float, horizon: float, q: float = 1.0, r: float = 1.0) -> float:
    """The iP gain ``K = lambda coth(lambda H)`` equivalent to the MFPC's first move.

    ``K -> 1/H`` as ``lambda H -> 0`` and ``K = lambda`` for ``H = inf``; always
    ``K >= max(lambda, 1/H)``.

    Parameters
    ----------
    alpha : float
        The ultra-local model's ``alpha`` (non-zero).
    horizon : float
        ``H > 0``, or ``inf``.
    q : float
        Weight of ``(y - y_sp)^2``.
    r : float
        Weight of ``u^2``.

    Examples
    --------
    >>> mfpc_gain(-5.0, math.inf, q=0.01)
    0.5
    """
    check_ultra_local_problem(alpha, horizon, q, r)
    lam = _decay_rate(alpha, q, r)
    if math.isinf(horizon):
        if lam == 0:
            if q > 0:
                raise OptimalControlError(
                    f"an infinite horizon needs lambda = |alpha| sqrt(q / r) > 0, but it underflows to 0 for "
                    f"alpha {alpha}, q {q}, r {r}: rescale q and r, or use a finite horizon"
                )
            raise OptimalControlError("an infinite horizon needs q > 0 (lambda = 0 has no decaying solution)")
        return lam
    x = lam * horizon
    if x == 0:
        K = 1.0 / horizon
    elif x < 1e-4:
        # coth x = 1/x + x/3 - x^3/45 ...; tanh would lose nothing here, but keep it explicit
        K = (1.0 + x * x / 3.0) / horizon
    else:
        K = lam / math.tanh(x)
    if not math.isfinite(K):
        raise OptimalControlError(
            f"horizon {horizon} is too short: the gain K = lambda coth(lambda H) ~ 1/H is not finite "
            f"(lambda = {lam}); use a longer horizon"
        )
    return K


def decay_shape(lam: float, horizon: float):
    """The optimal error shape ``s(t) = sinh(lam (H - t)) / sinh(lam H)`` and ``s'(t)``, as functions.

    ``y*(t) = y_sp + (y0 - y_sp) s(t)``. Evaluated without overflow or cancellation for any
    ``lam H`` (decaying exponentials for ``lam H >= 1``; ``exp(-lam t)`` for ``H = inf``;
    the straight line ``(H - t) / H`` for ``lam = 0``).

    Parameters
    ----------
    lam : float
        ``lambda = |alpha| sqrt(q / r) >= 0``.
    horizon : float
        ``H > 0``, or ``inf``.

    Raises :class:`OptimalControlError` for a negative or non-finite ``lam``, a horizon that is
    not positive, or a shape whose slope ``s'(0)`` (its largest, ``-lam coth(lam H)``) is not
    finite (a horizon too short for double precision).
    """
    lam, horizon = float(lam), float(horizon)
    if not (math.isfinite(lam) and lam >= 0):
        raise OptimalControlError(f"lam must be finite and >= 0, got {lam}")
    if not horizon > 0:
        raise OptimalControlError(f"horizon must be positive (or inf), got {horizon}")
    x = lam * horizon
    if math.isinf(horizon) or x > 1e300:
        # For lam H > 746 the second exponential below is exactly 0 on 0 <= t <= H and its
        # denominator exactly 1: this is the same shape, without overflow when lam H does.
        if lam == 0:
            raise OptimalControlError("an infinite horizon needs lam > 0 (lam = 0 has no decaying solution)")

        def s(t):
            with np.errstate(over="ignore"):  # lam t beyond 1e308: exp(-inf) = 0, as it should
                return np.exp(-lam * t)

        def ds(t):
            return -lam * s(t)
    elif x < 1e-100:
        # the straight line is exact to O(x^2); sinh of a subnormal argument would not be
        s, ds = (lambda t: (horizon - t) / horizon), (lambda t: np.full_like(t, -1.0 / horizon))
    elif x < 1.0:
        # sinh is accurate for small arguments; no cancellation in the ratio
        s, ds = (lambda t: np.sinh(lam * (horizon - t)) / math.sinh(x),
                 lambda t: -lam * np.cosh(lam * (horizon - t)) / math.sinh(x))
    else:
        # decaying exponentials: sinh(lam (H - t)) / sinh(lam H)
        #   = (exp(-lam t) - exp(-lam (2H - t))) / (1 - exp(-2 lam H))
        denom = -math.expm1(-2.0 * x)
        s, ds = (lambda t: (np.exp(-lam * t) - np.exp(-lam * (2 * horizon - t))) / denom,
                 lambda t: -lam * (np.exp(-lam * t) + np.exp(-lam * (2 * horizon - t))) / denom)
    with np.errstate(all="ignore"):
        slope = float(ds(np.zeros(1))[0])
    if not math.isfinite(slope):
        raise OptimalControlError(
            f"the optimal error shape for lam {lam} and horizon {horizon} has a non-finite slope s'(0) = "
            f"-lam coth(lam H): the horizon is too short for double precision; use a longer horizon"
        )
    return s, ds


def mfpc_closed_form(y0: float, setpoint: float, a: float, alpha: float, horizon: float,
                     q: float = 1.0, r: float = 1.0) -> UltraLocalTrajectory:
    """Closed-form optimum of the ultra-local OCP (the Euler–Lagrange solution).

    Parameters
    ----------
    y0 : float
        Output now.
    setpoint : float
        ``y_sp``, reached at the end of the horizon (``y(H) = y_sp``).
    a : float
        ``F`` frozen over the horizon (typically the latest ``F_est``).
    alpha : float
        The ultra-local model's ``alpha`` (non-zero).
    horizon : float
        ``H > 0``, or ``inf`` (then ``y*`` decays as ``exp(-lambda t)``).
    q : float
        Weight of ``(y - y_sp)^2`` (``q >= 0``).
    r : float
        Weight of ``u^2`` (``r > 0``).

    Returns
    -------
    UltraLocalTrajectory
        ``.u0``, ``.gain``, ``.y(t)``, ``.ydot(t)``, ``.u(t)``. Numerically safe for
        ``lambda H`` from 0 to 1e3 and beyond.

    Examples
    --------
    >>> sol = mfpc_closed_form(y0=1.0, setpoint=0.0, a=0.5, alpha=-2.0, horizon=1.0)
    >>> abs(sol.y(1.0)) < 1e-12, abs(sol.u0 - sol.u(0.0)) < 1e-12
    (True, True)
    """
    y0, setpoint, a, alpha, horizon, q, r = map(float, (y0, setpoint, a, alpha, horizon, q, r))
    for label, v in (("y0", y0), ("setpoint", setpoint), ("a", a)):
        if not math.isfinite(v):
            raise OptimalControlError(f"{label} must be finite, got {v}")
    gain = mfpc_gain(alpha, horizon, q, r)
    lam = abs(alpha) * math.sqrt(q / r)
    s, ds = decay_shape(lam, horizon)
    e0 = y0 - setpoint
    if not math.isfinite(e0):
        raise OptimalControlError(f"y0 - setpoint = {y0} - {setpoint} overflows; rescale y (e.g. other units)")
    # |u*(t)| <= (|a| + K |e0|) / |alpha| on the horizon (|dy*/dt| is largest at t = 0, where it is K |e0|)
    u_bound = (abs(a) + gain * abs(e0)) / abs(alpha)
    if not math.isfinite(u_bound):
        raise OptimalControlError(
            f"the optimal input is not finite: |u*(t)| reaches (|a| + K |y0 - setpoint|) / |alpha| = "
            f"({abs(a):g} + {gain:g} * {abs(e0):g}) / {abs(alpha):g}, beyond double precision (alpha {alpha}, "
            f"horizon {horizon}, q {q}, r {r}); rescale y, u or t (other units), or use a longer horizon"
        )
    return UltraLocalTrajectory(
        y0=y0, setpoint=setpoint, a=a, alpha=alpha, horizon=horizon, q=q, r=r,
        u0=-(a + gain * e0) / alpha, gain=gain, method="closed-form",
        y_func=lambda t: setpoint + e0 * s(t), ydot_func=lambda t: e0 * ds(t),
    )


@dataclass(frozen=True)
class EulerLagrange:
    """The Euler–Lagrange equation of a Lagrangian ``L(y, ydot[, t])``, derived with CasADi.

    Parameters
    ----------
    lagrangian : casadi.SX
        ``L`` as given.
    y : casadi.SX
        The symbol of ``y``.
    ydot : casadi.SX
        The symbol of ``dy/dt``.
    yddot : casadi.SX
        The symbol of ``d2y/dt2`` (created here).
    residual : casadi.SX
        ``dL/dy - d/dt (dL/dydot)``, an expression in ``y, ydot, yddot`` (and ``t``): the
        equation is ``residual = 0``.
    yddot_expr : casadi.SX
        ``d2y/dt2`` solved from it (the equation is linear in ``yddot``):
        ``(L_y - L_{ydot y} ydot - L_{ydot t}) / L_{ydot ydot}``.
    function : casadi.Function
        ``function(y, ydot[, t]) -> yddot``, to evaluate the second-order ODE numerically.
    """

    lagrangian: object
    y: object
    ydot: object
    yddot: object
    residual: object
    yddot_expr: object
    function: object

    def __str__(self) -> str:
        import casadi as ca

        return f"{self.yddot} = {ca.simplify(self.yddot_expr)}"


def euler_lagrange(L, y, ydot, t=None) -> EulerLagrange:
    """Derive the Euler–Lagrange equation ``dL/dy - d/dt dL/dydot = 0`` of a scalar Lagrangian.

    Parameters
    ----------
    L : casadi.SX
        Scalar Lagrangian, an expression of ``y``, ``ydot`` (and possibly ``t`` and free
        parameter symbols, which stay symbolic).
    y : casadi.SX
        Scalar symbol of the output.
    ydot : casadi.SX
        Scalar symbol of its derivative.
    t : casadi.SX, optional
        The time symbol, for a time-varying Lagrangian.

    Returns
    -------
    EulerLagrange
        The raw equation (``.residual``), ``y''`` solved from it (``.yddot_expr``) and a
        CasADi ``Function`` to evaluate it. ``str()`` shows ``yddot = ...``.

    Examples
    --------
    The paper's criterion ``q (y - y_sp)^2 + r u^2`` with ``u = (ydot - a) / alpha``:

    >>> import casadi as ca
    >>> y, ydot, ysp, a, alpha, q, r = (ca.SX.sym(n) for n in ("y", "ydot", "ysp", "a", "alpha", "q", "r"))
    >>> el = euler_lagrange(q * (y - ysp)**2 + r * ((ydot - a) / alpha)**2, y, ydot)
    >>> f = ca.Function("f", [y, ydot, ysp, a, alpha, q, r], [el.yddot_expr])
    >>> float(f(2.0, 0.3, 1.0, 0.5, -2.0, 3.0, 1.5))     # (q alpha^2 / r) (y - y_sp) = 8
    8.0
    """
    import casadi as ca

    for label, sym in (("y", y), ("ydot", ydot)) + ((("t", t),) if t is not None else ()):
        if not (isinstance(sym, ca.SX) and sym.is_scalar() and sym.is_symbolic()):
            raise OptimalControlError(f"{label} must be a scalar casadi.SX symbol, got {sym!r}")
    if not (isinstance(L, ca.SX) and L.is_scalar()):
        raise OptimalControlError(f"the Lagrangian must be a scalar casadi.SX expression, got {L!r}")
    yddot = ca.SX.sym(f"{y.name()}_ddot")
    L_y = ca.jacobian(L, y)
    L_v = ca.jacobian(L, ydot)
    L_vy = ca.jacobian(L_v, y)
    L_vv = ca.jacobian(L_v, ydot)
    L_vt = ca.jacobian(L_v, t) if t is not None else ca.SX(0)
    # d/dt L_v(y, ydot, t) along a trajectory: chain rule
    residual = L_y - (L_vy * ydot + L_vv * yddot + L_vt)
    if L_vv.is_zero():
        raise OptimalControlError("dL/dydot does not depend on ydot: the Euler–Lagrange equation is "
                                  "not a second-order ODE (degenerate Lagrangian)")
    yddot_expr = ca.simplify((L_y - L_vy * ydot - L_vt) / L_vv)
    free = [s for s in ca.symvar(L) if not any(ca.is_equal(s, v) for v in (y, ydot, t) if v is not None)]
    inputs = [y, ydot] + ([t] if t is not None else []) + free
    names = [s.name() for s in inputs]
    function = ca.Function("euler_lagrange_yddot", inputs, [yddot_expr], names, [yddot.name()])
    return EulerLagrange(L, y, ydot, yddot, residual, yddot_expr, function)
