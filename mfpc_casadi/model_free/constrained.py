"""The ultra-local optimal control problem with input bounds and rate limits, as a QP built once.

In error coordinates ``e = y - y_sp`` with ``F`` frozen at ``a`` over the horizon, the model is

- order 1: ``de/dt = a + alpha u``,
- order 2: ``d2e/dt2 = a + alpha u`` (state ``(e, de/dt)``).

The horizon ``H`` is split into ``n`` pieces of lengths ``h_k`` (``piece_time``: one float ``h``
for ``n = H / h`` uniform pieces, or the sequence ``(h_0, ..., h_(n-1))`` of a graded mesh,
e.g. :func:`graded_pieces`), starting at ``t_k = h_0 + ... + h_(k-1)``, and the input is held on
each: ``u = u_k`` on ``[t_k, t_k + h_k)``. On piece ``k`` the error is then a polynomial of
degree ``order`` in ``tau = t - t_k``,
``e = e_k + w_k tau`` or ``e = e_k + v_k tau + w_k tau^2 / 2`` with ``w_k = a + alpha u_k``, so the
criterion ``J = int_0^H q e^2 + r u^2 dt`` is, exactly,

``J = sum_k q z_k' M(h_k) z_k + r h_k u_k^2``, ``z_k = (e_k, [v_k,] w_k)``,

with the Gram matrix ``M(h) = int_0^h b(tau) b(tau)' dtau`` of the basis
``b = (1, tau)`` (order 1) or ``b = (1, tau, tau^2 / 2)`` (order 2), e.g.
``M = [[h, h^2/2], [h^2/2, h^3/3]]`` for order 1. The boundary values ``(e_k, v_k)`` are affine
in the data ``p = (e0, v0, a)`` and the inputs ``u`` (exact zero-order-hold propagation,
:func:`piecewise_response`), so ``J = 1/2 u' H u + (G p)' u + p' C p``: the Hessian ``H`` is
fixed by the design and only the linear term depends on the data (the *condensed* QP).

Graded pieces: a receding-horizon loop applies ``u_0`` for one control period ``T_c`` and
re-plans, so the first piece should be ``T_c`` long (a longer one averages the optimal input
over more than what is applied); later pieces only shape the rest of the plan and may be
longer. :func:`graded_pieces` makes ``h_k = T_c g^k`` (``g >= 1``, summing to ``H``). On the
tanks (order 2, ``H = 5 s``, ``T_c = 0.1 s``, u >= 0) 15 graded pieces give the first move of 50
uniform 0.1-s pieces to 2e-3 after a small error and 3e-2 (of 4.3) after a 2-m rise (10 uniform
0.5-s pieces: 4e-2 and 0.4; 25 of 0.2 s: 1e-2 and 0.12) for ~120 us per daqp solve instead of
~190 to 300 (benchmarks/bench_constrained.py).

Constraints: ``lower <= u_k <= upper`` and ``|u_k - u_(k-1)| <= rate_limit h_k`` with ``u_(-1) =
u_prev`` (the input applied now; the move into piece ``k`` is limited by that piece's length;
the first move's limit ``rate_limit h_0`` is a bound on ``u_0``, the others are rows of the
QP), and the terminal ``e(H) = 0`` (order 2 also ``de/dt(H) = 0``). The terminal may
be out of reach within the bounds, so it is soft, with an exact l1 penalty: slacks
``s >= |T(u, p)|`` on the terminal rows ``T = (e(H), H de/dt(H))`` (both in the unit of ``e``)
cost ``rho s + c s^2`` (the small quadratic part keeps the Hessian definite; it only pushes
``s`` down). Exactness: the soft optimum *is* the hard one whenever the hard problem is
feasible and ``rho`` exceeds its terminal multipliers ``nu`` (the dual norm of l1 is the max
norm). Stationarity in an input ``u_k`` that no bound holds gives
``|nu| <= |dJ/du_k| / |d T/du_k| <= 2 r |u| / (|alpha| H^(order-1)) + 2 q H max|e|``, so

``rho = terminal_penalty * (2 r u_s / (|alpha| H^(order-1)) + 2 q H e_s)``

per solve (``rho`` enters the linear term only), with ``u_s`` the largest of ``|u_prev|``,
``|a| / |alpha|``, ``(|e0| + H |v0|) / (|alpha| H^order)``, the finite bounds and the ends of
the rate limit's ramps from ``u_prev`` (``u_prev +- rate_limit H``), and
``e_s = |e0| + H |v0| + (|a| + |alpha| u_s) H^order``
(scales of the optimum's ``|u|`` and ``|e|``); ``terminal_penalty = 1e3`` by default (a larger
``rho`` buys nothing and costs digits: the linear term grows against the Hessian).

Whether the terminal is within reach of the constraints at all is known in closed form for
order 1 (``e(H)`` spans the interval between the inputs' extreme envelopes) and for order 2
without a rate limit (a fractional knapsack, see ``_reach_margins``), before the QP is solved:

- within reach, and the soft plan meets it: one solve, the hard optimum;
- within reach, and the soft plan misses it (``rho`` was below the hard multipliers): a second
  solve with the terminal hard (the same QP, slacks capped at 0), whose optimum is the plan. So
  the plan *is* the hard optimum whenever one exists, whatever ``rho``;
- out of reach: one solve with ``rho_far``, the same bound at the residual-minimal inputs
  (order 2: those may end in an impulse on one piece, ``u ~ (|v0| + |a| H) / (|alpha| h)``,
  whose sensitivities are ``~ h``, not ``~ H``; ``h`` the shortest piece, the safe side of the
  bound; order 1: ``rho``), so that the plan is the
  smallest residual ``|e(H)| + H |de/dt(H)|`` the constraints allow (e.g. order 1 with the input
  pinned at a bound: ``|e0 + H (a + alpha u_bound)|``) and, among those, the cheapest;
- not known (order 2 with a rate limit): the hard re-solve decides, and when it is infeasible a
  third solve with ``rho_far`` gives the smallest residual.

The large ``rho_far`` costs digits with daqp (a dual active-set solver that recovers ``u`` from
the multipliers: ~1e-8 relative on such plans at ``H / h_min = 50``, a few 1e-8 at 200, as
``rho_far ~ (H / h_min)^2``); qpOASES and hpipm keep them.

An input ``u_prev`` outside ``[lower, upper]`` is moved back by the rate limit; when it lies
more than one move ``rate_limit h_0`` outside, ``u_0`` is set to the nearest bound (the bounds win
over the rate limit, since nothing else is feasible) and the plan says ``rate_relaxed``.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from mfpc_casadi.core.checks import whole_multiple
from mfpc_casadi.core.conic import QUIET_OPTIONS, silenced_stdout
from mfpc_casadi.model_free.optimal import OptimalControlError, check_ultra_local_problem


class ConstrainedProblemError(OptimalControlError):
    """A setting of the constrained ultra-local problem is not usable."""


#: Most pieces of one horizon (the QP is dense: ``n^2`` Hessian entries, a solve ~ ``n^3``).
MAX_PIECES = 1000

#: The CasADi ``conic`` plugins this module is tested with, fastest first (benchmarks/bench_constrained.py).
SOLVERS = ("daqp", "qpoases", "hpipm", "osqp")

#: Factor on the estimated bound of the terminal multipliers (the penalty ``rho``, module docstring).
DEFAULT_TERMINAL_PENALTY = 1e3

#: Relative tolerances: "at a bound" (``active``), "terminal met" (``terminal_residual = 0``),
#: and an input put exactly on a bound it is within (the solvers' rounding).
ACTIVE_RTOL = 1e-7
TERMINAL_RTOL = 1e-9
SNAP_RTOL = 1e-9

#: Plugin options: silent, failures reported in the status (not raised), tight tolerances for
#: the iterative plugins (hpipm, osqp) so that their plans agree with the active-set ones.
_OPTIONS = {
    "daqp": {},
    "qpoases": dict(QUIET_OPTIONS["qpoases"]),
    # hpipm replaces infinite bounds by ``inf``: its default 1e8 stalls the interior point here, so
    # values beyond 1e5 (inputs, slacks) are out of its reach; residuals below 1e-10 too (it stops
    # at its iteration limit); active bounds come out ~1e-6 off (an interior point)
    "hpipm": {"inf": 1e5, "hpipm": {"mode": "balance", "res_g_max": 1e-10, "res_b_max": 1e-10,
                                    "res_d_max": 1e-10, "res_m_max": 1e-10, "iter_max": 200}},
    # ADMM: exact only polished, and slow to converge (or to fail) when many bounds are active
    "osqp": {"osqp": {"verbose": False, "eps_abs": 1e-10, "eps_rel": 1e-10, "polish": True,
                      "max_iter": 10000}},
}


# ---------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class InputConstraints:
    """Input bounds and rate limit of the constrained ultra-local problem.

    Parameters
    ----------
    lower : float
        ``u_k >= lower`` (``-inf``: none).
    upper : float
        ``u_k <= upper`` (``inf``: none); ``lower <= upper`` (equal pins the input).
    rate_limit : float
        ``|u_k - u_(k-1)| <= rate_limit * h_k`` (``h_k`` the length of piece ``k``): the largest
        slope of the input, in input units per time unit (``inf``: none).

    Examples
    --------
    >>> InputConstraints(lower=0.0, upper=2.0).bounded
    True
    >>> InputConstraints(lower=1.0, upper=0.0)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    mfpc_casadi.model_free.constrained.ConstrainedProblemError: infeasible input bounds: lower 1.0 > upper 0.0; ...
    """

    lower: float = -math.inf
    upper: float = math.inf
    rate_limit: float = math.inf

    def __post_init__(self):
        values = {name: _number(name, getattr(self, name)) for name in ("lower", "upper", "rate_limit")}
        lo, hi, rate = values["lower"], values["upper"], values["rate_limit"]
        if lo > hi:
            raise ConstrainedProblemError(
                f"infeasible input bounds: lower {lo} > upper {hi}; swap them or widen the range")
        if lo == math.inf or hi == -math.inf:
            raise ConstrainedProblemError(
                f"input bounds [{lo}, {hi}] admit no finite input; use a finite lower or upper bound")
        if not rate > 0:
            raise ConstrainedProblemError(
                f"rate_limit must be positive (inf for none), got {rate}; a zero limit would freeze u at u_prev")
        for name, value in values.items():
            object.__setattr__(self, name, value)

    @property
    def bounded(self) -> bool:
        """Whether a bound is finite."""
        return math.isfinite(self.lower) or math.isfinite(self.upper)

    @property
    def rate_limited(self) -> bool:
        """Whether the rate limit is finite."""
        return math.isfinite(self.rate_limit)


def _number(name: str, value) -> float:
    """``value`` as a float (``inf`` allowed, NaN and non-numbers not)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConstrainedProblemError(f"{name} must be a number, got {value!r}") from None
    if isinstance(value, bool) or math.isnan(v):
        raise ConstrainedProblemError(f"{name} must be a number (inf for no limit), got {value!r}")
    return v


