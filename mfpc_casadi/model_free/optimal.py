"""Optimal control of the ultra-local model in closed form (paper §2.2), orders 1 and 2.

Order 1. With ``F = a`` constant on the horizon, ``dy/dt = a + alpha u``, and the criterion
``J = int_0^H q (y - y_sp)^2 + r u^2 dt`` with ``y(0) = y0``, ``y(H) = y_sp``, the Euler–Lagrange
equation is ``y'' = lambda^2 (y - y_sp)`` with ``lambda = |alpha| sqrt(q / r)``, so

``y*(t) = y_sp + (y0 - y_sp) sinh(lambda (H - t)) / sinh(lambda H)``,
``u*(t) = (dy*/dt - a) / alpha``.

At ``t = 0`` this is exactly an intelligent proportional controller with gain
``K = lambda coth(lambda H)``: ``u*(0) = -(a + K (y0 - y_sp)) / alpha``.

Order 2. With ``d2y/dt2 = a + alpha u``, the same criterion, ``e = y - y_sp``, ``e(0) = e0``,
``de/dt(0) = v0`` and ``e(H) = de/dt(H) = 0``: substituting ``u = (e'' - a) / alpha`` makes ``J``
the integral of a second-order Lagrangian ``L(e, e'')``, whose Euler–Lagrange equation
``L_e - D L_{e'} + D^2 L_{e''} = 0`` (``D = d/dt``) is

``e'''' = -mu^4 e``, ``mu^4 = q alpha^2 / r`` (so ``mu = sqrt(lambda)``),

with the characteristic roots ``mu (+-1 +- i) / sqrt(2)``. Two modes decay,
``exp(-w t) (cos, sin)(w t)``, two grow, written ``exp(-w (H - t)) (cos, sin)(w (H - t))``
(``w = mu / sqrt(2)``) so that nothing overflows for a large ``mu H``; the four boundary
conditions fix their coefficients, and ``u*(t) = (e*''(t) - a) / alpha``. For ``H = inf`` only
the decaying modes remain,

``e*(t) = exp(-w t) (e0 cos(w t) + (v0 + w e0) / w sin(w t))``,

and ``e*''(0) = -mu^2 e0 - sqrt(2) mu v0``: the first move is an intelligent PD controller (iPD)

``u*(0) = -(a + K_P e0 + K_D v0) / alpha`` with ``K_P = mu^2``, ``K_D = sqrt(2) mu``

(closed-loop natural frequency ``mu``, damping ratio ``1 / sqrt(2)``). For a finite horizon,
with ``z = sqrt(2) mu H``,

``K_P(H) = mu^2 (cosh z - cos z) / (cosh z + cos z - 2)``,
``K_D(H) = sqrt(2) mu (sinh z - sin z) / (cosh z + cos z - 2)``,

which tend to ``(mu^2, sqrt(2) mu)`` as ``H -> inf`` and to ``(6 / H^2, 4 / H)`` as ``mu H -> 0``.
That limit is the ``q = 0`` problem, the minimum-energy transfer of the double integrator: the
cubic ``e*(t) = e0 + v0 t + A t^2 / 2 + B t^3 / 6`` with ``e*(H) = e*'(H) = 0`` has
``A = e*''(0) = -6 e0 / H^2 - 4 v0 / H`` and ``B = 12 e0 / H^3 + 6 v0 / H^2``. Numerically the
shapes (:func:`pd_decay_shapes`) use, for ``mu H < 2``, the power-series fundamental solutions of
``e'''' = -mu^4 e`` (exact polynomials for ``mu = 0``, no cancellation as ``mu H -> 0``) and,
above, the damped exponentials (whose 4x4 boundary system has condition number below 7 there).

:func:`euler_lagrange` derives both equations symbolically with CasADi, for ``L(y, y'[, t])``
and ``L(y, y', y''[, t])``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from mfpc_casadi.core.checks import check_alpha
from mfpc_casadi.core.checks import check_order as _check_order


class OptimalControlError(ValueError):
    """An optimal-control problem setting is not usable."""


@dataclass(frozen=True)
class UltraLocalTrajectory:
    """Optimal trajectory of the ultra-local OCP (closed form or numerical), order 1 or 2.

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
        The equivalent iP gain ``K`` with ``u*(0) = -(a + K (y0 - y_sp)) / alpha`` (order 1), or
        ``K_P`` of the iPD law ``u*(0) = -(a + K_P (y0 - y_sp) + K_D ydot0) / alpha`` (order 2).
    method : str
        ``"closed-form"`` or the numerical method that produced it.
    y_func : callable
        ``y*(t)`` on arrays of ``t`` (use the method ``y``).
    ydot_func : callable
        ``dy*/dt(t)`` on arrays of ``t`` (use the methods ``ydot``, ``u``).
    info : dict
        Solver details for numerical solutions (status, iterations, mesh).
    order : int
        ``1`` (``dy/dt = a + alpha u``) or ``2`` (``d2y/dt2 = a + alpha u``). Default: 1.
    ydot0 : float
        ``dy/dt`` at the start of the horizon (order 2; 0 for order 1). Default: 0.
    derivative_gain : float or None
        ``K_D`` of the iPD law (order 2); None for order 1.
    yddot_func : callable or None
        ``d2y*/dt2(t)`` on arrays of ``t`` (use the method ``yddot``; for order 2 also ``u``);
        None when the method does not provide it.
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
    order: int = 1
    ydot0: float = 0.0
    derivative_gain: float | None = None
    yddot_func: Callable[[np.ndarray], np.ndarray] | None = field(default=None, repr=False)

    def y(self, t):
        """Optimal output ``y*(t)``, for ``0 <= t <= horizon`` (a float for a scalar ``t``)."""
        return _scalar_or_array(self.y_func, t)

    def ydot(self, t):
        """Its derivative ``dy*/dt`` (a float for a scalar ``t``)."""
        return _scalar_or_array(self.ydot_func, t)

    def yddot(self, t):
        """Its second derivative ``d2y*/dt2`` (a float for a scalar ``t``).

        Raises :class:`OptimalControlError` when the trajectory does not carry it
        (``yddot_func`` is None: the order-1 collocation solution).
        """
        if self.yddot_func is None:
            raise OptimalControlError(
                f"this {self.method} trajectory (order {self.order}) has no d2y/dt2: use ydot, or the "
                f"closed form mfpc_closed_form")
        return _scalar_or_array(self.yddot_func, t)

    def u(self, t):
        """Optimal input: ``(dy*/dt - a) / alpha`` (order 1), ``(d2y*/dt2 - a) / alpha`` (order 2)."""
        if self.order == 2:
            return (self.yddot(t) - self.a) / self.alpha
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


