"""Sampled-data stability of iP / MFPC loops on the ultra-local model.

The loop analysed is the one the controller believes in, with an uncertain gain: the plant
``dy/dt = F + alpha_true u`` (``F`` constant), sampled every ``Ts`` with a zero-order-hold input;
the controller's estimator is the FIR filter of :mod:`mfpc_casadi.estimation` over the last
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

Examples
--------
>>> from mfpc_casadi.stability import spectral_radius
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

from .checks import check_alpha, positive, whole_multiple
from .estimation import estimator_weights, window_intervals
from .optimal import OptimalControlError, decay_shape, mfpc_gain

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
                       q: float = 1.0, r: float = 1.0) -> np.ndarray:
    """The linear map of one control period, on ``z = [y_{c-N} .. y_c, u_{c-N} .. u_{c-1}]``.

    Parameters
    ----------
    alpha : float
        The controller's ``alpha`` (used by the estimator and the control law).
    gain : float
        ``K`` of the law (``"hold"`` and ``"feedback"``); ignored by ``"play"``.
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

    Returns
    -------
    numpy.ndarray, shape (2N + 1, 2N + 1)

    Examples
    --------
    >>> phi = closed_loop_matrix(alpha=2.0, gain=1.0, window=0.2, sample_time=0.1, control_period=0.1)
    >>> phi.shape
    (5, 5)
    """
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


def spectral_radius(alpha: float, gain: float, window: float, sample_time: float, control_period: float,
                    alpha_true: float | None = None, update: str = "hold", horizon: float | None = None,
                    q: float = 1.0, r: float = 1.0) -> float:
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

    Examples
    --------
    >>> round(spectral_radius(alpha=1.0, gain=0.0, window=1.0, sample_time=0.1, control_period=0.1), 9)   # K = 0: marginal
    1.0
    """
    phi = closed_loop_matrix(alpha, gain, window, sample_time, control_period, alpha_true, update, horizon, q, r)
    return float(np.max(np.abs(np.linalg.eigvals(phi))))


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
    """

    loop: str
    gain: float
    radius: float
    stable: bool
    alpha_ratio: float

    def __str__(self) -> str:
        verdict = "stable" if self.stable else "UNSTABLE"
        return (f"{self.loop}: K = {self.gain:.4g}, spectral radius {self.radius:.4g} per control period "
                f"(alpha_true/alpha = {self.alpha_ratio:g}) -> {verdict}")


def check_loop(loop: str, alpha: float, gain: float, window: float, sample_time: float, control_period: float,
               alpha_true: float | None = None, update: str = "hold", horizon: float | None = None,
               q: float = 1.0, r: float = 1.0) -> LoopStability:
    """:func:`spectral_radius` of one loop, as a :class:`LoopStability` verdict.

    Parameters
    ----------
    loop : str
        The loop's name in the verdict, ``"output<-input"``.
    alpha : float
        The controller's ``alpha``.
    gain : float
        The equivalent gain ``K`` (MFPC: ``lambda coth(lambda H)``).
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

    Examples
    --------
    >>> check_loop("h<-F", alpha=-5.0, gain=5.0, window=1.0, sample_time=0.1, control_period=1.0).stable
    False
    """
    rho = spectral_radius(alpha, gain, window, sample_time, control_period, alpha_true, update, horizon, q, r)
    ratio = 1.0 if alpha_true is None else float(alpha_true) / float(alpha)
    return LoopStability(loop, float(gain), rho, rho < 1.0, ratio)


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