@dataclass(frozen=True)
class ConstrainedDesign:
    """What the constrained QP is built for (everything but the data of one solve).

    Parameters
    ----------
    order : int
        1 (``de/dt = a + alpha u``) or 2 (``d2e/dt2 = a + alpha u``).
    alpha : float
        The ultra-local model's input gain (finite, non-zero).
    horizon : float
        ``H``, finite (a whole multiple of ``piece_time`` when that is a float).
    q : float
        Weight of ``e^2`` (``>= 0``).
    r : float
        Weight of ``u^2`` (``> 0``).
    piece_time : float or sequence of float
        The time each input value is held. A float ``h``: ``n = H / h`` uniform pieces. A
        sequence: the lengths ``h_k`` of the ``n`` pieces in order (positive, finite, summing to
        ``H`` to ``1e-9`` relative), e.g. :func:`graded_pieces`; stored as a tuple and taken as
        given (per-piece arithmetic even when the lengths are equal). ``order <= n <= MAX_PIECES``.
    constraints : InputConstraints
        Bounds and rate limit. Default: none.
    terminal_penalty : float
        Factor on the estimated bound of the terminal multipliers that gives the exact penalty
        ``rho`` (module docstring). Default: ``DEFAULT_TERMINAL_PENALTY`` (1e3).

    Examples
    --------
    >>> ConstrainedDesign(order=1, alpha=5.0, horizon=5.0, q=1e-4, r=1.0, piece_time=0.1).n_pieces
    50
    >>> graded = ConstrainedDesign(order=2, alpha=0.25, horizon=5.0, q=1.0, r=1.0,
    ...                            piece_time=graded_pieces(5.0, first=0.1, n=15))
    >>> graded.n_pieces, graded.uniform, float(graded.piece_times[0])
    (15, False, 0.1)
    """

    order: int
    alpha: float
    horizon: float
    q: float
    r: float
    piece_time: float | tuple[float, ...]
    constraints: InputConstraints = InputConstraints()
    terminal_penalty: float = DEFAULT_TERMINAL_PENALTY

    def __post_init__(self):
        if self.order not in (1, 2) or isinstance(self.order, bool):
            raise ConstrainedProblemError(f"order must be 1 or 2, got {self.order!r}")
        try:
            check_ultra_local_problem(self.alpha, self.horizon, self.q, self.r)
        except OptimalControlError as err:
            raise ConstrainedProblemError(str(err)) from None
        if not math.isfinite(self.horizon):
            raise ConstrainedProblemError(
                f"horizon must be finite here (the QP has one input per piece), got {self.horizon}")
        if not isinstance(self.constraints, InputConstraints):
            raise ConstrainedProblemError(
                f"constraints must be an InputConstraints, got {type(self.constraints).__name__}")
        uniform = np.ndim(self.piece_time) == 0
        if uniform:
            _piece_count(self.horizon, self.piece_time, self.order)
        else:
            object.__setattr__(self, "piece_time", _piece_lengths(float(self.horizon), self.piece_time, self.order))
        if not (self.terminal_penalty > 0 and math.isfinite(self.terminal_penalty)):
            raise ConstrainedProblemError(
                f"terminal_penalty must be positive and finite, got {self.terminal_penalty}")
        for name in ("alpha", "horizon", "q", "r", "terminal_penalty") + (("piece_time",) if uniform else ()):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "order", int(self.order))

    @property
    def uniform(self) -> bool:
        """Whether ``piece_time`` is one float (uniform pieces) rather than a sequence of lengths."""
        return isinstance(self.piece_time, float)

    @property
    def n_pieces(self) -> int:
        """``n``: ``horizon / piece_time`` (a whole number, checked) or the number of lengths."""
        if self.uniform:
            return int(round(self.horizon / self.piece_time))
        return len(self.piece_time)

    @property
    def piece_times(self) -> np.ndarray:
        """The lengths ``h_k`` of the ``n`` pieces (a new array each call)."""
        if self.uniform:
            return np.full(self.n_pieces, self.piece_time)
        return np.array(self.piece_time)

    @property
    def piece_starts(self) -> np.ndarray:
        """The pieces' start times ``t_k = h_0 + ... + h_(k-1)``, ``k = 0..n-1`` (uniform: ``k h``)."""
        if self.uniform:
            return np.arange(self.n_pieces) * self.piece_time
        return np.concatenate([[0.0], np.cumsum(self.piece_time[:-1])])


