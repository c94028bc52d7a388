r"""Grey-box identification: fit some parameters (and the initial state) of a :class:`Plant` to data.

The fit minimizes the **simulation error** (free run, not one-step-ahead prediction) by
multiple shooting with one node per sample. For datasets :math:`d = 1..D`, each with
:math:`N_d` samples, inputs :math:`u_{d,k}` held over a sample (zero-order hold) and measured
outputs :math:`y_{d,k}`, the unknowns are the fitted parameters :math:`\theta` and the states
:math:`x_{d,0}, \dots, x_{d,N_d-1}` at every sample; the other parameters keep the plant's values.
The NLP is

.. math::

    \min_{\theta,\,x}\; \frac{1}{N} \sum_{d,k,j} \frac{\big(h_j(x_{d,k}, p) - y_{d,k,j}\big)^2}{\sigma_j^2}
    \;+\; \sum_i \lambda_i\, (\theta_i - \bar\theta_i)^2
    \quad \text{s.t.} \quad x_{d,k+1} = \Phi(x_{d,k}, u_{d,k}, p), \quad
    \theta_{lo} \le \theta \le \theta_{hi},

with :math:`N = \sum_d N_d`, :math:`\sigma_j^2` the variance of output :math:`j` over the data
(the "output variance scale"), :math:`h` the measurement map (default: the measured states),
:math:`\Phi` ``substeps`` classical RK4 steps over one sample time (the same map as
``plant.stepper(sample_time, "rk4", substeps)``), :math:`\bar\theta` the prior (default: the
starting values, a ridge towards the start). The data term is a *mean*, so a fixed
:math:`\lambda` keeps the same weight relative to the data whatever :math:`N`; to keep the
weight of a fixed Gaussian prior instead (one that fades as data accumulate), pass
:math:`\lambda \propto 1/N`. The first node of each dataset is its initial state, fitted or
held. IPOPT (through CasADi's ``nlpsol``) solves it with the exact Hessian; the continuity
constraints are the RK4 step mapped over the samples (``Function.map``), and the first
iterate is a free run at the starting parameters, which is what lets cold starts converge.
The nodes are not bounded (a barrier over thousands of bounded nodes would outweigh the mean
error at the first iterates); if IPOPT meets a non-finite derivative (a node outside the model's
domain, e.g. a negative level under a square root), the fit is solved once more with the plant's
state bounds on the nodes.

Standard errors are the Gauss–Newton ones: with :math:`r` the weighted residuals of the free
run from the fitted initial state and :math:`J = \partial r / \partial(\theta, x_0)` (fitted
components only) at the solution, :math:`s^2 = \lVert r \rVert^2 / (N_r - n)` and
:math:`\operatorname{cov} = s^2 (J^\top J)^{-1}`, :math:`N_r` the number of residuals and
:math:`n` the number of unknowns (the regularization is left out).

Examples
--------
>>> import numpy as np
>>> from mfpc_casadi import Dataset, plants
>>> from mfpc_casadi.learning.grey_box import GreyBoxModel, free_run
>>> true = plants.two_tanks()
>>> u = np.repeat([1.0, 0.4, 0.8, 0.5], 25)[:, None]
>>> y = free_run(true, Dataset(u=u, y=np.zeros((100, 1)), sample_time=1.0,
...                    input_names=["u"], output_names=["h2"]), x0={"h1": 1.0, "h2": 1.0}, substeps=4)
>>> data = Dataset(u=u, y=y, sample_time=1.0, input_names=["u"], output_names=["h2"])
>>> fit = GreyBoxModel(true.with_params(k1=0.5, k2=0.6), ["k1", "k2"], substeps=4).fit(data)
>>> round(fit.values["k1"], 4), round(fit.values["k2"], 4), fit.converged
(0.6, 0.5, True)
"""

from __future__ import annotations

import math
import numbers
import time
import warnings
from dataclasses import dataclass, field, fields, replace
from typing import Callable, Mapping, Sequence

import casadi as ca
import numpy as np

from mfpc_casadi.core.checks import short_repr
from mfpc_casadi.core.interrupts import interrupt_guard
from mfpc_casadi.core.plant import Plant, PlantError
from mfpc_casadi.learning.cache import CacheKeyError, entry_lock, fit_key, jsonable_floats, load_entry, store_entry
from mfpc_casadi.learning.dataset import DataError, Dataset
from mfpc_casadi.learning.report import FitReport, Validation

#: IPOPT settings of every fit unless ``solver_options`` changes them.
DEFAULT_SOLVER_OPTIONS = {"ipopt.max_iter": 300, "ipopt.tol": 1e-8, "ipopt.print_level": 0, "ipopt.sb": "yes",
                          "print_time": False, "show_eval_warnings": False}

#: IPOPT return statuses that count as a converged fit.
CONVERGED_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")

#: Smallest singular value of the column-normalized Jacobian, relative to the largest, under
#: which ``J^T J`` counts as singular (standard errors are then NaN).
SINGULAR_RTOL = 1e-8

#: Singular value of the column-normalized Jacobian (the ridge rows of ``regularization``
#: included), relative to the largest, under which a direction of the unknowns counts as not
#: identified: the Fisher information ``J^T J`` is then conditioned worse than ``1e12``, and the
#: fitted values along that direction are the starting point's or the round-off's, not the data's.
IDENTIFIABILITY_RTOL = 1e-6

#: Relative distance to a bound (of the bounds' span, or of the bound's size for a one-sided
#: bound) within which a fitted parameter counts as stopped at it.
AT_BOUND_RTOL = 1e-6

# nlpsol options that are not IPOPT's (the others given without the "ipopt." prefix go to IPOPT).
_NLPSOL_OPTIONS = frozenset({
    "expand", "print_time", "record_time", "error_on_fail", "iteration_callback", "iteration_callback_step",
    "iteration_callback_ignore_errors", "bound_consistency", "calc_f", "calc_g", "calc_lam_x", "calc_lam_p",
    "calc_multipliers", "discrete", "equality", "eval_errors_fatal", "ignore_check_vec", "min_lam", "no_nlp_grad",
    "oracle_options", "show_eval_warnings", "verbose", "verbose_init", "warn_initial_bounds",
    "detect_simple_bounds", "jit", "jit_options", "compiler", "jit_cleanup", "jit_name", "inputs_check",
    "regularity_check", "common_options", "specific_options", "sens_linsol", "sens_linsol_options",
})


#: What to do about a fit that stopped with an IPOPT status (the default for the others: "").
_FAILURE_HINTS = {
    "Maximum_Iterations_Exceeded": "Allow more iterations (solver_options={'max_iter': ...}) or start closer",
    "Invalid_Number_Detected": "The model's derivatives became NaN or infinite along the iterates (e.g. a square "
                               "root at or below 0): bound the parameters, smooth the model (the square root of "
                               "a softplus) or start closer",
    "": "Start closer, bound the parameters, or allow more iterations (solver_options={'max_iter': ...})",
}


class FitError(ValueError):
    """The fit cannot be set up as asked (unknown parameter, bad bounds, mismatched measurement...)."""


class FitWarning(UserWarning):
    """A fit did not converge, left unknowns the data do not identify, stopped at a parameter's bound,
    or its standard errors could not be computed: the result says how."""