#: ``mu H`` below which :func:`pd_decay_shapes` uses the power-series fundamental solutions
#: (exact polynomials for ``mu = 0``), and from which the damped exponentials: at the switch
#: both give the gains to a few ulps (the exponentials' 4x4 system has condition number ~7).
PD_SERIES_BELOW = 2.0

#: Terms of the power series ``sum_n (-1)^n k! z^n / (4 n + k)!`` (``z = (mu t)^4 < 16``): the
#: last term is below 1e-22 of the first.
_PD_SERIES_TERMS = 12

#: Its coefficients ``k! / (4 n + k)!``, per ``k = 0..3``, highest ``n`` first (for Horner).
_PD_SERIES_COEFFICIENTS = tuple(
    tuple(math.factorial(k) / math.factorial(4 * n + k) for n in reversed(range(_PD_SERIES_TERMS)))
    for k in range(4))

#: Orders of the ultra-local model.


def check_order(order) -> int:
    """The ultra-local model's order, 1 or 2; an :class:`OptimalControlError` naming it otherwise
    (:func:`~mfpc_casadi.core.checks.check_order`).

    Parameters
    ----------
    order : int
        ``1`` (``dy/dt = F + alpha u``) or ``2`` (``d2y/dt2 = F + alpha u``).

    Examples
    --------
    >>> check_order(2)
    2
    """
    return _check_order(order, error=OptimalControlError)


def pd_decay_rate(alpha: float, q: float, r: float) -> float:
    """``mu = (q alpha^2 / r)^(1/4) = sqrt(lambda)``, the rate of the order-2 optimal modes.

    Computed as ``sqrt(|alpha| sqrt(q / r))``, so it overflows only where ``lambda`` does (then an
    :class:`OptimalControlError`, as for order 1).

    Parameters
    ----------
    alpha : float
        The ultra-local model's ``alpha`` (non-zero).
    q : float
        Weight of ``(y - y_sp)^2``.
    r : float
        Weight of ``u^2``.

    Examples
    --------
    >>> pd_decay_rate(-4.0, 1.0, 1.0)
    2.0
    """
    return math.sqrt(_decay_rate(alpha, q, r))


def _infinite_horizon_rate(rate: float, name: str, alpha: float, q: float, r: float) -> None:
    """An infinite horizon needs a decaying solution: ``rate > 0``."""
    if rate == 0:
        if q > 0:
            raise OptimalControlError(
                f"an infinite horizon needs {name} > 0, but it underflows to 0 for alpha {alpha}, q {q}, r {r}: "
                f"rescale q and r, or use a finite horizon")
        raise OptimalControlError(f"an infinite horizon needs q > 0 ({name} = 0 has no decaying solution)")