def _piece_count(horizon: float, piece_time: float, order: int) -> int:
    """``n = H / h``; a :class:`ConstrainedProblemError` unless whole and in ``order..MAX_PIECES``."""
    if not (piece_time > 0 and math.isfinite(piece_time)):
        raise ConstrainedProblemError(f"piece_time must be positive and finite, got {piece_time}")
    if horizon / piece_time > MAX_PIECES + 0.5:
        raise ConstrainedProblemError(
            f"horizon {horizon} / piece_time {piece_time} = {horizon / piece_time:.6g} pieces, more than "
            f"MAX_PIECES = {MAX_PIECES} (the QP is dense); use a longer piece_time or a shorter horizon")
    # order 2 meets two terminal conditions: it needs at least two free inputs
    return whole_multiple(horizon, piece_time, "horizon", "piece_time", ConstrainedProblemError, minimum=order)


def _piece_lengths(horizon: float, lengths, order: int) -> tuple[float, ...]:
    """The pieces' lengths as a tuple of floats; an error unless positive, summing to ``H``, ``order..MAX_PIECES``."""
    try:
        h = np.asarray(lengths, dtype=float)
    except (TypeError, ValueError):
        raise ConstrainedProblemError(
            f"piece_time must be a number or a sequence of numbers, got {lengths!r}") from None
    if h.ndim != 1:
        raise ConstrainedProblemError(f"piece_time must be a flat sequence of lengths, got shape {h.shape}")
    bad = ~(np.isfinite(h) & (h > 0))
    if bad.any():
        k = int(np.argmax(bad))
        raise ConstrainedProblemError(
            f"piece lengths must be positive and finite, got piece_time[{k}] = {h[k]}")
    if not order <= h.size <= MAX_PIECES:
        raise ConstrainedProblemError(
            f"piece_time has {h.size} piece(s); order {order} needs {order} to MAX_PIECES = {MAX_PIECES} "
            f"(order 2 meets two terminal conditions: at least two free inputs)")
    total = math.fsum(h)
    if abs(total - horizon) > 1e-9 * horizon:
        raise ConstrainedProblemError(
            f"the piece lengths sum to {total!r}, not the horizon {horizon}; give lengths that add up "
            f"to it, e.g. graded_pieces(horizon, first, n)")
    return tuple(float(x) for x in h)


def graded_pieces(horizon: float, first: float, n: int) -> tuple[float, ...]:
    """Piece lengths for a receding-horizon plan: the first exactly ``first``, then growing geometrically.

    ``h_k = first * g^k`` with the growth ``g >= 1`` that makes the ``n`` lengths sum to the
    horizon (found by bisection; the last piece takes ``horizon`` minus the others, so that the
    sum is the horizon to rounding). When ``horizon / first <= n`` no growth is needed: the
    pieces are ``m = horizon / first`` uniform ones of length ``first`` (``m <= n``), which
    requires ``horizon`` to be a whole multiple of ``first`` (to ``1e-9`` relative). Otherwise
    ``n`` pieces of at least ``first`` would not fit, and a shorter last piece would leave an
    input that the cost hardly sees (its Hessian entry scales with its length), so that is an
    error.

    Parameters
    ----------
    horizon : float
        ``H``, positive and finite.
    first : float
        The first piece's length (the control period of the loop that applies ``u_0``), in
        ``(0, H]``.
    n : int
        The most pieces, ``1..MAX_PIECES``; exactly ``n`` when ``horizon / first > n``.

    Returns
    -------
    tuple of float
        The lengths, for ``ConstrainedDesign(piece_time=...)``.

    Examples
    --------
    >>> h = graded_pieces(5.0, first=0.1, n=15)
    >>> len(h), h[0], round(sum(h), 12), round(h[1] / h[0], 4), round(h[-1], 3)
    (15, 0.1, 5.0, 1.156, 0.761)
    >>> graded_pieces(1.0, first=0.25, n=10)                 # horizon / first = 4 <= n: uniform
    (0.25, 0.25, 0.25, 0.25)
    """
    H, f = _positive_finite("horizon", horizon), _positive_finite("first", first)
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or not 1 <= n <= MAX_PIECES:
        raise ConstrainedProblemError(f"n must be an integer in 1..MAX_PIECES = {MAX_PIECES}, got {n!r}")
    ratio, n = H / f, int(n)
    m = round(ratio)
    if abs(ratio - m) <= 1e-9 * max(1.0, ratio) and 1 <= m <= n:
        return (f,) * m
    if ratio < 1.0:
        raise ConstrainedProblemError(f"first {f} is longer than the horizon {H}; use first <= horizon")
    if n == 1:
        raise ConstrainedProblemError(
            f"n = 1: the one piece is the whole horizon {H}, not first {f}; use n >= 2 or first = horizon")
    if ratio < n:
        raise ConstrainedProblemError(
            f"horizon {H} / first {f} = {ratio:.6g} is not a whole number and {n} piece(s) of at least "
            f"first do not sum to it; use fewer pieces (n < {ratio:.6g}, graded) or a first that divides "
            f"the horizon (uniform)")
    g = _growth(ratio, n)
    lengths = [f * g**k for k in range(n - 1)]
    return tuple(lengths) + (H - math.fsum(lengths),)


