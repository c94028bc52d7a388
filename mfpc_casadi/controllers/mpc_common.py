"""Helpers shared by the model-based controllers (NMPC, linear MPC) and the collocation builder."""

from __future__ import annotations

import warnings
from typing import Sequence

import numpy as np

from ..checks import weight_matrix  # noqa: F401 - re-exported for the controllers


class InfeasibleTargetWarning(UserWarning):
    """No feasible steady state reaches the set-points (counted in ``signals["target_success"]``)."""


def target_violation(xs: np.ndarray, us: np.ndarray, x_bounds, u_bounds, names: Sequence[str]) -> str:
    """Which bound a steady-state target breaks (``""`` when it is within all of them).

    ``names``: the state names then the input names, for the message.

    Examples
    --------
    >>> inf = np.inf
    >>> target_violation(np.array([11.0]), np.array([0.5]), ([0.0], [10.0]), ([0.0], [inf]), ["h", "u"])
    'h = 11 > 10'
    """
    values = np.concatenate([np.asarray(xs, float), np.asarray(us, float)])
    lo = np.concatenate([np.asarray(x_bounds[0], float), np.asarray(u_bounds[0], float)])
    hi = np.concatenate([np.asarray(x_bounds[1], float), np.asarray(u_bounds[1], float)])
    tol = 1e-9 * np.maximum(1.0, np.abs(values))
    for name, v, a, b, e in zip(names, values, lo, hi, tol):
        if not np.isfinite(v):
            return f"{name} = {v}"
        if v < a - e:
            return f"{name} = {v:.6g} < {a:.6g}"
        if v > b + e:
            return f"{name} = {v:.6g} > {b:.6g}"
    return ""


class TargetMonitor:
    """Counts steady-state target failures and warns once per run, at the first one."""

    def __init__(self, controller_name: str):
        self.controller_name = controller_name
        self.failures = 0

    def record(self, ok: bool, t: float, why: str, stacklevel: int = 5) -> None:
        """Count a failure (``ok`` False) and warn at the first; ``stacklevel`` 5 points at the
        caller of ``simulate`` (record < step < the engine loop < simulate < caller)."""
        if ok:
            return
        self.failures += 1
        if self.failures == 1:
            warnings.warn(f"{self.controller_name}: no feasible steady-state target for the set-points at t = {t:g} "
                          f"({why}); counted in signals['target_success'] and in the result's solver health",
                          InfeasibleTargetWarning, stacklevel=stacklevel)
