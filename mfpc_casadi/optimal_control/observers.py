"""State observers of the model-based controllers: an extended Kalman filter and a steady-state one.

Both estimate a state ``z`` (for offset-free MPC: the plant's states and the integrating
disturbances) from measurements that may miss entries (NaN: a dropout), in two steps:
``predict(u)`` over one sample with the input applied, ``correct(y)`` with a measurement.

- :class:`ExtendedKalmanFilter` (NMPC): the model's transition and its Jacobian from one CasADi
  function, the covariance propagated, the Joseph-form update (symmetric PSD by construction).
  On a linear model it is the (time-varying) Kalman filter.
  :func:`ekf_update_function` writes that whole update as one CasADi function (which the NMPC
  compiles), :class:`ExtendedKalmanFilter` then calls it once per sample.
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

import casadi as ca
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
    fused_update : callable, optional
        :func:`ekf_update_function` of the same filter (compiled or not; or a callable returning its
        outputs as arrays): :meth:`update` is then one call of it instead of the numpy steps (the same numbers to round-off; each CasADi call and
        numpy <-> CasADi conversion costs ~10 us, which a control step pays at every sample).

    Attributes
    ----------
    z : numpy.ndarray
        The estimate.
    P : numpy.ndarray
        Its covariance.
    """

    def __init__(self, transition, H, process_cov, measurement_cov, z0, P0, fused_update=None):
        self.transition = transition
        self.H = np.asarray(H, dtype=float)
        self.process_cov = np.asarray(process_cov, dtype=float)
        self.measurement_cov = np.asarray(measurement_cov, dtype=float)
        self.z = np.array(z0, dtype=float).reshape(-1)
        self.P = np.array(P0, dtype=float)
        self.fused_update = fused_update
        self._n_u = transition.numel_in(1)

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
        if self.fused_update is not None:
            return self._fused(y, u)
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

    def _fused(self, y, u) -> bool:
        """:meth:`update` by one call of :attr:`fused_update` (packed input and output)."""
        y = np.asarray(y, dtype=float)
        ok = np.isfinite(y)
        nz = self.z.size
        v = np.concatenate([self.z, self.P.ravel(order="F"), np.zeros(self._n_u) if u is None else np.ravel(u),
                            np.where(ok, y, 0.0), ok, [u is not None]])
        out = self.fused_update(v)  # a casadi.Function gives a DM, a buffered call a list of arrays
        out = np.asarray(out[0] if isinstance(out, list) else out, dtype=float).ravel()
        if not np.isfinite(out).all():  # a breakdown: the previous estimate is kept
            return False
        self.z, self.P = out[:nz], out[nz:].reshape(nz, nz, order="F")
        return True


def ekf_update_function(transition, H, process_cov, measurement_cov) -> ca.Function:
    """:meth:`ExtendedKalmanFilter.update` as one CasADi function of one packed vector.

    ``v = (z, vec P, u, y, mask, predict) -> (z+, vec P+)``, ``vec`` by columns: when
    ``predict`` is 1 the transition over one sample with input ``u``, then the Joseph-form
    correction with the entries of ``y`` whose ``mask`` is 1 (the others, set to 0, are
    ignored: their rows of ``H`` and of the gain are zero and their block of the innovation
    covariance is the identity, which is the correction with the measured rows alone).

    Parameters
    ----------
    transition : casadi.Function
        ``(z, u) -> (z_next, dz_next/dz)``, as for :class:`ExtendedKalmanFilter`.
    H, process_cov, measurement_cov : array_like
        As for :class:`ExtendedKalmanFilter`.

    Examples
    --------
    >>> z, u = ca.SX.sym("z"), ca.SX.sym("u")
    >>> f = ca.Function("f", [z, u], [0.9 * z + u, ca.DM(0.9)])
    >>> fused = ekf_update_function(f, [[1.0]], [[0.01]], [[0.01]])
    >>> # z = 0, P = 1, no prediction, y = 1 measured: the gain is 1 / 1.01
    >>> round(float(fused([0.0, 1.0, 0.0, 1.0, 1.0, 0.0])[0]), 4)
    0.9901
    """
    H, Qn, Rn = (np.asarray(M, dtype=float) for M in (H, process_cov, measurement_cov))
    ny, nz = H.shape
    nu = transition.numel_in(1)
    sym = ca.SX if transition.is_a("SXFunction") else ca.MX
    v = sym.sym("v", nz + nz * nz + nu + 2 * ny + 1)
    z, P = v[:nz], ca.reshape(v[nz:nz + nz * nz], nz, nz)
    u, y = v[nz + nz * nz:nz + nz * nz + nu], v[nz + nz * nz + nu:nz + nz * nz + nu + ny]
    mask, predict = v[nz + nz * nz + nu + ny:-1], v[-1]
    zn, F = transition(z, u)
    z = ca.if_else(predict, zn, z)
    P = ca.if_else(predict, F @ P @ F.T + ca.DM(Qn), P)
    Hm = ca.diag(mask) @ ca.DM(H)
    Rm = ca.diag(mask) @ ca.DM(Rn) @ ca.diag(mask) + ca.diag(1 - mask)
    S = Hm @ P @ Hm.T + Rm
    K = ca.solve(S, Hm @ P).T
    z = z + K @ (mask * y - Hm @ z)
    I_KH = ca.DM.eye(nz) - K @ Hm
    P = I_KH @ P @ I_KH.T + K @ Rm @ K.T
    return ca.Function("ekf_update", [v], [ca.vertcat(z, ca.vec(P))], ["v"], ["zP"])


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