def _positive_finite(name: str, value) -> float:
    """``value`` as a float; a :class:`ConstrainedProblemError` unless positive and finite."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConstrainedProblemError(f"{name} must be a number, got {value!r}") from None
    if isinstance(value, bool) or not (math.isfinite(v) and v > 0):
        raise ConstrainedProblemError(f"{name} must be positive and finite, got {value!r}")
    return v


def _growth(ratio: float, n: int) -> float:
    """``g >= 1`` with ``1 + g + ... + g^(n-1) = ratio`` (``ratio > n >= 2``), by bisection.

    The sum grows with ``g``; it is ``n < ratio`` at ``g = 1`` and ``> g^(n-1)`` everywhere, so
    the root lies in ``[1, ratio^(1/(n-1))]``. Bisected until the bracket stops shrinking.
    """
    powers = np.arange(n)
    lo, hi = 1.0, ratio ** (1.0 / (n - 1))
    for _ in range(200):  # 2^-200: far past the ~60 halvings of a double's bracket
        mid = 0.5 * (lo + hi)
        if not lo < mid < hi:
            break
        if float(np.sum(mid**powers)) < ratio:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


# ---------------------------------------------------------------------------- the exact maths
def piecewise_response(order: int, alpha: float, a: float, e0: float, v0: float, inputs,
                       piece_time: float | Sequence[float]) -> tuple[np.ndarray, np.ndarray | None]:
    """Errors (and their rates) at the piece boundaries under held inputs: exact ZOH propagation.

    Order 1: ``e_(k+1) = e_k + h_k w_k``; order 2: ``e_(k+1) = e_k + h_k v_k + h_k^2 w_k / 2``,
    ``v_(k+1) = v_k + h_k w_k``; ``w_k = a + alpha u_k``.

    Parameters
    ----------
    order : int
        1 or 2.
    alpha : float
        Input gain.
    a : float
        ``F``, frozen over the horizon.
    e0 : float
        ``e(0) = y(0) - y_sp``.
    v0 : float
        ``de/dt(0)`` (order 2; must be 0 for order 1, whose rate is set by the input).
    inputs : array_like, shape (n,)
        ``u_k``, held on piece ``k``.
    piece_time : float or sequence of float
        ``h`` (uniform pieces) or the ``n`` lengths ``h_k``.

    Returns
    -------
    errors : numpy.ndarray, shape (n + 1,)
        ``e(t_k)`` at the boundaries ``t_k = h_0 + ... + h_(k-1)``, ``k = 0..n``.
    error_rates : numpy.ndarray, shape (n + 1,), or None
        ``de/dt(t_k)`` for order 2; None for order 1 (the rate jumps at each boundary).

    Examples
    --------
    >>> e, v = piecewise_response(2, alpha=1.0, a=0.0, e0=0.0, v0=0.0, inputs=[1.0, 1.0], piece_time=1.0)
    >>> e.tolist(), v.tolist()              # e = t^2 / 2, de/dt = t
    ([0.0, 0.5, 2.0], [0.0, 1.0, 2.0])
    >>> e, v = piecewise_response(2, alpha=1.0, a=0.0, e0=0.0, v0=0.0, inputs=[1.0, 1.0], piece_time=[1.0, 2.0])
    >>> e.tolist(), v.tolist()              # at t = 0, 1, 3
    ([0.0, 0.5, 4.5], [0.0, 1.0, 3.0])
    """
    if order not in (1, 2) or isinstance(order, bool):
        raise ConstrainedProblemError(f"order must be 1 or 2, got {order!r}")
    u = np.asarray(inputs, dtype=float).reshape(-1)
    h = _lengths_of(piece_time, u.size)
    if order == 1 and v0 != 0:
        raise ConstrainedProblemError(
            f"v0 = {v0}: order 1 has no initial rate (de/dt = a + alpha u_0); leave v0 = 0")
    return _response(order, float(alpha), float(a), float(e0), float(v0), u, h)


def _lengths_of(piece_time, n: int) -> float | np.ndarray:
    """``piece_time`` checked: a positive finite float, or ``n`` of them (an array)."""
    if np.ndim(piece_time) == 0:
        if not (piece_time > 0 and math.isfinite(piece_time)):
            raise ConstrainedProblemError(f"piece_time must be positive and finite, got {piece_time}")
        return float(piece_time)
    h = np.asarray(piece_time, dtype=float).reshape(-1)
    if h.size != n:
        raise ConstrainedProblemError(f"piece_time has {h.size} lengths for {n} inputs; give one per input")
    if not np.all(np.isfinite(h) & (h > 0)):
        raise ConstrainedProblemError(f"piece lengths must be positive and finite, got {h.tolist()}")
    return h


def _response(order: int, alpha: float, a: float, e0: float, v0: float, u: np.ndarray, h: float | np.ndarray):
    """The propagation of :func:`piecewise_response`: ``h`` one float (uniform) or ``n`` lengths."""
    w = a + alpha * u  # d^order e / dt^order on each piece
    # a float h keeps the uniform pieces' arithmetic (h times the sums), so their plans are unchanged
    gains = h * np.cumsum(w) if np.ndim(h) == 0 else np.cumsum(h * w)
    if order == 1:
        return e0 + np.concatenate([[0.0], gains]), None
    rates = v0 + np.concatenate([[0.0], gains])
    steps = h * rates[:-1] + (0.5 * h * h) * w
    return e0 + np.concatenate([[0.0], np.cumsum(steps)]), rates


def piece_gram(order: int, piece_time: float) -> np.ndarray:
    """``M = int_0^h b b' dtau`` for the basis ``b = (1, tau)`` or ``(1, tau, tau^2/2)``.

    ``int_0^h e^2 dtau = z' M z`` for ``e = z_0 + z_1 tau`` (order 1) or
    ``e = z_0 + z_1 tau + z_2 tau^2 / 2`` (order 2).

    Parameters
    ----------
    order : int
        1 or 2.
    piece_time : float
        ``h``.

    Examples
    --------
    >>> piece_gram(1, 1.0).tolist()
    [[1.0, 0.5], [0.5, 0.3333333333333333]]
    """
    h = float(piece_time)
    if order == 1:
        return np.array([[h, h**2 / 2], [h**2 / 2, h**3 / 3]])
    if order == 2:
        return np.array([[h, h**2 / 2, h**3 / 6],
                         [h**2 / 2, h**3 / 3, h**4 / 8],
                         [h**3 / 6, h**4 / 8, h**5 / 20]])
    raise ConstrainedProblemError(f"order must be 1 or 2, got {order!r}")


def piecewise_cost(order: int, alpha: float, a: float, e0: float, v0: float, inputs,
                   piece_time: float | Sequence[float], q: float, r: float) -> float:
    """The exact ``J = int_0^H q e^2 + r u^2 dt`` of held inputs (``H = h_0 + ... + h_(n-1)``).

    Parameters
    ----------
    order : int
        1 or 2.
    alpha : float
        Input gain.
    a : float
        ``F``, frozen over the horizon.
    e0 : float
        ``e(0)``.
    v0 : float
        ``de/dt(0)`` (0 for order 1).
    inputs : array_like, shape (n,)
        ``u_k``.
    piece_time : float or sequence of float
        ``h`` (uniform pieces) or the ``n`` lengths ``h_k``.
    q : float
        Weight of ``e^2``.
    r : float
        Weight of ``u^2``.

    Examples
    --------
    >>> piecewise_cost(1, alpha=1.0, a=0.0, e0=1.0, v0=0.0, inputs=[-1.0], piece_time=1.0, q=3.0, r=0.0)
    1.0
    >>> piecewise_cost(1, alpha=1.0, a=0.0, e0=0.0, v0=0.0, inputs=[1.0, 0.0], piece_time=[1.0, 2.0], q=0.0, r=1.0)
    1.0
    """
    u = np.asarray(inputs, dtype=float).reshape(-1)
    errors, rates = piecewise_response(order, alpha, a, e0, v0, u, piece_time)
    return _cost(order, float(alpha), float(a), errors, rates, u, _lengths_of(piece_time, u.size), float(q), float(r))


def _cost(order, alpha, a, errors, rates, u, h, q, r) -> float:
    cols = [errors[:-1]] + ([rates[:-1]] if order == 2 else []) + [a + alpha * u]
    Z = np.stack(cols, axis=1)
    if np.ndim(h) == 0:  # uniform: one Gram matrix
        return float(q * np.einsum("ki,ij,kj->", Z, piece_gram(order, h), Z) + r * h * (u @ u))
    grams = np.stack([piece_gram(order, hk) for hk in h])
    return float(q * np.einsum("ki,kij,kj->", Z, grams, Z) + r * (h @ (u * u)))


# ---------------------------------------------------------------------------- condensing
@dataclass(frozen=True, eq=False)
class _Condensed:
    """The linear maps of the condensed QP, on the stacked variables ``x = (u, p)``, ``p = (e0, v0, a)``.

    ``errors = E x``, ``error_rates = V x`` (zero rows for order 1), the terminal rows
    ``(e(H), H de/dt(H)) = T x`` and the cost ``J = q |S x|^2 + r sum_k h_k u_k^2`` (``S``
    stacks ``L_k' z_k`` with ``M(h_k) = L_k L_k'``: a sum of squares, free of cancellation).
    Every map is linear, so its columns are the responses to unit data, computed by the same
    :func:`_response` as :func:`piecewise_response` (the QP and the plans cannot disagree).
    """

    E: np.ndarray
    V: np.ndarray
    T: np.ndarray
    S: np.ndarray

    def hessian_and_linear(self, q: float, r: float, h: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``H`` and ``G`` of ``J = 1/2 u'Hu + (G p)'u + const`` (CasADi's conic convention); ``h``: the lengths."""
        n = self.E.shape[1] - 3
        Su, Sp = self.S[:, :n], self.S[:, n:]
        H = 2.0 * (q * Su.T @ Su + np.diag(r * np.broadcast_to(h, (n,))))
        return 0.5 * (H + H.T), 2.0 * q * Su.T @ Sp


