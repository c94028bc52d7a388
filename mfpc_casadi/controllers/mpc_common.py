"""Helpers shared by the model-based controllers (NMPC, linear MPC) and the collocation builder."""

from __future__ import annotations

import warnings
from typing import Sequence

import numpy as np

from .base import ControllerError


def weight_matrix(name: str, value, n: int, definite: bool = False, allow_none: bool = False,
                  error: type[ValueError] = ControllerError) -> np.ndarray | None:
    """A quadratic-cost weight as a symmetric ``(n, n)`` PSD (or PD) matrix, checked.

    Parameters
    ----------
    name : str
        Named in the error messages (``"Q"``, ``"R"``, ...).
    value : float, sequence or array
        A scalar (times the identity), ``n`` diagonal entries or an ``(n, n)`` matrix.
    n : int
        Expected size.
    definite : bool
        Require positive definite (e.g. an input weight that must make the QP strictly convex).
    allow_none : bool
        Return None for ``value=None`` (an optional weight) instead of a zero matrix.
    error : type
        The ``ValueError`` subclass raised (each caller names its own).

    Examples
    --------
    >>> weight_matrix("R", [1.0, 2.0], 2)
    array([[1., 0.],
           [0., 2.]])
    """
    if value is None:
        return None if allow_none else np.zeros((n, n))
    M = np.asarray(value, dtype=float)
    if M.ndim == 0:
        M = float(M) * np.eye(n)
    elif M.ndim == 1:
        if M.size != n:
            raise error(f"{name} has {M.size} diagonal entries, expected {n}")
        M = np.diag(M)
    elif M.shape != (n, n):
        raise error(f"{name} has shape {M.shape}, expected ({n}, {n})")
    if not np.all(np.isfinite(M)):
        raise error(f"{name} has non-finite entries")
    scale = max(1.0, float(np.abs(M).max()))
    if not np.allclose(M, M.T, rtol=1e-10, atol=1e-12 * scale):
        raise error(f"{name} must be symmetric, got {M.tolist()}")
    M = 0.5 * (M + M.T)
    low = float(np.linalg.eigvalsh(M).min())
    if definite and low <= 1e-12 * scale:
        raise error(f"{name} must be positive definite; smallest eigenvalue {low:.3g}")
    if low < -1e-12 * scale:
        raise error(f"{name} must be positive semidefinite; smallest eigenvalue {low:.3g}")
    return M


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
