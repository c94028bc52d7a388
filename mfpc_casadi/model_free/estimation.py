"""The algebraic estimators of the ultra-local models ``dy/dt = F + alpha u`` (paper Eq. (2), order 1)
and ``d2y/dt2 = F + alpha u`` (order 2).

Order 1
-------
``F_est(t) = -(6/T^3) int_0^T [(T - 2 s) y(t - T + s) + alpha s (T - s) u(t - T + s)] ds``

over a sliding window of ``T = N Ts``. Integrating by parts with ``g(s) = s (T - s)``
(``g(0) = g(T) = 0``, ``g' = T - 2 s``) gives ``int g' y = -int g (F + alpha u)``, so the formula
returns ``F`` exactly when ``F`` is constant. Discretized here so that this stays exact on
sampled data: ``y`` is taken piecewise linear between samples (hat-function weights, which sum
to zero) and ``u`` piecewise constant over each hold interval (the exact integrals of
``s (T - s)``). With a zero-order-hold input and a constant ``F`` the output *is* piecewise
linear, so the discrete estimate equals ``F`` to rounding. Trapezoid weights, by contrast,
under-weight ``u`` by about ``1/N^2`` and turn an iP loop into a leaky integrator.

The estimate lags the true ``F`` by about ``T/2``; white measurement noise of standard
deviation ``sigma`` gives an estimate noise of about ``sigma sqrt(12 Ts / T^3)``.

The kernel is a least-squares fit. With ``z(s) = y(s) - alpha int_0^s u``, ``dz/ds = F``: the
continuous least-squares slope of ``z`` on ``[0, T]`` is ``(12/T^3) int (s - T/2) z ds =
-(6/T^3) int (T - 2 s) z ds``, and by parts ``int (T - 2 s) (int_0^s u) ds = -int s (T - s) u ds``:
the formula above.

Order 2
-------
With ``D(s) = int_0^s (s - r) u(r) dr`` (the double integral of ``u``) and ``z = y - alpha D``,
``d2z/ds2 = F``: for a constant ``F``, ``z = a + b s + F s^2 / 2`` exactly. The continuous
least-squares curvature of ``z`` on ``[0, T]`` uses Legendre's ``q(s) = (s - T/2)^2 - T^2/12``
(orthogonal to ``1`` and ``s``, ``int q^2 = T^5/180``): ``F = (360/T^5) int q z ds``. By parts
twice with ``Q(s) = s^2 (T - s)^2 / 12`` (``Q'' = q``, ``Q = Q' = 0`` at both ends),
``int q D = int Q u``, so

``F_est = (30/T^5) int_0^T [(12 (s - T/2)^2 - T^2) y(s) - alpha s^2 (T - s)^2 u(s)] ds``,

the algebraic (Fliess--Sira-Ramirez) estimator of order 2: its kernel *is* the continuous
least-squares curvature. On samples, ``z_j = y_j - alpha D_j`` exactly, with the exact double
integral of the held input ``D_j = Ts^2 sum_{i<j} (j - i - 1/2) u_i`` (``D = C u``), and ``F`` is
the ordinary least-squares curvature of ``z`` over the ``N + 1`` samples: exact for a constant
``F`` (``z`` is then exactly quadratic at the samples) and, by Gauss--Markov, the best linear
unbiased estimate under white measurement noise. Its weights (discrete Gram polynomials, in
closed form: exact to rounding for any ``N``), with ``c_j = 2 j - N``, ``m_i = i + 1``,
``n_i = N - i`` (the samples up to and after the hold interval ``i``) and
``P = N (N - 1) (N + 1) (N + 2) (N + 3)``:

``y_weights_j = 30 (3 c_j^2 - N (N + 2)) / (P Ts^2)``, ``u_weights_i = -30 m_i n_i (m_i n_i - 1) / P``

(``F = y_weights @ y + alpha u_weights @ u``, the sampled form of the kernel above). The rate at
the newest sample is that of the fitted quadratic plus the input's share,
``dy/dt(t_N) = b + F T + alpha Ts sum(u)`` (``b``: the fitted slope of ``z`` at ``t_0``):

``ydot_y_weights_j = (6 c_j (N - 1) (N + 3) + 15 N (3 c_j^2 - N (N + 2))) / (P Ts)``,
``ydot_u_weights_i = Ts [m_i (m_i^2 + 3 m_i n_i - 1) / (N (N + 1) (N + 2))
- 15 m_i n_i (m_i n_i - 1) / ((N - 1) (N + 1) (N + 2) (N + 3))]``

(``N >= 3``: three parameters fitted to ``N + 1`` samples). They satisfy exactly
``y_weights @ [1, tau, tau^2/2] = [0, 0, 1]``, ``ydot_y_weights @ [1, tau, tau^2/2] = [0, 1, T]``,
``sum(u_weights) = -1`` and ``sum(ydot_u_weights) = 0`` (at rest under a constant ``u``,
``F = -alpha u`` and ``dy/dt = 0``).

*Lag.* For ``F`` linear in time (rate ``k``) the estimate is exactly ``F(t_N - T/2)``, the value at
the window's middle (the cubic part of ``y`` is odd about the middle, orthogonal to the even
``q``): a lag of ``T/2`` as at order 1. The rate estimate is then off by exactly
``-(k Ts^2 / 6) (3 N^2 / 4 - (3 (N + 1)^2 - 7) / 20)``, about ``-k T^2 / 10``.

*Noise.* White measurement noise of standard deviation ``sigma`` gives
``std(F_est) = sigma sqrt(sum(y_weights^2)) = sigma sqrt(720 / (P Ts^4))``, about
``sigma sqrt(720 Ts / T^5)``, and ``std(dy/dt) = (sigma / Ts) sqrt(12 / (N (N + 1) (N + 2)) +
180 N / ((N - 1) (N + 1) (N + 2) (N + 3)))``, about ``sigma sqrt(192 Ts / T^3)``. Second differences
``(y_{j+1} - 2 y_j + y_{j-1}) / Ts^2``, even averaged over the window, telescope to
``(y_N - y_{N-1} - y_1 + y_0) / ((N - 1) Ts^2)``: a noise ``2 sigma / ((N - 1) Ts^2)``, about
``N^1.5 / 13`` times the least-squares one (77 times at ``N = 100``) -- why they are
useless at the tanks' noise and the fit over the window works.
"""

