r"""Neural state-space models in CasADi: every learned model is a :class:`~mfpc_casadi.Plant`.

A :class:`NeuralStateSpace` is a continuous-time *residual cell*

.. math::

    \dot x = f_\mathrm{phys}(x, u, p) + R\, f_\theta(x, u),

with :math:`f_\mathrm{phys}` the ODE of a physics plant (zero for a purely neural model) and
:math:`f_\theta` a multilayer perceptron whose output is scattered by :math:`R` onto the
*residual states* only. The network sees normalized states and inputs,

.. math::

    \xi = \Big(\tfrac{x - \bar x}{s_x},\ \tfrac{u - \bar u}{s_u}\Big), \qquad
    h_0 = \xi,\quad h_l = \sigma(W_l h_{l-1} + b_l)\ (l < L), \qquad
    f_{\theta,i}(x, u) = r_i\, (W_L h_{L-1} + b_L)_i,

(plus a linear bypass :math:`A_0 \xi` in the last bracket with ``linear=True``), with
:math:`\sigma` the activation (``tanh`` by default) and the rate scale
:math:`r_i = s_{x,i} / T_s`: a unit output of the network moves state :math:`i` by about one
normalization scale per sample. The offsets and scales :math:`\bar x, s_x, \bar u, s_u, r` are a
fixed :class:`Normalization` taken from the training data (constants of the ODE, not
parameters), so that the ``tanh`` units work in their useful range and the weights are
:math:`O(1)`. The weights :math:`\theta = (W_l, b_l)` are the plant's *parameters*, named
``nn{l}_w{i}_{j}`` (layer ``l = 1..L``, unit ``i``, input ``j``) and ``nn{l}_b{i}``; the inputs of
layer 1 are the states then the inputs, in the plant's order. The hidden layers start random
(``seed``; standard deviation ``weight_scale / sqrt(fan_in)``, so the units start in the ``tanh``'s
useful range), the last layer (and the linear bypass) at zero, so that the untrained model *is*
the physics part (constant states without physics).

Measured on the Cascaded Tanks benchmark (real data; fit on the estimation record only, the
first 50 validation samples only estimate the initial state, RMSE over the rest; one RK4 step
of 4 s, 2-core machine): the grey-box physics model alone 0.298 V (7 s); with a 4-unit ``tanh``
residual on the lower tank (21 weights, ``regularization=1e-2``) 0.215 V in 18 s, 0.187–0.220 V
over seeds 0–4; purely neural, 2 states, 5 units and the linear bypass (38 weights,
``regularization=3e-2``) 0.395 V in 25 s, 0.353–0.606 V over seeds 0–4 (the purely neural model
depends on its start; the residual model much less).

Training is grey-box identification of these parameters: :meth:`NeuralStateSpace.fit` calls
:class:`mfpc_casadi.learning.grey_box.GreyBoxModel` (multiple shooting, one node per sample,
IPOPT with the exact Hessian) on the free-run error

.. math::

    \min_{\theta, p, x_0, \dots, x_{N-1}}\ \frac1N \sum_{k,j} \frac{(h_j(x_k) - y_{k,j})^2}{\sigma_j^2}
    + \lambda \sum_i \theta_i^2
    \quad\text{s.t.}\quad x_{k+1} = \Phi_{T_s}(x_k, u_k),

with :math:`\sigma_j^2` the variance of output :math:`j` (the data term is a mean, so
:math:`\lambda` keeps its weight whatever :math:`N`), :math:`\Phi_{T_s}` ``substeps`` steps of the
classical Runge–Kutta method over one sample (RK4, :meth:`Plant.stepper`), :math:`h` the
measurement (the output states, or a given map such as a saturating sensor), :math:`\lambda` the
regularization (on the network weights only, towards 0; the physics parameters are not
regularized) and early stopping on the held-out *tail* of the estimation data (the iterate with
the smallest free-run error on it is returned). The discrete-time view
:math:`x^+ = x + T_s f(x, u) + O(T_s^2)` is what :math:`\Phi_{T_s}` realizes; the learned object
stays the continuous-time :math:`f`, because every tool of the toolkit
(:func:`mfpc_casadi.engine.simulate`, NMPC, :meth:`Plant.linearize`, steady states, flatness) takes a
continuous-time :class:`Plant`. The weights were fitted *through* that RK4 step, so step the
trained ``.plant`` with the same RK4 at the same sample time and ``substeps`` to reproduce the fit
(``plant.stepper(Ts, "rk4", substeps)``, or ``mc.Scenario(sample_time=Ts, integrator="rk4",
substeps=fit.substeps, ...)`` in closed loop); a finer or adaptive integrator gives the flow of
:math:`f` itself, which differs from the fitted map by the RK4 error (small when the dynamics
are slow against :math:`T_s`, as they must be for one RK4 step to be stable: the trained
Cascaded-Tanks residual model scores 0.2152 V with 1, 4 or 20 substeps).

Examples
--------
>>> import numpy as np
>>> import mfpc_casadi as mc
>>> from mfpc_casadi.learning.neural import NeuralStateSpace
>>> model = NeuralStateSpace(2, 4, input_names=["u"], output_names=["h2"])
>>> model.plant.state_names, model.n_weights        # (2 + 1) * 4 + 4 + (4 + 1) * 2
(('h2', 'z1'), 26)
>>> model.plant.rhs([1.0, 0.0], [0.5]).tolist()     # last layer zero: no dynamics yet
[0.0, 0.0]
>>> from mfpc_casadi import plants
>>> tanks = plants.two_tanks()
>>> grey = NeuralStateSpace(None, 3, input_names=["u"], output_names=["h2"], physics=tanks,
...                         residual_states=["h2"])
>>> grey.n_weights, bool(np.allclose(grey.plant.rhs([2.0, 3.0], [0.8]), tanks.rhs([2.0, 3.0], [0.8])))
(16, True)
"""

