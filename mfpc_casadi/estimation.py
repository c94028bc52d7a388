"""The algebraic estimator of the ultra-local model ``dy/dt = F + alpha u`` (paper Eq. (2)).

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
"""

from __future__ import annotations

import functools
import math
import numbers
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .checks import check_alpha, positive, whole_multiple


class EstimatorError(ValueError):
    """An estimator setting is not usable."""


#: Start-up policies of the estimator (the model-free loops use the first two).
STARTUPS = ("wait", "steady", "history")

#: Most sample intervals in one window (each costs a stored sample and two weights).
MAX_INTERVALS = 10**7

#: Relative accuracy the weights must keep: they are checked against their exact sums.
_WEIGHT_RTOL = 1e-9


@dataclass(frozen=True)
class EstimatorWeights:
    """FIR weights of the estimator: ``F = y_weights @ y + alpha * u_weights @ u``.

    ``y`` holds the ``N + 1`` samples of the window, oldest first; ``u`` the ``N`` inputs held
    between them (``u[j]`` applied on ``[t_j, t_{j+1})``).

    Parameters
    ----------
    y_weights : numpy.ndarray, shape (N + 1,)
        Weights of the output samples (they sum to zero).
    u_weights : numpy.ndarray, shape (N,)
        Weights of the held inputs (they sum to -1).
    sample_time : float
        ``Ts``.
    """

    y_weights: np.ndarray
    u_weights: np.ndarray
    sample_time: float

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