def condensed_maps(design: ConstrainedDesign) -> _Condensed:
    """The linear maps ``E``, ``V``, ``T``, ``S`` of ``design``'s condensed QP (on ``x = (u, p)``).

    The QP of :class:`ConstrainedUltraLocalQP` is built from them, and so is the C code of the
    constrained loops (:mod:`mfpc_casadi.codegen.constrained`), so the two cannot disagree.

    Parameters
    ----------
    design : ConstrainedDesign
        The plan's design (order, ``alpha``, the pieces).

    Returns
    -------
    _Condensed
        ``errors = E x``, ``error_rates = V x`` (zero for order 1), the terminal rows ``T x``
        and the cost's square root ``S``; ``x`` stacks the ``n`` inputs, then ``e0, v0, a``.

    Examples
    --------
    >>> d = ConstrainedDesign(order=1, alpha=2.0, horizon=1.0, q=1.0, r=0.1, piece_time=0.25)
    >>> maps = condensed_maps(d)
    >>> maps.E.shape, maps.T.shape    # n + 1 error samples and one terminal row, over n + 3 columns
    ((5, 7), (1, 7))
    """
    d, n = design, design.n_pieces
    h = d.piece_time if d.uniform else d.piece_times  # a float keeps the uniform arithmetic
    columns = np.eye(n + 3)  # unit inputs u_j, then unit e0, v0, a
    E = np.zeros((n + 1, n + 3))
    V = np.zeros((n + 1, n + 3))
    W = np.zeros((n, n + 3))  # w_k = a + alpha u_k, the highest derivative on piece k
    for j, col in enumerate(columns):
        u, (e0, v0, a) = col[:n], col[n:]
        E[:, j], rates = _response(d.order, d.alpha, a, e0, v0, u, h)  # order 1 ignores v0
        if rates is not None:
            V[:, j] = rates
        W[:, j] = a + d.alpha * u
    Z = np.stack([E[:-1]] + ([V[:-1]] if d.order == 2 else []) + [W], axis=1)  # (n, order + 1, n + 3)
    if d.uniform:
        S = np.einsum("ij,kjc->kic", _gram_root(d.order, h).T, Z)
    else:  # L_k' z_k with each piece's own root
        S = np.einsum("kji,kjc->kic", np.stack([_gram_root(d.order, hk) for hk in h]), Z)
    S = S.reshape(n * (d.order + 1), n + 3)
    T = np.vstack([E[-1]] + ([d.horizon * V[-1]] if d.order == 2 else []))
    return _Condensed(E=E, V=V, T=T, S=S)


def _gram_root(order: int, h: float) -> np.ndarray:
    """``L`` with ``L L' = piece_gram(order, h)``, from the unit interval's Gram matrix.

    ``b(tau) = diag(1, h[, h^2]) b(tau / h)``, so ``M = h D M1 D`` and ``L = sqrt(h) D L1``: the
    Cholesky factor of the well-scaled ``M1``, not of ``M`` (entries from ``h`` to ``h^5``).
    """
    D = np.diag(h ** np.arange(order + 1))
    return math.sqrt(h) * D @ np.linalg.cholesky(piece_gram(order, 1.0))


def slack_weight(design: ConstrainedDesign) -> float:
    """``c`` of the slacks' ``c s^2``: the cost per ``e^2`` of the problem's natural scales.

    ``q H + r / (alpha^2 H^(2 order - 1))``: the tracking and the input cost of an error ``e``
    held over the horizon ``H`` (the constrained QP and its generated C both weigh the slacks so).

    Parameters
    ----------
    design : ConstrainedDesign
        The plan's design.

    Examples
    --------
    >>> d = ConstrainedDesign(order=1, alpha=2.0, horizon=1.0, q=1.0, r=0.1, piece_time=0.25)
    >>> slack_weight(d)               # 1 * 1 + 0.1 / (4 * 1)
    1.025
    """
    d = design
    return d.q * d.horizon + d.r / (d.alpha**2 * d.horizon ** (2 * d.order - 1))


# ---------------------------------------------------------------------------- the plan
@dataclass(frozen=True)
class ConstrainedPlan:
    """One solve of :class:`ConstrainedUltraLocalQP`: the held inputs and the errors they give.

    Parameters
    ----------
    inputs : numpy.ndarray, shape (n,)
        ``u_k``, held on ``[t_k, t_(k+1))``, ``t_k = h_0 + ... + h_(k-1)``.
    piece_time : float or None
        ``h`` of a uniform design (``piece_time`` given as a float); None for one given by lengths.
    errors : numpy.ndarray, shape (n + 1,)
        ``e(t_k)`` (exact propagation of ``inputs``).
    error_rates : numpy.ndarray, shape (n + 1,), or None
        ``de/dt(t_k)`` for order 2; None for order 1.
    cost : float
        The exact ``int_0^H q e^2 + r u^2 dt`` of the plan (without the terminal penalty).
    terminal_residual : float
        ``|e(H)| + H |de/dt(H)|`` (order 1: ``|e(H)|``); exactly 0 when it is below
        ``TERMINAL_RTOL`` times the problem's error scale (the terminal is met).
    active : bool
        Whether a bound or the rate limit holds an input (to ``ACTIVE_RTOL``).
    status : str
        The QP solver's return status.
    success : bool
        Whether the solver succeeded (otherwise ``inputs`` may be NaN: keep the previous plan).
    rate_relaxed : bool
        ``u_prev`` was more than one move ``rate_limit h_0`` outside the bounds: ``u_0`` jumps to
        the nearest bound, beyond the rate limit.
    penalty : float
        The terminal penalty ``rho`` of the solve that gave the plan.
    piece_times : numpy.ndarray, shape (n,), optional
        The lengths ``h_k`` (a solver's plans share one read-only array); default (None):
        ``piece_time`` for every piece (which must then be a float).
    """

    inputs: np.ndarray
    piece_time: float | None
    errors: np.ndarray
    error_rates: np.ndarray | None
    cost: float
    terminal_residual: float
    active: bool
    status: str
    success: bool = True
    rate_relaxed: bool = False
    penalty: float = math.nan
    piece_times: np.ndarray | None = None

    def __post_init__(self):
        if self.piece_times is None:
            if self.piece_time is None:
                raise ConstrainedProblemError("a plan needs piece_time (uniform) or piece_times (the lengths)")
            object.__setattr__(self, "piece_times", np.full(len(self.inputs), float(self.piece_time)))

    @property
    def times(self) -> np.ndarray:
        """The piece boundaries ``t_k``, ``k = 0..n`` (where ``errors`` are given)."""
        return np.concatenate([[0.0], np.cumsum(self.piece_times)])

    @property
    def u0(self) -> float:
        """The first input, what a receding-horizon controller applies."""
        return float(self.inputs[0])


