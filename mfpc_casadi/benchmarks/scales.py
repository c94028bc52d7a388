"""What every controller family of the suite starts from: two facts per loop, from the linearization.

A fair suite cannot hand-tune one family more than another, so every family's starting point
(the ``hand`` tuning its search begins from, :mod:`~mfpc_casadi.benchmarks.families`) comes from
the same few numbers of each loop ``y <- u`` at the operating point:

- the **relative degree** ``r`` and the **high-frequency gain** ``g = d y^(r) / d u``
  (:meth:`~mfpc_casadi.core.plant.Plant.input_gain`): the exact ``alpha`` of an ultra-local model of
  order ``r``;
- the **static gain** ``K = -c A^-1 b`` of the channel (None for an integrating plant, whose ``A``
  is singular) and its **time scale** ``T``: the average residence time
  ``T_ar = |c A^-2 b / c A^-1 b|`` (method of moments: ``T + L`` for ``K e^(-Ls) / (Ts + 1)``, ``n`` for
  ``1 / (s + 1)^n``), or, for an integrating channel, ``1 / |lambda|`` of the slowest mode that is
  not at 0; it is kept between two control periods and half the task.

From them: ``alpha`` of an order-1 ultra-local model (``g`` when ``r = 1``, else ``K / T``, the
slope that a first-order model with the same gain and residence time has), of an order-2 one
(``g`` when ``r = 2``, ``alpha_1 / T`` when ``r = 1``, else ``K / T^2``; without ``K``,
``g T^(r-1)`` and ``g T^(r-2)``), and a closed-loop rate ``mu = 2 / T`` (twice as fast as the plant),
at most ``0.5 / control_period``.

The **sign** a loop needs (:attr:`LoopScale.sign`) is the high-frequency gain's, flipped once per
real right half-plane zero of the channel: with such a zero the slow response goes the other way
(the Van de Vusse reactor's ``cB <- F/V``: ``g < 0``, ``K > 0``), and integral action must follow the
slow response. An unstable pole also flips the static gain's sign (the unstable CSTR: ``g > 0``,
``K < 0``), but there the loop must follow ``g``: pushing by ``K``'s sign runs the plant away at once.

Examples
--------
>>> from mfpc_casadi.benchmarks import cases
>>> s = loop_scales(cases.get("two_tanks"))["h2"]
>>> s.order, round(s.static_gain, 4), round(s.time_scale, 3)          # K = 2 sqrt(3) / 0.5
(2, 6.9282, 11.739)
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from mfpc_casadi.benchmarks import cases
from mfpc_casadi.benchmarks.case import Benchmark

#: Fastest closed-loop rate of a starting point, times the control period.
MAX_RATE_PERIODS = 0.5
#: How far below the slowest mode the static gain and residence time are read off ``G(j w)``.
LOW_FREQUENCY = 1e4


@dataclass(frozen=True)
class LoopScale:
    """The starting facts of one loop (module docstring).

    Attributes
    ----------
    output, input : str
        The loop's pair.
    order : int
        Relative degree ``r`` of ``output`` in ``input``.
    high_frequency_gain : float
        ``g = d y^(r) / d u``.
    static_gain : float or None
        ``K``; None for an integrating channel.
    time_scale : float
        ``T``.
    alpha1, alpha2 : float
        The ultra-local models' ``alpha`` of order 1 and 2 (``alpha1`` with the static gain's sign
        when it comes from ``K``).
    rhp_zeros : int
        The channel's real zeros in the open right half-plane.
    rate : float
        ``mu``, the closed-loop rate a starting point asks for.
    """

    output: str
    input: str
    order: int
    high_frequency_gain: float
    static_gain: float | None
    time_scale: float
    alpha1: float
    alpha2: float
    rate: float
    rhp_zeros: int = 0

    @property
    def sign(self) -> float:
        """The sign of the loop's gain (module docstring): ``g``'s, flipped per real right half-plane zero."""
        return math.copysign(1.0, self.high_frequency_gain) * (-1.0) ** self.rhp_zeros


def _channel(bench: Benchmark, output: str, input_name: str):
    plant = bench.plant()
    lin = plant.linearize(bench.operating_point, bench.operating_point)
    i, j = plant.output_names.index(output), plant.input_names.index(input_name)
    return np.asarray(lin.A), np.asarray(lin.B)[:, j], np.asarray(lin.C)[i, :]


def static_gain_and_time(A: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[float | None, float | None]:
    """``(K, T_ar)`` of the channel ``G(s) = c (sI - A)^-1 b`` (module docstring); ``(None, None)``
    for an integrating channel, ``(0.0, None)`` for one without static gain.

    Both come from ``G`` near ``s = 0``, ``G(j w) = K (1 - j w T_ar) + O(w^2)``, evaluated at a
    frequency :data:`LOW_FREQUENCY` times below the slowest mode that is not at 0: a mode at 0
    that the input does not reach or the output does not see (the CSTR's level, seen from the
    coolant and the concentration) does not make the channel integrating, as ``A^-1`` would.

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[-1.0, 0.0], [1.0, -1.0]])               # 1 / (s + 1)^2
    >>> K, T = static_gain_and_time(A, np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    >>> round(K, 9), round(T, 6)
    (1.0, 2.0)
    """
    lam = np.abs(np.linalg.eigvals(A))
    moving = lam[lam > 1e-9 * max(1.0, lam.max())]
    w = (moving.min() if moving.size else 1.0) / LOW_FREQUENCY
    n = A.shape[0]

    def gain(omega: float) -> complex:
        return complex(c @ np.linalg.solve(1j * omega * np.eye(n) - A, b))

    g1, g2 = gain(w), gain(w / 10)
    if abs(g2) > 5 * abs(g1):  # |G| grows as 1 / w: a pole at 0 that the channel sees
        return None, None
    K = g2.real
    if K == 0.0 or not math.isfinite(K):
        return 0.0, None
    return float(K), float(abs(g2.imag / ((w / 10) * K)))


def real_rhp_zeros(A: np.ndarray, b: np.ndarray, c: np.ndarray) -> int:
    """How many real zeros of ``c (sI - A)^-1 b`` lie in the open right half-plane.

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[-1.0, 0.0], [0.0, -2.0]])          # (1 - s) / ((s + 1)(s + 2)) up to scale
    >>> real_rhp_zeros(A, np.array([1.0, 1.0]), np.array([3.0, -4.0]))
    1
    """
    import control

    num = np.atleast_1d(np.squeeze(control.ss2tf(A, b.reshape(-1, 1), c.reshape(1, -1), 0.0).num[0][0]))
    if not np.any(num):
        return 0
    num = num / np.max(np.abs(num))
    num = num[np.argmax(np.abs(num) > 1e-9):]  # rounding leaves tiny leading terms: spurious huge zeros
    zeros = np.roots(num) if num.size > 1 else np.array([])
    real = zeros[np.abs(zeros.imag) <= 1e-9 * np.maximum(1.0, np.abs(zeros))].real
    return int(np.sum(real > 1e-9 * np.maximum(1.0, np.abs(real))))


def _slowest_mode_time(A: np.ndarray) -> float | None:
    lam = np.abs(np.linalg.eigvals(A))
    lam = lam[lam > 1e-9 * max(1.0, lam.max())]
    return None if lam.size == 0 else float(1.0 / lam.min())


def _alphas(r: int, g: float, K: float | None, T: float) -> tuple[float, float]:
    if K is None or K == 0.0:
        return g * T ** (r - 1), g * T ** (r - 2)
    one = g if r == 1 else K / T
    two = g if r == 2 else (one / T if r == 1 else K / T**2)
    return one, two


def loop_scale(bench: Benchmark, output: str, input_name: str) -> LoopScale:
    """The :class:`LoopScale` of the loop ``output <- input_name`` (module docstring).

    Raises
    ------
    ValueError
        When the input does not act on the output at the operating point.
    """
    plant = bench.plant()
    found = plant.input_gain(output, input_name, bench.operating_point, bench.operating_point)
    if found is None:
        raise ValueError(f"benchmark {bench.name!r}: {input_name!r} does not act on {output!r} at the operating point")
    r, g = found
    A, b, c = _channel(bench, output, input_name)
    K, T = static_gain_and_time(A, b, c)
    if T is None:
        T = _slowest_mode_time(A) or 20 * bench.control_period
    T = float(min(max(T, 2 * bench.control_period), bench.duration / 2))
    a1, a2 = _alphas(r, g, K, T)
    rate = min(2.0 / T, MAX_RATE_PERIODS / bench.control_period)
    return LoopScale(output, input_name, r, float(g), K, T, float(a1), float(a2), float(rate), real_rhp_zeros(A, b, c))


def loop_scales(bench: Benchmark) -> dict[str, LoopScale]:
    """``{output: LoopScale}`` for every loop of ``bench``."""
    return {y: loop_scale(bench, y, u) for y, u in bench.loops}


@functools.lru_cache(maxsize=None)
def scales_of(name: str) -> dict[str, LoopScale]:
    """:func:`loop_scales` of the registered benchmark ``name``, once per process (the families and
    the learned models' records all start from them)."""
    return loop_scales(cases.get(name))


def output_scale(bench: Benchmark, output: str) -> float:
    """The size of the errors of ``output``: its largest set-point span, else (an output without
    set-point steps, or not controlled) its operating value's magnitude, else 1 (how the suite
    makes outputs of different units comparable)."""
    values = [v for _, v in bench.setpoints.get(output, ())] + [bench.operating_point[output]]
    span = max(values) - min(values)
    if span > 0:
        return float(span)
    size = abs(bench.operating_point[output])
    return float(size) if size > 0 and math.isfinite(size) else 1.0


def input_scale(bench: Benchmark, input_name: str) -> float:
    """The size of ``input_name``'s moves: its bound span when both are finite, else its operating
    value's magnitude (at least 1e-9)."""
    lo, hi = bench.plant().bounds_array("input")
    j = bench.plant().input_names.index(input_name)
    if math.isfinite(lo[j]) and math.isfinite(hi[j]):
        return float(hi[j] - lo[j])
    return max(abs(bench.operating_point[input_name]), 1e-9)