def estimator_weights(n_intervals: int, sample_time: float, rule: str = "exact") -> EstimatorWeights:
    """The estimator's weights for a window of ``n_intervals`` samples intervals.

    Parameters
    ----------
    n_intervals : int
        ``N``, the window is ``T = N * sample_time`` (``2 <= N <= MAX_INTERVALS``; a float with
        an integral value, ``3.0``, is accepted, ``2.9`` or ``True`` are not).
    sample_time : float
        ``Ts``.
    rule : {"exact", "trapezoid"}
        ``"exact"``: piecewise-linear ``y``, zero-order-hold ``u`` (exact for constant ``F``).
        ``"trapezoid"``: the trapezoid rule on both integrands, for comparison only (biased).

    Raises
    ------
    EstimatorError
        For a bad ``N`` or rule, and when the weights come out non-finite or lose their exact
        sums (``T**3`` outside double precision: windows beyond about ``1e-100 .. 1e100``).

    Examples
    --------
    >>> w = estimator_weights(10, 0.1)
    >>> bool(abs(w.y_weights.sum()) < 1e-12)
    True
    """
    n = _interval_count(n_intervals)
    ts = positive("sample_time", sample_time, EstimatorError)
    if rule not in ("exact", "trapezoid"):
        raise EstimatorError(f"unknown rule {rule!r}; use 'exact' or 'trapezoid'")
    wy, wu = _weights(n, float(ts), rule)
    return EstimatorWeights(wy.copy(), wu.copy(), ts)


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
    :func:`estimate_F` (every window of a record) and :class:`BatchAlgebraicEstimator` (one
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


def ultra_local_prediction(y_last, F, alpha, u_prev, sample_time: float):
    """``y_last + Ts (F + alpha u_prev)``: the ultra-local model's next sample, which replaces a
    missing measurement (scalars, or arrays with a leading batch axis).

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
    """
    return y_last + sample_time * (F + alpha * u_prev)


def estimate_F(y, u, alpha: float, sample_time: float, window: float | None = None, rule: str = "exact"):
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

    Examples
    --------
    >>> import numpy as np
    >>> u = np.full(20, 0.5)
    >>> y = 1.0 + (2.0 + 3.0 * 0.5) * 0.1 * np.arange(21)   # dy/dt = F + alpha u, F = 2, alpha = 3
    >>> round(estimate_F(y, u, alpha=3.0, sample_time=0.1), 12)
    2.0
    """
    alpha = check_alpha(alpha, error=EstimatorError)
    y = np.asarray(y, dtype=float).reshape(-1)
    u = np.asarray(u, dtype=float).reshape(-1)
    if y.size != u.size + 1:
        raise EstimatorError(f"y needs one sample more than u (got {y.size} and {u.size})")
    if window is None:
        w = estimator_weights(u.size, sample_time, rule)
        with np.errstate(all="ignore"):
            F = fir_estimate(w.y_weights, w.u_weights, alpha, y, u)
        if not math.isfinite(F) and np.all(np.isfinite(y)) and np.all(np.isfinite(u)):
            raise _overflow_error(alpha, sample_time, y, u)
        return F
    n = window_intervals(window, sample_time)
    w = estimator_weights(n, sample_time, rule)
    out = np.full(y.size, np.nan)
    if y.size > n:
        yw = np.lib.stride_tricks.sliding_window_view(y, n + 1)
        uw = np.lib.stride_tricks.sliding_window_view(u, n)[: yw.shape[0]]
        with np.errstate(all="ignore"):
            out[n:] = fir_estimate(w.y_weights, w.u_weights, alpha, yw, uw)
        if not np.all(np.isfinite(out[n:])):
            # NaN data give NaN estimates (as documented); finite data must give finite ones
            finite_data = np.all(np.isfinite(yw), axis=1) & np.all(np.isfinite(uw), axis=1)
            if np.any(finite_data & ~np.isfinite(out[n:])):
                raise _overflow_error(alpha, sample_time, y, u)
    return out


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
    """Online estimator of ``F`` in ``dy/dt = F + alpha u``, one sample at a time.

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
    """

    def __init__(self, alpha: float, window: float, sample_time: float, startup: str = "wait",
                 history: tuple[Sequence[float], Sequence[float]] | None = None):
        self.alpha = check_alpha(alpha, error=EstimatorError)
        self.sample_time = float(sample_time)
        self.n_intervals = window_intervals(window, sample_time)
        self.window = self.n_intervals * self.sample_time
        if startup not in STARTUPS:
            raise EstimatorError(f"unknown startup {startup!r}; use one of {STARTUPS}")
        if startup == "history" and history is None:
            raise EstimatorError("startup='history' needs history=(y_past, u_past)")
        if startup != "history" and history is not None:
            raise EstimatorError(f"history is only used with startup='history', not {startup!r}")
        self.startup = startup
        self._history = history
        w = estimator_weights(self.n_intervals, self.sample_time)
        self._wy, self._wu = w.y_weights, w.u_weights
        self.reset()

    def weights(self) -> EstimatorWeights:
        """The FIR weights (see :func:`estimator_weights`), to inspect the filter."""
        return EstimatorWeights(self._wy.copy(), self._wu.copy(), self.sample_time)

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
            self.last = self._estimate()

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
        self.last = self._estimate()
        return self.last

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

    def _estimate(self) -> float:
        py, pu, n = self._py + 1, self._pu + 1, self.n_intervals
        F = fir_estimate(self._wy, self._wu, self.alpha, self._ybuf[py:py + n + 1], self._ubuf[pu:pu + n])
        if not math.isfinite(F):  # the buffers hold finite values only
            raise _overflow_error(self.alpha, self.sample_time, self._ybuf[py:py + n + 1], self._ubuf[pu:pu + n])
        return F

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
            predicted = self._y_last
            if self.last is not None:
                predicted = ultra_local_prediction(predicted, self.last, self.alpha, u_prev, self.sample_time)
                if not math.isfinite(predicted):
                    raise _prediction_error(self.alpha, u_prev, self.last, self._y_last)
            self._push_y(predicted)
            return self.last
        self._push_y(y)
        if self._ny <= self.n_intervals:
            return None
        self.last = self._estimate()
        return self.last


class BatchAlgebraicEstimator:
    """``B`` :class:`AlgebraicEstimator` s of one window and start-up, updated together.

    The batched engine (:func:`~mfpc_casadi.batch.simulate_batch`) runs one per model-free loop:
    row ``b`` behaves exactly as the ``b``-th estimator would, sample by sample (start-up,
    missing samples replaced by :func:`ultra_local_prediction`, the estimate
    :func:`fir_estimate`, now one matrix product over the ``(B, N + 1)`` windows). An error the
    estimator would raise (an overflow, a non-finite input) ends that row only: it is put in
    ``failures`` and the other rows go on.

    Parameters
    ----------
    estimators : sequence of AlgebraicEstimator
        One per run, freshly reset (or in any state), all with the same window, sample time
        and start-up; ``alpha`` may differ from run to run.

    Attributes
    ----------
    last : numpy.ndarray, shape (B,)
        Latest estimate per row, NaN where the estimator has none yet (``None``).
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
        n, L = first.n_intervals, first.n_intervals + 1
        self.n_intervals, self.sample_time, self.startup = n, first.sample_time, first.startup
        self._wy, self._wu = first._wy, first._wu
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
        self.has_estimate = np.array([est.last is not None for est in estimators])
        self.missing_samples = np.array([est.missing_samples for est in estimators])
        self._first = first._first
        self.failures: dict[int, EstimatorError] = {}

    _ROWS = ("alpha", "_ny", "_y_last", "last", "has_estimate", "missing_samples")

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
        for b in np.flatnonzero(bad):  # the buffers hold finite values only
            self.failures[int(b)] = _overflow_error(self.alpha[b], self.sample_time, y_win[b], u_win[b])
        self.last = np.where(rows, F, self.last)
        self.has_estimate = self.has_estimate | rows

    def _fail_where(self, bad: np.ndarray, error, *values) -> None:
        for b in np.flatnonzero(bad):
            self.failures.setdefault(int(b), error(*(v[b] for v in values)))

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
            missing = ~finite
            self.missing_samples = self.missing_samples + missing
            # a missing sample: the ultra-local prediction (the previous sample before any estimate)
            predicted = np.where(self.has_estimate,
                                 ultra_local_prediction(self._y_last, self.last, self.alpha, u_prev, self.sample_time),
                                 self._y_last)
            predicting = missing & started & self.has_estimate
            self._fail_where(predicting & ~np.isfinite(predicted), _prediction_error,
                             self.alpha, u_prev, self.last, self._y_last)
            pushed = np.where(finite, y, predicted)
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
