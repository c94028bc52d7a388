"""Sampled-data stability of iP / MFPC loops on the ultra-local model.

The loop analysed is the one the controller believes in, with an uncertain gain: the plant
``dy/dt = F + alpha_true u`` (``F`` constant), sampled every ``Ts`` with a zero-order-hold input;
the controller's estimator is the FIR filter of :mod:`mfpc_casadi.model_free.estimation` over the last
``N + 1`` outputs and ``N`` applied inputs (with the controller's ``alpha``), refreshed at every
control instant (every ``M = control_period / Ts`` samples), and the input law (``update``) is

- ``"hold"``: ``u = -(F_est + K e_c) / alpha`` computed at the control instant and held for the
  period (an iP, or an MFPC applying ``u*(0)``; MFPC: ``K = lambda coth(lambda H)``);
- ``"feedback"``: ``u_k = -(F_est,c + K e_k) / alpha`` at every sample, ``F_est`` held from the
  control instant;
- ``"play"``: the MFPC's open-loop ``u*`` over the period, sample-averaged
  (``u_i = ((y*(t_{i+1}) - y*(t_i)) / Ts - F_est) / alpha``).

Everything is linear in the deviations from the equilibrium, so one control period maps the
state ``z = [y_{c-N} .. y_c, u_{c-N} .. u_{c-1}]`` linearly to the next one; the loop is
asymptotically stable iff that map's spectral radius is below 1. The map is built exactly by
propagating the identity matrix through one period. It says nothing about the plant's own
unmodelled dynamics (the CSTR's concentration has relative degree 2): it is the check of the
controller's settings against the ultra-local model and a gain uncertainty ``alpha_true/alpha``.

Order 2 (``order=2``): the plant ``d2y/dt2 = F + alpha_true u``, sampled with a zero-order-hold
input, is exactly ``y+ = y + Ts v + Ts^2 / 2 alpha_true u``, ``v+ = v + Ts alpha_true u``
(``v = dy/dt``); the controller's order-2 estimator gives ``F_est`` and ``ydot_est`` (its rate at
the newest sample) from the window, and the law is the iPD (``K_P = gain``, ``K_D =
derivative_gain``; the MFPC's first optimal move of order 2 has this form):

- ``"hold"``: ``u = -(F_est + K_P e_c + K_D ydot_est,c) / alpha`` at the control instant, held;
- ``"feedback"``: ``u_k = -(F_est,c + K_P e_k + K_D ydot_est,k) / alpha`` at every sample,
  ``F_est`` held from the control instant, ``ydot_est,k`` the estimator's rate at sample ``k``
  (the estimator runs every sample);

(``"play"`` is order 1 only). The state ``z = [v_c, y_{c-N} .. y_c, u_{c-N} .. u_{c-1}]`` has
``2 N + 2`` entries. With ``alpha_true = alpha`` the estimator is exact on the loop's own data
(held inputs into the model itself), so once the window holds only such data ``F_est`` and
``ydot_est`` are exact and the estimator's modes vanish (eigenvalue 0): whatever the window, the
spectrum is that of the ideal sampled iPD ``[e, v]+ = A [e, v]`` with
``A = [[1 - d^2 K_P / 2, d - d^2 K_D / 2], [-d K_P, 1 - d K_D]]``, ``d = Delta`` for ``"hold"``
(``d = Ts`` and ``A^M`` per period for ``"feedback"``). Jury's test on its characteristic
polynomial ``l^2 - (2 - d^2 K_P / 2 - d K_D) l + 1 - d K_D + d^2 K_P / 2`` gives the stable region
``K_P > 0``, ``K_P d / 2 < K_D < 2 / d``, which tends to the continuous iPD's quadrant
(``e'' = -K_P e - K_D e'``: ``K_P, K_D > 0``) as ``d -> 0``. A gain error ``alpha_true != alpha``
breaks that exactness and brings the window's lag into the loop (``alpha_true = 4 alpha``
destabilizes loops that are stable with the exact gain).

Examples
--------
>>> from mfpc_casadi.model_free.stability import spectral_radius
>>> spectral_radius(alpha=-5.0, gain=5.0, window=1.0, sample_time=0.1, control_period=1.0) > 1   # paper's h loop
True
>>> spectral_radius(alpha=-5.0, gain=0.5, window=1.0, sample_time=0.1, control_period=1.0) < 1
True
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from mfpc_casadi.core.checks import check_alpha, positive, whole_multiple
from mfpc_casadi.model_free.estimation import EstimatorError, check_order, estimator_weights, window_intervals
from mfpc_casadi.model_free.optimal import OptimalControlError, decay_shape, mfpc_gain

#: How a model-free move is applied between control instants (the glossary's ``update``).
UPDATE_MODES = ("hold", "play", "feedback")


class StabilityError(ValueError):
    """A setting of the stability analysis is not usable."""


class UnstableLoopWarning(UserWarning):
    """A configured model-free loop is predicted unstable on its ultra-local model."""


def _samples_per_period(control_period: float, sample_time: float) -> int:
    return whole_multiple(control_period, sample_time, "control_period", "sample_time", StabilityError)


def _check_law(alpha: float, gain: float, alpha_true: float | None, update: str) -> tuple[float, float, float]:
    """``alpha``, ``gain`` and ``alpha_true`` (default ``alpha``) as checked floats."""
    if update not in UPDATE_MODES:
        raise StabilityError(f"unknown update {update!r}; use one of {UPDATE_MODES}")
    alpha = check_alpha(alpha, error=StabilityError)
    alpha_true = alpha if alpha_true is None else float(alpha_true)
    if not math.isfinite(alpha_true):
        raise StabilityError(f"alpha_true must be finite, got {alpha_true}")
    if not (math.isfinite(gain) and gain >= 0):
        raise StabilityError(f"gain must be finite and >= 0, got {gain}")
    return alpha, float(gain), alpha_true


def _check_order(order, derivative_gain, update: str) -> tuple[int, float | None]:
    """``order`` (1 or 2) and ``K_D`` (None for order 1, a finite float >= 0 for order 2)."""
    try:
        order = check_order(order)
    except EstimatorError as err:
        raise StabilityError(str(err)) from None
    if order == 1:
        if derivative_gain is not None:
            raise StabilityError(f"derivative_gain {derivative_gain!r} is for order 2 only (the iPD law); an order-1 "
                                 f"loop has no derivative term: leave it None or pass order=2")
        return 1, None
    if update == "play":
        raise StabilityError("update 'play' is order 1 only; an order-2 loop is checked with update 'hold' or "
                             "'feedback' (the iPD law)")
    if derivative_gain is None:
        raise StabilityError("order 2 needs derivative_gain, the K_D of the iPD law u = -(F + K_P e + K_D de/dt) "
                             "/ alpha")
    try:
        kd = float(derivative_gain)
    except (TypeError, ValueError):
        raise StabilityError(f"derivative_gain must be a number, got {derivative_gain!r}") from None
    if isinstance(derivative_gain, bool) or not (math.isfinite(kd) and kd >= 0):
        raise StabilityError(f"derivative_gain must be finite and >= 0, got {derivative_gain!r}")
    return 2, kd


def _play_slopes(alpha: float, horizon: float | None, q: float, r: float, m: int, sample_time: float) -> np.ndarray:
    """Per sample of a period, the slope of the MFPC plan's error shape (``"play"``): ``y*`` moves
    by ``slope * e_c * Ts`` over that sample."""
    if horizon is None:
        raise StabilityError("update 'play' needs the MFPC horizon (and q, r)")
    try:
        mfpc_gain(alpha, horizon, q, r)  # validates the problem
    except OptimalControlError as err:
        raise StabilityError(str(err)) from err
    lam = abs(alpha) * math.sqrt(q / r)
    shape, _ = decay_shape(lam, horizon)
    tau = np.minimum(np.arange(m + 1) * sample_time, horizon)
    # y* stays at the set-point after the horizon: s = 0 there
    s = np.where(np.arange(m + 1) * sample_time >= horizon, 0.0, shape(tau))
    return np.diff(s) / sample_time


def closed_loop_matrix(alpha: float, gain: float, window: float, sample_time: float, control_period: float,
                       alpha_true: float | None = None, update: str = "hold", horizon: float | None = None,
                       q: float = 1.0, r: float = 1.0, order: int = 1,
                       derivative_gain: float | None = None) -> np.ndarray:
    """The linear map of one control period, on ``z = [y_{c-N}, ..., y_c, u_{c-N}, ..., u_{c-1}]``
    (order 2: ``z = [v_c, y_{c-N}, ..., y_c, u_{c-N}, ..., u_{c-1}]``).

    Parameters
    ----------
    alpha : float
        The controller's ``alpha`` (used by the estimator and the control law).
    gain : float
        ``K`` of the law (``"hold"`` and ``"feedback"``; ``K_P`` for order 2); ignored by ``"play"``.
    window : float
        Estimator window ``T = N Ts`` (time units of the plant).
    sample_time : float
        ``Ts``.
    control_period : float
        ``Delta = M Ts``, the time between two control instants.
    alpha_true : float, optional
        The plant's true high-frequency gain (default: ``alpha``, no uncertainty).
    update : {"hold", "play", "feedback"}
        How the move is applied between control instants (module docstring).
    horizon : float, optional
        The MFPC horizon, needed by ``"play"`` (the shape of ``y*``).
    q : float
        The MFPC weight of ``(y - y_sp)^2`` (``"play"``).
    r : float
        The MFPC weight of ``u^2`` (``"play"``).
    order : {1, 2}
        The ultra-local model's order (module docstring).
    derivative_gain : float, optional
        ``K_D`` of the order-2 (iPD) law; required for order 2, None for order 1.

    Returns
    -------
    numpy.ndarray, shape (2N + 1, 2N + 1), order 2: (2N + 2, 2N + 2)

    Examples
    --------
    >>> phi = closed_loop_matrix(alpha=2.0, gain=1.0, window=0.2, sample_time=0.1, control_period=0.1)
    >>> phi.shape
    (5, 5)
    >>> closed_loop_matrix(alpha=2.0, gain=1.0, window=0.3, sample_time=0.1, control_period=0.1,
    ...                    order=2, derivative_gain=2.0).shape
    (8, 8)
    """
    order, derivative_gain = _check_order(order, derivative_gain, update)
    if order == 2:
        return _closed_loop_matrix2(alpha, gain, derivative_gain, window, sample_time, control_period, alpha_true,
                                    update)
    alpha, gain, alpha_true = _check_law(alpha, gain, alpha_true, update)
    n = window_intervals(window, sample_time)
    m = _samples_per_period(control_period, sample_time)
    w = estimator_weights(n, sample_time)
    slopes = _play_slopes(alpha, horizon, q, r, m, sample_time) if update == "play" else None
    z = np.eye(2 * n + 1)
    yh, uh = z[: n + 1].copy(), z[n + 1:].copy()  # rows: samples; columns: basis directions
    f_est = w.y_weights @ yh + alpha * (w.u_weights @ uh)
    e_c = yh[-1].copy()
    for i in range(m):
        if update == "hold":
            u = -(f_est + gain * e_c) / alpha
        elif update == "feedback":
            u = -(f_est + gain * yh[-1]) / alpha
        else:
            u = (slopes[i] * e_c - f_est) / alpha
        y_next = yh[-1] + sample_time * alpha_true * u
        yh = np.vstack([yh[1:], y_next])
        uh = np.vstack([uh[1:], u])
    return np.vstack([yh, uh])


def _closed_loop_matrix2(alpha: float, gain: float, derivative_gain: float, window: float, sample_time: float,
                         control_period: float, alpha_true: float | None, update: str) -> np.ndarray:
    """The order-2 period map (module docstring), built by propagating the identity."""
    alpha, gain, alpha_true = _check_law(alpha, gain, alpha_true, update)
    n = window_intervals(window, sample_time)
    m = _samples_per_period(control_period, sample_time)
    w = estimator_weights(n, sample_time, order=2)
    ts = sample_time
    z = np.eye(2 * n + 2)
    v, yh, uh = z[0].copy(), z[1:n + 2].copy(), z[n + 2:].copy()  # rows: samples; columns: basis directions
    f_est = w.y_weights @ yh + alpha * (w.u_weights @ uh)
    rate_c = w.ydot_y_weights @ yh + alpha * (w.ydot_u_weights @ uh)
    e_c = yh[-1].copy()
    for _ in range(m):
        if update == "hold":
            u = -(f_est + gain * e_c + derivative_gain * rate_c) / alpha
        else:  # "feedback": the rate estimated from the current window, F_est held
            rate = w.ydot_y_weights @ yh + alpha * (w.ydot_u_weights @ uh)
            u = -(f_est + gain * yh[-1] + derivative_gain * rate) / alpha
        # the exact zero-order-hold step of d2y/dt2 = alpha_true u
        y_next = yh[-1] + ts * v + ts**2 / 2 * alpha_true * u
        v = v + ts * alpha_true * u
        yh = np.vstack([yh[1:], y_next])
        uh = np.vstack([uh[1:], u])
    return np.vstack([v, yh, uh])


def spectral_radius(alpha: float, gain: float, window: float, sample_time: float, control_period: float,
                    alpha_true: float | None = None, update: str = "hold", horizon: float | None = None,
                    q: float = 1.0, r: float = 1.0, order: int = 1, derivative_gain: float | None = None) -> float:
    """Spectral radius of :func:`closed_loop_matrix` (per control period); < 1 means stable.

    Parameters
    ----------
    alpha : float
        The controller's ``alpha``.
    gain : float
        ``K`` of the law (``"hold"`` and ``"feedback"``).
    window : float
        Estimator window ``T``.
    sample_time : float
        ``Ts``.
    control_period : float
        ``Delta``, a whole multiple of ``sample_time``.
    alpha_true : float, optional
        The plant's true high-frequency gain (default: ``alpha``).
    update : {"hold", "play", "feedback"}
        How the move is applied between control instants.
    horizon : float, optional
        The MFPC horizon (``"play"``).
    q : float
        The MFPC weight of ``(y - y_sp)^2`` (``"play"``).
    r : float
        The MFPC weight of ``u^2`` (``"play"``).

    order : {1, 2}
        The ultra-local model's order.
    derivative_gain : float, optional
        ``K_D`` of the order-2 (iPD) law; required for order 2.

    Examples
    --------
    >>> round(spectral_radius(alpha=1.0, gain=0.0, window=1.0, sample_time=0.1, control_period=0.1), 9)   # K = 0: marginal
    1.0
    >>> spectral_radius(alpha=1.0, gain=1.0, window=0.5, sample_time=0.1, control_period=0.1,
    ...                 order=2, derivative_gain=2.0) < 1
    True
    """
    phi = closed_loop_matrix(alpha, gain, window, sample_time, control_period, alpha_true, update, horizon, q, r,
                             order, derivative_gain)
    rho = float(np.max(np.abs(np.linalg.eigvals(phi))))
    if order == 2 and gain == 0:
        # K_P = 0 leaves a constant offset (y window constant, v = 0, u at equilibrium) a fixed
        # point: the eigenvalue 1 is exact (doubled, a Jordan block, when K_D = 0 too), and the
        # eigenvalue solver's rounding must not turn it into a "stable" 1 - 1e-15
        rho = max(rho, 1.0)
    return rho


def stable_gain_range(alpha: float, window: float, sample_time: float, control_period: float,
                      alpha_true: float | None = None, update: str = "hold", gain_max: float | None = None,
                      points: int = 200, rtol: float = 1e-6) -> tuple[float, float] | None:
    """The interval of gains ``K > 0`` for which the loop is stable (``"hold"``/``"feedback"``).

    Scans ``K`` on a log grid from ``1e-4 / Delta`` to ``gain_max`` (default ``1e3 / Delta``,
    ``Delta`` the control period) and refines both ends of the first stable interval by
    bisection. Returns ``(K_low, K_high)``, or None when no scanned gain is stable (e.g. when
    ``alpha_true / alpha`` is too large or of the wrong sign). ``K_low`` is the grid's first
    point when the loop is stable down to ``K -> 0`` (where it becomes marginal).

    Parameters
    ----------
    alpha : float
        The controller's ``alpha``.
    window : float
        Estimator window ``T``.
    sample_time : float
        ``Ts``.
    control_period : float
        ``Delta``, a whole multiple of ``sample_time``.
    alpha_true : float, optional
        The plant's true high-frequency gain (default: ``alpha``).
    update : {"hold", "feedback"}
        How the move is applied between control instants (``"play"`` has no gain to scan).
    gain_max : float, optional
        Largest gain scanned.
    points : int
        Points of the log grid.
    rtol : float
        Relative accuracy of the two ends.

    Examples
    --------
    >>> lo, hi = stable_gain_range(alpha=-5.0, window=1.0, sample_time=0.1, control_period=1.0)
    >>> 0.5 < hi < 5.0      # the paper's level loop (K >= 5) is outside
    True
    """
    if update == "play":
        raise StabilityError("stable_gain_range scans K: use update 'hold' or 'feedback'")
    control_period = positive("control_period", control_period, StabilityError)
    gain_max = 1e3 / control_period if gain_max is None else float(gain_max)
    gains = np.geomspace(1e-4 / control_period, gain_max, points)

    def stable(k):
        return spectral_radius(alpha, k, window, sample_time, control_period, alpha_true, update) < 1.0

    return _first_stable_interval(stable, gains, rtol)


def _first_stable_interval(stable, gains: np.ndarray, rtol: float) -> tuple[float, float] | None:
    """The first run of stable grid gains, both ends refined by geometric bisection."""
    flags = np.array([stable(k) for k in gains])
    if not flags.any():
        return None
    first = int(np.argmax(flags))
    last = first
    while last + 1 < gains.size and flags[last + 1]:
        last += 1

    def edge(inside, outside):
        while abs(outside - inside) > rtol * inside:
            mid = math.sqrt(inside * outside)
            inside, outside = (mid, outside) if stable(mid) else (inside, mid)
        return inside

    lo = gains[first] if first == 0 else edge(gains[first], gains[first - 1])
    hi = gains[last] if last == gains.size - 1 else edge(gains[last], gains[last + 1])
    return float(lo), float(hi)


def stable_gain_region(alpha: float, window: float, sample_time: float, control_period: float, gains,
                       derivative_gains, alpha_true: float | None = None, update: str = "hold") -> np.ndarray:
    """Which ``(K_P, K_D)`` of a grid make the order-2 (iPD) loop stable.

    Parameters
    ----------
    alpha : float
        The controller's ``alpha`` (of ``d2y/dt2 = F + alpha u``).
    window : float
        Estimator window ``T`` (at least 3 sample times).
    sample_time : float
        ``Ts``.
    control_period : float
        ``Delta``, a whole multiple of ``sample_time``.
    gains : array_like, shape (P,)
        The ``K_P`` to try (finite, >= 0).
    derivative_gains : array_like, shape (D,)
        The ``K_D`` to try (finite, >= 0).
    alpha_true : float, optional
        The plant's true high-frequency gain (default: ``alpha``).
    update : {"hold", "feedback"}
        How the move is applied between control instants.

    Returns
    -------
    numpy.ndarray of bool, shape (P, D)
        ``[i, j]``: the spectral radius with ``K_P = gains[i]``, ``K_D = derivative_gains[j]`` is
        below 1.

    Examples
    --------
    >>> stable_gain_region(1.0, 0.5, 0.1, 0.1, gains=[0.0, 1.0], derivative_gains=[0.0, 2.0])
    array([[False, False],
           [False,  True]])
    """
    if update == "play":
        raise StabilityError("stable_gain_region scans K_P and K_D of the iPD law: use update 'hold' or 'feedback'")
    kp = _gain_grid("gains", gains)
    kd = _gain_grid("derivative_gains", derivative_gains)
    out = np.zeros((kp.size, kd.size), dtype=bool)
    for i, k in enumerate(kp):
        for j, d in enumerate(kd):
            rho = spectral_radius(alpha, float(k), window, sample_time, control_period, alpha_true, update,
                                  order=2, derivative_gain=float(d))
            out[i, j] = rho < 1.0
    return out


def _gain_grid(name: str, values) -> np.ndarray:
    """A 1-D array of finite gains >= 0."""
    try:
        arr = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise StabilityError(f"{name} must be a sequence of numbers, got {values!r}") from None
    if arr.size == 0 or not np.all(np.isfinite(arr) & (arr >= 0)):
        raise StabilityError(f"{name} must be a non-empty sequence of finite gains >= 0, got {values!r}")
    return arr


def settling_time(radius: float, control_period: float, fraction: float = 0.02) -> float:
    """The predicted time for the slowest mode to fall to ``fraction`` of its size.

    ``control_period * ln(fraction) / ln(radius)``: the slowest mode shrinks by ``radius`` per
    control period. ``inf`` when ``radius >= 1`` (no settling), 0 for ``radius = 0``.

    Parameters
    ----------
    radius : float
        The spectral radius per control period (:func:`spectral_radius`), >= 0.
    control_period : float
        ``Delta``, the period the radius is per.
    fraction : float
        What is left of the mode at the settling time, in ``(0, 1)`` (0.02: the 2 % settling time).

    Examples
    --------
    >>> round(settling_time(0.5, 0.1, fraction=0.25), 12)      # two halvings
    0.2
    >>> settling_time(1.0, 0.1)
    inf
    """
    control_period = positive("control_period", control_period, StabilityError)
    try:
        rho, frac = float(radius), float(fraction)
    except (TypeError, ValueError):
        raise StabilityError(f"radius and fraction must be numbers, got {radius!r} and {fraction!r}") from None
    if not rho >= 0:
        raise StabilityError(f"radius must be a spectral radius >= 0, got {radius!r}")
    if not 0 < frac < 1:
        raise StabilityError(f"fraction must lie in (0, 1), e.g. 0.02 for the 2 % settling time; got {fraction!r}")
    if rho >= 1:
        return math.inf
    if rho == 0:
        return 0.0
    return control_period * math.log(frac) / math.log(rho)


@dataclass(frozen=True)
class LoopStability:
    """The stability verdict of one configured loop.

    Parameters
    ----------
    loop : str
        ``"output<-input"``.
    gain : float
        The equivalent gain ``K`` (MFPC: ``lambda coth(lambda H)``).
    radius : float
        Spectral radius per control period.
    stable : bool
        ``radius < 1``.
    alpha_ratio : float
        ``alpha_true / alpha`` assumed.
    derivative_gain : float, optional
        ``K_D`` of an order-2 (iPD) loop, whose ``gain`` is ``K_P``; None for order 1.
    """

    loop: str
    gain: float
    radius: float
    stable: bool
    alpha_ratio: float
    derivative_gain: float | None = None

    def __str__(self) -> str:
        verdict = "stable" if self.stable else "UNSTABLE"
        if self.derivative_gain is None:
            gains = f"K = {self.gain:.4g}"
        else:
            gains = f"K_P = {self.gain:.4g}, K_D = {self.derivative_gain:.4g}"
        return (f"{self.loop}: {gains}, spectral radius {self.radius:.4g} per control period "
                f"(alpha_true/alpha = {self.alpha_ratio:g}) -> {verdict}")


def check_loop(loop: str, alpha: float, gain: float, window: float, sample_time: float, control_period: float,
               alpha_true: float | None = None, update: str = "hold", horizon: float | None = None,
               q: float = 1.0, r: float = 1.0, order: int = 1, derivative_gain: float | None = None) -> LoopStability:
    """:func:`spectral_radius` of one loop, as a :class:`LoopStability` verdict.

    Parameters
    ----------
    loop : str
        The loop's name in the verdict, ``"output<-input"``.
    alpha : float
        The controller's ``alpha``.
    gain : float
        The equivalent gain ``K`` (MFPC: ``lambda coth(lambda H)``; ``K_P`` for order 2).
    window : float
        Estimator window ``T``.
    sample_time : float
        ``Ts``.
    control_period : float
        ``Delta``, a whole multiple of ``sample_time``.
    alpha_true : float, optional
        The plant's true high-frequency gain (default: ``alpha``).
    update : {"hold", "play", "feedback"}
        How the move is applied between control instants.
    horizon : float, optional
        The MFPC horizon (``"play"``).
    q : float
        The MFPC weight of ``(y - y_sp)^2`` (``"play"``).
    r : float
        The MFPC weight of ``u^2`` (``"play"``).
    order : {1, 2}
        The ultra-local model's order.
    derivative_gain : float, optional
        ``K_D`` of the order-2 (iPD) law; required for order 2.

    Examples
    --------
    >>> check_loop("h<-F", alpha=-5.0, gain=5.0, window=1.0, sample_time=0.1, control_period=1.0).stable
    False
    >>> print(check_loop("y<-u", alpha=1.0, gain=1.0, window=0.5, sample_time=0.1, control_period=0.1,
    ...                  order=2, derivative_gain=2.0))        # doctest: +ELLIPSIS
    y<-u: K_P = 1, K_D = 2, spectral radius 0.9... per control period (alpha_true/alpha = 1) -> stable
    """
    rho = spectral_radius(alpha, gain, window, sample_time, control_period, alpha_true, update, horizon, q, r,
                          order, derivative_gain)
    ratio = 1.0 if alpha_true is None else float(alpha_true) / float(alpha)
    if order == 1:
        return LoopStability(loop, float(gain), rho, rho < 1.0, ratio)
    return LoopStability(loop, float(gain), rho, rho < 1.0, ratio, float(derivative_gain))


def warn_if_unstable(verdicts, who: str, stacklevel: int = 3) -> None:
    """``warnings.warn(UnstableLoopWarning)`` for each unstable verdict, saying what to change.

    Parameters
    ----------
    verdicts : iterable of LoopStability
        The loops' verdicts (:func:`check_loop`).
    who : str
        The controller named in the warning.
    stacklevel : int
        Passed to :func:`warnings.warn` (the frame the warning points at).
    """
    for v in verdicts:
        if not v.stable:
            warnings.warn(
                f"{who}: loop {v} on its ultra-local model: the closed loop is predicted to diverge. "
                f"Lower the gain K (MFPC: a longer horizon or a smaller q/r), shorten the control period "
                f"(or use update='feedback'), or correct alpha.",
                UnstableLoopWarning, stacklevel=stacklevel)
