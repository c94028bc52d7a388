"""Sampled-data stability of iP / MFPC loops on the ultra-local model.

The loop analysed is the one the controller believes in, with an uncertain gain: the plant
``dy/dt = F + alpha_true u`` (``F`` constant), sampled every ``Ts`` with a zero-order-hold input;
the controller's estimator is the FIR filter of :mod:`mfpc_casadi.estimation` over the last
``N + 1`` outputs and ``N`` applied inputs (with the controller's ``alpha``), refreshed at every
control instant (every ``M = hold / Ts`` samples), and the input law is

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
>>> spectral_radius(alpha=-5.0, gain=5.0, window=1.0, sample_time=0.1, hold=1.0) > 1   # paper's h loop
True
>>> spectral_radius(alpha=-5.0, gain=0.5, window=1.0, sample_time=0.1, hold=1.0) < 1
True
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from .estimation import estimator_weights, window_intervals
from .optimal import OptimalControlError, decay_shape, mfpc_gain

MODES = ("hold", "feedback", "play")


class StabilityError(ValueError):
    """A setting of the stability analysis is not usable."""


class UnstableLoopWarning(UserWarning):
    """A configured model-free loop is predicted unstable on its ultra-local model."""


def _hold_samples(hold: float, sample_time: float) -> int:
    ratio = hold / sample_time
    m = int(round(ratio))
    if m < 1 or abs(ratio - m) > 1e-9 * max(1.0, ratio):
        raise StabilityError(f"hold {hold} must be a whole positive multiple of the sample time {sample_time}")
    return m


def closed_loop_matrix(alpha: float, gain: float, window: float, sample_time: float, hold: float,
                       alpha_true: float | None = None, mode: str = "hold", horizon: float | None = None,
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
    hold : float
        Control period ``Delta = M Ts``.
    alpha_true : float, optional
        The plant's true high-frequency gain (default: ``alpha``, no uncertainty).
    mode : {"hold", "feedback", "play"}
        See the module docstring.
    horizon, q, r : float
        The MFPC problem, needed by ``"play"`` (the shape of ``y*``).

    Returns
    -------
    numpy.ndarray, shape (2N + 1, 2N + 1)
    """
    if mode not in MODES:
        raise StabilityError(f"unknown mode {mode!r}; use one of {MODES}")
    if not (math.isfinite(alpha) and alpha != 0):
        raise StabilityError(f"alpha must be finite and non-zero, got {alpha}")
    alpha_true = alpha if alpha_true is None else float(alpha_true)
    if not math.isfinite(alpha_true):
        raise StabilityError(f"alpha_true must be finite, got {alpha_true}")
    if not (math.isfinite(gain) and gain >= 0):
        raise StabilityError(f"gain must be finite and >= 0, got {gain}")
    n = window_intervals(window, sample_time)
    m = _hold_samples(hold, sample_time)
    w = estimator_weights(n, sample_time)
    if mode == "play":
        if horizon is None:
            raise StabilityError("mode 'play' needs the MFPC horizon (and q, r)")
        try:
            mfpc_gain(alpha, horizon, q, r)  # validates the problem
        except OptimalControlError as err:
            raise StabilityError(str(err)) from err
        lam = abs(alpha) * math.sqrt(q / r)
        shape, _ = decay_shape(lam, horizon)
        tau = np.minimum(np.arange(m + 1) * sample_time, horizon)
        # y* stays at the set-point after the horizon: s = 0 there
        s = np.where(np.arange(m + 1) * sample_time >= horizon, 0.0, shape(tau))
        slopes = np.diff(s) / sample_time
    dim = 2 * n + 1
    z = np.eye(dim)
    yh, uh = z[: n + 1].copy(), z[n + 1:].copy()  # rows: samples; columns: basis directions
    f_est = w.y_weights @ yh + alpha * (w.u_weights @ uh)
    e_c = yh[-1].copy()
    for i in range(m):
        if mode == "hold":
            u = -(f_est + gain * e_c) / alpha
        elif mode == "feedback":
            u = -(f_est + gain * yh[-1]) / alpha
        else:
            u = (slopes[i] * e_c - f_est) / alpha
        y_next = yh[-1] + sample_time * alpha_true * u
        yh = np.vstack([yh[1:], y_next])
        uh = np.vstack([uh[1:], u])
    return np.vstack([yh, uh])