from __future__ import annotations

import math
import numbers
import warnings
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import casadi as ca
import numpy as np

from mfpc_casadi.core.plant import Plant
from mfpc_casadi.learning.dataset import Dataset
from mfpc_casadi.learning.grey_box import FitWarning, GreyBoxFit, GreyBoxModel
from mfpc_casadi.learning.report import FitReport, Validation

__all__ = ["NeuralStateSpace", "NeuralFit", "Normalization", "NeuralError", "weight_names", "ACTIVATIONS"]

#: Activations of the hidden layers: CasADi expression of the pre-activation ``a``.
ACTIVATIONS = {
    "tanh": ca.tanh,
    "sigmoid": lambda a: 1.0 / (1.0 + ca.exp(-a)),
    "softplus": lambda a: ca.log1p(ca.exp(a)),
}

#: Smallest normalization scale (relative to the largest of the signal's magnitude and 1), so a
#: constant signal does not divide by zero.
MIN_SCALE = 1e-3


class NeuralError(ValueError):
    """A neural state-space model is built or trained with unusable settings (the message says which)."""


# ---------------------------------------------------------------------------------------------- validation
def _positive_int(name: str, value) -> int:
    if not isinstance(value, numbers.Integral) or isinstance(value, (bool, np.bool_)) or value < 1:
        raise NeuralError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _hidden_sizes(hidden) -> tuple[int, ...]:
    sizes = (hidden,) if isinstance(hidden, numbers.Integral) and not isinstance(hidden, bool) else hidden
    try:
        sizes = tuple(sizes)
    except TypeError:
        raise NeuralError(f"hidden must be a positive integer or a tuple of them (units per hidden layer), "
                          f"got {hidden!r}") from None
    if not sizes:
        raise NeuralError("hidden must name at least one hidden layer, got ()")
    for h in sizes:
        if not isinstance(h, numbers.Integral) or isinstance(h, bool) or h < 1:
            raise NeuralError(f"hidden layer sizes must be positive integers, got {h!r} in hidden={hidden!r}; "
                              "e.g. hidden=4 or hidden=(8, 8)")
    return tuple(int(h) for h in sizes)


def _names(kind: str, names) -> tuple[str, ...]:
    if isinstance(names, str):
        names = [names]
    names = tuple(names)
    if not names:
        raise NeuralError(f"{kind} must name at least one signal")
    for n in names:
        if not isinstance(n, str) or not n.isidentifier():
            raise NeuralError(f"{kind}: {n!r} is not a valid Python identifier")
    if len(set(names)) != len(names):
        raise NeuralError(f"{kind} must be distinct, got {list(names)}")
    return names


def weight_names(sizes: Sequence[int], linear: bool = False) -> list[str]:
    """The parameter names of an MLP with layer widths ``sizes`` (inputs first, outputs last).

    Layer ``l`` (from 1) has weights ``nn{l}_w{i}_{j}`` (unit ``i``, input ``j``, row by row) then
    biases ``nn{l}_b{i}``; with ``linear``, the linear bypass from the inputs to the outputs
    follows as "layer 0", ``nn0_w{i}_{j}``.

    Examples
    --------
    >>> weight_names([2, 1, 1])
    ['nn1_w0_0', 'nn1_w0_1', 'nn1_b0', 'nn2_w0_0', 'nn2_b0']
    """
    names = []
    for l, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:]), start=1):
        names += [f"nn{l}_w{i}_{j}" for i in range(n_out) for j in range(n_in)]
        names += [f"nn{l}_b{i}" for i in range(n_out)]
    if linear:
        names += [f"nn0_w{i}_{j}" for i in range(sizes[-1]) for j in range(sizes[0])]
    return names