def mfpc_pd_gains(alpha: float, horizon: float, q: float = 1.0, r: float = 1.0) -> tuple[float, float]:
    """The iPD gains ``(K_P, K_D)`` equivalent to the order-2 MFPC's first move.

    ``u*(0) = -(a + K_P e0 + K_D v0) / alpha`` (``e0 = y0 - y_sp``, ``v0 = dy/dt(0)``):
    ``(mu^2, sqrt(2) mu)`` for ``H = inf`` (``mu^4 = q alpha^2 / r``), ``-> (6 / H^2, 4 / H)`` as
    ``mu H -> 0`` (exactly that for ``q = 0``); the finite-horizon formulas are in the module
    docstring.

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
    >>> mfpc_pd_gains(-4.0, math.inf)            # mu = 2
    (4.0, 2.8284271247461903)
    >>> mfpc_pd_gains(1.0, 2.0, q=0.0)           # the minimum-energy cubic: (6 / H^2, 4 / H)
    (1.5, 2.0)
    """
    _, _, K_P, K_D = _pd_problem(alpha, horizon, q, r)
    return K_P, K_D


def _pd_problem(alpha: float, horizon: float, q: float, r: float):
    """The checked order-2 problem's shapes and gains ``(p, v, K_P, K_D)``."""
    check_ultra_local_problem(alpha, horizon, q, r)
    mu = pd_decay_rate(alpha, q, r)
    if math.isinf(horizon):
        _infinite_horizon_rate(mu, "mu = (q alpha^2 / r)^(1/4)", alpha, q, r)
    return _pd_shapes(mu, horizon)