def spectral_radius(alpha: float, gain: float, window: float, sample_time: float, hold: float,
                    alpha_true: float | None = None, mode: str = "hold", horizon: float | None = None,
                    q: float = 1.0, r: float = 1.0) -> float:
    """Spectral radius of :func:`closed_loop_matrix` (per control period); < 1 means stable.

    Examples
    --------
    >>> round(spectral_radius(alpha=1.0, gain=0.0, window=1.0, sample_time=0.1, hold=0.1), 9)   # K = 0: marginal
    1.0
    """
    phi = closed_loop_matrix(alpha, gain, window, sample_time, hold, alpha_true, mode, horizon, q, r)
    return float(np.max(np.abs(np.linalg.eigvals(phi))))


def stable_gain_range(alpha: float, window: float, sample_time: float, hold: float,
                      alpha_true: float | None = None, mode: str = "hold", gain_max: float | None = None,
                      points: int = 200, rtol: float = 1e-6) -> tuple[float, float] | None:
    """The interval of gains ``K > 0`` for which the loop is stable (``"hold"``/``"feedback"``).

    Scans ``K`` on a log grid from ``1e-4 / Delta`` to ``gain_max`` (default ``1e3 / Delta``,
    ``Delta`` the control period) and refines both ends of the first stable interval by
    bisection. Returns ``(K_low, K_high)``, or None when no scanned gain is stable (e.g. when
    ``alpha_true / alpha`` is too large or of the wrong sign). ``K_low`` is the grid's first
    point when the loop is stable down to ``K -> 0`` (where it becomes marginal).

    Examples
    --------
    >>> lo, hi = stable_gain_range(alpha=-5.0, window=1.0, sample_time=0.1, hold=1.0)
    >>> 0.5 < hi < 5.0      # the paper's level loop (K >= 5) is outside
    True
    """
    if mode == "play":
        raise StabilityError("stable_gain_range scans K: use mode 'hold' or 'feedback'")
    gain_max = 1e3 / hold if gain_max is None else float(gain_max)
    gains = np.geomspace(1e-4 / hold, gain_max, points)

    def stable(k):
        return spectral_radius(alpha, k, window, sample_time, hold, alpha_true, mode) < 1.0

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

    Attributes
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


def check_loop(loop: str, alpha: float, gain: float, window: float, sample_time: float, hold: float,
               alpha_true: float | None = None, mode: str = "hold", horizon: float | None = None,
               q: float = 1.0, r: float = 1.0) -> LoopStability:
    """:func:`spectral_radius` of one loop, as a :class:`LoopStability` verdict."""
    rho = spectral_radius(alpha, gain, window, sample_time, hold, alpha_true, mode, horizon, q, r)
    ratio = 1.0 if alpha_true is None else float(alpha_true) / float(alpha)
    return LoopStability(loop, float(gain), rho, rho < 1.0, ratio)


def warn_if_unstable(verdicts, who: str, stacklevel: int = 3) -> None:
    """``warnings.warn(UnstableLoopWarning)`` for each unstable verdict, saying what to change."""
    for v in verdicts:
        if not v.stable:
            warnings.warn(
                f"{who}: loop {v} on its ultra-local model: the closed loop is predicted to diverge. "
                f"Lower the gain K (MFPC: a longer horizon or a smaller q/r), shorten the control period "
                f"(or use update='feedback'), or correct alpha.",
                UnstableLoopWarning, stacklevel=stacklevel)
