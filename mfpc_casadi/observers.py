"""State observers of the model-based controllers: an extended Kalman filter and a steady-state one.

Both estimate a state ``z`` (for offset-free MPC: the plant's states and the integrating
disturbances) from measurements that may miss entries (NaN: a dropout), in two steps:
``predict(u)`` over one sample with the input applied, ``correct(y)`` with a measurement.

- :class:`ExtendedKalmanFilter` (NMPC): the model's transition and its Jacobian from one CasADi
  function, the covariance propagated, the Joseph-form update (symmetric PSD by construction).
  On a linear model it is the (time-varying) Kalman filter.
- :class:`SteadyStateKalmanFilter` (LinearMPC): a linear model and a fixed filter gain (e.g.
  from ``control.dlqe``), corrected only with a complete measurement.

Foundation code: it imports nothing from the rest of the package.

Examples
--------
>>> import casadi as ca
>>> z, u = ca.SX.sym("z"), ca.SX.sym("u")
>>> zn = 0.9 * z + u
>>> ekf = ExtendedKalmanFilter(ca.Function("f", [z, u], [zn, ca.jacobian(zn, z)]), H=[[1.0]],
...                            process_cov=[[0.01]], measurement_cov=[[0.01]], z0=[0.0], P0=[[1.0]])
>>> ekf.correct(np.array([1.0]))
True
>>> round(float(ekf.z[0]), 4)
0.9901
"""

from __future__ import annotations

import numpy as np


class ExtendedKalmanFilter:
    """Extended Kalman filter with a Joseph-form update and dropouts skipped per output.

    Parameters
    ----------
    transition : casadi.Function
        ``transition(z, u) -> (z_next, dz_next/dz)``: the model over one sample and its Jacobian.
    H : array_like
        ``(ny, nz)`` measurement matrix (``y = H z + v``).
    process_cov : array_like
        ``(nz, nz)`` covariance of the process noise per sample.
    measurement_cov : array_like
        ``(ny, ny)`` covariance of the measurement noise (positive definite).
    z0 : array_like
        Initial estimate.
    P0 : array_like
        ``(nz, nz)`` initial covariance.

    Attributes
    ----------
    z : numpy.ndarray
        The estimate.
    P : numpy.ndarray
        Its covariance.
    """

    def __init__(self, transition, H, process_cov, measurement_cov, z0, P0):
        self.transition = transition
        self.H = np.asarray(H, dtype=float)
        self.process_cov = np.asarray(process_cov, dtype=float)
        self.measurement_cov = np.asarray(measurement_cov, dtype=float)
        self.z = np.array(z0, dtype=float).reshape(-1)
        self.P = np.array(P0, dtype=float)

    def predict(self, u) -> None:
        """Propagate the estimate and its covariance over one sample with input ``u``.

        Parameters
        ----------
        u : array_like
            The input applied over the sample.
        """
        zn, F = self.transition(self.z, u)
        self.z = np.asarray(zn, dtype=float).ravel()
        F = np.asarray(F, dtype=float)
        self.P = F @ self.P @ F.T + self.process_cov

    def correct(self, y) -> bool:
        """Update with measurement ``y`` (NaN entries skipped); False when none was usable.

        Parameters
        ----------
        y : array_like
            The measurement, in the rows of ``H``.
        """
        ok = np.isfinite(y)
        if not ok.any():
            return False
        H, Rk = self.H[ok], self.measurement_cov[np.ix_(ok, ok)]
        innov = np.asarray(y, dtype=float)[ok] - H @ self.z
        S = H @ self.P @ H.T + Rk
        K = np.linalg.solve(S, H @ self.P).T
        self.z = self.z + K @ innov
        I_KH = np.eye(self.z.size) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ Rk @ K.T  # Joseph form: stays symmetric PSD
        return True

    def update(self, y, u=None) -> bool:
        """``predict(u)`` (unless ``u`` is None), then ``correct(y)``; undone if it breaks down.

        When the result is not finite (e.g. an infinite Jacobian: a square-root outflow at an
        empty tank) or the innovation covariance is singular, the previous estimate is kept.

        Parameters
        ----------
        y : array_like
            The measurement (NaN entries skipped).
        u : array_like, optional
            The input applied since the last update; None at the first sample (no prediction).

        Returns
        -------
        bool
            Whether the estimate was updated.
        """
        saved = (self.z.copy(), self.P.copy())
        try:
            with np.errstate(invalid="ignore", over="ignore"):  # a breakdown is reported by the return value
                if u is not None:
                    self.predict(u)
                self.correct(y)
        except np.linalg.LinAlgError:
            self.z = np.full_like(self.z, np.nan)
        if np.all(np.isfinite(self.z)) and np.all(np.isfinite(self.P)):
            return True
        self.z, self.P = saved
        return False


class SteadyStateKalmanFilter:
    """Linear Kalman filter with a fixed gain: ``z+ = A z + B u``, ``z += L (y - C z)``.

    Parameters
    ----------
    A, B, C : array_like
        The model ``z_(k+1) = A z_k + B u_k``, ``y_k = C z_k``.
    L : array_like
        Filter-form gain (``z(k|k) = z(k|k-1) + L (y_k - C z(k|k-1))``).
    z0 : array_like
        Initial estimate.

    Attributes
    ----------
    z : numpy.ndarray
        The estimate.
    """

    def __init__(self, A, B, C, L, z0):
        self.A, self.B, self.C, self.L = (np.asarray(M, dtype=float) for M in (A, B, C, L))
        self.z = np.array(z0, dtype=float).reshape(-1)

    def predict(self, u) -> None:
        """Propagate the estimate over one sample with input ``u``.

        Parameters
        ----------
        u : array_like
            The input applied over the sample.
        """
        self.z = self.A @ self.z + self.B @ np.asarray(u, dtype=float)

    def correct(self, y) -> bool:
        """Update with a complete measurement ``y``; with a missing entry keep the prediction (False).

        Parameters
        ----------
        y : array_like
            The measurement (a fixed gain needs all of it; a partial update would need another gain).
        """
        y = np.asarray(y, dtype=float)
        if not np.all(np.isfinite(y)):
            return False
        self.z = self.z + self.L @ (y - self.C @ self.z)
        return True