# ---------------------------------------------------------------------------------------------- results
@dataclass(frozen=True, kw_only=True)
class GreyBoxFit(FitReport):
    """The outcome of :meth:`GreyBoxModel.fit`: a :class:`~mfpc_casadi.learning.report.FitReport`.

    Attributes
    ----------
    plant : Plant
        The plant with the fitted values (``plant.with_params(**values)``).
    values : dict
        Fitted parameter -> value.
    rmse : dict
        Output -> RMSE of the free run over the fitting data (all datasets pooled).
    n_samples : int
        Samples fitted (all datasets).
    time_s : float
        CPU seconds of the fitting process (set-up included): what the fit costs, whatever else
        the machine runs meanwhile (a fit sharing the cores with a study is not billed for it,
        nor for waiting on another process's fit of the same key); for a fit loaded from the
        cache, of the fit that made the entry.
    std_errors : dict
        Fitted parameter -> Gauss–Newton standard error (NaN when ``J^T J`` is singular).
    x0 : dict
        The initial state of the (first) dataset, fitted or held.
    status : str
        IPOPT's return status, followed by what limits the estimate, if anything:
        ``"Solve_Succeeded; not identifiable: c, x0[z]; at a bound: k (lower 1.1)"``.
    converged : bool
        IPOPT converged (its status in :data:`CONVERGED_STATUSES`; it says nothing of
        ``unidentified`` or ``at_bounds``).
    iterations : int
        IPOPT iterations (of both solves when the fit was solved again with the state bounds).
    stopped_early : bool
        The held-out error stopped IPOPT (``validation`` and ``patience``).
    best_iteration : int or None
        With ``validation``: the iteration whose parameters are returned; else None.
    initial_states : tuple of dict
        The initial state of every dataset, in order.
    objective : float
        The NLP objective at the returned iterate.
    measurement : callable or None
        The measurement map of the fit (None: the measured states).
    substeps : int
        RK4 steps per sample of the fit's discretization.
    unidentified : tuple of str
        The unknowns (parameters, ``x0[state]``) that dominate a direction the data do not
        identify (:data:`IDENTIFIABILITY_RTOL`); with a :class:`FitWarning`.
    at_bounds : tuple of str
        The fitted parameters that stopped at one of their ``bounds`` (their standard errors
        ignore the bound); with a :class:`FitWarning`.
    """

    std_errors: dict
    x0: dict
    status: str
    converged: bool
    iterations: int
    stopped_early: bool = False
    best_iteration: int | None = None
    initial_states: tuple = ()
    objective: float = math.nan
    measurement: Callable | None = field(default=None, repr=False)
    substeps: int = 1
    unidentified: tuple = ()
    at_bounds: tuple = ()

    def simulate(self, data: Dataset, x0: Mapping[str, float] | None = None) -> np.ndarray:
        """The fitted model's free run with the inputs of ``data`` (:func:`free_run`).

        Parameters
        ----------
        data : Dataset
            Inputs (and output names) to simulate.
        x0 : mapping, optional
            Initial state; default: the fitted one (right for the fitting data only).
        """
        return free_run(self.plant, data, self.x0 if x0 is None else x0, measurement=self.measurement,
                        substeps=self.substeps)

    def validate(self, data: Dataset, warmup: int = 50) -> Validation:
        """Free-run RMSE on held-out data after estimating the initial state on its first samples.

        Parameters
        ----------
        data : Dataset
            Held-out data (never used by the fit).
        warmup : int
            Samples used only by :func:`estimate_initial_state`; the RMSE is over the rest.
        """
        return validate_model(self.plant, data, warmup=warmup, measurement=self.measurement,
                              substeps=self.substeps)

    def record(self) -> dict:
        """The report's figures as JSON-able data (a fit-cache entry; the plant and measurement left out)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("plant", "measurement")}
        out.update(values=jsonable_floats(self.values), std_errors=jsonable_floats(self.std_errors),
                   x0=jsonable_floats(self.x0), rmse=jsonable_floats(self.rmse), objective=float(self.objective),
                   time_s=float(self.time_s), initial_states=[jsonable_floats(x) for x in self.initial_states],
                   unidentified=list(self.unidentified), at_bounds=list(self.at_bounds))
        return out

    @classmethod
    def from_record(cls, record: Mapping, plant: Plant, measurement: Callable | None) -> "GreyBoxFit":
        """The report :meth:`record` wrote, with its fitted ``plant`` and the fit's ``measurement``.

        Parameters
        ----------
        record : mapping
            What :meth:`record` returned.
        plant : Plant
            The fitted plant.
        measurement : callable or None
            The fit's measurement map.
        """
        given = dict(record)
        given.update(initial_states=tuple(dict(x) for x in given["initial_states"]),
                     unidentified=tuple(given["unidentified"]), at_bounds=tuple(given["at_bounds"]))
        return cls(plant=plant, measurement=measurement, **given)


# ---------------------------------------------------------------------------------------------- checks
def _datasets(data) -> tuple[Dataset, ...]:
    items = (data,) if isinstance(data, Dataset) else tuple(data) if isinstance(data, Sequence) else None
    if not items or not all(isinstance(d, Dataset) for d in items):
        raise FitError(f"data must be a Dataset or a non-empty sequence of Datasets, got {short_repr(data)}")
    return items


def _check_inputs(plant: Plant, data: Dataset) -> np.ndarray:
    """The data's inputs in the plant's order; a DataError when the input names differ."""
    if sorted(data.input_names) != sorted(plant.input_names):
        raise DataError(
            f"data {data.name or '(unnamed)'} do not match plant {plant.name!r}: data inputs "
            f"{list(data.input_names)}, plant inputs {list(plant.input_names)}; rename the columns (input_names=)")
    return data.u[:, [data.input_names.index(n) for n in plant.input_names]]


def _measurement_function(plant: Plant, measurement: Callable | None, outputs: tuple[str, ...]) -> ca.Function:
    """``h(x, p) -> y`` (the data's outputs, in their order) as a CasADi function."""
    if measurement is None:
        exprs = [plant.x[y] for y in outputs]
    else:
        if not callable(measurement):
            raise FitError(f"measurement must be callable as measurement(x, p), got {short_repr(measurement)}")
        got = measurement(plant.x, plant.p)
        if not isinstance(got, Mapping):
            raise FitError(f"measurement(x, p) must return {{output: expression}}, got {short_repr(got)}")
        extra, missing = [k for k in got if k not in outputs], [y for y in outputs if y not in got]
        if extra or missing:
            raise FitError(
                f"measurement(x, p) returns outputs {list(got)} but the data hold {list(outputs)}"
                + (f": {extra} are not in the data" if extra else "")
                + (f"; {missing} are not measured" if missing else "")
                + "; make the measurement return exactly the data's outputs")
        exprs = []
        for y in outputs:
            e = ca.SX(got[y]) if isinstance(got[y], (ca.SX, ca.DM, numbers.Real)) else None
            if e is None or e.shape != (1, 1):
                raise FitError(f"measurement output {y!r} must be a scalar CasADi SX expression, got {short_repr(got[y])}")
            exprs.append(e)
    return ca.Function("measurement", [plant.x_sym, plant.p_sym], [ca.vertcat(*exprs)], ["x", "p"], ["y"])


def _checked_data(plant: Plant, datasets: tuple[Dataset, ...], measurement,
                  min_samples: int = 2) -> tuple[tuple[str, ...], tuple]:
    """The fitted outputs and each dataset's inputs in plant order (names checked)."""
    outputs = datasets[0].output_names
    for d in datasets:
        if measurement is None:
            d.check_against(plant)
        if d.output_names != outputs:
            raise FitError(f"all datasets must hold the same outputs in the same order: "
                           f"{list(outputs)} and {list(d.output_names)}")
        if len(d) < min_samples:
            raise FitError(f"dataset {d.name or '(unnamed)'} has {len(d)} sample; a fit needs at least "
                           f"{min_samples} per dataset")
    return outputs, tuple(_check_inputs(plant, d) for d in datasets)


def _checked_params(plant: Plant, params) -> tuple[str, ...]:
    names = (params,) if isinstance(params, str) else tuple(params) if isinstance(params, Sequence) else None
    if names is None:
        raise FitError(f"params must be a sequence of parameter names, got {short_repr(params)}")
    if not names:
        raise FitError(f"params is empty: name the parameters to fit, among {list(plant.param_names)} "
                       "(use estimate_initial_state to fit the initial state only)")
    unknown = [n for n in names if n not in plant.param_names]
    if unknown:
        raise FitError(f"plant {plant.name!r} has no parameter(s) {unknown}; its parameters: {list(plant.param_names)}")
    if len(set(names)) != len(names):
        raise FitError(f"params names a parameter twice: {list(names)}")
    return names


def _checked_bounds(plant: Plant, params: tuple[str, ...], bounds) -> tuple[np.ndarray, np.ndarray]:
    bounds = dict(bounds or {})
    stray = [k for k in bounds if k not in params]
    if stray:
        raise FitError(f"bounds given for {stray}, which are not fitted (params: {list(params)}); "
                       "drop them or add them to params")
    lo, hi = np.full(len(params), -np.inf), np.full(len(params), np.inf)
    for i, name in enumerate(params):
        if name not in bounds:
            continue
        try:
            lo[i], hi[i] = (float(v) for v in bounds[name])
        except (TypeError, ValueError):
            raise FitError(f"bounds of {name!r} must be a (lower, upper) pair of numbers, got "
                           f"{short_repr(bounds[name])}") from None
        if math.isnan(lo[i]) or math.isnan(hi[i]) or lo[i] > hi[i]:
            raise FitError(f"bounds of {name!r} must satisfy lower <= upper (no NaN), got {bounds[name]}")
        v = plant.params[name]
        if not lo[i] <= v <= hi[i]:
            raise FitError(f"the starting value {name} = {v:g} lies outside its bounds [{lo[i]:g}, {hi[i]:g}]: "
                           f"start inside them (plant.with_params({name}=...)) or widen the bounds")
    return lo, hi


def _checked_weights(plant: Plant, params, regularization, prior) -> tuple[np.ndarray, np.ndarray]:
    """Per-parameter ridge weights and the values they pull towards."""
    if isinstance(regularization, Mapping):
        stray = [k for k in regularization if k not in params]
        if stray:
            raise FitError(f"regularization given for {stray}, which are not fitted (params: {list(params)})")
        lam = np.array([regularization.get(n, 0.0) for n in params], dtype=float)
    elif isinstance(regularization, numbers.Real) and not isinstance(regularization, bool):
        lam = np.full(len(params), float(regularization))
    else:
        raise FitError(f"regularization must be a number >= 0 or {{param: weight}}, got {short_repr(regularization)}")
    if not np.all(np.isfinite(lam)) or np.any(lam < 0):
        raise FitError(f"regularization weights must be finite and >= 0, got {short_repr(regularization)}")
    prior = dict(prior or {})
    stray = [k for k in prior if k not in params]
    if stray:
        raise FitError(f"prior given for {stray}, which are not fitted (params: {list(params)})")
    mean = np.array([prior.get(n, plant.params[n]) for n in params], dtype=float)
    if not np.all(np.isfinite(mean)):
        raise FitError(f"prior values must be finite, got {prior}")
    return lam, mean


def _checked_int(name: str, value, low: int) -> int:
    if not isinstance(value, numbers.Integral) or isinstance(value, bool) or value < low:
        raise FitError(f"{name} must be an integer >= {low}, got {short_repr(value)}")
    return int(value)


def _free_states(plant: Plant, fit_x0) -> np.ndarray:
    """Which states of the initial state are fitted."""
    if fit_x0 is True or fit_x0 is False:
        return np.full(len(plant.state_names), bool(fit_x0))
    names = (fit_x0,) if isinstance(fit_x0, str) else tuple(fit_x0) if isinstance(fit_x0, Sequence) else None
    if names is None:
        raise FitError(f"fit_x0 must be True, False or a sequence of state names, got {short_repr(fit_x0)}")
    unknown = [n for n in names if n not in plant.state_names]
    if unknown:
        raise FitError(f"fit_x0 names {unknown}, which are not states of plant {plant.name!r}: "
                       f"{list(plant.state_names)}")
    return np.array([s in names for s in plant.state_names])


def _solver_options(solver_options) -> dict:
    """nlpsol options: IPOPT options may be given without their ``ipopt.`` prefix."""
    opts = dict(DEFAULT_SOLVER_OPTIONS)
    for key, value in dict(solver_options or {}).items():
        if key == "ipopt" and isinstance(value, Mapping):
            opts.update({f"ipopt.{k}": v for k, v in value.items()})
        elif "." in key or key in _NLPSOL_OPTIONS:
            opts[key] = value
        else:
            opts[f"ipopt.{key}"] = value
    return opts


# ---------------------------------------------------------------------------------------------- simulation
def _steps(plant: Plant, datasets, substeps: int) -> tuple[ca.Function, ...]:
    return tuple(plant.stepper(d.sample_time, "rk4", substeps) for d in datasets)


def _free_run(step: ca.Function, x0: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """States ``(n_states, n)`` of the free run from ``x0`` with the inputs ``u`` ``(n, n_inputs)``."""
    n = len(u)
    if n == 1:
        return np.asarray(x0, dtype=float).reshape(-1, 1)
    with np.errstate(all="ignore"):
        xs = np.asarray(step.mapaccum(n - 1)(x0, u[:-1].T, np.tile(p[:, None], n - 1)), dtype=float)
    return np.hstack([np.asarray(x0, dtype=float).reshape(-1, 1), xs.reshape(len(x0), n - 1)])


def _outputs(h: ca.Function, xs: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Outputs ``(n, n_outputs)`` of the states ``(n_states, n)``."""
    with np.errstate(all="ignore"):
        return np.asarray(h.map(xs.shape[1])(xs, p), dtype=float).reshape(-1, xs.shape[1]).T


def free_run(plant: Plant, data: Dataset, x0: Mapping[str, float] | Sequence[float],
                   measurement: Callable | None = None, substeps: int = 1) -> np.ndarray:
    """The free run of ``plant`` with the inputs of ``data``, as the fit simulates it.

    Zero-order hold, ``substeps`` RK4 steps per sample: the map of
    ``plant.stepper(data.sample_time, "rk4", substeps)``, the continuity constraint of
    :class:`GreyBoxModel`.

    Parameters
    ----------
    plant : Plant
        The model, with the parameter values to simulate.
    data : Dataset
        Its inputs drive the run; its output names say which outputs to return.
    x0 : mapping or sequence of float
        State at the first sample.
    measurement : callable, optional
        ``measurement(x, p) -> {output: expression}``; default: the measured states.
    substeps : int
        RK4 steps per sample time.

    Returns
    -------
    numpy.ndarray
        ``(n, n_outputs)``, the columns in ``data.output_names`` order (may hold NaN or inf if
        the run diverges).

    Examples
    --------
    >>> import numpy as np
    >>> from mfpc_casadi import Dataset, plants
    >>> data = Dataset(u=np.full((3, 1), 0.6), y=np.zeros((3, 1)), sample_time=1.0,
    ...                input_names=["u"], output_names=["h2"])
    >>> free_run(plants.two_tanks(), data, {"h1": 1.0, "h2": 1.0}).round(4).ravel().tolist()
    [1.0, 1.0886, 1.1584]
    """
    substeps = _checked_int("substeps", substeps, 1)
    if not isinstance(data, Dataset):
        raise FitError(f"data must be a Dataset, got {short_repr(data)}")
    outputs, (u,) = _checked_data(plant, (data,), measurement, min_samples=1)
    h = _measurement_function(plant, measurement, outputs)
    p = plant.param_vector()
    xs = _free_run(plant.stepper(data.sample_time, "rk4", substeps), plant.state_vector(x0), u, p)
    return _outputs(h, xs, p)


# ---------------------------------------------------------------------------------------------- the NLP
@dataclass(frozen=True)
class _Problem:
    """A checked fitting problem: everything the NLP is built from."""

    plant: Plant
    datasets: tuple
    params: tuple
    outputs: tuple
    inputs: tuple            # per dataset, (n, n_inputs) in plant order
    h: ca.Function
    steps: tuple
    weights: np.ndarray      # 1 / (N sigma_j^2) per output
    x0_guess: tuple          # per dataset, (n_states,)
    free_x0: np.ndarray      # (n_states,) bool
    theta0: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    lam: np.ndarray
    prior: np.ndarray
    substeps: int
    measurement: Callable | None

    @property
    def nx(self) -> int:
        return len(self.plant.state_names)

    def full_params(self, theta):
        """The plant's parameter vector with ``theta`` in the fitted places (numeric or symbolic)."""
        idx = {n: i for i, n in enumerate(self.params)}
        base = self.plant.param_vector()
        if isinstance(theta, np.ndarray):
            p = base.copy()
            p[[self.plant.param_names.index(n) for n in self.params]] = theta
            return p
        return ca.vertcat(*[theta[idx[n]] if n in idx else base[j] for j, n in enumerate(self.plant.param_names)])


def _output_weights(outputs, datasets) -> np.ndarray:
    y = np.vstack([d.y for d in datasets])
    var = y.var(axis=0)
    tiny = 1e-12 * (1.0 + (y**2).mean(axis=0))
    return 1.0 / (len(y) * np.where(var > tiny, var, 1.0 + (y**2).mean(axis=0)))


def _default_x0(plant: Plant, data: Dataset, u0: np.ndarray, measurement, p: np.ndarray | None = None) -> np.ndarray:
    """The steady state at the first input if there is one; else the bounds' midpoints or 1, the
    measured states at their first measurement."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ss = plant.steady_state(u=dict(zip(plant.input_names, u0.tolist())),
                                    p=None if p is None else dict(zip(plant.param_names, p.tolist())))
        return np.array([ss[s] for s in plant.state_names])
    except (PlantError, ValueError, RuntimeError, np.linalg.LinAlgError):
        pass
    guess = np.array([plant._default_guess(s) for s in plant.state_names])
    if measurement is None:
        for j, y in enumerate(data.output_names):
            guess[plant.state_names.index(y)] = data.y[0, j]
    return guess


def _x0_guesses(plant: Plant, datasets, inputs, x0, measurement) -> tuple[np.ndarray, ...]:
    if x0 is None or isinstance(x0, Mapping):
        given = [x0] * len(datasets)
    elif isinstance(x0, Sequence) and len(x0) == len(datasets) and all(isinstance(v, Mapping) for v in x0):
        given = list(x0)
    else:
        raise FitError(f"x0 must be a mapping state -> value, or one mapping per dataset ({len(datasets)}), "
                       f"got {short_repr(x0)}")
    out = []
    for d, u, g in zip(datasets, inputs, given):
        base = _default_x0(plant, d, u[0], measurement)
        if g:
            unknown = [k for k in g if k not in plant.state_names]
            if unknown:
                raise FitError(f"x0 names {unknown}, which are not states of plant {plant.name!r}: "
                               f"{list(plant.state_names)}")
            bad = [k for k, v in g.items() if not (isinstance(v, numbers.Real) and math.isfinite(v))]
            if bad:
                raise FitError(f"x0 values of {bad} must be finite numbers, got {[g[k] for k in bad]}")
            base = np.array([float(g.get(s, base[i])) for i, s in enumerate(plant.state_names)])
        out.append(base)
    return tuple(out)


def _node_guess(problem: _Problem, k: int, theta: np.ndarray) -> np.ndarray:
    """The free run at ``theta``, kept finite: a non-finite value is held at the last finite one, and
    every value is clipped to the plant's state bounds and to 1e6 times the initial state's size."""
    xs = _free_run(problem.steps[k], problem.x0_guess[k], problem.inputs[k], problem.full_params(theta))
    for j in range(1, xs.shape[1]):
        bad = ~np.isfinite(xs[:, j])
        xs[bad, j] = xs[bad, j - 1]
    lo, hi = problem.plant.bounds_array("state")
    size = 1e6 * max(1.0, float(np.max(np.abs(problem.x0_guess[k]))))
    return np.clip(xs, np.maximum(lo, -size)[:, None], np.minimum(hi, size)[:, None])


@dataclass(frozen=True)
class _Layout:
    """Where things are in the NLP's decision vector ``w`` (scaled: ``value = scale * w``)."""

    n_theta: int
    theta_scale: np.ndarray
    x_scale: np.ndarray
    offsets: tuple   # start of each dataset's nodes
    lengths: tuple

    def theta(self, w: np.ndarray) -> np.ndarray:
        return np.asarray(w[: self.n_theta]).ravel() * self.theta_scale

    def nodes(self, w: np.ndarray, k: int) -> np.ndarray:
        seg = np.asarray(w).ravel()[self.offsets[k]: self.offsets[k] + len(self.x_scale) * self.lengths[k]]
        return seg.reshape(self.lengths[k], len(self.x_scale)).T * self.x_scale[:, None]


def _theta_scale(problem: _Problem) -> np.ndarray:
    """Each parameter's size: its starting magnitude (1 if it starts at 0). Parameters pulled
    towards 0 (regularization > 0, prior 0: e.g. network weights) start at a random draw, not at
    their size: they share the largest starting magnitude among them, so none is scaled tiny."""
    size = np.abs(problem.theta0)
    to_zero = (problem.lam > 0) & (problem.prior == 0)
    if to_zero.any():
        size[to_zero] = np.max(size[to_zero])
    return np.where(size > 0, size, 1.0)


def _layout(problem: _Problem, guesses) -> _Layout:
    theta_scale = _theta_scale(problem)
    peak = np.max(np.hstack([np.abs(g) for g in guesses]), axis=1)
    x_scale = np.where(np.isfinite(peak) & (peak > 1e-8), peak, 1.0)
    lengths = tuple(len(d) for d in problem.datasets)
    offsets = tuple(len(theta_scale) + len(x_scale) * int(sum(lengths[:k])) for k in range(len(lengths)))
    return _Layout(len(theta_scale), theta_scale, x_scale, offsets, lengths)


def _build_nlp(problem: _Problem, lay: _Layout) -> tuple[dict, int]:
    """The multiple-shooting NLP ``{x, f, g}`` in CasADi MX and the number of constraints."""
    nx, n_theta = problem.nx, lay.n_theta
    w = ca.MX.sym("w", lay.offsets[-1] + nx * lay.lengths[-1] if lay.lengths else n_theta)
    theta = w[:n_theta] * ca.DM(lay.theta_scale)
    p = problem.full_params(theta)
    f = ca.sum1((theta - ca.DM(problem.prior)) ** 2 * ca.DM(problem.lam)) if n_theta else ca.MX(0)
    g = []
    for k, d in enumerate(problem.datasets):
        n = lay.lengths[k]
        xs = ca.reshape(w[lay.offsets[k]: lay.offsets[k] + nx * n], nx, n) * ca.repmat(ca.DM(lay.x_scale), 1, n)
        err = problem.h.map(n)(xs, p) - ca.DM(d.y.T)
        f += ca.sum1(ca.sum2(err**2 * ca.repmat(ca.DM(problem.weights), 1, n)))
        nxt = problem.steps[k].map(n - 1)(xs[:, : n - 1], ca.DM(problem.inputs[k][:-1].T), p)
        g.append(ca.vec((nxt - xs[:, 1:]) / ca.repmat(ca.DM(lay.x_scale), 1, n - 1)))
    g = ca.vertcat(*g)
    return {"x": w, "f": f, "g": g}, g.shape[0]


def _variable_bounds(problem: _Problem, lay: _Layout, node_bounds: bool) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of ``w``: the parameters' bounds, the held initial states and, with ``node_bounds``,
    the plant's state bounds on every node (else the nodes are free).

    The state bounds are left off at first: IPOPT's barrier over thousands of bounded nodes
    outweighs the mean squared error at the first iterates and drags the nodes towards the middle
    of their bounds (a fit can then land in a flat, saturated region).
    """
    slo, shi = problem.plant.bounds_array("state")
    if not node_bounds:
        slo, shi = np.full(problem.nx, -np.inf), np.full(problem.nx, np.inf)
    lbx, ubx = [problem.lower / lay.theta_scale], [problem.upper / lay.theta_scale]
    for k, n in enumerate(lay.lengths):
        lo, hi = np.tile(slo / lay.x_scale, (n, 1)), np.tile(shi / lay.x_scale, (n, 1))
        fixed = ~problem.free_x0
        lo[0, fixed] = hi[0, fixed] = problem.x0_guess[k][fixed] / lay.x_scale[fixed]
        lbx.append(lo.ravel())
        ubx.append(hi.ravel())
    return np.concatenate(lbx), np.concatenate(ubx)


class _Monitor(ca.Callback):
    """IPOPT iteration callback: scores every iterate on held-out data, keeps the best, stops after
    ``patience`` iterations without improvement."""

    def __init__(self, n_w: int, n_g: int, score: Callable[[np.ndarray], float], patience: int):
        ca.Callback.__init__(self)
        self.n_w, self.n_g, self.score, self.patience = n_w, n_g, score, patience
        self.iteration, self.best, self.best_iteration, self.best_w, self.stopped = -1, math.inf, None, None, False
        self.construct("held_out_monitor", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "stop"

    def get_sparsity_in(self, i):
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.scalar()
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.n_w)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self.n_g)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        self.iteration += 1
        w = np.asarray(arg[0], dtype=float).ravel()
        try:
            s = float(self.score(w))
        except Exception:  # noqa: BLE001 - an unusable iterate scores infinitely badly
            s = math.inf
        if self.best_w is None or (math.isfinite(s) and s < self.best):
            self.best, self.best_iteration, self.best_w = s, self.iteration, w.copy()
        self.stopped = self.iteration - self.best_iteration >= self.patience
        return [1 if self.stopped else 0]


def _held_out_score(problem: _Problem, lay: _Layout, validation: Dataset) -> Callable[[np.ndarray], float]:
    """Score of an iterate ``w``: the free run's mean squared error on ``validation``, each output
    divided by its variance over the fitting data (the fit's weighting).

    Its initial state: when ``validation`` directly follows the last dataset (same sample time and
    ``t0`` one sample after its last sample, as :meth:`Dataset.window` keeps it), one step from
    that dataset's last node; otherwise the steady state at ``validation.u[0]`` with the iterate's
    parameters (failing that, the default guess of :class:`GreyBoxModel`).
    """
    plant, last = problem.plant, problem.datasets[-1]
    u = _check_inputs(plant, validation)
    step = plant.stepper(validation.sample_time, "rk4", problem.substeps)
    follows = (math.isclose(validation.sample_time, last.sample_time)
               and math.isclose(validation.t0, last.t0 + len(last) * last.sample_time, rel_tol=1e-9, abs_tol=1e-9))
    weights = problem.weights * sum(len(d) for d in problem.datasets) / len(validation)

    def score(w: np.ndarray) -> float:
        p = problem.full_params(lay.theta(w))
        if follows:
            x_last = lay.nodes(w, len(problem.datasets) - 1)[:, -1]
            x0 = np.asarray(problem.steps[-1](x_last, problem.inputs[-1][-1], p), dtype=float).ravel()
        else:
            x0 = _default_x0(plant, validation, u[0], problem.measurement, p)
        err = _outputs(problem.h, _free_run(step, x0, u, p), p) - validation.y
        value = float(np.sum(err**2 * weights))
        return value if math.isfinite(value) else math.inf

    return score


@dataclass(frozen=True)
class _Solution:
    layout: _Layout
    w: np.ndarray
    status: str
    iterations: int
    objective: float
    stopped_early: bool = False
    best_iteration: int | None = None


def _initial_iterate(problem: _Problem, lay: _Layout, guesses, lbx, ubx) -> np.ndarray:
    parts = [problem.theta0 / lay.theta_scale] + [(g / lay.x_scale[:, None]).T.ravel() for g in guesses]
    return np.clip(np.concatenate(parts), lbx, ubx)


def _solve(problem: _Problem, validation: Dataset | None, patience: int, solver_options) -> _Solution:
    """Solve the NLP with free nodes; if IPOPT meets a non-finite derivative (a node left the
    model's domain, e.g. a negative level under a square root), once more with the plant's state
    bounds on the nodes."""
    sol = _solve_once(problem, validation, patience, solver_options, node_bounds=False)
    lo, hi = problem.plant.bounds_array("state")
    if sol.status == "Invalid_Number_Detected" and (np.isfinite(lo).any() or np.isfinite(hi).any()):
        again = _solve_once(problem, validation, patience, solver_options, node_bounds=True)
        sol = replace(again, iterations=sol.iterations + again.iterations)
    return sol


def _solve_once(problem: _Problem, validation: Dataset | None, patience: int, solver_options,
                node_bounds: bool) -> _Solution:
    """Build and solve the multiple-shooting NLP; with ``validation``, keep the best held-out iterate."""
    guesses = [_node_guess(problem, k, problem.theta0) for k in range(len(problem.datasets))]
    lay = _layout(problem, guesses)
    nlp, n_g = _build_nlp(problem, lay)
    lbx, ubx = _variable_bounds(problem, lay, node_bounds)
    opts = _solver_options(solver_options)
    monitor = None
    if validation is not None:
        monitor = _Monitor(nlp["x"].shape[0], n_g, _held_out_score(problem, lay, validation), patience)
        opts["iteration_callback"] = monitor
    try:
        solver = ca.nlpsol("grey_box_fit", "ipopt", nlp, opts)
        with interrupt_guard():  # CasADi turns Ctrl-C into a failed solve: raise it instead
            sol = solver(x0=_initial_iterate(problem, lay, guesses, lbx, ubx), lbx=lbx, ubx=ubx, lbg=0, ubg=0)
    except RuntimeError as err:
        raise FitError(f"IPOPT could not run this fit: {str(err).strip().splitlines()[-1]}; "
                       f"check solver_options {dict(solver_options or {})}") from None
    stats = solver.stats()
    status = str(stats.get("return_status", "unknown"))
    if status in ("Invalid_Option", "Invalid_Problem_Definition"):
        raise FitError(f"IPOPT rejected the problem ({status}): check solver_options {dict(solver_options or {})}")
    w = np.asarray(sol["x"], dtype=float).ravel()
    if monitor is not None and monitor.best_w is not None:
        w = monitor.best_w
    objective = float(ca.Function("f", [nlp["x"]], [nlp["f"]])(w))
    return _Solution(lay, w, status, int(stats.get("iter_count", 0)), objective,
                     stopped_early=bool(monitor is not None and monitor.stopped and status == "User_Requested_Stop"),
                     best_iteration=None if monitor is None else monitor.best_iteration)


# ---------------------------------------------------------------------------------------------- statistics
def _weighted_residuals(problem: _Problem, theta: np.ndarray, x0s) -> tuple[np.ndarray, np.ndarray]:
    """Residuals ``r`` of the free runs, each output over its standard deviation, and ``dr/d(theta, x0)``
    (all initial states' components, dataset after dataset)."""
    th = ca.MX.sym("theta", len(theta))
    starts = [ca.MX.sym(f"x0_{k}", problem.nx) for k in range(len(x0s))]
    p = problem.full_params(th)
    res = []
    for k, d in enumerate(problem.datasets):
        n = len(d)
        xs = starts[k] if n == 1 else ca.horzcat(starts[k], problem.steps[k].mapaccum(n - 1)(
            starts[k], ca.DM(problem.inputs[k][:-1].T), ca.repmat(p, 1, n - 1)))
        err = (problem.h.map(n)(xs, p) - ca.DM(d.y.T)) * ca.repmat(ca.DM(np.sqrt(problem.weights)), 1, n)
        res.append(ca.vec(err))
    r, z = ca.vertcat(*res), ca.vertcat(th, *starts)
    fn = ca.Function("residuals", [th, *starts], [r, ca.jacobian(r, z)])
    r_val, J = fn(theta, *x0s)
    return np.asarray(r_val, dtype=float).ravel(), np.asarray(J, dtype=float)


def _unknown_names(problem: _Problem, n_datasets: int) -> list[str]:
    """Names of the Jacobian's columns: the parameters, then each dataset's fitted initial states."""
    states = list(np.array(problem.plant.state_names)[problem.free_x0])
    per = [[f"x0[{s}]" for s in states]] if n_datasets == 1 else \
        [[f"x0[{s}] of dataset {k}" for s in states] for k in range(n_datasets)]
    return list(problem.params) + [name for names in per for name in names]


def _fisher_columns(problem: _Problem, theta: np.ndarray, x0s) -> tuple[np.ndarray, np.ndarray]:
    """The residuals and the Jacobian of the fitted unknowns (held initial states dropped)."""
    r, J = _weighted_residuals(problem, theta, x0s)
    keep = np.concatenate([np.ones(len(theta), bool), np.tile(problem.free_x0, len(x0s))])
    return r, J[:, keep]


def _std_errors(problem: _Problem, r: np.ndarray, J: np.ndarray, unidentified: list[str]) -> dict[str, float]:
    """Gauss–Newton standard errors of the fitted parameters (NaN, with a FitWarning, when singular)."""
    n_res, n = J.shape
    nan = {name: math.nan for name in problem.params}
    if n_res <= n or not (np.all(np.isfinite(J)) and np.all(np.isfinite(r))):
        why = (f"{n_res} residuals for {n} unknowns" if n_res <= n else "the free run's Jacobian is not finite")
        warnings.warn(f"standard errors of {list(problem.params)} are NaN: {why}", FitWarning, stacklevel=4)
        return nan
    norms = np.linalg.norm(J, axis=0)
    sv = np.linalg.svd(J / np.where(norms > 0, norms, 1.0), compute_uv=False) if np.all(norms > 0) else [1.0, 0.0]
    if sv[-1] < SINGULAR_RTOL * sv[0]:
        if not unidentified:  # else the identifiability warning has said it
            warnings.warn(
                f"standard errors of {list(problem.params)} are NaN: J^T J is singular; fit fewer parameters, "
                "fix the initial state (fit_x0=False) or use more exciting data", FitWarning, stacklevel=4)
        return nan
    Jn = J / norms
    cov = np.linalg.inv(Jn.T @ Jn) / np.outer(norms, norms) * float(r @ r) / (n_res - n)
    return {name: float(np.sqrt(max(cov[i, i], 0.0))) for i, name in enumerate(problem.params)}


def _unidentified(problem: _Problem, J: np.ndarray, n_datasets: int) -> tuple[list[str], float, str]:
    """The unknowns dominating the directions the data (and the ridge) leave undetermined.

    The Fisher information of the regularized fit is ``J^T J + diag(lambda)`` (the objective is
    ``|r|^2 + sum lambda (theta - prior)^2``): its square root is ``J`` with a row
    ``sqrt(lambda_i)`` per parameter. Columns are normalized (units drop out); each right singular
    vector of a singular value under :data:`IDENTIFIABILITY_RTOL` times the largest is a direction
    along which the fit is not determined, and its entries of at least a third of its largest
    name the unknowns involved. Returns the names, the reciprocal condition and the directions
    in words.
    """
    if not np.all(np.isfinite(J)) or J.shape[1] == 0:
        return [], math.nan, ""
    ridge = np.zeros((len(problem.params), J.shape[1]))
    ridge[:, : len(problem.params)] = np.diag(np.sqrt(problem.lam))
    A = np.vstack([J, ridge])
    norms = np.linalg.norm(A, axis=0)
    wide = A.shape[0] < A.shape[1]  # fewer rows than unknowns: the missing singular values are 0
    _, sv, Vt = np.linalg.svd(A / np.where(norms > 0, norms, 1.0), full_matrices=wide)
    sv = np.r_[sv, np.zeros(A.shape[1] - sv.size)]
    rcond = float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0
    names, found, directions = _unknown_names(problem, n_datasets), [], []
    for k in np.flatnonzero(sv < IDENTIFIABILITY_RTOL * sv[0]):
        v = np.abs(Vt[k])  # normalized columns: the entries compare unknowns of any units
        big = [j for j in np.argsort(-v) if v[j] >= v.max() / 3]
        found += [names[j] for j in big if names[j] not in found]
        directions.append(" and ".join(names[j] for j in big) if len(big) > 1 else f"{names[big[0]]} alone")
    return found, rcond, "; ".join(directions)


def _at_bounds(problem: _Problem, theta: np.ndarray) -> list[str]:
    """``name (lower 1.1)`` for each fitted parameter stopped at a finite bound."""
    out = []
    span = problem.upper - problem.lower
    for i, name in enumerate(problem.params):
        for side, bound in (("lower", problem.lower[i]), ("upper", problem.upper[i])):
            if not math.isfinite(bound):
                continue
            scale = span[i] if math.isfinite(span[i]) and span[i] > 0 else max(1.0, abs(bound))
            if abs(theta[i] - bound) <= AT_BOUND_RTOL * scale:
                out.append(f"{name} ({side} {bound:g})")
                break
    return out


def _limits_warning(problem: _Problem, unidentified: list[str], rcond: float, directions: str,
                    at_bounds: list[str]) -> None:
    """One FitWarning saying which unknowns the data leave open and which parameters a bound holds."""
    parts = []
    if unidentified:
        parts.append(
            f"the data do not identify {', '.join(unidentified)}: the Fisher information J^T J is "
            f"{'singular' if rcond < SINGULAR_RTOL else 'nearly singular'} (reciprocal condition of the "
            f"normalized Jacobian {rcond:.2g} < {IDENTIFIABILITY_RTOL:g}) along a direction of {directions}, "
            "so the values along it are not estimates (they come from the start or from round-off). Fix or drop those unknowns (fit_x0=False "
            "holds the initial state), regularize them (regularization=, prior=) or use data that excite them")
    if at_bounds:
        parts.append(
            f"{', '.join(at_bounds)} stopped at its bound: the data pull it further, so the bound, not the "
            "data, sets the value and its standard error ignores the bound; widen the bound if it is not "
            "physical, or check the model")
    if parts:
        fitted = list(problem.params) if len(problem.params) <= 6 else f"{len(problem.params)} parameters"
        warnings.warn(f"fit of {fitted}: " + "; ".join(parts), FitWarning, stacklevel=4)


def _rmse(problem: _Problem, plant: Plant, x0s) -> dict[str, float]:
    p = plant.param_vector()
    err = np.vstack([_outputs(problem.h, _free_run(problem.steps[k], x0s[k], problem.inputs[k], p), p) - d.y
                     for k, d in enumerate(problem.datasets)])
    return {y: float(np.sqrt(np.mean(err[:, j] ** 2))) for j, y in enumerate(problem.outputs)}


# ---------------------------------------------------------------------------------------------- public API
def _problem(plant, data, params, *, x0, fit_x0, bounds, measurement, regularization, prior, substeps) -> _Problem:
    if not isinstance(plant, Plant):
        raise FitError(f"plant must be a Plant, got {short_repr(plant)}")
    datasets = _datasets(data)
    substeps = _checked_int("substeps", substeps, 1)
    outputs, inputs = _checked_data(plant, datasets, measurement)
    h = _measurement_function(plant, measurement, outputs)
    params = tuple(params)
    lower, upper = _checked_bounds(plant, params, bounds)
    lam, mean = _checked_weights(plant, params, regularization, prior)
    return _Problem(
        plant=plant, datasets=datasets, params=params, outputs=outputs, inputs=inputs, h=h,
        steps=_steps(plant, datasets, substeps), weights=_output_weights(outputs, datasets),
        x0_guess=_x0_guesses(plant, datasets, inputs, x0, measurement), free_x0=_free_states(plant, fit_x0),
        theta0=np.array([plant.params[n] for n in params]), lower=lower, upper=upper, lam=lam, prior=mean,
        substeps=substeps, measurement=measurement)


def _checked_validation(problem: _Problem, validation, measurement) -> Dataset | None:
    if validation is None:
        return None
    if not isinstance(validation, Dataset):
        raise FitError(f"validation must be a Dataset, got {short_repr(validation)}")
    _checked_data(problem.plant, (validation,), measurement, min_samples=2)
    if validation.output_names != problem.outputs:
        raise FitError(f"validation outputs {list(validation.output_names)} differ from the fitting data's "
                       f"{list(problem.outputs)}")
    return validation


def _result(problem: _Problem, sol: _Solution, measurement, started: float, with_validation: bool) -> GreyBoxFit:
    theta = np.clip(sol.layout.theta(sol.w), problem.lower, problem.upper)  # IPOPT relaxes bounds by ~1e-8
    values = dict(zip(problem.params, theta.tolist()))
    fitted = problem.plant.with_params(**values)
    x0s = [np.where(problem.free_x0, sol.layout.nodes(sol.w, k)[:, 0], problem.x0_guess[k])  # held: exactly
           for k in range(len(problem.datasets))]
    converged = sol.status in CONVERGED_STATUSES
    if not converged and not sol.stopped_early:
        warnings.warn(
            f"the fit of {list(problem.params)} did not converge: IPOPT status {sol.status} after "
            f"{sol.iterations} iterations; the result holds the last iterate (converged=False). "
            + _FAILURE_HINTS.get(sol.status, _FAILURE_HINTS[""]), FitWarning, stacklevel=3)
    r, J = _fisher_columns(problem, theta, x0s)
    unidentified, rcond, directions = _unidentified(problem, J, len(x0s))
    at_bounds = _at_bounds(problem, theta)
    _limits_warning(problem, unidentified, rcond, directions, at_bounds)
    status = sol.status + (f"; not identifiable: {', '.join(unidentified)}" if unidentified else "") \
        + (f"; at a bound: {', '.join(at_bounds)}" if at_bounds else "")
    states = tuple(problem.plant.as_dict("state", x) for x in x0s)
    return GreyBoxFit(
        plant=fitted, values=values, std_errors=_std_errors(problem, r, J, unidentified), x0=states[0],
        rmse=_rmse(problem, fitted, x0s), status=status, converged=converged, iterations=sol.iterations,
        time_s=time.process_time() - started, n_samples=sum(len(d) for d in problem.datasets),
        stopped_early=sol.stopped_early, best_iteration=sol.best_iteration if with_validation else None,
        initial_states=states, objective=sol.objective, measurement=measurement, substeps=problem.substeps,
        unidentified=tuple(unidentified), at_bounds=tuple(name.split(" (")[0] for name in at_bounds))


@dataclass(frozen=True, eq=False)
class GreyBoxModel:
    """Some parameters of a :class:`Plant` (and its initial state), to be fitted to data by free-run multiple shooting.

    ``GreyBoxModel(plant, params, ...).fit(data)`` returns a :class:`GreyBoxFit`. The NLP and
    the statistics are in the module docstring (:mod:`mfpc_casadi.learning.grey_box`).

    Parameters
    ----------
    plant : Plant
        The model; its current values of ``params`` are the starting point.
    params : sequence of str
        Parameters to fit (the others keep the plant's values).
    fit_x0 : bool or sequence of str
        Estimate the initial state (True: all states; a sequence: those states); False: hold the
        ``x0`` given to :meth:`fit`.
    bounds : mapping, optional
        ``{param: (lower, upper)}`` for fitted parameters.
    measurement : callable, optional
        ``measurement(x, p) -> {output: expression}`` (``x``, ``p`` namespaces as in the plant's
        ODE), returning exactly the data's outputs; default: the measured states.
    regularization : float or mapping
        Ridge weight ``lambda`` (or ``{param: lambda}``) of ``lambda (theta - prior)^2``, added to
        the *mean* normalized squared error: its weight relative to the data does not change with
        the number of samples.
    prior : mapping, optional
        Values the regularization pulls towards; default: the starting values.
    substeps : int
        RK4 steps per sample in the shooting (and in :func:`free_run`).
    patience : int
        With a ``validation`` record in :meth:`fit`: iterations without held-out improvement
        before stopping.
    solver_options : mapping, optional
        nlpsol/IPOPT options; IPOPT's may drop the ``ipopt.`` prefix (``{"max_iter": 50}``).
        Defaults: :data:`DEFAULT_SOLVER_OPTIONS`.

    Raises
    ------
    FitError
        An unknown or repeated parameter, an empty ``params``, bounds or priors of parameters not
        fitted, a starting value outside its bounds, bad ``substeps``, ``patience`` or ``fit_x0``.

    Examples
    --------
    >>> import numpy as np
    >>> from mfpc_casadi import Dataset, plants
    >>> tanks = plants.two_tanks()
    >>> u = np.repeat([1.0, 0.3, 0.7], 30)[:, None]
    >>> blank = Dataset(u=u, y=np.zeros((90, 1)), sample_time=2.0, input_names=["u"], output_names=["h2"])
    >>> y = free_run(tanks, blank, {"h1": 2.0, "h2": 2.5}, substeps=2)
    >>> data = Dataset(u=u, y=y, sample_time=2.0, input_names=["u"], output_names=["h2"])
    >>> model = GreyBoxModel(tanks.with_params(k2=0.4), ["k2"], substeps=2, bounds={"k2": (0.1, 2)})
    >>> fit = model.fit(data)
    >>> round(fit.values["k2"], 6), {k: round(v, 4) for k, v in fit.x0.items()}
    (0.5, {'h1': 2.0, 'h2': 2.5})
    """

    plant: Plant
    params: Sequence[str]
    fit_x0: bool | Sequence[str] = True
    bounds: Mapping[str, tuple[float, float]] | None = None
    measurement: Callable | None = None
    regularization: float | Mapping[str, float] = 0.0
    prior: Mapping[str, float] | None = None
    substeps: int = 1
    patience: int = 20
    solver_options: Mapping | None = None

    def __post_init__(self):
        if not isinstance(self.plant, Plant):
            raise FitError(f"plant must be a Plant, got {short_repr(self.plant)}")
        names = _checked_params(self.plant, self.params)
        object.__setattr__(self, "params", names)
        _checked_bounds(self.plant, names, self.bounds)
        _checked_weights(self.plant, names, self.regularization, self.prior)
        _free_states(self.plant, self.fit_x0)
        object.__setattr__(self, "substeps", _checked_int("substeps", self.substeps, 1))
        object.__setattr__(self, "patience", _checked_int("patience", self.patience, 1))

    def fit(self, data: Dataset | Sequence[Dataset], *, x0: Mapping[str, float] | None = None,
            validation: Dataset | None = None, cache: bool = False) -> GreyBoxFit:
        """Fit the parameters (and the initial state) to ``data``.

        Parameters
        ----------
        data : Dataset or sequence of Dataset
            Fitting data; several datasets share the parameters, each has its own initial state.
        x0 : mapping, optional
            Initial-state guess (some or all states; or one mapping per dataset). Default: the
            steady state at the first input, else the bounds' midpoints (or 1) with the measured
            states at their first measurement.
        validation : Dataset, optional
            Held-out data for early stopping: every IPOPT iterate is scored by its free-run error
            on it (initial state: one step on from the last node when it directly follows the
            last dataset in time, else the steady state at its first input), the best iterate is
            returned and IPOPT stops after ``patience`` iterations without improvement.
        cache : bool
            Look the fit up in the fit cache (:mod:`mfpc_casadi.learning.cache`), keyed by the
            data, ``x0``, ``validation``, the model and its settings; fit and store it on a miss.

        Returns
        -------
        GreyBoxFit

        Raises
        ------
        FitError
            A measurement not matching the data's outputs, bad ``x0`` or ``validation``.
        DataError
            Data whose names do not match the plant.

        Warns
        -----
        FitWarning
            When IPOPT does not converge (``converged=False``), the data leave an unknown
            unidentified, or a parameter stops at a bound (a fit loaded from the cache does not
            warn again: its report says the same).
        """
        started = time.process_time()  # CPU seconds: a fit on a busy machine is not billed for the rest
        problem = _problem(self.plant, data, self.params, x0=x0, fit_x0=self.fit_x0, bounds=self.bounds,
                           measurement=self.measurement, regularization=self.regularization, prior=self.prior,
                           substeps=self.substeps)
        checked = _checked_validation(problem, validation, self.measurement)
        key = self._cache_key(problem, x0, checked) if cache else None
        if key is None:
            return _result(problem, _solve(problem, checked, self.patience, self.solver_options), self.measurement,
                           started, checked is not None)
        with entry_lock(key):  # a process fitting the same key first: wait, then load its fit
            hit = load_entry("grey-box", key, self.params)
            if hit is not None:
                values, record = hit
                fitted = self.plant.with_params(**dict(zip(self.params, values.tolist())))
                return GreyBoxFit.from_record(record, fitted, self.measurement)
            sol = _solve(problem, checked, self.patience, self.solver_options)
            result = _result(problem, sol, self.measurement, started, checked is not None)
            store_entry("grey-box", key, self.params, [result.values[k] for k in self.params], result.record())
        return result

    def _cache_key(self, problem: _Problem, x0, validation: Dataset | None) -> str | None:
        """The fit's cache key; None when a setting has no value the key can hold (then no cache)."""
        try:
            return fit_key("grey-box", {
                "plant": self.plant, "params": self.params, "fit_x0": self.fit_x0, "bounds": self.bounds,
                "measurement": problem.h, "regularization": self.regularization, "prior": self.prior,
                "substeps": self.substeps, "patience": self.patience, "solver_options": self.solver_options,
                "data": list(problem.datasets), "x0": x0, "validation": validation})
        except CacheKeyError:
            return None


def estimate_initial_state(plant: Plant, data: Dataset, *, measurement: Callable | None = None, substeps: int = 1,
                           x0: Mapping[str, float] | None = None, solver_options: Mapping | None = None
                           ) -> dict[str, float]:
    """The initial state that best explains a short record, the parameters held.

    The same free-run multiple shooting as :class:`GreyBoxModel`, with only the states as
    unknowns (the benchmark protocol: a warm-up window of the held-out data serves only to
    estimate the state the free run starts from).

    Parameters
    ----------
    plant : Plant
        The model with its (fitted) parameter values.
    data : Dataset
        The warm-up window.
    measurement : callable, optional
        As in :class:`GreyBoxModel`.
    substeps : int
        RK4 steps per sample.
    x0 : mapping, optional
        Guess; default as in :class:`GreyBoxModel`.
    solver_options : mapping, optional
        nlpsol/IPOPT options.

    Returns
    -------
    dict
        State -> value at the first sample of ``data``.

    Warns
    -----
    FitWarning
        When IPOPT does not converge.

    Examples
    --------
    >>> import numpy as np
    >>> from mfpc_casadi import Dataset, plants
    >>> tanks = plants.two_tanks()
    >>> blank = Dataset(u=np.full((40, 1), 0.8), y=np.zeros((40, 1)), sample_time=1.0,
    ...                 input_names=["u"], output_names=["h2"])
    >>> y = free_run(tanks, blank, {"h1": 3.0, "h2": 1.0})
    >>> warm = Dataset(u=blank.u, y=y, sample_time=1.0, input_names=["u"], output_names=["h2"])
    >>> {k: round(v, 4) for k, v in estimate_initial_state(tanks, warm).items()}
    {'h1': 3.0, 'h2': 1.0}
    """
    started = time.perf_counter()
    if not isinstance(data, Dataset):
        raise FitError(f"data must be a Dataset, got {short_repr(data)}")
    problem = _problem(plant, data, (), x0=x0, fit_x0=True, bounds=None, measurement=measurement,
                       regularization=0.0, prior=None, substeps=substeps)
    sol = _solve(problem, None, 1, solver_options)
    if sol.status not in CONVERGED_STATUSES:
        warnings.warn(f"the initial-state estimate did not converge: IPOPT status {sol.status} after "
                      f"{sol.iterations} iterations ({time.perf_counter() - started:.1f} s); the last iterate "
                      "is returned. Give a better guess (x0=...), or fit the model's parameters again",
                      FitWarning, stacklevel=2)
    return plant.as_dict("state", sol.layout.nodes(sol.w, 0)[:, 0])


def validate_model(plant: Plant, data: Dataset, *, warmup: int = 50, measurement: Callable | None = None,
                   substeps: int = 1) -> Validation:
    """Free-run RMSE of a model on held-out data, the initial state estimated on a warm-up window.

    Parameters
    ----------
    plant : Plant
        The model (fitted values).
    data : Dataset
        Held-out data.
    warmup : int
        The first ``warmup`` samples serve only :func:`estimate_initial_state`; ``rmse`` is over
        the samples after them, ``rmse_all`` over all.
    measurement : callable, optional
        As in :class:`GreyBoxModel`.
    substeps : int
        RK4 steps per sample.

    Returns
    -------
    Validation
    """
    warmup = _checked_int("warmup", warmup, 2)
    if not isinstance(data, Dataset) or len(data) <= warmup:
        raise FitError(f"validate_model needs a Dataset longer than warmup = {warmup} samples, got {short_repr(data)}")
    x0 = estimate_initial_state(plant, data.window(0, warmup), measurement=measurement, substeps=substeps)
    y = free_run(plant, data, x0, measurement=measurement, substeps=substeps)
    err = y - data.y

    def rmse(e):
        return {name: float(np.sqrt(np.mean(e[:, j] ** 2))) for j, name in enumerate(data.output_names)}

    return Validation(rmse=rmse(err[warmup:]), rmse_all=rmse(err), x0=x0, warmup=warmup, y=y)