from __future__ import annotations

import functools
import math
import numbers
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from mfpc_casadi.core.checks import check_alpha
from mfpc_casadi.core.checks import check_order as _check_order
from mfpc_casadi.core.checks import positive, whole_multiple


class EstimatorError(ValueError):
    """An estimator setting is not usable."""


#: Start-up policies of the estimator (the model-free loops use the first two).
STARTUPS = ("wait", "steady", "history")

#: Orders of the ultra-local model: ``dy/dt = F + alpha u`` (1), ``d2y/dt2 = F + alpha u`` (2).

#: Most sample intervals in one window (each costs a stored sample and two weights).
MAX_INTERVALS = 10**7

#: Relative accuracy the weights must keep: they are checked against their exact sums.
_WEIGHT_RTOL = 1e-9


@dataclass(frozen=True)
class EstimatorWeights:
    """FIR weights of the estimator: ``F = y_weights @ y + alpha * u_weights @ u``.

    ``y`` holds the ``N + 1`` samples of the window, oldest first; ``u`` the ``N`` inputs held
    between them (``u[j]`` applied on ``[t_j, t_{j+1})``). For order 2 the rate at the newest
    sample is ``dy/dt(t_N) = ydot_y_weights @ y + alpha * ydot_u_weights @ u``.

    Parameters
    ----------
    y_weights : numpy.ndarray, shape (N + 1,)
        Weights of the output samples (they sum to zero).
    u_weights : numpy.ndarray, shape (N,)
        Weights of the held inputs (they sum to -1).
    sample_time : float
        ``Ts``.
    order : int
        The ultra-local model's order, 1 or 2.
    ydot_y_weights : numpy.ndarray, shape (N + 1,), optional
        Order 2: weights of the output samples in the ``dy/dt`` estimate (None for order 1).
    ydot_u_weights : numpy.ndarray, shape (N,), optional
        Order 2: weights of the held inputs in the ``dy/dt`` estimate (they sum to 0).
    """

    y_weights: np.ndarray
    u_weights: np.ndarray
    sample_time: float
    order: int = 1
    ydot_y_weights: np.ndarray | None = None
    ydot_u_weights: np.ndarray | None = None

    @property
    def n_intervals(self) -> int:
        """``N``, the sample intervals of the window."""
        return self.u_weights.size

    @property
    def window(self) -> float:
        """``T = N Ts``."""
        return self.n_intervals * self.sample_time


def window_intervals(window: float, sample_time: float) -> int:
    """Number of sample intervals ``N`` in an estimator window.

    Parameters
    ----------
    window : float
        ``T``, the window's length in the plant's time unit.
    sample_time : float
        ``Ts``.

    Returns
    -------
    int
        ``N = T / Ts``; an :class:`EstimatorError` unless ``window = N Ts`` with
        ``2 <= N <= MAX_INTERVALS``.

    Examples
    --------
    >>> window_intervals(1.0, 0.1)
    10
    """
    ts = positive("sample_time", sample_time, EstimatorError)
    T = positive("window", window, EstimatorError)
    ratio = T / ts
    if not ratio <= MAX_INTERVALS:
        raise EstimatorError(
            f"window {window} / sample_time {sample_time} = {ratio:.3g} sample intervals, more than the "
            f"{MAX_INTERVALS:.0e} a window can hold; use a longer sample time or a shorter window"
        )
    return whole_multiple(T, ts, "window", "sample_time", EstimatorError, minimum=2)


def estimator_weights(n_intervals: int, sample_time: float, rule: str = "exact", order: int = 1) -> EstimatorWeights:
    """The estimator's weights for a window of ``n_intervals`` samples intervals.

    Parameters
    ----------
    n_intervals : int
        ``N``, the window is ``T = N * sample_time`` (``2 <= N <= MAX_INTERVALS``, ``N >= 3`` for
        order 2; a float with an integral value, ``3.0``, is accepted, ``2.9`` or ``True`` are not).
    sample_time : float
        ``Ts``.
    rule : {"exact", "trapezoid"}
        ``"exact"``: piecewise-linear ``y``, zero-order-hold ``u`` (exact for constant ``F``).
        ``"trapezoid"``: the trapezoid rule on both integrands, for comparison only (biased;
        order 1 only).
    order : {1, 2}
        The ultra-local model's order. Order 2: the least-squares curvature of
        ``y - alpha D`` (module docstring), with the ``dy/dt`` weights.

    Raises
    ------
    EstimatorError
        For a bad ``N``, rule or order, and when the weights come out non-finite or lose their
        exact sums (``T**3`` outside double precision: windows beyond about ``1e-100 .. 1e100``;
        order 2: ``Ts**2``, sample times beyond about ``1e-150 .. 1e150``).

    Examples
    --------
    >>> w = estimator_weights(10, 0.1)
    >>> bool(abs(w.y_weights.sum()) < 1e-12)
    True
    >>> w2 = estimator_weights(10, 0.1, order=2)
    >>> tau = 0.1 * np.arange(11)
    >>> [round(float(w2.y_weights @ v), 12) + 0.0 for v in (np.ones(11), tau, tau**2 / 2)]   # + 0.0: no -0.0
    [0.0, 0.0, 1.0]
    >>> round(float(w2.u_weights.sum()), 12), round(float(w2.ydot_u_weights.sum()), 12) + 0.0
    (-1.0, 0.0)
    """
    order = check_order(order)
    n = _interval_count(n_intervals)
    ts = positive("sample_time", sample_time, EstimatorError)
    if rule not in ("exact", "trapezoid"):
        raise EstimatorError(f"unknown rule {rule!r}; use 'exact' or 'trapezoid'")
    if order == 1:
        wy, wu = _weights(n, float(ts), rule)
        return EstimatorWeights(wy.copy(), wu.copy(), ts)
    if rule != "exact":
        raise EstimatorError(f"rule {rule!r} is for order 1 only; the order-2 estimator has the exact weights "
                             f"only (rule='exact')")
    if n < 3:
        raise EstimatorError(f"the order-2 estimator needs at least 3 sample intervals (it fits a, b and F to the "
                             f"N + 1 samples), got {n}; use a window of at least 3 sample times")
    wy, wu, wdy, wdu = _weights2(n, float(ts))
    return EstimatorWeights(wy.copy(), wu.copy(), ts, 2, wdy.copy(), wdu.copy())