# ---------------------------------------------------------------------------------------------- normalization
@dataclass(frozen=True)
class Normalization:
    """The fixed affine scaling of the network's inputs and outputs (constants, not parameters).

    The network sees ``(x - state_offset) / state_scale`` and ``(u - input_offset) /
    input_scale``; its output for state ``i`` is multiplied by ``rate_scale[i]``.

    Attributes
    ----------
    state_offset, state_scale : mapping of str to float
        Per state: the mean and spread of the state over the training data (for a measured state
        its measurements; for an unmeasured physics state its simulation by the physics model;
        for a latent state 0 and 1: the network chooses its scale).
    input_offset, input_scale : mapping of str to float
        Per input: mean and standard deviation over the training data.
    rate_scale : mapping of str to float
        Per state: ``state_scale / sample_time``, the rate (state unit per time unit) of a unit
        network output.
    """

    state_offset: Mapping[str, float]
    state_scale: Mapping[str, float]
    input_offset: Mapping[str, float]
    input_scale: Mapping[str, float]
    rate_scale: Mapping[str, float]

    def __post_init__(self):
        for label in ("state_offset", "state_scale", "input_offset", "input_scale", "rate_scale"):
            values = {str(k): float(v) for k, v in dict(getattr(self, label)).items()}
            bad = [k for k, v in values.items() if not math.isfinite(v) or ("scale" in label and v <= 0)]
            if bad:
                need = "positive and finite" if "scale" in label else "finite"
                raise NeuralError(f"normalization {label} of {bad} must be {need}, got "
                                  f"{[values[k] for k in bad]}")
            object.__setattr__(self, label, values)

    @classmethod
    def identity(cls, states: Sequence[str], inputs: Sequence[str]) -> "Normalization":
        """Offsets 0, scales 1 (the scaling of a model not trained yet)."""
        return cls({s: 0.0 for s in states}, {s: 1.0 for s in states}, {u: 0.0 for u in inputs},
                   {u: 1.0 for u in inputs}, {s: 1.0 for s in states})

    @classmethod
    def from_data(cls, states: Sequence[str], inputs: Sequence[str], data: Dataset,
                  state_trajectory: Mapping[str, np.ndarray] | None = None) -> "Normalization":
        """Means and standard deviations of ``data`` (and of simulated unmeasured states).

        Parameters
        ----------
        states, inputs : sequence of str
            The model's states and inputs.
        data : Dataset
            The training data: the inputs, and the states measured as outputs.
        state_trajectory : mapping of str to array, optional
            Trajectories of unmeasured states (e.g. the physics model simulated on ``data``);
            a state neither measured nor given here is latent (offset 0, scale 1).

        Examples
        --------
        >>> import numpy as np, mfpc_casadi as mc
        >>> data = mc.Dataset(u=[0.0, 2.0, 0.0, 2.0], y=[1.0, 1.0, 3.0, 3.0], sample_time=2.0,
        ...                   input_names=["u"], output_names=["y"])
        >>> n = Normalization.from_data(["y", "z1"], ["u"], data)
        >>> n.state_offset, n.state_scale, n.rate_scale
        ({'y': 2.0, 'z1': 0.0}, {'y': 1.0, 'z1': 1.0}, {'y': 0.5, 'z1': 0.5})
        """
        trajectories = dict(state_trajectory or {})
        for i, y in enumerate(data.output_names):
            if y in states:
                trajectories[y] = data.y[:, i]
        for i, u in enumerate(data.input_names):
            trajectories.setdefault(u, data.u[:, i])
        missing = [u for u in inputs if u not in trajectories]
        if missing:
            raise NeuralError(f"the data have no input(s) {missing}; data inputs: {list(data.input_names)}")

        def stats(name: str) -> tuple[float, float]:
            if name not in trajectories:
                return 0.0, 1.0
            v = np.asarray(trajectories[name], dtype=float)
            mean, std = float(np.mean(v)), float(np.std(v))
            return mean, max(std, MIN_SCALE * max(1.0, float(np.max(np.abs(v)))))

        xs, us = {s: stats(s) for s in states}, {u: stats(u) for u in inputs}
        return cls({s: m for s, (m, _) in xs.items()}, {s: d for s, (_, d) in xs.items()},
                   {u: m for u, (m, _) in us.items()}, {u: d for u, (_, d) in us.items()},
                   {s: d / data.sample_time for s, (_, d) in xs.items()})


# ---------------------------------------------------------------------------------------------- the ODE
class _NeuralODE:
    """``ode(x, u, p)`` of a residual cell: a picklable callable (a plant rebuilds from it)."""

    def __init__(self, states, inputs, sizes, activation, normalization: Normalization,
                 physics: Plant | None, residual_states, linear: bool = False):
        self.states, self.inputs, self.sizes = tuple(states), tuple(inputs), tuple(sizes)
        self.activation, self.normalization, self.physics = activation, normalization, physics
        self.residual_states, self.linear = tuple(residual_states), bool(linear)

    def _normalized(self, x, u) -> ca.SX:
        n = self.normalization
        return ca.vertcat(*[(x[s] - n.state_offset[s]) / n.state_scale[s] for s in self.states],
                          *[(u[v] - n.input_offset[v]) / n.input_scale[v] for v in self.inputs])

    def network(self, x, u, p) -> list:
        """The network's outputs (one per residual state) as CasADi expressions."""
        xi = h = self._normalized(x, u)
        act = ACTIVATIONS[self.activation]
        layers = len(self.sizes) - 1
        for l, (n_in, n_out) in enumerate(zip(self.sizes[:-1], self.sizes[1:]), start=1):
            h = ca.mtimes(self._matrix(p, l, n_out, n_in), h) + ca.vertcat(*[p[f"nn{l}_b{i}"] for i in range(n_out)])
            if l < layers:
                h = act(h)
        if self.linear:
            h = h + ca.mtimes(self._matrix(p, 0, self.sizes[-1], self.sizes[0]), xi)
        return [h[i] for i in range(h.shape[0])]

    @staticmethod
    def _matrix(p, layer: int, rows: int, cols: int) -> ca.SX:
        return ca.vertcat(*[ca.horzcat(*[p[f"nn{layer}_w{i}_{j}"] for j in range(cols)]) for i in range(rows)])

    def __call__(self, x, u, p) -> dict:
        rhs = {s: ca.SX(0.0) for s in self.states}
        if self.physics is not None:
            ph = self.physics
            xdot = ph.ode_function(ca.vertcat(*[x[s] for s in ph.state_names]),
                                   ca.vertcat(*[u[v] for v in ph.input_names]),
                                   ca.vertcat(*[p[k] for k in ph.param_names]))
            rhs.update({s: xdot[i] for i, s in enumerate(ph.state_names)})
        for s, out in zip(self.residual_states, self.network(x, u, p)):
            rhs[s] = rhs[s] + self.normalization.rate_scale[s] * out
        return rhs