# ---------------------------------------------------------------------------- the solver
def _reach_margins(design: ConstrainedDesign, Tu: np.ndarray, target, lo0, hi0) -> list:
    """Margins, all ``>= 0`` iff ``T_u u = target`` has a solution within the constraints (exact).

    In the unit of ``e``; an empty list where no closed form is at hand (order 2 with a rate
    limit: the hard re-solve decides). Order 1: ``e(H)`` spans the interval between the inputs'
    extreme envelopes ``min(upper, hi0 + R_k)`` and ``max(lower, lo0 - R_k)``,
    ``R_k = rate_limit (h_1 + ... + h_k)`` (each a feasible sequence, and pointwise extreme).
    Order 2 without a rate limit: ``H de/dt(H)`` fixes the mass ``sum w_k u_k = S`` (``w_k = h_k
    / h_0``), and over that plane in the box ``e(H)`` is extreme when the mass comes first or
    last (``e(H)``'s weight per unit of mass, proportional to ``H - t_k - h_k / 2``, falls with
    ``k``: a fractional knapsack). Uniform pieces have ``w_k = 1``: the same arithmetic as without weights.
    """
    c, n = design.constraints, Tu.shape[1]
    h = design.piece_times
    if design.order == 1:
        # R_k as multiples of the first move's limit (uniform: k rate h, exactly)
        ramps = np.concatenate([[0.0], np.cumsum(h[1:] / h[0]) * (c.rate_limit * h[0])])
        envelopes = [ca.fmin(c.upper, hi0 + ramps), ca.fmax(c.lower, lo0 - ramps)]
        if design.uniform:  # every piece adds alpha h to e(H)
            ends = [Tu[0, 0] * ca.sum1(env) for env in envelopes]
        else:
            ends = [ca.dot(ca.DM(Tu[0]), env) for env in envelopes]
        return [target[0] - ca.fmin(*ends), ca.fmax(*ends) - target[0]]
    if c.rate_limited:
        return []
    if not c.bounded:
        return [ca.DM(math.inf)]
    gain = Tu[1, 0]  # H alpha h_0: what u_0 adds to H de/dt(H); piece k adds w_k times that
    w = Tu[1] / gain
    S, mass = target[1] / gain, float(np.sum(w))
    ends = [ca.dot(ca.DM(Tu[0]), _filled(S, c.lower, c.upper, w, early)) for early in (True, False)]
    return [target[0] - ca.fmin(*ends), ca.fmax(*ends) - target[0],
            abs(gain) * (S - mass * c.lower), abs(gain) * (mass * c.upper - S)]


def _filled(S, lower: float, upper: float, w: np.ndarray, early: bool):
    """The inputs in ``[lower, upper]`` with ``sum w_k u_k = S``, their mass first (``early``) or last."""
    width = upper - lower
    mass, room = float(np.sum(w)), w * width  # piece k holds w_k width of mass
    # the room of the pieces before / after piece k (0, not 0 * inf, where there are none)
    before = np.concatenate([[0.0], np.cumsum(w)[:-1] * width])
    after = np.concatenate([np.cumsum(w[::-1])[:-1][::-1] * width, [0.0]])
    if math.isfinite(lower):  # excess over the lower bound, first pieces first
        return lower + ca.fmin(ca.fmax(S - mass * lower - (before if early else after), 0.0), room) / w
    # deficit under the upper bound, last pieces first
    return upper - ca.fmin(ca.fmax(mass * upper - S - (after if early else before), 0.0), room) / w


def _onto_bounds(u: ca.MX, lo: ca.MX, hi: ca.MX) -> ca.MX:
    """``u`` clipped into ``[lo, hi]`` and put *on* a bound it is within ``SNAP_RTOL`` of.

    Dual active-set solvers (daqp) recover ``u`` from the multipliers, which leaves an active
    bound off by rounding (~1e-11 here); the true optimum sits on it.
    """
    u = ca.fmin(ca.fmax(u, lo), hi)
    tol = SNAP_RTOL * ca.fmax(1.0, ca.fabs(u))  # of u, finite (an infinite bound is never near)
    u = ca.if_else(u - lo <= tol, lo, u)
    return ca.if_else(hi - u <= tol, hi, u)


