r"""Linear models identified from data: ARX by least squares, and its continuous-time :class:`~mfpc_casadi.core.plant.Plant`.

ARX(``na``, ``nb``, ``nk``), one input and one output, sample time ``Ts``::

    y_k + a_1 y_{k-1} + ... + a_na y_{k-na} = b_1 u_{k-nk} + ... + b_nb u_{k-nk-nb+1} + e_k

**Least squares** (:meth:`ArxModel.fit`). With ``p = max(na, nk + nb - 1)`` lags, the rows
``k = p, ..., n - 1`` give ``Y = Phi theta + E`` with
``Phi_k = [-y_{k-1}, ..., -y_{k-na}, u_{k-nk}, ..., u_{k-nk-nb+1}]`` and
``theta = [a_1..a_na, b_1..b_nb]``, solved by ``numpy.linalg.lstsq``. A rank-deficient
``Phi`` (an input that does not excite the model) is an error.

**Operating point** (``offset=``). ``"mean"`` (default): the model is fitted on deviations
``y - ybar``, ``u - ubar`` from the means of the estimation data, and every prediction adds
``ybar`` back (the finite record's means do not balance exactly, so on noise-free data the
coefficients are then close to, not exactly, the true ones). ``"intercept"``: one more
regressor, a constant ``c``; then ``ubar`` is the input mean and ``ybar = (sum b ubar + c) / (1 + sum a)``,
the equilibrium at ``ubar`` (exact on noise-free data with any operating point; needs
``1 + sum a != 0``). ``"none"``: raw data, ``ubar = ybar = 0``.

**Free-run simulation** (:meth:`ArxFit.free_run`). ``yhat_k = y_init_k`` for the ``m`` given
initial outputs, then ``yhat_k = ybar - sum_i a_i (yhat_{k-i} - ybar) + sum_j b_j (u_{k-nk-j+1} - ubar)``,
each output computed from past *simulated* outputs, never from measured ones; values before
sample 0 are at the operating point (a model at rest).

**Realization.** With ``n = p`` (the order), the transfer function is
``H(z) = (beta_1 z^{n-1} + ... + beta_n) / (z^n + a_1 z^{n-1} + ... + a_n)`` where ``beta_i``
is the coefficient of ``u_{k-i}`` (``b_j`` at ``i = nk + j - 1``, zero elsewhere) and
``a_i = 0`` beyond ``na``. Its observable canonical form is
``A_d = [[-a_1, 1, 0, ...], [-a_2, 0, 1, ...], ..., [-a_n, 0, ..., 0]]``, ``B_d = beta``,
``C = e_1^T`` (the output is the first state), ``D = 0`` (``nk >= 1``).

**Continuous time, exactly for a zero-order-hold input** (:func:`zoh_to_continuous`). ZOH
sampling of ``dx/dt = A_c x + B_c u`` gives ``expm(Ts [[A_c, B_c], [0, 0]]) = [[A_d, B_d], [0, I]]``,
so ``[[A_c, B_c], [0, 0]] = logm([[A_d, B_d], [0, I]]) / Ts`` (``scipy.linalg.logm``, the principal
logarithm: the continuous poles ``s = log(z) / Ts`` with ``|Im s| < pi / Ts``). A real logarithm
exists only when ``A_d`` has no eigenvalue on the closed negative real axis: a pole at ``z = 0``
(a pure delay, or ``nk + nb - 1 > na``) or at a negative real ``z`` (a sign-alternating mode)
has no continuous-time counterpart, which is an error. :meth:`ArxFit.realize` returns
``dz/dt = A_c (z - ybar e_1) + B_c (u - ubar)`` with output ``z_1``: its states, stepped over
``Ts`` with the input held, reproduce the discrete model.

**Order choice** (:func:`arx_order_search`): each candidate is fitted on the first part of the
*estimation* data and scored by the RMSE of its free-run simulation over the held-out tail
(the simulation runs from the start of the record, initialized by its first measured outputs,
so no output of the tail is used); the best orders are refitted on the whole estimation record.
The validation record plays no part.

Examples
--------
>>> import numpy as np
>>> from scipy.signal import lfilter
>>> from mfpc_casadi.learning.dataset import Dataset
>>> from mfpc_casadi.learning.arx import ArxModel
>>> u = np.random.default_rng(0).standard_normal(200)
>>> y = lfilter([0.0, 0.5, 0.2], [1.0, -1.2, 0.5], u)       # a_1 = -1.2, a_2 = 0.5, b = (0.5, 0.2)
>>> model = ArxModel(2, 2, offset="none").fit(Dataset(u=u, y=y, sample_time=1.0, input_names=["u"],
...                                                   output_names=["y"]))
>>> np.round(model.a, 9).tolist(), np.round(model.b, 9).tolist()
([-1.2, 0.5], [0.5, 0.2])
"""

