"""Helpers shared by the model-based controllers (NMPC, linear MPC) and the collocation builder."""

from __future__ import annotations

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
