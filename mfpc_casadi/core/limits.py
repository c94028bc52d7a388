"""Where a value stops being plausible: one rule for divergence and for sensor outliers.

A variable with both bounds finite, ``[lower, upper]`` of span ``s = upper - lower``, is
*implausible* outside ``[lower - s, upper + s]``: a tank level of 0..10 m read as 25 m, or
simulated at -12 m, says that the model or the sensor has left the physical world. A variable
with an infinite bound on one side or both has no span; there the rule is a magnitude limit,
``factor * max(1, |x0|, |finite bounds|)`` by default, so that a plant written in Pa or J is
not "diverged" at its first sample because its states are large numbers.

The closed-loop engine ends a run as diverged when a true state leaves its plausible range;
the estimating controllers (iP, MFPC, HEOL, the Kalman filters of NMPC and LinearMPC) treat a
measurement outside it like a dropout (:func:`screen_measurements`).

Examples
--------
>>> import numpy as np
>>> lo, hi = plausible_range(np.array([0.0, 0.0, -np.inf]), np.array([10.0, np.inf, np.inf]))
>>> lo.tolist(), hi.tolist()
([-10.0, -inf, -inf], [20.0, inf, inf])
"""

from __future__ import annotations

import numpy as np

#: Default magnitude limit of a variable without a finite span, relative to its scale.
DIVERGENCE_FACTOR = 1e6


def plausible_range(lower: np.ndarray, upper: np.ndarray, magnitude: np.ndarray | float = np.inf
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Per variable, the range ``[lower - span, upper + span]`` where both bounds are finite,
    ``[-magnitude, magnitude]`` elsewhere.

    Parameters
    ----------
    lower, upper : numpy.ndarray
        Bounds (``-inf``/``inf`` where unbounded).
    magnitude : float or numpy.ndarray
        Limit of ``|value|`` for variables without a finite span (``inf``: no limit).
    """
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    magnitude = np.broadcast_to(np.asarray(magnitude, dtype=float), lower.shape)
    span = upper - lower
    finite = np.isfinite(span)
    lo = np.where(finite, lower - np.where(finite, span, 0.0), -magnitude)
    hi = np.where(finite, upper + np.where(finite, span, 0.0), magnitude)
    return lo, hi


def magnitude_limits(lower: np.ndarray, upper: np.ndarray, scale: np.ndarray,
                     factor: float = DIVERGENCE_FACTOR) -> np.ndarray:
    """``factor * max(1, |scale|, |finite bounds|)`` per variable (the default divergence limit).

    Examples
    --------
    >>> magnitude_limits(np.array([0.0]), np.array([np.inf]), np.array([2.5e5]), factor=1e6).tolist()
    [250000000000.0]
    """
    finite_lo = np.where(np.isfinite(lower), np.abs(lower), 0.0)
    finite_hi = np.where(np.isfinite(upper), np.abs(upper), 0.0)
    return factor * np.maximum.reduce([np.ones_like(scale, dtype=float), np.abs(scale), finite_lo, finite_hi])


def screen_measurements(y: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Measurements outside their plausible range replaced by NaN, and which were.

    ``lower``/``upper`` are the plausible range (:func:`plausible_range`), not the bounds.

    Examples
    --------
    >>> y, rejected = screen_measurements(np.array([3.0, 1e6]), np.array([-10.0, -10.0]), np.array([20.0, 20.0]))
    >>> y.tolist(), rejected.tolist()
    ([3.0, nan], [False, True])
    """
    y = np.array(y, dtype=float, copy=True)
    with np.errstate(invalid="ignore"):
        rejected = (y < lower) | (y > upper)
    y[rejected] = np.nan
    return y, rejected