def check_order(order) -> int:
    """``order`` as an int, 1 or 2 (:func:`~mfpc_casadi.core.checks.check_order` with this module's error).

    Parameters
    ----------
    order : int
        The ultra-local model's order.

    Examples
    --------
    >>> check_order(3)
    Traceback (most recent call last):
    ...
    mfpc_casadi.model_free.estimation.EstimatorError: order must be 1 or 2, got 3
    """
    return _check_order(order, error=EstimatorError)


@functools.lru_cache(maxsize=256)
def _weights(n: int, ts: float, rule: str) -> tuple[np.ndarray, np.ndarray]:
    """The checked weights (read-only; a pure function of its arguments, computed once per window)."""
    T = n * ts
    s = np.arange(n + 1) * ts
    try:
        scale = -6.0 / T**3
        with np.errstate(all="ignore"):
            wy, wu = _raw_weights(n, ts, T, s, rule)
            wy, wu = scale * wy, scale * wu
    except (OverflowError, ZeroDivisionError):  # T**3 or ts**2 outside double precision
        wy, wu = np.full(n + 1, math.nan), np.full(n, math.nan)
    _check_weights(wy, wu, n, ts, T, rule)
    wy.setflags(write=False)
    wu.setflags(write=False)
    return wy, wu


@functools.lru_cache(maxsize=256)
def _weights2(n: int, ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The checked order-2 weights ``(y, u, ydot_y, ydot_u)`` (read-only, computed once per window)."""
    try:
        with np.errstate(all="ignore"):
            weights = _raw_weights2(n, ts)
    except (OverflowError, ZeroDivisionError):  # Ts**2 or Ts**-1 outside double precision
        weights = (np.full(n + 1, math.nan), np.full(n, math.nan), np.full(n + 1, math.nan), np.full(n, math.nan))
    _check_weights2(*weights, n, ts)
    for w in weights:
        w.setflags(write=False)
    return weights


def _raw_weights2(n: int, ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The order-2 closed forms of the module docstring (the least-squares rows, summed exactly).

    Every numerator is a polynomial with integer values, exact in double precision while below
    ``2**53`` (``N`` up to about 5000) and accurate to rounding beyond: no pseudo-inverse, no
    cumulative sum, so no error growing with ``N``."""
    c = 2.0 * np.arange(n + 1) - n  # 2 (j - N/2): the centred sample index, an integer
    i = np.arange(n, dtype=float)
    a, b = i + 1.0, n - i  # samples before and after the hold interval i
    p = float(n) * (n - 1) * (n + 1) * (n + 2) * (n + 3)  # 180 x the Gram norm of the curvature
    curvature = 3.0 * c * c - n * (n + 2)  # 12 x the centred quadratic, zero-mean over the window
    ab = a * b
    wy = 30.0 * curvature / p / ts**2
    wu = -30.0 * ab * (ab - 1.0) / p
    wdy = (6.0 * c * (n - 1) * (n + 3) + 15.0 * n * curvature) / p / ts
    # the slope's share (1 - its response to a pulse) minus N times the curvature's
    wdu = ts * (a * (a * a + 3.0 * ab - 1.0) / (float(n) * (n + 1) * (n + 2))
                - 15.0 * ab * (ab - 1.0) / (float(n - 1) * (n + 1) * (n + 2) * (n + 3)))
    return wy, wu, wdy, wdu


def _check_weights2(wy: np.ndarray, wu: np.ndarray, wdy: np.ndarray, wdu: np.ndarray, n: int, ts: float) -> None:
    """The order-2 weights must be finite and keep their exact moments (module docstring):
    ``wy @ [1, tau, tau^2/2] = [0, 0, 1]``, ``wdy @ [1, tau, tau^2/2] = [0, 1, T]``,
    ``sum(wu) = -1``, ``sum(wdu) = 0``. Fails where ``Ts**2`` under- or overflows."""
    T = n * ts
    with np.errstate(all="ignore"):
        ok = all(bool(np.all(np.isfinite(w))) for w in (wy, wu, wdy, wdu))
        if ok:
            j = np.arange(n + 1.0)
            basis = np.stack([np.ones(n + 1), j * ts, (j * ts) ** 2 / 2])
            scale = np.abs(basis) @ np.abs(np.stack([wy, wdy])).T  # (3, 2): the moments' magnitudes
            err = np.abs(basis @ np.stack([wy, wdy]).T - np.array([[0.0, 0.0], [0.0, 1.0], [1.0, T]]))
            ok = (bool(np.all(err <= _WEIGHT_RTOL * scale))
                  and abs(wu.sum() + 1.0) <= _WEIGHT_RTOL
                  and abs(wdu.sum()) <= _WEIGHT_RTOL * np.abs(wdu).sum())
    if not ok:
        raise EstimatorError(
            f"sample_time {ts!r} with {n} intervals (window T = {T:g}) gives non-finite or inaccurate order-2 "
            f"estimator weights: their factor 1 / Ts**2 is outside double precision; express time "
            f"in another unit so that the sample time lies within about 1e-150 .. 1e150"
        )


def _interval_count(n_intervals) -> int:
    """``n_intervals`` as an int >= 2: an integer, or a float with an integral value (3.0)."""
    if isinstance(n_intervals, (bool, np.bool_)) or not isinstance(n_intervals, numbers.Real):
        raise EstimatorError(
            f"n_intervals must be a whole number of sample intervals (>= 2), got {n_intervals!r} "
            f"({type(n_intervals).__name__})"
        )
    if not isinstance(n_intervals, numbers.Integral):
        v = float(n_intervals)
        if not (math.isfinite(v) and v.is_integer()):
            raise EstimatorError(
                f"n_intervals must be a whole number of sample intervals (>= 2), got {n_intervals!r}; "
                f"window_intervals(window, sample_time) gives it for a window"
            )
    n = int(n_intervals)
    if n < 2:
        raise EstimatorError(f"the estimator needs at least 2 sample intervals, got {n}")
    if n > MAX_INTERVALS:
        raise EstimatorError(f"n_intervals {n} is more than the {MAX_INTERVALS:.0e} sample intervals a window can hold")
    return n


def _check_weights(wy: np.ndarray, wu: np.ndarray, n: int, ts: float, T: float, rule: str) -> None:
    """The weights must be finite and keep their exact sums: ``sum(wy) = 0``, ``sum(wu) = -1``
    (``-(1 - 1/N^2)`` for the trapezoid rule). Fails where ``T**3`` under- or overflows."""
    with np.errstate(all="ignore"):
        ok = bool(np.all(np.isfinite(wy)) and np.all(np.isfinite(wu)))
        if ok:
            expected = -1.0 if rule == "exact" else -(1.0 - 1.0 / n**2)
            ok = (abs(wu.sum() - expected) <= _WEIGHT_RTOL
                  and abs(wy.sum()) <= _WEIGHT_RTOL * np.abs(wy).sum())
    if not ok:
        raise EstimatorError(
            f"sample_time {ts!r} with {n} intervals (window T = {T:g}) gives non-finite or inaccurate estimator "
            f"weights: their factor 6 / T**3 is outside double precision; express time in another unit so that "
            f"the window lies within about 1e-100 .. 1e100"
        )


def _raw_weights(n: int, ts: float, T: float, s: np.ndarray, rule: str) -> tuple[np.ndarray, np.ndarray]:
    """The weights before the factor ``-6 / T**3``."""
    if rule == "exact":
        wy = ts * (T - 2.0 * s)  # interior hats: int (T - 2 s) phi_j = Ts (T - 2 s_j)
        wy[0] = T * ts / 2 - ts**2 / 3
        wy[-1] = -T * ts / 2 + ts**2 / 3
        a, b = s[:-1], s[1:]
        wu = T * (b**2 - a**2) / 2 - (b**3 - a**3) / 3
    elif rule == "trapezoid":
        c = np.full(n + 1, ts)
        c[0] = c[-1] = ts / 2
        wy = c * (T - 2.0 * s)
        # trapezoid on s (T - s) u(s), with u(s_j) = u_j (the input held from s_j); the end
        # terms vanish since s (T - s) = 0 there
        wu = ts * s[:-1] * (T - s[:-1])
    return wy, wu


def fir_estimate(y_weights: np.ndarray, u_weights: np.ndarray, alpha, y_window, u_window):
    """The estimator's FIR filter: ``F = y_window @ y_weights + alpha * (u_window @ u_weights)``.

    The one formula of the estimate, shared by :class:`AlgebraicEstimator` (one window),
    :func:`estimate_F_offline` (every window of a record) and :class:`BatchAlgebraicEstimator` (one
    window per run, a leading batch axis: one matrix product over ``(B, N + 1)``).

    Parameters
    ----------
    y_weights : numpy.ndarray, shape (N + 1,)
        Weights of the output samples (:func:`estimator_weights`).
    u_weights : numpy.ndarray, shape (N,)
        Weights of the held inputs.
    alpha : float or numpy.ndarray
        The ultra-local model's ``alpha`` (one per row for a batch).
    y_window : numpy.ndarray, shape (N + 1,) or (B, N + 1)
        The window's output samples, oldest first.
    u_window : numpy.ndarray, shape (N,) or (B, N)
        The inputs held between them.

    Returns
    -------
    float or numpy.ndarray
        A float for one window (Python floats: an overflow gives ``inf`` without a warning),
        an array of ``B`` estimates for a batch.

    Examples
    --------
    >>> w = estimator_weights(4, 0.1)
    >>> y = 1.0 + 0.1 * np.arange(5)                 # dy/dt = 1 with u = 0: F = 1
    >>> round(fir_estimate(w.y_weights, w.u_weights, 2.0, y, np.zeros(4)), 12)
    1.0
    >>> fir_estimate(w.y_weights, w.u_weights, np.array([2.0, 3.0]), np.stack([y, y]), np.zeros((2, 4))).round(12)
    array([1., 1.])
    """
    yw, uw = y_window.dot(y_weights), u_window.dot(u_weights)
    if isinstance(yw, np.ndarray):
        return yw + alpha * uw
    return float(yw) + alpha * float(uw)


def ultra_local_prediction(y_last, F, alpha, u_prev, sample_time: float, ydot=None):
    """``y_last + Ts (F + alpha u_prev)``: the ultra-local model's next sample, which replaces a
    missing measurement (scalars, or arrays with a leading batch axis); with ``ydot`` (order 2)
    ``y_last + Ts ydot + Ts^2 / 2 (F + alpha u_prev)``, exact for ``d2y/dt2 = F + alpha u_prev``
    over the sample.

    Parameters
    ----------
    y_last : float or numpy.ndarray
        The previous sample.
    F : float or numpy.ndarray
        The last estimate of ``F``.
    alpha : float or numpy.ndarray
        The ultra-local model's ``alpha``.
    u_prev : float or numpy.ndarray
        The input applied since the previous sample.
    sample_time : float
        ``Ts``.
    ydot : float or numpy.ndarray, optional
        Order 2: the estimate of ``dy/dt`` at the previous sample. None: order 1.

    Examples
    --------
    >>> ultra_local_prediction(1.0, 0.5, 2.0, 0.25, 0.1)
    1.1
    >>> round(ultra_local_prediction(1.0, 0.5, 2.0, 0.25, 0.1, ydot=3.0), 12)   # 1 + 0.3 + 0.005
    1.305
    """
    if ydot is None:
        return y_last + sample_time * (F + alpha * u_prev)
    return y_last + sample_time * ydot + sample_time**2 / 2 * (F + alpha * u_prev)


def estimate_F_offline(y, u, alpha: float, sample_time: float, window: float | None = None, rule: str = "exact",
               order: int = 1):
    """Batch estimates of ``F`` from sampled data.

    Parameters
    ----------
    y : array, shape (M + 1,)
        Output samples at ``t_0 .. t_M``.
    u : array, shape (M,)
        ``u[j]`` applied on ``[t_j, t_{j+1})``.
    alpha : float
        The ultra-local model's ``alpha`` (non-zero).
    sample_time : float
        ``Ts``.
    window : float, optional
        Estimator window ``T``. Default: the whole record, one estimate (a float). Otherwise
        an array of ``M + 1`` estimates at each ``t_k``, NaN while the window is not yet full.
    rule : {"exact", "trapezoid"}
        See :func:`estimator_weights`.
    order : {1, 2}
        The ultra-local model's order (2: ``d2y/dt2 = F + alpha u``; the window needs ``N >= 3``).

    Raises
    ------
    EstimatorError
        For a NaN or infinite sample of ``y`` or ``u`` (named; :class:`AlgebraicEstimator` handles
        missing measurements), or an estimate that overflows for finite data.

    Examples
    --------
    >>> import numpy as np
    >>> u = np.full(20, 0.5)
    >>> y = 1.0 + (2.0 + 3.0 * 0.5) * 0.1 * np.arange(21)   # dy/dt = F + alpha u, F = 2, alpha = 3
    >>> round(estimate_F_offline(y, u, alpha=3.0, sample_time=0.1), 12)
    2.0
    >>> t = 0.1 * np.arange(21)
    >>> y2 = 1.0 + 0.5 * t + (2.0 + 3.0 * 0.5) * t**2 / 2         # d2y/dt2 = F + alpha u
    >>> round(estimate_F_offline(y2, u, alpha=3.0, sample_time=0.1, order=2), 12)
    2.0
    """
    alpha = check_alpha(alpha, error=EstimatorError)
    y = np.asarray(y, dtype=float).reshape(-1)
    u = np.asarray(u, dtype=float).reshape(-1)
    if y.size != u.size + 1:
        raise EstimatorError(f"y needs one sample more than u (got {y.size} and {u.size})")
    _check_finite_data(y, u)
    if window is None:
        w = estimator_weights(u.size, sample_time, rule, order)
        with np.errstate(all="ignore"):
            F = fir_estimate(w.y_weights, w.u_weights, alpha, y, u)
        if not math.isfinite(F):
            raise _overflow_error(alpha, sample_time, y, u)
        return F
    n = window_intervals(window, sample_time)
    w = estimator_weights(n, sample_time, rule, order)
    out = np.full(y.size, np.nan)
    if y.size > n:
        yw = np.lib.stride_tricks.sliding_window_view(y, n + 1)
        uw = np.lib.stride_tricks.sliding_window_view(u, n)[: yw.shape[0]]
        with np.errstate(all="ignore"):
            out[n:] = fir_estimate(w.y_weights, w.u_weights, alpha, yw, uw)
        if not np.all(np.isfinite(out[n:])):
            raise _overflow_error(alpha, sample_time, y, u)
    return out


def _check_finite_data(y: np.ndarray, u: np.ndarray) -> None:
    """An error naming the non-finite samples: one NaN would silently turn the estimate into NaN."""
    for name, data in (("y", y), ("u", u)):
        bad = np.flatnonzero(~np.isfinite(data))
        if bad.size:
            shown = ", ".join(f"{name}[{i}] = {data[i]}" for i in bad[:3]) + (", ..." if bad.size > 3 else "")
            raise EstimatorError(
                f"estimate_F_offline needs finite data; {bad.size} sample(s) of {name} are not: {shown}. Drop or "
                f"fill them, or feed the samples to AlgebraicEstimator, which replaces a missing measurement "
                f"by the ultra-local model's prediction")


def _prediction_error(alpha, u_prev, last, y_last) -> EstimatorError:
    return EstimatorError(
        f"the ultra-local prediction of a missing sample overflows (alpha {alpha}, u_prev "
        f"{u_prev}, last estimate {last}, previous sample {y_last}); rescale y, u or alpha"
    )


def _steady_start_error(u_prev) -> EstimatorError:
    return EstimatorError(f"startup='steady' needs u_prev, the finite input held before the run, at the "
                          f"first sample; got {u_prev}")


def _input_error(u_prev) -> EstimatorError:
    return EstimatorError(f"u_prev must be the finite input applied before this sample, got {u_prev}")


def _overflow_error(alpha: float, sample_time: float, y, u) -> EstimatorError:
    with np.errstate(all="ignore"):
        y_max = float(np.nanmax(np.abs(y))) if np.size(y) else 0.0
        u_max = float(np.nanmax(np.abs(u))) if np.size(u) else 0.0
    return EstimatorError(
        f"the estimate of F is not finite for finite data (alpha {alpha}, sample_time {sample_time}, "
        f"largest |y| {y_max:.3g}, largest |u| {u_max:.3g}): y_weights @ y + alpha * u_weights @ u "
        f"overflows double precision; rescale y, u or alpha (e.g. other units)"
    )


class AlgebraicEstimator:
    """Online estimator of ``F`` in ``dy/dt = F + alpha u`` (or ``d2y/dt2 = F + alpha u``), one sample at a time.

    Parameters
    ----------
    alpha : float
        The ultra-local model's ``alpha`` (finite, non-zero).
    window : float
        ``T``, a whole multiple (>= 2) of ``sample_time``.
    sample_time : float
        ``Ts``, the period of ``update`` calls.
    startup : {"wait", "steady", "history"}
        What the estimator does before its window is full (see :data:`STARTUPS`).
        ``"wait"``: ``update`` returns ``None`` until the window is full (the controller holds
        its input meanwhile). ``"steady"``: the first call fills the window with its ``y`` and
        ``u_prev``, as if the plant had been at rest before the run, so an estimate
        (``-alpha u_prev``) comes from the first sample on; a missing first sample falls back
        to ``"wait"``. ``"history"``: the window is pre-filled with ``history``.
    history : (y, u), optional
        With ``startup="history"``: ``N + 1`` past outputs and ``N`` past inputs, oldest first
        (e.g. a steady state: ``([y0] * (N + 1), [u0] * N)``, what ``"steady"`` does).
    order : {1, 2}
        The ultra-local model's order. Order 2 (``d2y/dt2 = F + alpha u``, a window of at least
        3 sample times) also estimates ``dy/dt`` at the newest sample: :attr:`last_ydot`.

    Attributes
    ----------
    last : float or None
        The latest estimate of ``F`` (None before the first).
    last_ydot : float or None
        Order 2: the latest estimate of ``dy/dt`` at the newest sample (None before the first,
        and always for order 1).
    missing_samples : int
        NaN samples replaced so far.

    Notes
    -----
    Call ``update(y_k, u_prev)`` at every sample with ``y_k`` measured at ``t_k`` and ``u_prev``
    the input *actually applied* (after saturation) on ``[t_{k-1}, t_k)``. On the first call of a
    ``"wait"`` start-up ``u_prev`` is ignored (there is no earlier sample); with ``"steady"``
    and ``"history"`` the first call needs the input applied on ``[t_{-1}, t_0)`` (the input
    held before the run). The input being computed at ``t_k`` is not in the window.

    A NaN measurement is replaced by the ultra-local model's prediction
    ``y_{k-1} + Ts (F_last + alpha u_prev)`` and the last estimate is returned unchanged;
    ``missing_samples`` counts them. Before any estimate exists the previous sample is repeated.
    Order 2 predicts ``y_{k-1} + Ts ydot_last + Ts^2 / 2 (F_last + alpha u_prev)`` and advances
    ``last_ydot`` by ``Ts (F_last + alpha u_prev)``, so that consecutive missing samples follow
    the model's parabola.

    Examples
    --------
    >>> est = AlgebraicEstimator(alpha=2.0, window=0.5, sample_time=0.1)
    >>> y, F = 0.0, 1.0
    >>> for k in range(8):
    ...     F_est = est.update(y, 0.25)
    ...     y += 0.1 * (F + 2.0 * 0.25)
    >>> round(F_est, 12)
    1.0
    >>> at_rest = AlgebraicEstimator(alpha=2.0, window=0.5, sample_time=0.1, startup="steady")
    >>> round(at_rest.update(3.0, 0.25), 12)       # at rest: F = -alpha u
    -0.5

    Order 2, on the exact samples of ``d2y/dt2 = 1 + 2 u`` with ``u = 0.25`` held (``y = 1.5 t^2 / 2``):

    >>> est2 = AlgebraicEstimator(alpha=2.0, window=0.5, sample_time=0.1, order=2)
    >>> for k in range(8):
    ...     F_est = est2.update(1.5 * (0.1 * k) ** 2 / 2, 0.25)
    >>> round(F_est, 9), round(est2.last_ydot, 9)    # F, and dy/dt = 1.5 t at t = 0.7
    (1.0, 1.05)
    """

    def __init__(self, alpha: float, window: float, sample_time: float, startup: str = "wait",
                 history: tuple[Sequence[float], Sequence[float]] | None = None, order: int = 1):
        self.alpha = check_alpha(alpha, error=EstimatorError)
        self.order = check_order(order)
        self.sample_time = float(sample_time)
        self.n_intervals = window_intervals(window, sample_time)
        self.window = self.n_intervals * self.sample_time
        if self.order == 2 and self.n_intervals < 3:
            raise EstimatorError(f"window {window} spans {self.n_intervals} sample intervals of {sample_time}; the "
                                 f"order-2 estimator needs at least 3 (it fits a, b and F to the N + 1 samples)")
        if startup not in STARTUPS:
            raise EstimatorError(f"unknown startup {startup!r}; use one of {STARTUPS}")
        if startup == "history" and history is None:
            raise EstimatorError("startup='history' needs history=(y_past, u_past)")
        if startup != "history" and history is not None:
            raise EstimatorError(f"history is only used with startup='history', not {startup!r}")
        self.startup = startup
        self._history = history
        w = estimator_weights(self.n_intervals, self.sample_time, order=self.order)
        self._wy, self._wu = w.y_weights, w.u_weights
        self._wdy, self._wdu = w.ydot_y_weights, w.ydot_u_weights  # None for order 1
        self.reset()

    def weights(self) -> EstimatorWeights:
        """The FIR weights (see :func:`estimator_weights`), to inspect the filter."""
        return estimator_weights(self.n_intervals, self.sample_time, order=self.order)

    def reset(self) -> None:
        """Empty the window (or refill it from ``history``)."""
        n = self.n_intervals
        # Ring buffers written twice (at p and p + length) so that the window, oldest first, is
        # always the contiguous view buf[p + 1 : p + 1 + length]: no copy per sample.
        self._ybuf = np.zeros(2 * (n + 1))
        self._ubuf = np.zeros(2 * n)
        self._py = -1  # where the newest y was written (-1: none yet)
        self._pu = -1
        self._ny = 0  # samples seen, capped at n + 1
        self._y_last = math.nan
        self._first = True  # the next update is the run's first (a "steady" start-up fills the window there)
        self.last: float | None = None
        self.last_ydot: float | None = None
        self.missing_samples = 0
        if self.startup == "history":
            y_past, u_past = (np.asarray(v, dtype=float).reshape(-1) for v in self._history)
            if y_past.size != n + 1 or u_past.size != n:
                raise EstimatorError(f"history needs {n + 1} outputs and {n} inputs, got {y_past.size} and {u_past.size}")
            if not (np.all(np.isfinite(y_past)) and np.all(np.isfinite(u_past))):
                raise EstimatorError("history must be finite")
            for v in u_past:
                self._push_u(float(v))
            for v in y_past:
                self._push_y(float(v))
            self._refresh()

    def _start_at_rest(self, y: float, u_prev) -> float:
        """The ``"steady"`` start-up: the window filled with ``y`` and ``u_prev``; its estimate."""
        if u_prev is None or not math.isfinite(u_prev):
            raise _steady_start_error(u_prev)
        n = self.n_intervals
        self._ybuf[:] = y
        self._ubuf[:] = float(u_prev)
        self._py, self._pu = n, n - 1  # the newest entries: the window is buf[n + 1 : 2 n + 2], buf[n : 2 n]
        self._ny = n + 1
        self._y_last = y
        return self._refresh()

    def _push_y(self, y: float) -> None:
        L = self.n_intervals + 1
        p = self._py + 1
        if p == L:
            p = 0
        self._ybuf[p] = y
        self._ybuf[p + L] = y
        self._py = p
        self._y_last = y
        if self._ny < L:
            self._ny += 1

    def _push_u(self, u: float) -> None:
        L = self.n_intervals
        p = self._pu + 1
        if p == L:
            p = 0
        self._ubuf[p] = u
        self._ubuf[p + L] = u
        self._pu = p

    def _estimate(self, y_weights: np.ndarray | None = None, u_weights: np.ndarray | None = None) -> float:
        """The FIR filter on the window: ``F`` by default, ``dy/dt`` with the order-2 rate weights."""
        wy, wu = (self._wy, self._wu) if y_weights is None else (y_weights, u_weights)
        py, pu, n = self._py + 1, self._pu + 1, self.n_intervals
        F = fir_estimate(wy, wu, self.alpha, self._ybuf[py:py + n + 1], self._ubuf[pu:pu + n])
        if not math.isfinite(F):  # the buffers hold finite values only
            raise _overflow_error(self.alpha, self.sample_time, self._ybuf[py:py + n + 1], self._ubuf[pu:pu + n])
        return F

    def _refresh(self) -> float:
        """New estimates from the full window: ``last`` (and ``last_ydot`` for order 2)."""
        self.last = self._estimate()
        if self.order == 2:
            self.last_ydot = self._estimate(self._wdy, self._wdu)
        return self.last

    def _predict_missing(self, u_prev: float) -> float:
        """The ultra-local model's value of a missing sample (the previous one before any
        estimate); order 2 also moves ``last_ydot`` on by one sample of the model."""
        if self.last is None:
            return self._y_last
        predicted = ultra_local_prediction(self._y_last, self.last, self.alpha, u_prev, self.sample_time,
                                           ydot=self.last_ydot)
        if not math.isfinite(predicted):
            raise _prediction_error(self.alpha, u_prev, self.last, self._y_last)
        if self.order == 2:
            self.last_ydot = self.last_ydot + self.sample_time * (self.last + self.alpha * u_prev)
        return predicted

    @property
    def ready(self) -> bool:
        """Whether the window is full."""
        return self._ny == self.n_intervals + 1

    def update(self, y: float, u_prev: float | None) -> float | None:
        """Add the sample ``y`` at ``t_k`` (and ``u_prev`` on ``[t_{k-1}, t_k)``); the estimate or None.

        Parameters
        ----------
        y : float
            The output measured at ``t_k`` (NaN for a missing sample).
        u_prev : float or None
            The input applied on ``[t_{k-1}, t_k)``; ignored at the first call of a ``"wait"``
            start-up (None is accepted there).
        """
        y = float(y)
        if self._first:
            self._first = False
            if self.startup == "steady" and math.isfinite(y):
                return self._start_at_rest(y, u_prev)
        if self._ny:
            if u_prev is None or not math.isfinite(u_prev):
                raise _input_error(u_prev)
            u_prev = float(u_prev)
            self._push_u(u_prev)
        if not math.isfinite(y):
            self.missing_samples += 1
            if not self._ny:
                return self.last
            self._push_y(self._predict_missing(u_prev))
            return self.last
        self._push_y(y)
        if self._ny <= self.n_intervals:
            return None
        return self._refresh()


class BatchAlgebraicEstimator:
    """``B`` :class:`AlgebraicEstimator` s of one window and start-up, updated together.

    The batched engine (:func:`~mfpc_casadi.engine.batch.simulate_batch`) runs one per model-free loop:
    row ``b`` behaves exactly as the ``b``-th estimator would, sample by sample (start-up,
    missing samples replaced by :func:`ultra_local_prediction`, the estimate
    :func:`fir_estimate`, now one matrix product over the ``(B, N + 1)`` windows). An error the
    estimator would raise (an overflow, a non-finite input) ends that row only: it is put in
    ``failures`` and the other rows go on.

    Parameters
    ----------
    estimators : sequence of AlgebraicEstimator
        One per run, freshly reset (or in any state), all with the same window, sample time,
        start-up and order; ``alpha`` may differ from run to run.

    Attributes
    ----------
    last : numpy.ndarray, shape (B,)
        Latest estimate per row, NaN where the estimator has none yet (``None``).
    last_ydot : numpy.ndarray, shape (B,)
        Order 2: latest ``dy/dt`` estimate per row, NaN where there is none (always NaN for order 1).
    has_estimate : numpy.ndarray of bool, shape (B,)
        Rows with an estimate.
    missing_samples : numpy.ndarray of int, shape (B,)
        NaN samples skipped per row.
    failures : dict of int to EstimatorError
        Rows whose last update raised (filled by :meth:`update`, emptied by the caller).
    """

    def __init__(self, estimators: Sequence[AlgebraicEstimator]):
        estimators = list(estimators)
        if not estimators:
            raise EstimatorError("a batch of estimators needs at least one")
        first = estimators[0]
        for est in estimators[1:]:
            if (est.n_intervals, est.sample_time, est.startup) != (first.n_intervals, first.sample_time, first.startup):
                raise EstimatorError("the estimators of a batch must share their window, sample time and start-up")
            if est.order != first.order:
                raise EstimatorError(f"the estimators of a batch must share their order (got {first.order} and "
                                     f"{est.order}); batch the loops of each order separately")
        n, L = first.n_intervals, first.n_intervals + 1
        self.n_intervals, self.sample_time, self.startup = n, first.sample_time, first.startup
        self.order = first.order
        self._wy, self._wu = first._wy, first._wu
        self._wdy, self._wdu = first._wdy, first._wdu
        self.alpha = np.array([est.alpha for est in estimators], dtype=float)
        B = len(estimators)
        # Ring buffers as in AlgebraicEstimator (written twice, the window a contiguous slice), one
        # column per run (a sample of all runs is one row) and one write position for all: every
        # run is pushed at every sample (a run the scalar estimator would not push yet holds no
        # sample: it only pads before its first).
        self._ybuf = np.zeros((2 * L, B))
        self._ubuf = np.zeros((2 * n, B))
        self._py, self._pu = L - 1, n - 1
        for b, est in enumerate(estimators):
            if est._ny:
                y_win, u_win = est._ybuf[est._py + 1:est._py + 1 + L], est._ubuf[est._pu + 1:est._pu + 1 + n]
                self._ybuf[:, b], self._ubuf[:, b] = np.concatenate([y_win, y_win]), np.concatenate([u_win, u_win])
        self._ny = np.array([est._ny for est in estimators])
        self._y_last = np.array([est._y_last for est in estimators], dtype=float)
        self.last = np.array([np.nan if est.last is None else est.last for est in estimators], dtype=float)
        self.last_ydot = np.array([np.nan if est.last_ydot is None else est.last_ydot for est in estimators],
                                  dtype=float)
        self.has_estimate = np.array([est.last is not None for est in estimators])
        self.missing_samples = np.array([est.missing_samples for est in estimators])
        self._first = first._first
        self.failures: dict[int, EstimatorError] = {}

    _ROWS = ("alpha", "_ny", "_y_last", "last", "last_ydot", "has_estimate", "missing_samples")

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the rows ``rows`` (a boolean mask), e.g. when the other runs have ended.

        Parameters
        ----------
        rows : numpy.ndarray of bool
            One entry per current row.
        """
        for name in self._ROWS:
            setattr(self, name, getattr(self, name)[rows])
        self._ybuf, self._ubuf = np.ascontiguousarray(self._ybuf[:, rows]), np.ascontiguousarray(self._ubuf[:, rows])

    def _window(self) -> tuple[np.ndarray, np.ndarray]:
        """The windows ``(B, N + 1)`` and ``(B, N)``, oldest sample first (views)."""
        py, pu, n = self._py + 1, self._pu + 1, self.n_intervals
        return self._ybuf[py:py + n + 1].T, self._ubuf[pu:pu + n].T

    def _push(self, y: np.ndarray, u: np.ndarray) -> None:
        L, n = self.n_intervals + 1, self.n_intervals
        self._pu = pu = 0 if self._pu + 1 == n else self._pu + 1
        self._ubuf[pu] = u
        self._ubuf[pu + n] = u
        self._py = py = 0 if self._py + 1 == L else self._py + 1
        self._ybuf[py] = y
        self._ybuf[py + L] = y

    def _estimate(self, rows: np.ndarray) -> None:
        """New estimates for the rows ``rows`` (boolean mask); an overflow fails its row."""
        y_win, u_win = self._window()
        F = fir_estimate(self._wy, self._wu, self.alpha, y_win, u_win)
        bad = rows & ~np.isfinite(F)
        if self.order == 2:
            ydot = fir_estimate(self._wdy, self._wdu, self.alpha, y_win, u_win)
            bad = bad | (rows & ~np.isfinite(ydot))
            self.last_ydot = np.where(rows, ydot, self.last_ydot)
        for b in np.flatnonzero(bad):  # the buffers hold finite values only
            self.failures[int(b)] = _overflow_error(self.alpha[b], self.sample_time, y_win[b], u_win[b])
        self.last = np.where(rows, F, self.last)
        self.has_estimate = self.has_estimate | rows

    def _fail_where(self, bad: np.ndarray, error, *values) -> None:
        for b in np.flatnonzero(bad):
            self.failures.setdefault(int(b), error(*(v[b] for v in values)))

    def _fill_missing(self, y: np.ndarray, u_prev: np.ndarray, finite: np.ndarray, started: np.ndarray) -> np.ndarray:
        """``y`` with its missing samples replaced (``AlgebraicEstimator._predict_missing`` per row)."""
        missing = ~finite
        self.missing_samples = self.missing_samples + missing
        # a missing sample: the ultra-local prediction (the previous sample before any estimate)
        ydot = self.last_ydot if self.order == 2 else None
        predicted = np.where(self.has_estimate,
                             ultra_local_prediction(self._y_last, self.last, self.alpha, u_prev, self.sample_time,
                                                    ydot=ydot),
                             self._y_last)
        predicting = missing & started & self.has_estimate
        self._fail_where(predicting & ~np.isfinite(predicted), _prediction_error,
                         self.alpha, u_prev, self.last, self._y_last)
        if self.order == 2:  # the rate moves on along the model, as AlgebraicEstimator's
            self.last_ydot = np.where(predicting, ydot + self.sample_time * (self.last + self.alpha * u_prev),
                                      self.last_ydot)
        return np.where(finite, y, predicted)

    def update(self, y, u_prev) -> np.ndarray:
        """Add one sample per row (``AlgebraicEstimator.update`` on every row); the estimates.

        Parameters
        ----------
        y : numpy.ndarray, shape (B,)
            The outputs measured at ``t_k`` (NaN for a missing sample).
        u_prev : numpy.ndarray, shape (B,)
            The inputs applied on ``[t_{k-1}, t_k)``.

        Returns
        -------
        numpy.ndarray, shape (B,)
            ``last``: the latest estimate per row, NaN where there is none (``has_estimate``).
        """
        y = np.asarray(y, dtype=float)
        u_prev = np.asarray(u_prev, dtype=float)
        finite = np.isfinite(y)
        L = self.n_intervals + 1
        if self._first:
            self._first = False
            if self.startup == "steady":
                # the "steady" start-up: rows with a first sample are filled as if at rest; the
                # others (a missing first sample) wait, and nothing is pushed at this sample
                self._fail_where(finite & ~np.isfinite(u_prev), _steady_start_error, u_prev)
                self._ybuf = np.where(finite, y, self._ybuf)
                self._ubuf = np.where(finite, u_prev, self._ubuf)
                self._ny = np.where(finite, L, self._ny)
                self._y_last = np.where(finite, y, self._y_last)
                self.missing_samples = self.missing_samples + ~finite
                self._estimate(finite)
                return self.last
        started = self._ny > 0
        self._fail_where(started & ~np.isfinite(u_prev), _input_error, u_prev)
        pushed = y
        if not finite.all():
            pushed = self._fill_missing(y, u_prev, finite, started)
            counted = finite | started
            self._ny = np.minimum(self._ny + counted, L)
            self._y_last = np.where(counted, pushed, self._y_last)
        else:
            self._ny = np.minimum(self._ny + 1, L)
            self._y_last = y
        self._push(pushed, u_prev)
        fresh = finite & (self._ny == L)
        if fresh.any():
            self._estimate(fresh)
        return self.last