class ConstrainedUltraLocalQP:
    """The condensed QP of a :class:`ConstrainedDesign`, built once, re-solved per call.

    Decision variables: the ``n`` held inputs and one slack per terminal row (``order``). The
    Hessian and the constraint matrix (rate rows ``u_k - u_(k-1)``, ``k >= 1``, and the soft
    terminal rows) are fixed; a solve changes only the linear term, the first input's bounds
    (its rate limit from ``u_prev``), the slacks' cap and the terminal rows' bounds. One CasADi
    Function wraps the ``conic`` solver with the data's maps and the plan's errors and cost, so
    a solve is one call into C++.

    Parameters
    ----------
    design : ConstrainedDesign
        The problem.
    solver : str
        CasADi ``conic`` plugin, one of ``SOLVERS``. Default: ``"daqp"`` (the fastest exact one
        here, benchmarks/bench_constrained.py).
    solver_options : mapping, optional
        Plugin options on top of this module's (silent, tight tolerances).

    Attributes
    ----------
    design : ConstrainedDesign
        The problem.
    solver_name : str
        The plugin.
    n_pieces : int
        ``n``, the inputs of a plan.

    Examples
    --------
    >>> design = ConstrainedDesign(order=1, alpha=5.0, horizon=5.0, q=0.1, r=1.0, piece_time=0.5,
    ...                            constraints=InputConstraints(lower=0.0, upper=2.0))
    >>> qp = ConstrainedUltraLocalQP(design)
    >>> plan = qp.solve(e0=-20.0, a=-1.0, u_prev=0.0)   # 20 below the set-point: u at its bound first
    >>> round(plan.u0, 12), plan.active, plan.terminal_residual
    (2.0, True, 0.0)
    >>> far = qp.solve(e0=-60.0, a=-1.0, u_prev=0.0)    # out of reach: u = 2 throughout
    >>> float(far.inputs.min()), round(far.terminal_residual, 9)   # |e0 + H (a + alpha u)| = |-60 + 5 (-1 + 10)|
    (2.0, 15.0)
    """

    def __init__(self, design: ConstrainedDesign, solver: str = "daqp", solver_options: Mapping | None = None):
        if not isinstance(design, ConstrainedDesign):
            raise ConstrainedProblemError(f"design must be a ConstrainedDesign, got {type(design).__name__}")
        if solver not in SOLVERS:
            raise ConstrainedProblemError(f"unknown solver {solver!r}; use one of {SOLVERS}")
        if not ca.has_conic(solver):
            raise ConstrainedProblemError(f"this CasADi build has no conic plugin {solver!r}; use another of {SOLVERS}")
        self.design, self.solver_name = design, solver
        self.n_pieces = design.n_pieces
        self._h = design.piece_times  # the lengths h_k (uniform: n times the float, exactly)
        self._h.setflags(write=False)  # shared by every plan's piece_times
        # as Python floats: numpy scalars in the per-solve arithmetic cost more than the solver
        self._h0, self._h_min = float(self._h[0]), float(self._h.min())
        self._piece_time = design.piece_time if design.uniform else None  # the plans' piece_time
        maps = condensed_maps(design)
        qp = self._conic(maps, solver, solver_options)
        self._plan = self._plan_function(qp, maps)
        with silenced_stdout(True):  # the first call allocates the solver's memory (and prints)
            self._plan([0.0, 0.0, 0.0, 0.0, 1.0, 1.0, math.inf])

    @property
    def hessian(self) -> np.ndarray:
        """The QP's Hessian over ``(pieces, slacks)`` (what the generated C factorizes)."""
        return self._H

    @property
    def constraint_matrix(self) -> np.ndarray:
        """The QP's constraint matrix ``A`` (its rows: the rate limits, then the terminal conditions)."""
        return self._A

    def _constraint_matrix(self, maps: _Condensed) -> np.ndarray:
        """Rate rows ``u_k - u_(k-1)`` (k >= 1), then the soft terminal rows ``T u + s``, ``T u - s``."""
        d, n, no = self.design, self.n_pieces, self.design.order
        Tu, eye = maps.T[:, :n], np.eye(no)
        blocks = [np.hstack([Tu, eye]), np.hstack([Tu, -eye])]
        if self._rate_rows:
            D = (np.eye(n) - np.eye(n, k=-1))[1:]
            blocks.insert(0, np.hstack([D, np.zeros((n - 1, no))]))
        return np.vstack(blocks)

    @property
    def _rate_rows(self) -> int:
        return self.n_pieces - 1 if self.design.constraints.rate_limited else 0

    def _conic(self, maps: _Condensed, solver: str, solver_options) -> ca.Function:
        d, n, no = self.design, self.n_pieces, self.design.order
        H, G = maps.hessian_and_linear(d.q, d.r, self._h)
        Hfull = np.zeros((n + no, n + no))
        Hfull[:n, :n] = H
        Hfull[n:, n:] = 2.0 * slack_weight(d) * np.eye(no)
        A = self._constraint_matrix(maps)
        self._H, self._G, self._A = Hfull, G, A
        opts = {**_OPTIONS[solver], "error_on_fail": False}
        if solver == "hpipm":  # one dense stage: its structure detection looks for OCP stages
            opts.update(N=0, nx=[n + no], nu=[0], ng=[A.shape[0]])
        opts.update(dict(solver_options or {}))
        structure = {"h": ca.DM(Hfull).sparsity(), "a": ca.sparsify(ca.DM(A)).sparsity()}
        with silenced_stdout(True):  # qpOASES prints a banner when built, whatever its printLevel
            try:
                return ca.conic("constrained_ultra_local_qp", solver, structure, opts)
            except RuntimeError as err:
                raise ConstrainedProblemError(f"cannot build the QP with solver {solver!r}: {err}") from None

    def _plan_function(self, qp: ca.Function, maps: _Condensed) -> ca.Function:
        """``data = (e0, v0, a, u_prev, rho, rho_far, slack_cap) -> out``, one vector (read by :meth:`_unpack`).

        ``out`` holds a finiteness check, the cost, ``max|e_k|``, ``max|u_k|``, the distances to
        the bounds, the smallest room to a rate limit (``<= 0``: one is active), the penalty used (``rho_far`` when the margins prove the
        terminal out of reach), the smallest margin (NaN: no closed form), then the inputs, the
        errors (and rates): the QP, the plan's propagation and the checks in one call into C++.
        """
        d, n, no = self.design, self.n_pieces, self.design.order
        cons = d.constraints
        data = ca.MX.sym("data", 7)
        p, u_prev, cap = data[:3], data[3], data[6]
        steps = cons.rate_limit * self._h  # the largest move into each piece
        step = steps[0]
        # u_0's rate interval around u_prev, moved onto the nearest bound when it misses [lower, upper]
        lo0 = ca.fmin(ca.fmax(cons.lower, u_prev - step), cons.upper)
        hi0 = ca.fmax(ca.fmin(cons.upper, u_prev + step), cons.lower)
        lbx = ca.vertcat(lo0, ca.DM.ones(n - 1) * cons.lower, ca.DM.zeros(no))
        ubx = ca.vertcat(hi0, ca.DM.ones(n - 1) * cons.upper, ca.DM.ones(no) * cap)
        target = -ca.mtimes(ca.DM(maps.T[:, n:]), p)  # the terminal rows' bound: T_u u = -T_p p
        margins = _reach_margins(d, maps.T[:, :n], target, lo0, hi0)
        scale = ca.fabs(p[0]) + d.horizon * ca.fabs(p[1]) + ca.fabs(p[2]) * d.horizon**no
        # proved out of reach: rho_far, so that the plan is the smallest residual
        rho = data[4]
        if margins:
            rho = ca.if_else(ca.mmin(ca.vertcat(*margins)) < -TERMINAL_RTOL * scale, data[5], rho)
        rate = ca.DM(steps[1:1 + self._rate_rows])
        inf = ca.DM.inf(no)
        sol = qp(h=ca.DM(self._H), g=ca.vertcat(ca.mtimes(ca.DM(self._G), p), rho * ca.DM.ones(no)),
                 a=ca.DM(self._A), lbx=lbx, ubx=ubx, lba=ca.vertcat(-rate, target, -inf),
                 uba=ca.vertcat(rate, inf, target))
        u = _onto_bounds(sol["x"][:n], lbx[:n], ubx[:n])
        x = ca.vertcat(u, p)
        errors = ca.mtimes(ca.DM(maps.E), x)
        rates = [ca.mtimes(ca.DM(maps.V), x)] if no == 2 else []
        if d.uniform:
            input_cost = d.r * d.piece_time * ca.sumsqr(u)
        else:
            input_cost = d.r * ca.dot(ca.DM(self._h), u * u)
        cost = d.q * ca.sumsqr(ca.mtimes(ca.DM(maps.S), x)) + input_cost
        u_max = ca.mmax(ca.fabs(u))
        # a move at its limit to ACTIVE_RTOL: the room (limit - tolerance) - move is <= 0 (exact in sign)
        u_tol = ACTIVE_RTOL * ca.fmax(ca.fmax(1.0, ca.fabs(u_prev)), u_max)
        # the input before each piece (u[:-1] of one piece is 1x0 in CasADi, not 0x1: a single
        # piece, a horizon of one control period, failed to build)
        before = ca.vertcat(u_prev, u[:-1]) if n > 1 else u_prev
        moves = ca.fabs(u - before)
        # the scalars first (read as Python floats: numpy calls cost more than the solver here)
        scalars = [ca.sum1(u) + ca.sum1(errors) + cost,  # finite iff the plan is
                   cost, ca.mmax(ca.fabs(errors)), u_max, ca.mmin(u - cons.lower),
                   ca.mmin(cons.upper - u), ca.mmin((ca.DM(steps) - u_tol) - moves), rho,
                   ca.mmin(ca.vertcat(*margins)) if margins else ca.DM(math.nan)]
        return ca.Function("constrained_ultra_local_plan", [data], [ca.vertcat(*scalars, u, errors, *rates)])

    def penalties(self, e0: float, a: float, u_prev: float, v0: float = 0.0) -> tuple[float, float]:
        """The exact-penalty weights ``(rho, rho_far)`` of a solve with these data (module docstring).

        ``rho`` for a terminal within reach; ``rho_far`` for one out of reach (order 2: its
        residual-minimal inputs may be an impulse on one piece, ``u ~ 1 / h``, whose terminal
        sensitivities are ``~ h`` instead of ``~ H``, with ``h`` the shortest piece, the safe
        side; order 1: ``rho``).

        Parameters
        ----------
        e0 : float
            ``e(0) = y(0) - y_sp``.
        a : float
            ``F`` frozen over the horizon.
        u_prev : float
            The input applied now.
        v0 : float
            ``de/dt(0)`` (order 2).
        """
        d, c = self.design, self.design.constraints
        H, h, al, order = d.horizon, self._h_min, abs(d.alpha), d.order
        e_ref = abs(e0) + H * abs(v0)
        # how far the rate limit lets the inputs go (uniform: the n h of the previous arithmetic)
        ramp = self.n_pieces * c.rate_limit * d.piece_time if d.uniform else c.rate_limit * H
        reach = (min(c.upper, u_prev + ramp), max(c.lower, u_prev - ramp), c.lower, c.upper)
        u_s = max([abs(u_prev), abs(a) / al, e_ref / (al * H**order)] + [abs(b) for b in reach if math.isfinite(b)])
        e_s = e_ref + (abs(a) + al * u_s) * H**order
        rho = d.terminal_penalty * (2.0 * d.r * u_s / (al * H ** (order - 1)) + 2.0 * d.q * H * e_s)
        if order == 1:
            far = rho
        else:
            u_v = max(u_s, (abs(v0) + abs(a) * H) / (al * h))  # one piece's impulse that stops the rate
            e_v = e_ref + (abs(a) + al * u_v) * H**2
            far = d.terminal_penalty * (2.0 * d.r * u_v / (al * h) + 2.0 * d.q * H**2 * e_v / h)
        # all data zero: the plan is u = 0 at any rho > 0; keep it positive and of the problem's scale
        floor = d.terminal_penalty * slack_weight(d)
        return (rho if rho > 0 else floor), (far if far > 0 else floor)

    def solve(self, e0: float, a: float, u_prev: float, v0: float = 0.0) -> ConstrainedPlan:
        """The constrained optimum for the data of one control instant.

        Parameters
        ----------
        e0 : float
            ``e(0) = y(0) - y_sp``.
        a : float
            ``F`` frozen over the horizon (the latest ``F_est``).
        u_prev : float
            The input applied now (``u_(-1)`` of the rate limit); may lie outside the bounds.
        v0 : float
            ``de/dt(0)`` (order 2: the estimate ``ydot - dy*/dt``); must be 0 for order 1.

        Returns
        -------
        ConstrainedPlan
            One QP solve when the terminal is met or proved out of reach; otherwise re-solved
            with a hard terminal (module docstring). ``success`` False when the solver fails.
        """
        data = [float(e0), float(v0), float(a), float(u_prev)]
        for name, value in zip(("e0", "v0", "a", "u_prev"), data):
            if not math.isfinite(value):
                raise ConstrainedProblemError(f"{name} must be finite, got {value}")
        if self.design.order == 1 and data[1] != 0:
            raise ConstrainedProblemError(
                f"v0 = {v0}: order 1 has no initial rate (de/dt = a + alpha u_0); leave v0 = 0")
        data += self.penalties(e0, a, u_prev, v0)
        plan, reachable = self._solve_once(data, math.inf)
        if plan.success and plan.terminal_residual > 0 and reachable is not False:
            # rho was below the hard multipliers, or the terminal is out of reach: the hard QP decides
            # (qpOASES has been seen printing its infeasibility errors on stdout, whatever printLevel)
            with silenced_stdout(self.solver_name == "qpoases"):
                hard, _ = self._solve_once(data, 0.0)
            if hard.success:
                return hard
            if reachable is None:  # out of reach after all: the smallest residual needs rho_far
                plan, _ = self._solve_once(data[:4] + [data[5], data[5]], math.inf)
        return plan

    def _solve_once(self, data: list, slack_cap: float) -> tuple[ConstrainedPlan, bool | None]:
        """The plan, and whether the terminal is within reach (None: not known without the hard QP)."""
        try:
            out = self._plan(data + [slack_cap]).nonzeros()
        except RuntimeError as err:  # some plugins flag a failed QP as a failed evaluation
            return self._failed(f"evaluation failed: {str(err).splitlines()[-1]}", data[4]), None
        stats = self._plan.stats()  # the wrapper reports its QP call's statistics
        status = str(stats.get("return_status", ""))
        if not (stats.get("success", False) and math.isfinite(out[0])):
            return self._failed(status, data[4]), None
        return self._unpack(out, data, status)

    def _unpack(self, out: list, data: list, status: str) -> tuple[ConstrainedPlan, bool | None]:
        d, n = self.design, self.n_pieces
        e0, v0, a, u_prev = data[:4]
        _, cost, e_max, u_max, below, above, rate_room, rho, margin = out[:9]
        u, errors = np.array(out[9:9 + n]), np.array(out[9 + n:10 + 2 * n])
        rates = np.array(out[10 + 2 * n:]) if d.order == 2 else None
        residual = abs(errors[-1]) + (d.horizon * abs(rates[-1]) if d.order == 2 else 0.0)
        # "met", "reachable" and "active" to tolerances of the problem's scales (solvers stop at rounding)
        e_tol = TERMINAL_RTOL * max(abs(e0) + d.horizon * abs(v0), e_max, abs(a) * d.horizon**d.order)
        u_tol = ACTIVE_RTOL * max(1.0, abs(u_prev), u_max)
        c = d.constraints
        step = c.rate_limit * self._h0  # the first move's limit
        plan = ConstrainedPlan(
            inputs=u, piece_time=self._piece_time, errors=errors, error_rates=rates, cost=cost,
            terminal_residual=0.0 if residual <= e_tol else float(residual),
            active=below <= u_tol or above <= u_tol or rate_room <= 0.0, status=status, success=True,
            rate_relaxed=u_prev > c.upper + step or u_prev < c.lower - step, penalty=rho,
            piece_times=self._h)
        return plan, (None if math.isnan(margin) else margin >= -e_tol)

    def _failed(self, status: str, rho: float) -> ConstrainedPlan:
        n = self.n_pieces
        nan = np.full(n + 1, math.nan)
        return ConstrainedPlan(np.full(n, math.nan), self._piece_time, nan,
                               nan.copy() if self.design.order == 2 else None, math.nan, math.nan, False,
                               status, success=False, penalty=rho, piece_times=self._h)

    def __repr__(self) -> str:
        d = self.design
        pieces = f"piece_time={d.piece_time:g}" if d.uniform else f"piece_times={self._h[0]:g}..{self._h[-1]:g}"
        return f"ConstrainedUltraLocalQP(order={d.order}, n_pieces={self.n_pieces}, {pieces}, solver={self.solver_name!r})"