# ---------------------------------------------------------------------------------------------- results
@dataclass(frozen=True, kw_only=True, eq=False)
class NeuralFit(FitReport):
    """A trained neural state-space model (what :meth:`NeuralStateSpace.fit` returns, a :class:`FitReport`).

    Attributes
    ----------
    plant : Plant
        The trained continuous-time plant (weights and physics parameters as its nominal
        parameters): usable in :func:`mfpc_casadi.engine.simulate`, NMPC, :meth:`Plant.linearize`.
        Step it with RK4 at the data's sample time and the fit's ``substeps`` to reproduce the fit.
    values : dict
        Fitted parameter (physics ones, then the weights) -> value.
    rmse : dict
        Output -> RMSE of the free run over the estimation part.
    n_samples : int
        Samples fitted (the estimation part).
    time_s : float
        CPU seconds of the training (the grey-box fit of the weights, building its problem
        included; for a fit loaded from the cache, of the fit that made the entry).
    result : GreyBoxFit
        The grey-box fit of the weights (values, initial state, RMSE, solver status, iterations,
        early stopping).
    normalization : Normalization
        The fixed scaling the network was trained with.
    n_weights : int
        Number of network weights (biases included).
    fitted_params : tuple of str
        The parameters fitted: the physics ones (if any) then the weights.
    estimation, held_out : Dataset or None
        The part fitted on, and the held-out tail used for early stopping (None without one).
    substeps : int
        RK4 steps per sample of the fit: simulate the plant with as many to reproduce it.
    weight_names : tuple of str
        The network's parameters (:attr:`NeuralStateSpace.weight_names`).
    """

    result: GreyBoxFit
    normalization: Normalization
    n_weights: int
    fitted_params: tuple[str, ...]
    estimation: Dataset
    held_out: Dataset | None
    substeps: int = 1
    weight_names: tuple[str, ...] = ()

    @property
    def weights(self) -> dict[str, float]:
        """The trained network weights by name."""
        return {k: self.plant.params[k] for k in self.weight_names}

    def simulate(self, data: Dataset, x0: Mapping[str, float] | None = None) -> np.ndarray:
        """The trained model's free run with the inputs of ``data`` (:meth:`GreyBoxFit.simulate`).

        Parameters
        ----------
        data : Dataset
            Inputs (and output names) to simulate.
        x0 : mapping, optional
            Initial state; default: the fitted one (right for the estimation data only).
        """
        return self.result.simulate(data, x0)

    def validate(self, data: Dataset, warmup: int = 50) -> Validation:
        """Free-run RMSE on held-out data after estimating the initial state on its first ``warmup``
        samples, with the fit's measurement and RK4 substeps (:meth:`GreyBoxFit.validate`).

        Parameters
        ----------
        data : Dataset
            Held-out data.
        warmup : int
            Samples used only to estimate the initial state.
        """
        return self.result.validate(data, warmup=warmup)

    @property
    def x0(self) -> dict[str, float]:
        """The fitted initial state of the estimation data."""
        return dict(self.result.x0)

    def __repr__(self) -> str:
        rmse = ", ".join(f"{k} {v:.4g}" for k, v in dict(self.result.rmse).items())
        return (f"NeuralFit({self.plant.name!r}: {self.n_weights} weights, {len(self.fitted_params)} parameters "
                f"fitted, RMSE {rmse}, {self.result.status}, {self.time_s:.1f} s)")