from __future__ import annotations

import math
import numbers
import time
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

import casadi as ca
import numpy as np
import scipy.linalg

from mfpc_casadi.core.plant import Plant
from mfpc_casadi.learning.dataset import Dataset
from mfpc_casadi.learning.report import FitReport, Validation, output_rmse

#: Ways of handling the operating point (see the module docstring).
OFFSETS = ("mean", "intercept", "none")
#: An eigenvalue of ``A_d`` this close to 0, or to the negative real axis (relative), has no real logarithm.
LOG_TOL = 1e-10


class LinearModelError(ValueError):
    """A linear model that cannot be fitted, simulated or realized as asked."""


def _order(label: str, value, least: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < least:
        raise LinearModelError(f"{label} must be a whole number >= {least}, got {value!r}")
    return int(value)


def _den(a: np.ndarray, order: int) -> np.ndarray:
    return np.concatenate([[1.0], a, np.zeros(order - a.size)])


def _state_space(a: np.ndarray, b: np.ndarray, nk: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(A_d, B_d, C, D)`` of the coefficients in observable canonical form."""
    n = max(a.size, nk + b.size - 1)
    A = np.zeros((n, n))
    A[:, 0] = -_den(a, n)[1:]
    A[:-1, 1:] += np.eye(n - 1)
    beta = np.zeros(n + 1)
    beta[nk:nk + b.size] = b
    return A, beta[1:].reshape(n, 1), np.eye(1, n), np.zeros((1, 1))


def _arx_free_run(a: np.ndarray, b: np.ndarray, nk: int, u_offset: float, y_offset: float, u,
                  y_init=None) -> np.ndarray:
    """The free-run recursion of the module docstring (outputs ``(n,)``)."""
    u = _column("u", u)
    y_init = np.zeros(0) if y_init is None else _column("y_init", y_init)
    if y_init.size > u.size:
        raise LinearModelError(f"y_init has {y_init.size} values for {u.size} inputs: give at most one per input")
    na, nb = a.size, b.size
    p, n = max(na, nk + nb - 1), u.size
    ud = np.concatenate([np.zeros(p), u - u_offset])
    yd = np.concatenate([np.zeros(p), y_init - y_offset, np.zeros(n - y_init.size)])
    a_rev, b_rev = a[::-1], b[::-1]
    lo_b = nk + nb - 1
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(p + y_init.size, p + n):
            yd[k] = b_rev @ ud[k - lo_b:k - nk + 1] - (a_rev @ yd[k - na:k] if na else 0.0)
    return yd[p:] + y_offset


def _realizable(a: np.ndarray, b: np.ndarray, nk: int, sample_time: float) -> bool:
    """Whether the coefficients have a real continuous-time realization (:func:`zoh_to_continuous`)."""
    A, B, _, _ = _state_space(a, b, nk)
    try:
        zoh_to_continuous(A, B, sample_time)
    except LinearModelError:
        return False
    return True


@dataclass(frozen=True, kw_only=True, eq=False)
class ArxFit(FitReport):
    """An identified ARX model ``A(q) y = B(q) u`` (see the module docstring), one input, one output.

    What :meth:`ArxModel.fit` returns (a :class:`~mfpc_casadi.learning.report.FitReport`); it can
    also be written down from known coefficients.

    Attributes
    ----------
    a : numpy.ndarray
        ``(a_1, ..., a_na)``.
    b : numpy.ndarray
        ``(b_1, ..., b_nb)``, the coefficients of ``u_{k-nk}, ..., u_{k-nk-nb+1}``.
    nk : int
        Input delay in samples, >= 1.
    sample_time : float
        ``Ts``.
    input_name, output_name : str
        Names of the data's input and output.
    u_offset, y_offset : float
        The operating point ``(ubar, ybar)``.
    offset : str
        How it was fitted: ``"mean"``, ``"intercept"`` or ``"none"``.
    one_step_rmse : float
        RMS of the one-step-ahead residuals on the fitting data.
    units : mapping
        Units of the data's columns and of time.
    plant : Plant or None
        The continuous-time realization with the data's names (:meth:`realize`); None when the
        discrete model has none (a pole at 0 or on the negative real axis). Derived, not given.
    values : dict
        ``{"a1": ..., "b1": ...}``, the coefficients by name. Derived, not given.
    rmse : dict
        Output -> RMSE of the free run over the fitting data from its first ``order`` measured
        outputs (empty for a model written down by hand).
    n_samples : int
        Samples fitted (0 for a model written down by hand).
    time_s : float
        CPU seconds of the fit.
    """

    a: np.ndarray
    b: np.ndarray
    nk: int
    sample_time: float
    input_name: str = "u"
    output_name: str = "y"
    u_offset: float = 0.0
    y_offset: float = 0.0
    offset: str = "none"
    one_step_rmse: float = math.nan
    units: Mapping[str, str] = field(default_factory=dict)
    plant: Plant | None = field(default=None, init=False)
    values: dict = field(default_factory=dict, init=False)
    rmse: dict = field(default_factory=dict)
    n_samples: int = 0
    time_s: float = 0.0

    def __post_init__(self):
        for label in ("a", "b"):
            v = np.array(getattr(self, label), dtype=float).reshape(-1)
            if not np.isfinite(v).all():
                raise LinearModelError(f"ARX coefficients {label} must be finite, got {v.tolist()}")
            v.setflags(write=False)
            object.__setattr__(self, label, v)
        if self.b.size == 0:
            raise LinearModelError("an ARX model needs at least one b coefficient (nb >= 1)")
        object.__setattr__(self, "nk", _order("nk", self.nk, 1))
        object.__setattr__(self, "units", dict(self.units or {}))
        object.__setattr__(self, "values", {**{f"a{i}": float(v) for i, v in enumerate(self.a, start=1)},
                                            **{f"b{j}": float(v) for j, v in enumerate(self.b, start=1)}})
        realizable = _realizable(self.a, self.b, self.nk, self.sample_time)
        object.__setattr__(self, "plant", self.realize() if realizable else None)

    @property
    def na(self) -> int:
        return self.a.size

    @property
    def nb(self) -> int:
        return self.b.size

    @property
    def order(self) -> int:
        """``n = max(na, nk + nb - 1)``: the lags needed, and the number of states."""
        return max(self.na, self.nk + self.nb - 1)

    @property
    def den(self) -> np.ndarray:
        """Denominator of ``H(z)``, descending powers ``z^n ... z^0``."""
        return _den(self.a, self.order)

    @property
    def num(self) -> np.ndarray:
        """Numerator of ``H(z)``, descending powers ``z^n ... z^0`` (leading zero: ``nk >= 1``)."""
        beta = np.zeros(self.order + 1)
        beta[self.nk:self.nk + self.nb] = self.b
        return beta

    @property
    def poles(self) -> np.ndarray:
        """The discrete poles (eigenvalues of ``A_d``)."""
        return np.linalg.eigvals(self.state_space()[0])

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(A_d, B_d, C, D)`` in observable canonical form (deviations from the operating point).

        Examples
        --------
        >>> A, B, C, D = ArxFit(a=[-1.2, 0.5], b=[0.5, 0.2], nk=1, sample_time=1.0).state_space()
        >>> A.tolist(), B.ravel().tolist(), C.tolist()
        ([[1.2, 1.0], [-0.5, 0.0]], [0.5, 0.2], [[1.0, 0.0]])
        """
        return _state_space(self.a, self.b, self.nk)

    def free_run(self, u, y_init=None) -> np.ndarray:
        """Free-run simulation: each output from past *simulated* outputs and the inputs.

        Parameters
        ----------
        u : array_like
            Inputs ``u_0 ... u_{n-1}`` (1-D, or ``(n, 1)``), in the data's units.
        y_init : array_like, optional
            The first ``m`` outputs (measured), which the simulation takes as given; the rest
            is simulated. Default: none (the model starts at rest at the operating point).

        Returns
        -------
        numpy.ndarray
            ``(n,)`` outputs; the first ``m`` are ``y_init``.

        Examples
        --------
        >>> ArxFit(a=[-0.5], b=[1.0], nk=1, sample_time=1.0).free_run([1, 1, 1, 1]).tolist()
        [0.0, 1.0, 1.5, 1.75]
        """
        return _arx_free_run(self.a, self.b, self.nk, self.u_offset, self.y_offset, u, y_init)

    def simulate(self, data: Dataset, y_init=None) -> np.ndarray:
        """The free run with the input of ``data``: outputs ``(n, 1)`` (:meth:`free_run`).

        Parameters
        ----------
        data : Dataset
            One input (its column is simulated).
        y_init : array_like, optional
            As in :meth:`free_run`; default: the model at rest at the operating point.
        """
        u, _ = _siso(data, "ArxFit.simulate")
        return self.free_run(u, y_init)[:, None]

    def validate(self, data: Dataset, warmup: int = 50) -> Validation:
        """Free-run RMSE on held-out data, the recursion started from its first ``warmup`` measured outputs.

        Parameters
        ----------
        data : Dataset
            Held-out data (one input, one output).
        warmup : int
            The first outputs taken as given (at least ``order``); the RMSE is over the rest.

        Examples
        --------
        >>> from mfpc_casadi.learning.dataset import Dataset
        >>> model = ArxFit(a=[-0.5], b=[1.0], nk=1, sample_time=1.0, output_name="h")
        >>> data = Dataset(u=np.ones(6), y=model.free_run(np.ones(6)) + 0.1, sample_time=1.0,
        ...                input_names=["u"], output_names=["h"])
        >>> check = model.validate(data, warmup=2)     # from y_1 + 0.1, the free run loses the offset
        >>> (check.y[2:, 0] - data.y[2:, 0]).round(6).tolist(), round(check.rmse["h"], 6)
        ([-0.05, -0.075, -0.0875, -0.09375], 0.078375)
        """
        u, y = _siso(data, "ArxFit.validate")
        warmup = _order("warmup", warmup, self.order)
        if len(data) <= warmup:
            raise LinearModelError(f"validate needs more than warmup = {warmup} samples, got {len(data)}")
        sim = self.free_run(u, y[:warmup])[:, None]
        name = data.output_names[0]
        return Validation(rmse=output_rmse(sim[warmup:], data.y[warmup:], [name]),
                          rmse_all=output_rmse(sim, data.y, [name]), x0={}, warmup=warmup, y=sim)

    def rest_state(self, state_names: Sequence[str] | None = None) -> dict[str, float]:
        """The state of :meth:`realize` at rest at the operating point (``x0`` of a scenario).

        Parameters
        ----------
        state_names : sequence of str, optional
            As in :meth:`realize`.

        Examples
        --------
        >>> ArxFit(a=[-0.5, 0.1], b=[1.0], nk=1, sample_time=1.0, y_offset=2.0).rest_state()
        {'y': 2.0, 'x2': 0.0}
        """
        names = self._state_names(state_names, self.output_name)
        return {n: (self.y_offset if i == 0 else 0.0) for i, n in enumerate(names)}

    def _state_names(self, state_names, output_name: str) -> tuple[str, ...]:
        if state_names is None:
            return (output_name, *(f"x{i}" for i in range(2, self.order + 1)))
        names = tuple(state_names)
        if len(names) != self.order or names[0] != output_name:
            raise LinearModelError(f"state_names must be {self.order} names, the first the output {output_name!r} "
                                   f"(the realization's first state is the output), got {list(names)}")
        return names

    def realize(self, state_names: Sequence[str] | None = None, input_name: str | None = None,
                output_name: str | None = None, name: str = "arx") -> Plant:
        """The continuous-time realization as a :class:`~mfpc_casadi.core.plant.Plant` (exact for a ZOH input).

        Parameters
        ----------
        state_names : sequence of str, optional
            ``order`` names, the first the output's. Default: the output, ``x2``, ..., ``xn``.
        input_name, output_name : str, optional
            Default: the data's names (so the data match the plant by name).
        name : str
            The plant's name.

        Raises
        ------
        LinearModelError
            ``A_d`` has an eigenvalue at 0 or on the negative real axis (no real continuous model).

        Examples
        --------
        >>> m = ArxFit(a=[-0.9], b=[0.2], nk=1, sample_time=0.5, u_offset=1.0, y_offset=3.0)
        >>> plant = m.realize()
        >>> round(float(plant.integrate(m.rest_state(), {"u": 1.5}, dt=0.5)[0]), 6)   # 3 + 0.2 * 0.5
        3.1
        """
        input_name = self.input_name if input_name is None else input_name
        output_name = self.output_name if output_name is None else output_name
        names = self._state_names(state_names, output_name)
        A, B, _, _ = self.state_space()
        Ac, Bc = zoh_to_continuous(A, B, self.sample_time)
        z_op = np.zeros(self.order)
        z_op[0] = self.y_offset
        ode = _LinearODE(Ac, Bc.ravel(), z_op, self.u_offset, names, input_name)
        units = {k: v for k, v in self.units.items() if k == "time"}
        units.update({k: v for k, v in ((input_name, self.units.get(self.input_name)),
                                        (output_name, self.units.get(self.output_name))) if v})
        return Plant(name, names, [input_name], {}, ode, outputs=[output_name], units=units,
                     description=f"ARX({self.na}, {self.nb}, {self.nk}) realized in continuous time (ZOH-exact)")

    def __repr__(self) -> str:
        return (f"ArxFit(na={self.na}, nb={self.nb}, nk={self.nk}, Ts={self.sample_time:g}, "
                f"{self.input_name} -> {self.output_name}, offset {self.offset!r})")


class _LinearODE:
    """``dz/dt = Ac (z - z_op) + Bc (u - u_op)`` (a class, so the plant pickles to worker processes)."""

    def __init__(self, Ac, Bc, z_op, u_op: float, state_names, input_name: str):
        self.Ac, self.Bc, self.z_op, self.u_op = Ac, Bc, z_op, float(u_op)
        self.state_names, self.input_name = tuple(state_names), input_name

    def __call__(self, x, u, p):
        z = ca.vertcat(*[x[s] for s in self.state_names])
        dz = ca.mtimes(ca.DM(self.Ac), z - ca.DM(self.z_op)) + ca.DM(self.Bc) * (u[self.input_name] - self.u_op)
        return [dz[i] for i in range(len(self.state_names))]


def zoh_to_continuous(A, B, sample_time: float) -> tuple[np.ndarray, np.ndarray]:
    """``(A_c, B_c)`` whose zero-order-hold sampling at ``sample_time`` is exactly ``(A, B)``.

    ``[[A_c, B_c], [0, 0]] = logm([[A, B], [0, I]]) / Ts``, the principal matrix logarithm.

    Parameters
    ----------
    A : array_like
        ``(n, n)`` discrete state matrix.
    B : array_like
        ``(n, m)`` discrete input matrix.
    sample_time : float
        ``Ts > 0``.

    Raises
    ------
    LinearModelError
        An eigenvalue of ``A`` at 0 or on the negative real axis: no real continuous model.

    Examples
    --------
    >>> Ac, Bc = zoh_to_continuous([[np.exp(-0.5)]], [[1 - np.exp(-0.5)]], 0.5)   # dx/dt = -x + u
    >>> np.round(Ac, 12).tolist(), np.round(Bc, 12).tolist()
    ([[-1.0]], [[1.0]])
    """
    A, B = np.atleast_2d(np.asarray(A, dtype=float)), np.asarray(B, dtype=float)
    B = B.reshape(A.shape[0], -1)
    n, m = B.shape
    lam = np.linalg.eigvals(A)
    scale = max(1.0, float(np.max(np.abs(lam)))) if lam.size else 1.0
    bad = lam[(np.abs(lam) <= LOG_TOL * scale) | ((lam.real < 0) & (np.abs(lam.imag) <= LOG_TOL * np.abs(lam)))]
    if bad.size:
        raise LinearModelError(
            f"the discrete model has pole(s) {_fmt_poles(bad)} at 0 or on the negative real axis, which no "
            f"real continuous-time model sampled every {sample_time:g} produces (a pole at 0 is a pure delay, e.g. "
            "nk + nb - 1 > na; a negative one alternates sign each sample); choose other orders "
            "(arx_order_search) or keep the discrete model")
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:], M[n:, n:] = A, B, np.eye(m)
    L = scipy.linalg.logm(M) / sample_time
    if np.iscomplexobj(L):
        if np.max(np.abs(L.imag)) > 1e-8 * max(1.0, np.max(np.abs(L.real))):
            raise LinearModelError("the matrix logarithm of the sampled model is not real; no real continuous model")
        L = L.real
    return L[:n, :n], L[:n, n:]


def _fmt_poles(z: np.ndarray) -> str:
    z = np.real_if_close(z).astype(complex)
    return "[" + ", ".join(f"{p.real:.6g}" if p.imag == 0 else f"{p:.6g}" for p in z) + "]"


def _column(label: str, values) -> np.ndarray:
    v = np.asarray(values, dtype=float)
    if v.ndim == 2 and v.shape[1] == 1:
        v = v[:, 0]
    if v.ndim != 1:
        raise LinearModelError(f"{label} must be one signal (1-D or (n, 1)), got shape {v.shape}; the ARX model "
                               "has one input and one output")
    if not np.isfinite(v).all():
        raise LinearModelError(f"{label} holds NaN or infinite values")
    return v


# ---------------------------------------------------------------------- fitting
def _siso(data: Dataset, what: str) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(data, Dataset):
        raise LinearModelError(f"{what} needs a Dataset, got {type(data).__name__}")
    if data.u.shape[1] != 1 or data.y.shape[1] != 1:
        raise LinearModelError(
            f"{what} fits one input and one output (SISO); the data have inputs {list(data.input_names)} and "
            f"outputs {list(data.output_names)}: fit one model per output on a Dataset of the columns it uses")
    return data.u[:, 0], data.y[:, 0]


def arx_regressors(u: np.ndarray, y: np.ndarray, na: int, nb: int, nk: int) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi, Y)``: the ARX regressor matrix and targets, rows ``k = p, ..., n - 1``.

    Parameters
    ----------
    u, y : numpy.ndarray
        Input and output, ``(n,)``.
    na, nb, nk : int
        Orders and delay.

    Examples
    --------
    >>> Phi, Y = arx_regressors(np.arange(4.0), 10 + np.arange(4.0), na=1, nb=1, nk=1)
    >>> Phi.tolist(), Y.tolist()
    ([[-10.0, 0.0], [-11.0, 1.0], [-12.0, 2.0]], [11.0, 12.0, 13.0])
    """
    p, n = max(na, nk + nb - 1), len(y)
    rows = np.arange(p, n)
    lag_y = [-y[rows - i] for i in range(1, na + 1)]
    lag_u = [u[rows - nk - j] for j in range(nb)]
    return np.column_stack(lag_y + lag_u) if rows.size else np.zeros((0, na + nb)), y[rows]


def _least_squares(u: np.ndarray, y: np.ndarray, na: int, nb: int, nk: int, offset: str) -> dict:
    """The ARX coefficients, operating point and one-step residual RMS of ``(u, y)`` (module docstring)."""
    u_bar, y_bar = (float(np.mean(u)), float(np.mean(y))) if offset == "mean" else (0.0, 0.0)
    Phi, Y = arx_regressors(u - u_bar, y - y_bar, na, nb, nk)
    if offset == "intercept":
        Phi = np.column_stack([Phi, np.ones(len(Y))])
    if len(Y) < Phi.shape[1]:
        raise LinearModelError(f"ARX({na}, {nb}, {nk}) has {Phi.shape[1]} parameters but {len(y)} samples give "
                               f"only {len(Y)} equations; use lower orders or more data")
    theta, _, rank, _ = np.linalg.lstsq(Phi, Y, rcond=None)
    if rank < Phi.shape[1]:
        raise LinearModelError(
            f"the ARX({na}, {nb}, {nk}) regressors have rank {rank} of {Phi.shape[1]}: the data do not excite the "
            "model (a constant or too simple input); use an exciting input (mfpc_casadi.learning.excitation) or lower orders")
    a, b = theta[:na], theta[na:na + nb]
    if offset == "intercept":
        u_bar = float(np.mean(u))
        gain_den = 1.0 + float(np.sum(a))
        if abs(gain_den) < 1e-12:
            raise LinearModelError("the fitted model integrates (1 + sum a = 0): it has no equilibrium for "
                                   "offset='intercept'; use offset='mean'")
        y_bar = (float(np.sum(b)) * u_bar + float(theta[-1])) / gain_den
    rms = float(np.sqrt(np.mean((Y - Phi @ theta) ** 2)))
    return dict(a=a, b=b, u_offset=u_bar, y_offset=y_bar, one_step_rmse=rms)


@dataclass(frozen=True)
class ArxModel:
    """An ARX(``na``, ``nb``, ``nk``) model of one-input one-output data, to be fitted by least squares.

    ``ArxModel(na, nb, nk).fit(data)`` returns an :class:`ArxFit`.

    Parameters
    ----------
    na : int
        Number of past outputs, >= 0.
    nb : int
        Number of past inputs, >= 1.
    nk : int
        Input delay in samples, >= 1 (a sampled continuous plant has no direct feedthrough).
    offset : {"mean", "intercept", "none"}
        The operating point (module docstring): fit on deviations from the data's means
        (default), estimate a constant term, or use the raw data.

    Raises
    ------
    LinearModelError
        Bad orders or offset.

    Examples
    --------
    >>> import numpy as np
    >>> from mfpc_casadi.learning.dataset import Dataset
    >>> u = np.random.default_rng(1).uniform(0, 1, 100)
    >>> y = np.empty(100); y[0] = 2.0
    >>> for k in range(1, 100): y[k] = 0.8 * y[k - 1] + 0.5 * u[k - 1] + 0.3
    >>> m = ArxModel(1, 1, offset="intercept").fit(Dataset(u=u, y=y, sample_time=1.0, input_names=["u"],
    ...                                                    output_names=["h"]))
    >>> round(float(m.a[0]), 9), round(float(m.b[0]), 9), bool(np.isclose(m.y_offset, (0.5 * m.u_offset + 0.3) / 0.2))
    (-0.8, 0.5, True)
    """

    na: int
    nb: int
    nk: int = 1
    offset: str = "mean"

    def __post_init__(self):
        object.__setattr__(self, "na", _order("na", self.na, 0))
        object.__setattr__(self, "nb", _order("nb", self.nb, 1))
        object.__setattr__(self, "nk", _order("nk", self.nk, 1))
        if self.offset not in OFFSETS:
            raise LinearModelError(f"offset must be one of {OFFSETS}, got {self.offset!r}")

    @property
    def order(self) -> int:
        """``max(na, nk + nb - 1)``: the lags the model needs."""
        return max(self.na, self.nk + self.nb - 1)

    def fit(self, data: Dataset) -> ArxFit:
        """The least-squares fit on ``data``.

        Parameters
        ----------
        data : Dataset
            One input and one output (the estimation record).

        Returns
        -------
        ArxFit

        Raises
        ------
        LinearModelError
            Several inputs or outputs, too few samples, or regressors without full rank (an
            input that does not excite the model).
        """
        started = time.process_time()  # CPU seconds, as the grey-box and neural fits
        u, y = _siso(data, "ArxModel.fit")
        coefficients = _least_squares(u, y, self.na, self.nb, self.nk, self.offset)
        sim = _arx_free_run(coefficients["a"], coefficients["b"], self.nk, coefficients["u_offset"],
                            coefficients["y_offset"], u, y[:self.order])
        return ArxFit(**coefficients, nk=self.nk, sample_time=data.sample_time, input_name=data.input_names[0],
                      output_name=data.output_names[0], offset=self.offset, units=data.units,
                      rmse=output_rmse(sim, y, data.output_names), n_samples=len(data),
                      time_s=time.process_time() - started)


def rmse(a, b) -> float:
    """Root-mean-square difference of two signals (``inf`` when the difference is not finite).

    Examples
    --------
    >>> rmse([1.0, 2.0], [1.0, 4.0])
    1.4142135623730951
    """
    d = np.asarray(a, dtype=float).ravel() - np.asarray(b, dtype=float).ravel()
    with np.errstate(over="ignore", invalid="ignore"):
        value = float(np.sqrt(np.mean(d ** 2)))
    return value if math.isfinite(value) else math.inf


@dataclass(frozen=True, eq=False)
class ArxOrderSearch:
    """What :func:`arx_order_search` found.

    Attributes
    ----------
    best : (int, int, int)
        ``(na, nb, nk)`` with the smallest held-out free-run RMSE.
    best_fit : ArxFit
        The best orders refitted on the whole estimation record.
    scores : dict
        ``{(na, nb, nk): RMSE on the held-out tail}`` (``inf`` for orders that could not be
        fitted or whose simulation blew up).
    holdout_fraction : float
        The share of the estimation record held out.
    """

    best: tuple[int, int, int]
    best_fit: ArxFit
    scores: dict
    holdout_fraction: float


def _candidates(orders) -> list[tuple[int, int, int]]:
    out = []
    for o in orders:
        o = tuple(o)
        if len(o) not in (2, 3):
            raise LinearModelError(f"an order is (na, nb) or (na, nb, nk), got {o!r}")
        out.append((_order("na", o[0], 0), _order("nb", o[1], 1), _order("nk", o[2] if len(o) == 3 else 1, 1)))
    if not out:
        raise LinearModelError("arx_order_search needs at least one (na, nb[, nk]) order")
    return out


def _score(u_fit, y_fit, sample_time: float, order, u, y, lags: int, cut: int, offset: str,
           realizable: bool) -> float:
    """The held-out free-run RMSE of one candidate (``inf`` when it cannot be used)."""
    na, nb, nk = order
    try:
        c = _least_squares(u_fit, y_fit, na, nb, nk, offset)
    except LinearModelError:
        return math.inf
    if realizable and not _realizable(c["a"], c["b"], nk, sample_time):
        return math.inf
    return rmse(_arx_free_run(c["a"], c["b"], nk, c["u_offset"], c["y_offset"], u, y[:lags])[cut:], y[cut:])


def arx_order_search(data: Dataset, orders: Iterable[Sequence[int]], holdout_fraction: float = 0.25, *,
                     offset: str = "mean", realizable: bool = False) -> ArxOrderSearch:
    """Choose ARX orders by free-run error on a held-out tail of the estimation data.

    Each candidate is fitted on the first ``1 - holdout_fraction`` of ``data`` and simulated
    free-run over the whole record from its first ``L`` measured outputs (``L``: the largest
    lag of all candidates, the same for each); its score is the RMSE over the held-out tail.
    Pass the *estimation* record only: the validation record is for the final comparison.

    Parameters
    ----------
    data : Dataset
        The estimation record (one input, one output).
    orders : iterable of (na, nb) or (na, nb, nk)
        The candidates (``nk = 1`` when left out).
    holdout_fraction : float
        Share of the record held out at its end, in ``(0, 1)``.
    offset : {"mean", "intercept", "none"}
        As in :class:`ArxModel`.
    realizable : bool
        Keep only models with a continuous-time realization (:attr:`ArxFit.plant`; no pole at 0 or on the
        negative real axis; so ``nk + nb - 1 <= na``), both when scored and when refitted.

    Returns
    -------
    ArxOrderSearch

    Examples
    --------
    >>> import numpy as np
    >>> from scipy.signal import lfilter
    >>> from mfpc_casadi.learning.dataset import Dataset
    >>> u = np.random.default_rng(2).standard_normal(300)
    >>> y = lfilter([0, 0.3, 0.2], [1, -1.1, 0.3], u)
    >>> data = Dataset(u=u, y=y, sample_time=1.0, input_names=["u"], output_names=["y"])
    >>> arx_order_search(data, [(1, 1), (2, 2), (3, 3)], offset="none").best
    (2, 2, 1)
    """
    _siso(data, "arx_order_search")
    candidates = _candidates(orders)
    if not (isinstance(holdout_fraction, numbers.Real) and 0.0 < holdout_fraction < 1.0):
        raise LinearModelError(f"holdout_fraction must lie in (0, 1), got {holdout_fraction!r}")
    cut = int(round((1.0 - holdout_fraction) * len(data)))
    lags = max(max(na, nk + nb - 1) for na, nb, nk in candidates)
    if cut <= lags or cut >= len(data):
        raise LinearModelError(f"holdout_fraction {holdout_fraction} of {len(data)} samples leaves no fitting part "
                               f"beyond the {lags} lags or no held-out tail; choose one nearer 0.25")
    u, y, fitting = data.u[:, 0], data.y[:, 0], data.window(0, cut)
    u_fit, y_fit = fitting.u[:, 0], fitting.y[:, 0]
    scores = {o: _score(u_fit, y_fit, data.sample_time, o, u, y, lags, cut, offset, realizable) for o in candidates}
    for best in sorted((o for o in candidates if math.isfinite(scores[o])), key=lambda o: (scores[o], sum(o))):
        fit = ArxModel(*best, offset=offset).fit(data)
        if not realizable or fit.plant is not None:
            return ArxOrderSearch(best=best, best_fit=fit, scores=scores, holdout_fraction=float(holdout_fraction))
    why = " with a continuous-time realization" if realizable else ""
    raise LinearModelError(f"no candidate order could be fitted{why} and simulated on {data.name or 'the data'}; "
                           "try other orders")