def _damped(w: float, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``f = exp(-w s) cos(w s)`` and ``g = exp(-w s) sin(w s)``; exactly 0 where the decay underflows.

    Their derivatives close on them: ``f' = -w (f + g)``, ``g' = w (f - g)``, ``f'' = 2 w^2 g``,
    ``g'' = -2 w^2 f``.
    """
    with np.errstate(over="ignore", invalid="ignore"):  # w s = inf: exp -> 0, cos -> nan, masked
        ws = w * s
        decay = np.exp(-ws)
        live = decay > 0
        return np.where(live, decay * np.cos(ws), 0.0), np.where(live, decay * np.sin(ws), 0.0)


def _pd_decaying_shapes(mu: float):
    """``H = inf`` (or ``mu H`` beyond 1e300): the decaying modes only (``w = mu / sqrt(2)``), and the gains.

    ``e0`` part ``f + g`` (``e(0) = 1``, ``e'(0) = 0``), ``v0`` part ``g / w`` (``e'(0) = 1``);
    ``2 w^2`` and ``2 w`` written ``mu^2`` and ``sqrt(2) mu`` so the gains are those, rounded once.
    """
    w, mu2, root2_mu = mu / math.sqrt(2.0), mu * mu, math.sqrt(2.0) * mu

    def p(t):
        f, g = _damped(w, np.asarray(t, dtype=float))
        return f + g, -root2_mu * g, mu2 * (g - f)

    def v(t):
        f, g = _damped(w, np.asarray(t, dtype=float))
        return g / w, f - g, -root2_mu * f

    return p, v, mu2, root2_mu


def _pd_exponential_shapes(w: float, horizon: float):
    """``mu H >= 2``: ``e = c1 f(t) + c2 g(t) + c3 f(H - t) + c4 g(H - t)`` (see :func:`_damped`), and the gains.

    The rows are ``e(0)``, ``e'(0) / w``, ``e(H)``, ``e'(H) / w``: an identity plus terms of size
    ``exp(-w H) <= 0.25``, so the solve is well conditioned, and for a large ``w H`` the growing
    modes' coefficients are exactly 0 (no overflow anywhere).
    """
    x = w * horizon
    E = math.exp(-x)
    fH, gH = E * math.cos(x), E * math.sin(x)
    A = np.array([[1.0, 0.0, fH, gH],
                  [-1.0, 1.0, fH + gH, gH - fH],
                  [fH, gH, 1.0, 0.0],
                  [-(fH + gH), fH - gH, 1.0, -1.0]])
    coef = np.linalg.solve(A, np.array([[1.0, 0.0], [0.0, 1.0 / w], [0.0, 0.0], [0.0, 0.0]]))
    mu2 = 2.0 * w * w

    def shape(c):
        def evaluate(t):
            t = np.asarray(t, dtype=float)
            f0, g0 = _damped(w, t)
            f1, g1 = _damped(w, horizon - t)  # the growing modes, relative to t = H
            value = c[0] * f0 + c[1] * g0 + c[2] * f1 + c[3] * g1
            d1 = w * (-c[0] * (f0 + g0) + c[1] * (f0 - g0) + c[2] * (f1 + g1) - c[3] * (f1 - g1))
            d2 = mu2 * (c[0] * g0 - c[1] * f0 + c[2] * g1 - c[3] * f1)
            return value, d1, d2
        return evaluate

    # e''(0) = mu^2 (-c2 + c3 g(H) - c4 f(H)), with 2 w^2 = mu^2
    K_P, K_D = (-mu2 * (-c[1] + c[2] * gH - c[3] * fH) for c in coef.T)
    return shape(coef[:, 0]), shape(coef[:, 1]), float(K_P), float(K_D)


def _series_sums(z: np.ndarray) -> list[np.ndarray]:
    """``c_k(z) = sum_n (-1)^n k! z^n / (4 n + k)!``, ``k = 0..3`` (Horner), all ``1`` at ``z = 0``.

    For ``z < 16`` the alternating terms fall off like ``16^n / (4 n)!`` and the sum stays above
    a third of its first term (less than a digit lost); ``z = 0`` gives exactly 1.
    """
    out = []
    for coefficients in _PD_SERIES_COEFFICIENTS:
        acc = 0.0 * z  # a float for a float z (the gains), an array for an array
        for c in coefficients:
            acc = acc * (-z) + c
        out.append(acc)
    return out


def _series_basis(m4: float, tau: np.ndarray) -> list[np.ndarray]:
    """The fundamental solutions ``C_k(tau) = tau^k / k! c_k(m4 tau^4)`` of ``e'''' = -m4 e``.

    ``C_k^(j)(0) = [j = k]``, ``k = 0..3``; the polynomials ``tau^k / k!`` for ``m4 = 0``.
    """
    sums = _series_sums(m4 * tau**4)
    return [c * tau**k / math.factorial(k) for k, c in enumerate(sums)]


def _pd_series_shapes(mu: float, horizon: float):
    """``mu H < 2``: ``e = e0 C0 + v C1 + A C2 + B C3`` in the time ``tau = t / H`` (``m = mu H``).

    ``C_0' = -m^4 C_3``, ``C_k' = C_(k-1)``; ``A``, ``B`` from ``e(1) = e'(1) = 0`` by Cramer's
    rule, written with the sums ``c_k = k! C_k(1)`` (all 1 for ``m = 0``): the determinant
    ``C_2^2 - C_1 C_3`` is ``(3 c_2^2 - 2 c_1 c_3) / 12``, and ``m = 0`` gives exactly
    ``A = -6, B = 12`` (the ``e0`` part) and ``A = -4, B = 6`` (the ``v0`` part).
    """
    m4 = (mu * horizon) ** 4
    c0, c1, c2, c3 = _series_sums(m4)
    det12 = 3.0 * c2 * c2 - 2.0 * c1 * c3
    e0_part = (1.0, 0.0, (-6.0 * c0 * c2 - m4 * c3 * c3 / 3.0) / det12, (m4 * c2 * c3 + 12.0 * c0 * c1) / det12)
    v0_part = (0.0, 1.0, (2.0 * c0 * c3 - 6.0 * c1 * c2) / det12, (12.0 * c1 * c1 - 6.0 * c0 * c2) / det12)

    def shape(c, scale):
        # e(t) = scale * sum c_k C_k(t / H); d/dt = (1 / H) d/dtau
        def evaluate(t):
            b0, b1, b2, b3 = _series_basis(m4, np.asarray(t, dtype=float) / horizon)
            value = c[0] * b0 + c[1] * b1 + c[2] * b2 + c[3] * b3
            d1 = -m4 * c[0] * b3 + c[1] * b0 + c[2] * b1 + c[3] * b2
            d2 = -m4 * (c[0] * b2 + c[1] * b3) + c[2] * b0 + c[3] * b1
            return scale * value, scale * d1 / horizon, scale * d2 / horizon**2
        return evaluate

    # the v0 part: de/dtau(0) = H, i.e. H times the shape with de/dtau(0) = 1; e''(0) is the C_2
    # coefficient (over H^2 for the e0 part, over H for the v0 part)
    with np.errstate(over="ignore", divide="ignore"):  # H^2 may underflow: K_P = inf, refused by the caller
        K_P, K_D = float(-e0_part[2] / np.float64(horizon) ** 2), float(-v0_part[2] / np.float64(horizon))

    return shape(e0_part, 1.0), shape(v0_part, horizon), K_P, K_D


def pd_decay_shapes(mu: float, horizon: float):
    """The order-2 optimal error shapes: ``e*(t) = e0 p(t) + v0 v(t)``, with derivatives.

    ``p`` solves ``e'''' = -mu^4 e`` with ``e(0) = 1``, ``e'(0) = 0``, ``e(H) = e'(H) = 0``, and
    ``v`` the same with ``e(0) = 0``, ``e'(0) = 1``; so ``y*(t) = y_sp + e0 p(t) + v0 v(t)`` and
    ``u*(t) = (e0 p''(t) + v0 v''(t) - a) / alpha``, and ``(K_P, K_D) = (-p''(0), -v''(0))``.
    Evaluated without overflow or cancellation for any ``mu H`` (see the module docstring):
    power series for ``mu H < 2`` (the minimum-energy cubics for ``mu = 0``), damped
    exponentials above, the decaying pair alone for ``H = inf``. Vectorized over ``t``.

    Parameters
    ----------
    mu : float
        ``mu = (q alpha^2 / r)^(1/4) >= 0`` (:func:`pd_decay_rate`).
    horizon : float
        ``H > 0``, or ``inf``.

    Returns
    -------
    (p, v) : tuple of callables
        Each maps an array ``t`` (``0 <= t <= H``) to the tuple ``(shape, d/dt, d2/dt2)`` of
        arrays of ``t``'s shape.

    Raises :class:`OptimalControlError` for a negative or non-finite ``mu``, a horizon that is
    not positive, ``mu = 0`` with ``H = inf``, or shapes whose curvature at 0 (the gains) is not
    finite (a horizon too short for double precision, ``K_P ~ 6 / H^2``).

    Examples
    --------
    >>> p, v = pd_decay_shapes(0.0, 2.0)        # q = 0: the cubic 1 - 3 (t/H)^2 + 2 (t/H)^3
    >>> [round(float(s[0]), 12) for s in p(np.array([1.0]))]
    [0.5, -0.75, 0.0]
    """
    p, v, _, _ = _pd_shapes(float(mu), float(horizon))
    return p, v


def _pd_shapes(mu: float, horizon: float):
    """:func:`pd_decay_shapes` and the gains ``(p, v, K_P, K_D)``."""
    if not (math.isfinite(mu) and mu >= 0):
        raise OptimalControlError(f"mu must be finite and >= 0, got {mu}")
    if not horizon > 0:
        raise OptimalControlError(f"horizon must be positive (or inf), got {horizon}")
    x = mu * horizon
    if math.isinf(horizon) or x > 1e300:
        # beyond mu H ~ 1e3 the growing modes are exactly 0 on [0, H]: the same shapes
        if mu == 0:
            raise OptimalControlError("an infinite horizon needs mu > 0 (mu = 0 has no decaying solution)")
        shapes = _pd_decaying_shapes(mu)
    elif x < PD_SERIES_BELOW:
        shapes = _pd_series_shapes(mu, horizon)
    else:
        shapes = _pd_exponential_shapes(mu / math.sqrt(2.0), horizon)
    K_P, K_D = shapes[2:]
    if not (math.isfinite(K_P) and math.isfinite(K_D)):
        raise OptimalControlError(
            f"the order-2 optimal error shapes for mu {mu} and horizon {horizon} have a non-finite curvature "
            f"e''(0) (K_P, K_D = {K_P}, {K_D}): the horizon is too short for double precision (K_P ~ 6 / H^2), "
            f"or mu too large (K_P ~ mu^2); use a longer horizon or rescale t")
    return shapes


def mfpc_closed_form(y0: float, setpoint: float, a: float, alpha: float, horizon: float,
                     q: float = 1.0, r: float = 1.0, *, order: int = 1, ydot0: float = 0.0) -> UltraLocalTrajectory:
    """Closed-form optimum of the ultra-local OCP (the Euler–Lagrange solution), order 1 or 2.

    Parameters
    ----------
    y0 : float
        Output now.
    setpoint : float
        ``y_sp``, reached at the end of the horizon (``y(H) = y_sp``; order 2 also ``dy/dt(H) = 0``).
    a : float
        ``F`` frozen over the horizon (typically the latest ``F_est``).
    alpha : float
        The ultra-local model's ``alpha`` (non-zero).
    horizon : float
        ``H > 0``, or ``inf`` (then ``y*`` decays as ``exp(-lambda t)``, or for order 2 as
        ``exp(-mu t / sqrt(2))`` times an oscillation).
    q : float
        Weight of ``(y - y_sp)^2`` (``q >= 0``).
    r : float
        Weight of ``u^2`` (``r > 0``).
    order : {1, 2}
        ``1``: ``dy/dt = a + alpha u``; ``2``: ``d2y/dt2 = a + alpha u``. Default: 1.
    ydot0 : float
        ``dy/dt`` now (order 2; must be 0 for order 1). Default: 0.

    Returns
    -------
    UltraLocalTrajectory
        ``.u0``, ``.gain``, ``.y(t)``, ``.ydot(t)``, ``.yddot(t)``, ``.u(t)``; for order 2 also
        ``.derivative_gain`` (``gain``, ``derivative_gain`` = :func:`mfpc_pd_gains`).
        Numerically safe for ``lambda H`` (``mu H``) from 0 to 1e3 and beyond.

    Examples
    --------
    >>> sol = mfpc_closed_form(y0=1.0, setpoint=0.0, a=0.5, alpha=-2.0, horizon=1.0)
    >>> abs(sol.y(1.0)) < 1e-12, abs(sol.u0 - sol.u(0.0)) < 1e-12
    (True, True)
    >>> sol = mfpc_closed_form(1.0, 0.0, a=0.5, alpha=-2.0, horizon=1.0, order=2, ydot0=0.3)
    >>> abs(sol.y(1.0)) < 1e-12, abs(sol.ydot(1.0)) < 1e-12, abs(sol.u0 - sol.u(0.0)) < 1e-12
    (True, True, True)
    """
    y0, setpoint, a, alpha, horizon, q, r, ydot0 = map(float, (y0, setpoint, a, alpha, horizon, q, r, ydot0))
    order = check_order(order)
    for label, v in (("y0", y0), ("setpoint", setpoint), ("a", a), ("ydot0", ydot0)):
        if not math.isfinite(v):
            raise OptimalControlError(f"{label} must be finite, got {v}")
    if order == 1 and ydot0 != 0:
        raise OptimalControlError(
            f"ydot0 = {ydot0} is only used by the order-2 problem (order 1 fixes y(0) alone): pass order=2, "
            f"or leave ydot0 at 0")
    if order == 2:
        return _closed_form_order2(y0, setpoint, a, alpha, horizon, q, r, ydot0)
    gain = mfpc_gain(alpha, horizon, q, r)
    lam = abs(alpha) * math.sqrt(q / r)
    s, ds = decay_shape(lam, horizon)
    e0 = _error_now(y0, setpoint)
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
        # the Euler-Lagrange equation itself: y'' = lambda^2 (y - y_sp)
        yddot_func=lambda t: lam * (lam * (e0 * s(t))),
    )


def _error_now(y0: float, setpoint: float) -> float:
    e0 = y0 - setpoint
    if not math.isfinite(e0):
        raise OptimalControlError(f"y0 - setpoint = {y0} - {setpoint} overflows; rescale y (e.g. other units)")
    return e0


def _closed_form_order2(y0: float, setpoint: float, a: float, alpha: float, horizon: float, q: float, r: float,
                        v0: float) -> UltraLocalTrajectory:
    """:func:`mfpc_closed_form` for ``d2y/dt2 = a + alpha u``: ``e*(t) = e0 p(t) + v0 v(t)``."""
    p, v, K_P, K_D = _pd_problem(alpha, horizon, q, r)
    e0 = _error_now(y0, setpoint)

    # the size of the first move; where it is not finite nothing on the horizon is usable
    u_scale = (abs(a) + K_P * abs(e0) + K_D * abs(v0)) / abs(alpha)
    if not math.isfinite(u_scale):
        raise OptimalControlError(
            f"the optimal input is not finite: |u*(0)| reaches (|a| + K_P |y0 - setpoint| + K_D |ydot0|) / |alpha| "
            f"= ({abs(a):g} + {K_P:g} * {abs(e0):g} + {K_D:g} * {abs(v0):g}) / {abs(alpha):g}, beyond double "
            f"precision (alpha {alpha}, horizon {horizon}, q {q}, r {r}); rescale y, u or t (other units), or use "
            f"a longer horizon")

    def part(k):
        def combination(t):
            ps, vs = p(t), v(t)
            return e0 * ps[k] + v0 * vs[k]
        return combination

    value = part(0)
    return UltraLocalTrajectory(
        y0=y0, setpoint=setpoint, a=a, alpha=alpha, horizon=horizon, q=q, r=r,
        u0=-(a + K_P * e0 + K_D * v0) / alpha, gain=K_P, method="closed-form",
        y_func=lambda t: setpoint + value(t), ydot_func=part(1),
        order=2, ydot0=v0, derivative_gain=K_D, yddot_func=part(2),
    )


@dataclass(frozen=True)
class EulerLagrange:
    """The Euler–Lagrange equation of a Lagrangian ``L(y, ydot[, t])`` or ``L(y, ydot, yddot[, t])``.

    Derived with CasADi by :func:`euler_lagrange`. Order 1 (``L(y, y'[, t])``): a second-order
    ODE solved for ``y''``. Order 2 (``L(y, y', y''[, t])``): a fourth-order ODE solved for
    ``y''''``; then ``yddot`` is the given symbol and ``yddot_expr`` is None (``y''`` is a
    state of that ODE, not its solved highest derivative): ``highest``, ``highest_expr`` hold the
    equation for both orders.

    Parameters
    ----------
    lagrangian : casadi.SX
        ``L`` as given.
    y : casadi.SX
        The symbol of ``y``.
    ydot : casadi.SX
        The symbol of ``dy/dt``.
    yddot : casadi.SX
        The symbol of ``d2y/dt2`` (created here for order 1; given for order 2).
    residual : casadi.SX
        The equation ``residual = 0``: ``L_y - D L_{y'}`` (order 1) or
        ``L_y - D L_{y'} + D^2 L_{y''}`` (order 2), ``D`` the total time derivative; an
        expression of the jet ``y, y', ..., highest`` (and ``t``).
    yddot_expr : casadi.SX or None
        Order 1: ``d2y/dt2`` solved from it (the equation is linear in ``yddot``):
        ``(L_y - L_{ydot y} ydot - L_{ydot t}) / L_{ydot ydot}``. Order 2: None.
    function : casadi.Function
        ``function(y, ydot[, t], params...) -> yddot`` (order 1) or
        ``function(y, ydot, yddot, y_dddot[, t], params...) -> y''''`` (order 2): the ODE,
        numerically; its arguments are named after the symbols.
    order : int
        ``1`` or ``2``, the order of the Lagrangian. Default: 1.
    highest : casadi.SX or None
        The symbol of the highest derivative the equation is solved for: ``yddot`` (order 1) or
        ``d4y/dt4`` (order 2, created here).
    highest_expr : casadi.SX or None
        That derivative solved from the equation (order 1: ``yddot_expr``; order 2: the
        equation is linear in ``y''''`` with coefficient ``L_{y'' y''}``).
    jet : tuple of casadi.SX
        ``(y, ydot, yddot)`` (order 1) or ``(y, ydot, yddot, y_dddot, y_ddddot)`` (order 2): the
        symbols ``residual`` is written in.
    """

    lagrangian: object
    y: object
    ydot: object
    yddot: object
    residual: object
    yddot_expr: object
    function: object
    order: int = 1
    highest: object = None
    highest_expr: object = None
    jet: tuple = ()

    def __str__(self) -> str:
        import casadi as ca

        if self.highest is None:  # built by hand with the order-1 fields only
            return f"{self.yddot} = {ca.simplify(self.yddot_expr)}"
        return f"{self.highest} = {ca.simplify(self.highest_expr)}"


def euler_lagrange(L, y, ydot, t=None, *, yddot=None) -> EulerLagrange:
    """Derive the Euler–Lagrange equation of a scalar Lagrangian of order 1 or 2.

    Order 1, ``L(y, y'[, t])``: ``L_y - D L_{y'} = 0``, solved for ``y''``. Order 2 (pass
    ``yddot``), ``L(y, y', y''[, t])``: ``L_y - D L_{y'} + D^2 L_{y''} = 0``, solved for
    ``y''''``, with ``D f = df/dt + sum_k df/dy_k y_(k+1)`` the total time derivative along the
    jet ``y, y', y'', y''', y''''``.

    Parameters
    ----------
    L : casadi.SX
        Scalar Lagrangian, an expression of ``y``, ``ydot`` (``yddot``) and possibly ``t`` and free
        parameter symbols, which stay symbolic.
    y : casadi.SX
        Scalar symbol of the output.
    ydot : casadi.SX
        Scalar symbol of its derivative.
    t : casadi.SX, optional
        The time symbol, for a time-varying Lagrangian.
    yddot : casadi.SX, optional
        Scalar symbol of the second derivative: the Lagrangian is then of order 2.

    Returns
    -------
    EulerLagrange
        The raw equation (``.residual``), the highest derivative solved from it
        (``.highest_expr``; ``.yddot_expr`` for order 1) and a CasADi ``Function`` to evaluate
        it. ``str()`` shows ``y_ddot = ...`` (order 1) or ``y_ddddot = ...`` (order 2).

    Examples
    --------
    The paper's criterion ``q (y - y_sp)^2 + r u^2`` with ``u = (ydot - a) / alpha``:

    >>> import casadi as ca
    >>> y, ydot, ysp, a, alpha, q, r = (ca.SX.sym(n) for n in ("y", "ydot", "ysp", "a", "alpha", "q", "r"))
    >>> el = euler_lagrange(q * (y - ysp)**2 + r * ((ydot - a) / alpha)**2, y, ydot)
    >>> f = ca.Function("f", [y, ydot, ysp, a, alpha, q, r], [el.yddot_expr])
    >>> float(f(2.0, 0.3, 1.0, 0.5, -2.0, 3.0, 1.5))     # (q alpha^2 / r) (y - y_sp) = 8
    8.0

    and for the order-2 model, ``u = (yddot - a) / alpha``: ``y'''' = -(q alpha^2 / r) (y - y_sp)``

    >>> yddot = ca.SX.sym("yddot")
    >>> el = euler_lagrange(q * (y - ysp)**2 + r * ((yddot - a) / alpha)**2, y, ydot, yddot=yddot)
    >>> out = el.function(y=2.0, ydot=0.3, yddot=0.7, y_dddot=-0.1, ysp=1.0, a=0.5, alpha=-2.0, q=3.0, r=1.5)
    >>> float(out["y_ddddot"])
    -8.0
    """
    import casadi as ca

    given = (("y", y), ("ydot", ydot)) + ((("t", t),) if t is not None else ()) \
        + ((("yddot", yddot),) if yddot is not None else ())
    for label, sym in given:
        if not (isinstance(sym, ca.SX) and sym.is_scalar() and sym.is_symbolic()):
            raise OptimalControlError(f"{label} must be a scalar casadi.SX symbol, got {sym!r}")
    if not (isinstance(L, ca.SX) and L.is_scalar()):
        raise OptimalControlError(f"the Lagrangian must be a scalar casadi.SX expression, got {L!r}")
    if yddot is None:
        return _euler_lagrange_order1(L, y, ydot, t)
    for i, (label, sym) in enumerate(given):
        for other, sym2 in given[i + 1:]:
            if ca.is_equal(sym, sym2):
                raise OptimalControlError(f"{label} and {other} are the same symbol {sym}: use one symbol each")
    return _euler_lagrange_order2(L, y, ydot, yddot, t)


def _free_symbols(L, jet_and_time) -> list:
    """The symbols of ``L`` that are neither the jet nor ``t``: parameters, kept symbolic."""
    import casadi as ca

    return [s for s in ca.symvar(L) if not any(ca.is_equal(s, v) for v in jet_and_time if v is not None)]


def _euler_lagrange_order1(L, y, ydot, t) -> EulerLagrange:
    import casadi as ca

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
    free = _free_symbols(L, (y, ydot, t))
    inputs = [y, ydot] + ([t] if t is not None else []) + free
    names = [s.name() for s in inputs]
    function = ca.Function("euler_lagrange_yddot", inputs, [yddot_expr], names, [yddot.name()])
    return EulerLagrange(L, y, ydot, yddot, residual, yddot_expr, function,
                         order=1, highest=yddot, highest_expr=yddot_expr, jet=(y, ydot, yddot))


def _total_derivative(f, jet, t):
    """``D f = df/dt + sum_k df/dy_k y_(k+1)``: the time derivative of ``f(jet, t)`` along a trajectory.

    ``f`` must not depend on the last jet symbol (there is no ``y_(k+1)`` for it).
    """
    import casadi as ca

    out = ca.jacobian(f, t) if t is not None else ca.SX(0)
    for low, high in zip(jet[:-1], jet[1:]):
        out = out + ca.jacobian(f, low) * high
    return out


def _euler_lagrange_order2(L, y, ydot, yddot, t) -> EulerLagrange:
    import casadi as ca

    y3, y4 = ca.SX.sym(f"{y.name()}_dddot"), ca.SX.sym(f"{y.name()}_ddddot")
    jet = (y, ydot, yddot, y3, y4)
    L_y, L_v, L_a = (ca.jacobian(L, s) for s in (y, ydot, yddot))
    if ca.simplify(ca.jacobian(L_a, yddot)).is_zero():
        raise OptimalControlError(
            "dL/dyddot does not depend on yddot: the Euler–Lagrange equation is not a fourth-order ODE "
            "(degenerate Lagrangian; if L does not depend on yddot at all, call euler_lagrange without yddot)")
    residual = L_y - _total_derivative(L_v, jet, t) + _total_derivative(_total_derivative(L_a, jet, t), jet, t)
    # y'''' enters only through D(D L_a), as L_{y''y''} y'''': the equation is affine in it
    coefficient = ca.jacobian(residual, y4)
    highest_expr = ca.simplify(-ca.substitute(residual, y4, ca.SX(0)) / coefficient)
    free = _free_symbols(L, (y, ydot, yddot, t))
    inputs = [y, ydot, yddot, y3] + ([t] if t is not None else []) + free
    names = [s.name() for s in inputs]
    function = ca.Function("euler_lagrange_y4", inputs, [highest_expr], names, [y4.name()])
    return EulerLagrange(L, y, ydot, yddot, residual, None, function,
                         order=2, highest=y4, highest_expr=highest_expr, jet=jet)