# ---------------------------------------------------------------------------------------------- the model
class NeuralStateSpace:
    """A neural (or grey-box + neural) continuous-time state-space model, trained as a :class:`Plant`.

    ``dx/dt = f_phys(x, u, p) + R f_theta(x, u)`` (see the module docstring): without ``physics``
    the states are the outputs plus latent states and the dynamics are the network alone; with
    ``physics`` the states are the physics plant's (plus any latent ones) and the network adds a
    residual to ``residual_states`` only.

    Parameters
    ----------
    n_states : int or None
        Number of states. Without physics at least the number of outputs (the outputs are the
        first states, then latent states ``z1, z2, ...``). With physics: None for the physics
        plant's states, or more to add latent states driven by the network.
    hidden : int or tuple of int
        Units of the hidden layer(s), e.g. ``4`` or ``(8, 8)``.
    input_names, output_names : sequence of str
        The model's inputs and measured outputs (matched by name to a :class:`Dataset`). Each
        output is a state.
    state_names : sequence of str, optional
        All state names (``n_states`` of them, the outputs among them). With physics they must
        begin with the physics plant's states. Default: the outputs (or the physics states),
        then ``z1, z2, ...``.
    physics : Plant, optional
        The physics part ``f_phys``; its parameters become parameters of the model too (fitted
        with the weights when ``fit(fit_physics=True)``). It must have the inputs ``input_names``.
    residual_states : sequence of str, optional
        The states the network acts on. Default: all states. Latent states always get one.
    activation : {"tanh", "sigmoid", "softplus"}
        Activation of the hidden layers.
    linear : bool
        Add a linear bypass ``A xi`` to the network's output (weights ``nn0_w{i}_{j}``, starting
        at zero): the network then extrapolates linearly instead of flattening out where the
        ``tanh`` units saturate (outside the training data's range).
    seed : int
        Seed of the initial hidden-layer weights (normal, standard deviation
        ``weight_scale / sqrt(fan_in)``; biases ``weight_scale / 2``). The last layer starts at
        zero: the untrained model is the physics part (or constant states without physics).
    weight_scale : float
        Spread of the initial hidden weights (positive). Default 1.0: with 0.5, one of five
        residual fits on the Cascaded Tanks (seed 4) stayed at the physics model's error, and
        the purely neural fits spread more (0.35–0.64 V against 0.35–0.61 V).
    normalization : Normalization, optional
        Fixed scaling; default: taken from the training data at the first :meth:`fit`, then kept.
    name : str, optional
        The plant's name. Default ``"neural_ss"``, or ``"<physics>_neural"``.
    validation_fraction : float
        Fraction in ``[0, 1)`` of the training samples (the tail) held out for early stopping; 0: none.
    regularization : float
        Weight ``lambda >= 0`` of ``sum(theta**2)`` over the network weights (not the physics
        parameters), added to the fit's mean normalized squared error. For the Cascaded Tanks
        (real, noisy data) ``1e-2`` suits the residual model and ``3e-2`` the purely neural
        one (with 1e-3 the residual fits stop early after 2–3 iterations, at 0.25–0.31 V
        over seeds 0–2, against 0.19–0.22 V); noise-free simulated data need far less
        (``1e-4``: ``1e-2`` leaves a 50 % error on a first-order plant).
    measurement : callable, optional
        Measurement map of the fit (as in :class:`~mfpc_casadi.learning.grey_box.GreyBoxModel`,
        e.g. a saturating sensor); default: the outputs are the output states.
    substeps : int
        RK4 steps per sample in training (use the same to simulate the trained plant).
    fit_physics : bool or sequence of str
        Fit physics parameters along with the weights: True for those the fit's ``warm_start``
        fitted (a ``GreyBoxFit``) or else all of them; a list to choose; False to keep them fixed.
    bounds : mapping, optional
        ``{parameter: (lower, upper)}`` of fitted physics parameters (others are ignored),
        e.g. to keep one RK4 step stable.
    patience : int
        IPOPT iterations without improvement of the held-out error before stopping.
    solver_options : mapping, optional
        IPOPT options, passed on (e.g. ``{"max_iter": 100}``).

    Attributes
    ----------
    plant : Plant
        The model with its current weights: the initial ones, then those of the last fit.
    n_weights : int
        Number of network weights and biases.
    weight_names : tuple of str
        The network's parameters in the plant (:func:`weight_names`).
    initial_weights : dict
        The starting weights (from ``seed``).
    sizes : tuple of int
        Layer widths: ``n_states + n_inputs``, the hidden layers, the number of residual states.
    normalization : Normalization or None
        The fixed scaling (None until the first fit when not given).
    last_fit : NeuralFit or None
        The last :meth:`fit`.

    Raises
    ------
    NeuralError
        ``hidden`` or ``n_states`` not positive, fewer states than outputs, an output that is not
        a state, residual states that are not states, inputs that differ from the physics
        plant's, a weight name that is also a physics parameter.

    Examples
    --------
    >>> model = NeuralStateSpace(1, (4, 4), input_names=["u"], output_names=["y"], seed=1)
    >>> model.n_weights, model.plant.param_names[:3]
    (37, ('nn1_w0_0', 'nn1_w0_1', 'nn1_w1_0'))
    >>> NeuralStateSpace(1, 0, input_names=["u"], output_names=["y"])
    Traceback (most recent call last):
    ...
    mfpc_casadi.learning.neural.NeuralError: hidden layer sizes must be positive integers, got 0 in hidden=0; e.g. hidden=4 or hidden=(8, 8)
    """

    def __init__(self, n_states: int | None, hidden: int | Sequence[int], *, input_names: Sequence[str],
                 output_names: Sequence[str], state_names: Sequence[str] | None = None,
                 physics: Plant | None = None, residual_states: Sequence[str] | None = None,
                 activation: str = "tanh", linear: bool = False, seed: int = 0, weight_scale: float = 1.0,
                 normalization: Normalization | None = None, name: str | None = None,
                 validation_fraction: float = 0.2, regularization: float = 1e-2, measurement: Callable | None = None,
                 substeps: int = 1, fit_physics: bool | Sequence[str] = True,
                 bounds: Mapping[str, tuple[float, float]] | None = None, patience: int = 20,
                 solver_options: Mapping | None = None):
        self.hidden = _hidden_sizes(hidden)
        self.input_names = _names("input_names", input_names)
        self.output_names = _names("output_names", output_names)
        if physics is not None and not isinstance(physics, Plant):
            raise NeuralError(f"physics must be a Plant (or None), got a {type(physics).__name__}")
        self.physics = physics
        self.state_names = self._state_names(n_states, state_names)
        missing = [y for y in self.output_names if y not in self.state_names]
        if missing:
            raise NeuralError(f"output(s) {missing} are not states of the model (states {list(self.state_names)}): "
                              "every output is a state; name them in state_names=")
        self.residual_states = self._residual_states(residual_states)
        self._check_settings(activation, seed, weight_scale)
        self.activation, self.linear = activation, bool(linear)
        self.seed, self.weight_scale = int(seed), float(weight_scale)
        self.sizes = (len(self.state_names) + len(self.input_names), *self.hidden, len(self.residual_states))
        self.weight_names = tuple(weight_names(self.sizes, self.linear))
        if physics is not None:
            clash = sorted(set(self.weight_names) & set(physics.param_names))
            if clash:
                raise NeuralError(f"physics parameter(s) {clash[:4]} of plant {physics.name!r} use the network's "
                                  "weight names nn<l>_w<i>_<j> / nn<l>_b<i>: rename them in the physics plant")
        self.normalization = self._checked_normalization(normalization)
        self.name = name or (f"{physics.name}_neural" if physics is not None else "neural_ss")
        self.initial_weights = self._initial_weights()
        self._check_training(validation_fraction, regularization, substeps, patience)
        self.validation_fraction, self.regularization = float(validation_fraction), float(regularization)
        self.measurement, self.substeps, self.fit_physics = measurement, int(substeps), fit_physics
        self.bounds, self.patience = dict(bounds or {}), int(patience)
        self.solver_options = dict(solver_options or {})
        self.last_fit: NeuralFit | None = None
        self.plant = self._build_plant({**(physics.params if physics else {}), **self.initial_weights})

    @property
    def n_weights(self) -> int:
        """Number of network weights and biases."""
        return len(self.weight_names)

    # ------------------------------------------------------------------ construction
    @staticmethod
    def _check_training(validation_fraction, regularization, substeps, patience) -> None:
        lam = regularization
        if not (isinstance(lam, numbers.Real) and not isinstance(lam, bool) and math.isfinite(lam) and lam >= 0):
            raise NeuralError(f"regularization must be a number >= 0 (the weight of sum(theta**2)), got {lam!r}")
        if not (isinstance(validation_fraction, numbers.Real) and 0.0 <= validation_fraction < 1.0):
            raise NeuralError(f"validation_fraction must lie in [0, 1), got {validation_fraction!r}; "
                              "0 fits on all the data without early stopping")
        for label, value in (("substeps", substeps), ("patience", patience)):
            _positive_int(label, value)

    @staticmethod
    def _check_settings(activation, seed, weight_scale) -> None:
        if activation not in ACTIVATIONS:
            raise NeuralError(f"unknown activation {activation!r}; use one of {list(ACTIVATIONS)}")
        if not isinstance(seed, numbers.Integral) or isinstance(seed, bool) or seed < 0:
            raise NeuralError(f"seed must be a non-negative integer, got {seed!r}")
        if not (isinstance(weight_scale, numbers.Real) and math.isfinite(weight_scale) and weight_scale > 0):
            raise NeuralError(f"weight_scale must be a positive number, got {weight_scale!r}")

    def _checked_normalization(self, normalization) -> Normalization | None:
        if normalization is None:
            return None
        if not isinstance(normalization, Normalization):
            raise NeuralError(f"normalization must be a Normalization (or None), got {type(normalization).__name__}")
        lacking = [s for s in self.state_names if s not in normalization.state_offset or s not in
                   normalization.state_scale or s not in normalization.rate_scale]
        lacking += [u for u in self.input_names if u not in normalization.input_offset or u not in
                    normalization.input_scale]
        if lacking:
            raise NeuralError(f"normalization has no offset, scale or rate for {lacking}; it must cover the states "
                              f"{list(self.state_names)} and inputs {list(self.input_names)}")
        return normalization

    def _state_names(self, n_states, state_names) -> tuple[str, ...]:
        base = self.physics.state_names if self.physics is not None else self.output_names
        if n_states is None and self.physics is None:
            raise NeuralError("n_states=None needs a physics plant; give the number of states "
                              f"(at least the {len(self.output_names)} output(s))")
        n = len(base) if n_states is None else _positive_int("n_states", n_states)
        if n < len(base):
            what = (f"the physics plant {self.physics.name!r} has {len(base)} states {list(base)}"
                    if self.physics is not None else f"there are {len(base)} outputs {list(base)}, each a state")
            raise NeuralError(f"n_states={n} is too small: {what}; use n_states >= {len(base)}")
        if state_names is None:
            extra = [f"z{k}" for k in range(1, n - len(base) + 1)]
            clash = sorted(set(extra) & set(self.input_names))
            if clash:
                raise NeuralError(f"latent state name(s) {clash} are input names: give state_names=")
            return (*base, *extra)
        names = _names("state_names", state_names)
        if len(names) != n:
            raise NeuralError(f"state_names has {len(names)} names {list(names)} for n_states={n}")
        if self.physics is not None and names[:len(base)] != tuple(base):
            raise NeuralError(f"state_names {list(names)} must begin with the physics plant's states {list(base)}")
        return names

    def _residual_states(self, residual_states) -> tuple[str, ...]:
        if self.physics is not None:
            ph = self.physics
            if set(self.input_names) != set(ph.input_names):
                raise NeuralError(f"input_names {list(self.input_names)} differ from the inputs {list(ph.input_names)} "
                                  f"of the physics plant {ph.name!r}")
        if residual_states is None:
            return self.state_names
        chosen = _names("residual_states", residual_states)
        unknown = [s for s in chosen if s not in self.state_names]
        if unknown:
            of = f"the physics plant {self.physics.name!r}" if self.physics is not None else "the model"
            raise NeuralError(f"residual_states {unknown} are not states of {of} (states {list(self.state_names)})")
        latent = [s for s in self.state_names
                  if s not in chosen and (self.physics is None or s not in self.physics.state_names)]
        return tuple(s for s in self.state_names if s in chosen or s in latent)

    def _initial_weights(self) -> dict[str, float]:
        rng = np.random.default_rng(self.seed)
        values: list[float] = []
        last = len(self.sizes) - 1
        for l, (n_in, n_out) in enumerate(zip(self.sizes[:-1], self.sizes[1:]), start=1):
            if l == last:
                values += [0.0] * (n_out * n_in + n_out)
            else:
                values += list(rng.normal(0.0, self.weight_scale / math.sqrt(n_in), n_out * n_in))
                values += list(rng.normal(0.0, self.weight_scale / 2, n_out))
        if self.linear:  # the linear bypass starts at zero too
            values += [0.0] * (self.sizes[-1] * self.sizes[0])
        return dict(zip(self.weight_names, (float(v) for v in values)))

    def _build_plant(self, values: Mapping[str, float]) -> Plant:
        norm = self.normalization or Normalization.identity(self.state_names, self.input_names)
        ode = _NeuralODE(self.state_names, self.input_names, self.sizes, self.activation, norm, self.physics,
                         self.residual_states, self.linear)
        ph = self.physics
        params = {**(ph.params if ph else {}), **values}
        bounds = {k: (b.lower, b.upper) for k, b in ph.bounds.items()} if ph else None
        kind = f"{ph.name} + a neural residual on {list(self.residual_states)}" if ph else "neural state space"
        return Plant(self.name, self.state_names, self.input_names, params, ode, outputs=self.output_names,
                     units=dict(ph.units) if ph else None, bounds=bounds,
                     description=f"{kind}, MLP {'-'.join(map(str, self.sizes))} ({self.activation})")

    # ------------------------------------------------------------------ training
    def fit(self, data: Dataset, *, warm_start=None, x0: Mapping[str, float] | None = None,
            cache: bool = False) -> NeuralFit:
        """Train the weights (and the physics parameters) on ``data``: grey-box identification.

        The last ``validation_fraction`` of ``data`` (its *tail*) is held out for early stopping:
        the fit runs on the first part and returns the iterate with the smallest free-run error
        on the tail. Never pass a benchmark's validation record here. The settings are the
        model's (``regularization``, ``measurement``, ``substeps``, ...).

        Parameters
        ----------
        data : Dataset
            Estimation data, with the model's inputs and outputs by name.
        warm_start : NeuralFit, GreyBoxFit or mapping, optional
            Start values: a previous fit of this model, a physics fit (its parameter values and
            initial state), or ``{parameter: value}``. Default: the physics plant's nominal values
            and the initial weights.
        x0 : mapping, optional
            Guess of the initial state of ``data`` (it is fitted). Default: ``warm_start``'s,
            else the first measured outputs, the latent states' offsets, and the fit's default
            for unmeasured physics states (the steady state at the first input).
        cache : bool
            Look the trained weights up in the fit cache (:mod:`mfpc_casadi.learning.cache`), keyed
            by the data, the start values (the seed's weights, ``warm_start``), the normalization
            and every setting; train and store them on a miss.

        Returns
        -------
        NeuralFit
            The trained plant and the fit's report; :attr:`plant` becomes the trained plant and
            :attr:`last_fit` this result. A second fit keeps the normalization of the first.

        Raises
        ------
        NeuralError
            A ``validation_fraction`` leaving fewer than 2 samples in a part, fewer fitted
            measurements (samples times outputs) than weights and fitted physics parameters,
            ``warm_start`` or ``x0`` values of unknown names, ``fit_physics`` naming parameters the
            physics plant does not have.
        DataError
            Data whose inputs and outputs do not match the model's names.

        Notes
        -----
        The standard errors of ``result`` are NaN for the weights (a network's weights are not
        identifiable: permuting hidden units or flipping the signs of a ``tanh`` unit's weights
        gives the same model), and the fit's warning about them is silenced.

        Examples
        --------
        >>> import numpy as np
        >>> import mfpc_casadi as mc
        >>> from mfpc_casadi.learning.grey_box import free_run
        >>> true = mc.Plant("lag", ["y"], ["u"], {}, lambda x, u, p: {"y": (u.u - x.y - 0.3 * x.y**2) / 5})
        >>> u = np.repeat([0.5, 1.8, 0.2, 1.2, 0.9, 1.5, 0.1, 0.7], 20)[:, None]
        >>> blank = mc.Dataset(u=u, y=np.zeros((160, 1)), sample_time=1.0, input_names=["u"], output_names=["y"])
        >>> data = mc.Dataset(u=u, y=free_run(true, blank, {"y": 0.5}, substeps=20), sample_time=1.0,
        ...                   input_names=["u"], output_names=["y"])
        >>> model = NeuralStateSpace(1, 4, input_names=["u"], output_names=["y"],
        ...                          regularization=1e-4)     # noise-free data: a light regularization
        >>> fit = model.fit(data)
        >>> fit.n_weights, len(fit.estimation), len(fit.held_out), bool(fit.rmse["y"] < 0.01)
        (17, 128, 32, True)
        >>> op = model.plant.steady_state(u={"u": 1.0}, guess={"y": 0.8})   # the trained plant, as any other
        >>> bool(abs(op["y"] - true.steady_state(u={"u": 1.0}, guess={"y": 0.8})["y"]) < 0.02)
        True
        """
        est, held = self._split(data, self.validation_fraction, self.measurement)
        start = self._start_values(warm_start)
        physics_params = self._physics_params(self.fit_physics, warm_start)
        self._check_enough_data(est, len(physics_params))
        guess = self._x0_guess(est, warm_start, x0)
        if self.normalization is None:
            self.normalization = self._data_normalization(est, start, guess, self.substeps)
        plant = self._build_plant(start)
        params = [*physics_params, *self.weight_names]
        lam = self.regularization
        weights = GreyBoxModel(
            plant, params, fit_x0=True, measurement=self.measurement,
            bounds={k: v for k, v in dict(self.bounds or {}).items() if k in physics_params},
            regularization={w: lam for w in self.weight_names}, prior={w: 0.0 for w in self.weight_names},
            substeps=self.substeps, patience=self.patience, solver_options=dict(self.solver_options or {}))
        with warnings.catch_warnings():  # a network's weights are not identifiable (unit permutations, signs)
            warnings.filterwarnings("ignore", message="standard errors", category=FitWarning)
            result = weights.fit(est, x0=guess, validation=held, cache=cache)
        self.plant = result.plant
        self.last_fit = NeuralFit(plant=result.plant, values=dict(result.values), rmse=dict(result.rmse),
                                  n_samples=len(est), time_s=result.time_s, result=result,
                                  normalization=self.normalization, n_weights=self.n_weights,
                                  fitted_params=tuple(params), estimation=est, held_out=held,
                                  substeps=self.substeps, weight_names=self.weight_names)
        return self.last_fit

    def _check_enough_data(self, est: Dataset, n_physics: int) -> None:
        """Refuse fewer fitted measurements than unknowns: the ridge would then pick the weights,
        not the data (3 samples for 26 weights fitted silently, with a 'converged' status)."""
        n_meas, n_unknowns = len(est) * len(est.output_names), self.n_weights + n_physics
        if n_meas < n_unknowns:
            raise NeuralError(
                f"{len(est)} samples of {len(est.output_names)} output(s) to fit ({n_meas} measurements) for "
                f"{self.n_weights} weights{f' and {n_physics} physics parameters' if n_physics else ''}: a fit "
                f"needs at least as many measurements as unknowns ({n_unknowns}); give more data (the "
                f"held-out tail is not fitted: validation_fraction=) or a smaller network (fewer hidden units)")

    def _split(self, data: Dataset, validation_fraction: float, measurement) -> tuple[Dataset, Dataset | None]:
        if not isinstance(data, Dataset):
            raise NeuralError(f"data must be a Dataset, got a {type(data).__name__}")
        if measurement is None:  # else the measurement names the outputs (the grey-box fit checks them)
            data.check_against(self.plant)
        elif sorted(data.input_names) != sorted(self.input_names):
            raise NeuralError(f"data inputs {list(data.input_names)} differ from the model's {list(self.input_names)}")
        if validation_fraction == 0.0:
            return data, None
        cut = len(data) - int(round(float(validation_fraction) * len(data)))
        if cut < 2 or len(data) - cut < 2:
            raise NeuralError(f"validation_fraction={validation_fraction!r} of {len(data)} samples leaves "
                              f"{cut} to fit and {len(data) - cut} held out; each part needs at least 2")
        # window, not split: the tail keeps its time stamps, so the fit continues the estimation
        # part's last node into it (the held-out free run starts where the fitted one ends)
        return data.window(0, cut), data.window(cut)

    def _start_values(self, warm_start) -> dict[str, float]:
        values = {**(self.physics.params if self.physics else {}), **self.initial_weights}
        if warm_start is None:
            return values
        given = self._warm_values(warm_start)
        unknown = [k for k in given if k not in values]
        if unknown:
            raise NeuralError(f"warm_start gives value(s) for {unknown[:4]}, which are not parameters of the model "
                              f"(physics parameters and nn<l>_w<i>_<j>/nn<l>_b<i> weights)")
        values.update({k: float(v) for k, v in given.items()})
        return values

    @staticmethod
    def _warm_values(warm_start) -> dict[str, float]:
        if isinstance(warm_start, NeuralFit):
            return dict(warm_start.plant.params)
        if isinstance(warm_start, Mapping):
            return dict(warm_start)
        if isinstance(warm_start, GreyBoxFit):
            return {**dict(warm_start.plant.params), **dict(warm_start.values)}
        raise NeuralError(f"warm_start must be a NeuralFit, a GreyBoxFit or a {{parameter: value}} mapping, "
                          f"got a {type(warm_start).__name__}")

    def _physics_params(self, fit_physics, warm_start) -> list[str]:
        if self.physics is None or fit_physics is False:
            return []
        names = list(self.physics.param_names)
        if fit_physics is True:
            if isinstance(warm_start, NeuralFit):
                return [k for k in warm_start.fitted_params if k in names]
            if isinstance(warm_start, GreyBoxFit):
                return [k for k in dict(warm_start.values) if k in names]
            return names
        chosen = [fit_physics] if isinstance(fit_physics, str) else list(fit_physics)
        unknown = [k for k in chosen if k not in names]
        if unknown:
            raise NeuralError(f"fit_physics names {unknown}, which are not parameters of the physics plant "
                              f"{self.physics.name!r} ({names})")
        return chosen

    def _x0_guess(self, est: Dataset, warm_start, x0) -> dict[str, float]:
        """The initial-state guess: ``x0``, else ``warm_start``'s, else the first measurement of an
        output and the offset of a latent state; unmeasured physics states are left to the fit's
        default (the steady state at the first input) unless given."""
        guess = {s: (self.normalization.state_offset[s] if self.normalization else 0.0) for s in self.state_names
                 if self.physics is None or s not in self.physics.state_names}
        guess.update({y: float(est.y[0, i]) for i, y in enumerate(est.output_names) if y in self.state_names})
        warm_x0 = None if warm_start is None or isinstance(warm_start, Mapping) else getattr(warm_start, "x0", None)
        guess.update({k: float(v) for k, v in dict(warm_x0 or {}).items() if k in self.state_names})
        if x0 is not None:
            unknown = [k for k in x0 if k not in self.state_names]
            if unknown:
                raise NeuralError(f"x0 names {unknown}, which are not states of the model {list(self.state_names)}")
            guess.update({k: float(v) for k, v in x0.items()})
        return guess

    def _data_normalization(self, est: Dataset, start: Mapping[str, float], x0: Mapping[str, float],
                            substeps: int) -> Normalization:
        """The scaling of the training data; unmeasured physics states from a free run of the physics."""
        ph = self.physics
        unmeasured = [s for s in (ph.state_names if ph else ()) if s not in est.output_names]
        if not unmeasured:
            return Normalization.from_data(self.state_names, self.input_names, est)
        u = est.u[:, [est.input_names.index(n) for n in ph.input_names]]
        p = ph.param_vector({k: start[k] for k in ph.param_names})
        x = np.array([x0[s] if s in x0 else self._physics_start(s, u[0], p) for s in ph.state_names])
        rows = []
        for uk in u:
            rows.append(x)
            x = np.asarray(ph.stepper(est.sample_time, "rk4", substeps)(x, uk, p), dtype=float).reshape(-1)
        traj = np.array(rows)
        ok = [s for s in unmeasured if np.all(np.isfinite(traj[:, ph.state_names.index(s)]))]
        return Normalization.from_data(self.state_names, self.input_names, est,
                                       {s: traj[:, ph.state_names.index(s)] for s in ok})

    def _physics_start(self, state: str, u0: np.ndarray, p: np.ndarray) -> float:
        """A physics state at the start: the steady state at the first input, else its bounds' midpoint or 1."""
        ph = self.physics
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return float(ph.steady_state(u=dict(zip(ph.input_names, u0.tolist())),
                                             p=dict(zip(ph.param_names, p.tolist())))[state])
        except (ValueError, RuntimeError, np.linalg.LinAlgError):
            b = ph.bounds.get(state)
            finite = b is not None and math.isfinite(b.lower) and math.isfinite(b.upper)
            return 0.5 * (b.lower + b.upper) if finite else 1.0

    def __repr__(self) -> str:
        physics = f", physics={self.physics.name!r}, residual on {list(self.residual_states)}" if self.physics else ""
        return (f"NeuralStateSpace(states {list(self.state_names)}, MLP {'-'.join(map(str, self.sizes))} "
                f"{self.activation}, {self.n_weights} weights{physics})")
