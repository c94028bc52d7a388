"""Symbolic plants: one CasADi definition feeds simulation, steady states and linearization.

A :class:`Plant` is written once as a Python function of CasADi symbols. Everything else in
the toolkit (closed-loop simulation, flatness maps, homeostat coefficients, NMPC, linear MPC)
derives from that single definition, so no derivative is ever written by hand.
"""

from __future__ import annotations

import math
import numbers
import re
import warnings
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import casadi as ca
import numpy as np

from mfpc_casadi.core.checks import short_repr

ArrayLike = "Mapping[str, float] | Sequence[float] | np.ndarray"


class PlantError(ValueError):
    """A plant definition or a value given to a plant is not usable."""


class NonUniqueSteadyStateWarning(UserWarning):
    """:meth:`Plant.steady_state` found a point of a family of steady states (singular Jacobian)."""


class NotSteadyStateWarning(UserWarning):
    """:meth:`Plant.linearize` was called at a point where ``dx/dt`` is not zero."""


class IntegrationWarning(UserWarning):
    """The integration step is too coarse for the plant's fastest mode."""


#: RK4 steps are chosen so that ``rho * h <= RK4_STEP_RATIO`` (``rho``: the Jacobian's spectral radius).
RK4_STEP_RATIO = 0.2
#: RK4 substeps used when the choice is left to the toolkit, unless more are needed.
DEFAULT_RK4_SUBSTEPS = 10
#: Beyond this many substeps per step RK4 is the wrong tool (the engine switches to CVODES).
MAX_RK4_SUBSTEPS = 200
#: Steps of the RK4 march that locates where a state stopped being finite (:meth:`Plant.integrate`).
LOCATE_STEPS = 1000

#: What the SUNDIALS return codes in a CasADi integrator error mean, for the error messages.
_SUNDIALS_CODES = {
    "TOO_MUCH_WORK": "too many internal steps (a finite escape, or a very stiff stretch)",
    "RHSFUNC_FAIL": "the ODE returned NaN or inf (e.g. the square root or log of a negative value)",
    "REPTD_RHSFUNC_ERR": "the ODE returned NaN or inf (e.g. the square root or log of a negative value)",
    "FIRST_RHSFUNC_ERR": "the ODE returned NaN or inf at the start",
    "UNREC_RHSFUNC_ERR": "the ODE returned NaN or inf",
    "RES_FAIL": "the ODE returned NaN or inf",
    "REP_RES_ERR": "the ODE returned NaN or inf (e.g. the square root or log of a negative value)",
    "ERR_FAILURE": "the error test failed repeatedly (a singularity, or a step in the ODE)",
    "CONV_FAILURE": "the corrector did not converge (a singularity, or a step in the ODE)",
    "TOO_CLOSE": "the step is too short to integrate",
}


#: Default of ``Plant.linearize(drift_tol=...)``: a point drifts when some
#: ``|dx_i/dt| > drift_tol * max(1, |x_i|)``.
DRIFT_TOL = 1e-6

#: Relative singular-value threshold under which the steady-state Jacobian counts as singular.
_RANK_RTOL = 1e-10

_MATH_HINT = (
    "Python's math module turns CasADi symbols into NaN: "
    "use casadi or numpy functions (e.g. casadi.exp / numpy.exp) instead of math.*"
)


def _is_real(value) -> bool:
    """A real number (int, float, numpy scalar), not a bool, str or None."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _fmt_bounds(b: "Bounds") -> str:
    return f"[{b.lower:g}, {b.upper:g}]"


def _bounds(var: str, pair) -> "Bounds":
    """Validated :class:`Bounds` of variable ``var`` from a ``(lower, upper)`` pair."""
    try:
        lower, upper = pair
    except (TypeError, ValueError):
        raise PlantError(f"bounds of {var!r} must be a (lower, upper) pair, got {short_repr(pair)}") from None
    for side, v in (("lower", lower), ("upper", upper)):
        if not _is_real(v) or math.isnan(v):
            raise PlantError(
                f"{side} bound of {var!r} must be a number (-inf/inf when unbounded), got {short_repr(v)}"
            )
    if lower > upper:
        raise PlantError(f"bounds of {var!r}: lower bound {lower} exceeds upper bound {upper}")
    return Bounds(float(lower), float(upper))


def _check_step_length(dt) -> None:
    if not (_is_real(dt) and dt > 0 and math.isfinite(dt)):
        raise PlantError(f"step length must be positive and finite, got {short_repr(dt)}")


def _check_substeps(substeps) -> int:
    if not isinstance(substeps, numbers.Integral) or isinstance(substeps, (bool, np.bool_)):
        raise PlantError(f"substeps must be a positive integer, got {short_repr(substeps)}")
    if substeps < 1:
        raise PlantError(f"substeps must be at least 1 (a positive integer), got {substeps!r}")
    return int(substeps)


def _rank(M: np.ndarray) -> int:
    """Numerical rank: singular values above ``_RANK_RTOL`` times the largest."""
    if M.size == 0:
        return 0
    s = np.linalg.svd(M, compute_uv=False)
    return int(np.sum(s > _RANK_RTOL * s[0])) if s[0] > 0 else 0


class Symbols:
    """Namespace of named CasADi symbols: ``x.c`` and ``x["c"]`` are the same symbol.

    Parameters
    ----------
    names : sequence of str
        The symbols' names, in vector order.
    vector : casadi.SX
        The column of symbols, one per name.
    """

    def __init__(self, names: Sequence[str], vector: ca.SX):
        object.__setattr__(self, "_names", tuple(names))
        object.__setattr__(self, "_vector", vector)
        for i, name in enumerate(names):
            object.__setattr__(self, name, vector[i])

    def __getitem__(self, name: str) -> ca.SX:
        try:
            return getattr(self, name)
        except AttributeError:
            raise KeyError(f"no symbol named {name!r}; known: {', '.join(self._names)}") from None

    def __getattr__(self, name: str):
        # Only reached when the attribute does not exist: say which names do.
        raise AttributeError(f"no symbol named {name!r}; known: {', '.join(self._names)}")

    def __setattr__(self, name, value):
        raise AttributeError("symbol namespaces are read-only")

    def __iter__(self):
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)


def _check_names(kind: str, names: Sequence[str]) -> tuple[str, ...]:
    names = tuple(names)
    if not names and kind != "param":
        raise PlantError(f"a plant needs at least one {kind}")
    for name in names:
        if not isinstance(name, str) or not name.isidentifier():
            raise PlantError(f"{kind} name {name!r} is not a valid Python identifier")
    if len(set(names)) != len(names):
        raise PlantError(f"duplicate {kind} names in {names}")
    return names


@dataclass(frozen=True)
class Bounds:
    """Lower and upper bound of one variable.

    Attributes
    ----------
    lower, upper : float
        The bounds, ``-inf``/``inf`` when unbounded; ``lower <= upper``.
    """

    lower: float = -math.inf
    upper: float = math.inf

    def __post_init__(self):
        if math.isnan(self.lower) or math.isnan(self.upper):
            raise PlantError(f"a bound is NaN ({self.lower}, {self.upper}); use -inf/inf when unbounded")
        if self.lower > self.upper:
            raise PlantError(f"lower bound {self.lower} exceeds upper bound {self.upper}")


class Plant:
    """A continuous-time plant ``dx/dt = f(x, u, p)`` defined with CasADi symbols.

    Parameters
    ----------
    name : str
        Short name, used in experiment names and metrics.
    states, inputs : sequence of str
        State and input names (valid Python identifiers).
    params : mapping of str to float
        Parameter names and their nominal values.
    ode : callable
        ``ode(x, u, p) -> {state: expression}`` where ``x``, ``u``, ``p`` are namespaces of
        CasADi ``SX`` symbols (``x.c`` or ``x["c"]``). A sequence in state order is accepted too.
    outputs : sequence of str, optional
        The measured outputs, as state names. Default: all states.
    units : mapping of str to str, optional
        Units of states, inputs, parameters and ``"time"`` (documentation and plot labels).
    bounds : mapping of str to (lower, upper), optional
        Bounds of states and inputs. Input bounds saturate the applied input in simulation;
        state bounds are constraints reported in the metrics (and used by MPC).
    description : str, optional
        One line shown by ``mfpc-casadi list``.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> motor = mc.Plant(
    ...     name="dc_motor", states=["i", "w"], inputs=["v"],
    ...     params={"R": 1.0, "L": 0.5, "K": 0.01, "J": 0.01, "b": 0.1},
    ...     ode=lambda x, u, p: {"i": (u.v - p.R * x.i - p.K * x.w) / p.L,
    ...                          "w": (p.K * x.i - p.b * x.w) / p.J},
    ...     outputs=["w"])
    >>> motor.rhs({"i": 1.0, "w": 0.0}, {"v": 1.0}).tolist()
    [0.0, 1.0]
    """

    def __init__(
        self,
        name: str,
        states: Sequence[str],
        inputs: Sequence[str],
        params: Mapping[str, float],
        ode: Callable,
        outputs: Sequence[str] | None = None,
        units: Mapping[str, str] | None = None,
        bounds: Mapping[str, tuple[float, float]] | None = None,
        description: str = "",
    ):
        self.name = str(name)
        self.state_names = _check_names("state", states)
        self.input_names = _check_names("input", inputs)
        self.param_names = _check_names("param", list(params))
        clash = set(self.state_names) & set(self.input_names) | (
            (set(self.state_names) | set(self.input_names)) & set(self.param_names)
        )
        if clash:
            raise PlantError(f"names used twice across states, inputs and params: {sorted(clash)}")
        for k, v in params.items():
            if not _is_real(v):
                raise PlantError(f"parameter {k!r} must be a real number, got {short_repr(v)} ({type(v).__name__})")
        self.params = {k: float(v) for k, v in params.items()}
        for k, v in self.params.items():
            if not math.isfinite(v):
                raise PlantError(f"parameter {k!r} must be finite, got {v}")
        self.output_names = _check_names("output", outputs if outputs is not None else states)
        for y in self.output_names:
            if y not in self.state_names:
                raise PlantError(f"output {y!r} is not a state; states: {self.state_names}")
        self._all_names = set(self.state_names) | set(self.input_names) | set(self.param_names)
        self.units = dict(units or {})
        self.description = description
        if not callable(ode):
            raise PlantError(
                f"plant {self.name!r}: ode must be callable as ode(x, u, p), got a {type(ode).__name__} {short_repr(ode)}"
            )
        self._ode = ode
        self.bounds: dict[str, Bounds] = {}
        for var, b in (bounds or {}).items():
            if var not in self.state_names and var not in self.input_names:
                raise PlantError(f"bound given for {var!r}, which is neither a state nor an input")
            self.bounds[var] = _bounds(var, b)

        self.x_sym = ca.SX.sym("x", len(self.state_names))
        self.u_sym = ca.SX.sym("u", len(self.input_names))
        self.p_sym = ca.SX.sym("p", len(self.param_names))
        self.x = Symbols(self.state_names, self.x_sym)
        self.u = Symbols(self.input_names, self.u_sym)
        self.p = Symbols(self.param_names, self.p_sym)
        self.xdot_sym = self._build_ode()
        self._derive_functions()

    def _derive_functions(self) -> None:
        """The ODE and Jacobian functions of ``xdot_sym``, and an empty cache of steppers."""
        self.ode_function = ca.Function(
            f"{self.name}_ode", [self.x_sym, self.u_sym, self.p_sym], [self.xdot_sym],
            ["x", "u", "p"], ["xdot"],
        )
        self._jacobians = ca.Function(
            f"{self.name}_jac", [self.x_sym, self.u_sym, self.p_sym],
            [ca.jacobian(self.xdot_sym, self.x_sym), ca.jacobian(self.xdot_sym, self.u_sym)],
        )
        self._steppers: dict = {}

    # ------------------------------------------------------------------ definition
    def _build_ode(self) -> ca.SX:
        rhs = self._derivative_list(self._call_ode())
        expr = ca.vertcat(*[self._scalar_derivative(s, e) for s, e in zip(self.state_names, rhs)])
        self._check_derivatives(expr)
        return expr

    def _call_ode(self):
        try:
            return self._ode(self.x, self.u, self.p)
        except (AttributeError, KeyError) as err:
            raise PlantError(f"plant {self.name!r}: the ODE uses an unknown name: {err}") from None
        except RuntimeError as err:
            text = str(err)
            if "truth value" in text:
                raise PlantError(
                    f"plant {self.name!r}: the ODE branches on a CasADi symbol (Python if/and/or/max/min "
                    "need a True/False value a symbol does not have): use casadi.if_else / casadi.fmax / "
                    "casadi.fmin instead of Python if, max and min"
                ) from None
            if "to_int" in text:
                raise PlantError(
                    f"plant {self.name!r}: the ODE converts a CasADi symbol to a Python number "
                    f"(int(), math.*): {_MATH_HINT}"
                ) from None
            raise

    def _derivative_list(self, rhs) -> list:
        """The ODE's return value as one entry per state, in state order."""
        n = len(self.state_names)
        if isinstance(rhs, Mapping):
            missing = [s for s in self.state_names if s not in rhs]
            extra = [s for s in rhs if s not in self.state_names]
            if missing:
                raise PlantError(f"plant {self.name!r}: the ODE gives no derivative for state(s) {missing}")
            if extra:
                raise PlantError(f"plant {self.name!r}: the ODE names unknown state(s) {extra}")
            return [rhs[s] for s in self.state_names]
        if isinstance(rhs, (ca.SX, ca.DM)):
            if min(rhs.shape) > 1:
                raise PlantError(
                    f"plant {self.name!r}: the ODE returned a {rhs.shape[0]}x{rhs.shape[1]} matrix; "
                    f"return {{state: expression}} or a vector of {n} derivatives"
                )
            rhs = [rhs[i] for i in range(rhs.numel())]
        elif isinstance(rhs, np.ndarray) and rhs.ndim > 1 and min(rhs.shape) > 1:
            raise PlantError(f"plant {self.name!r}: the ODE returned a {'x'.join(map(str, rhs.shape))} array")
        try:
            if rhs is None or isinstance(rhs, (str, bytes)):
                raise TypeError
            rhs = list(np.ravel(rhs) if isinstance(rhs, np.ndarray) else rhs)
        except TypeError:
            raise PlantError(
                f"plant {self.name!r}: the ODE returned "
                f"{'None' if rhs is None else f'a {type(rhs).__name__} {short_repr(rhs)}'}; "
                "return {state: expression} or a sequence in state order"
            ) from None
        if len(rhs) != n:
            raise PlantError(f"plant {self.name!r}: the ODE returns {len(rhs)} derivatives for {n} states")
        return list(rhs)

    def _scalar_derivative(self, state: str, e) -> ca.SX:
        what = f"plant {self.name!r}: the derivative of state {state!r}"
        if isinstance(e, np.ndarray) and e.ndim == 0 and e.dtype.kind in "iuf":
            e = e.item()
        if not isinstance(e, (ca.SX, ca.DM)) and not _is_real(e):
            kind = "None" if e is None else f"a {type(e).__name__} {short_repr(e)}"
            raise PlantError(f"{what} is {kind}, not a CasADi expression or a number")
        e = ca.SX(e)
        if e.shape != (1, 1):
            raise PlantError(
                f"{what} is a {e.shape[0]}x{e.shape[1]} matrix; each derivative must be a scalar expression"
            )
        return e

    def _check_derivatives(self, expr: ca.SX) -> None:
        """Reject NaN (what ``math.*`` makes of a symbol) and infinite constant derivatives."""
        for i, state in enumerate(self.state_names):
            e, what = expr[i], f"plant {self.name!r}: the derivative of state {state!r}"
            if e.is_constant():
                value = float(ca.DM(e))
                if math.isinf(value):
                    raise PlantError(f"{what} is the constant {value}; a derivative must be finite")
                has_nan = math.isnan(value)
            else:
                try:
                    f = ca.Function("check", [self.x_sym, self.u_sym, self.p_sym], [e])
                except RuntimeError as err:
                    raise PlantError(f"{what} uses CasADi symbols that are not this plant's x, u, p: {err}") from None
                has_nan = any(
                    f.instruction_id(k) == ca.OP_CONST and math.isnan(f.instruction_constant(k))
                    for k in range(f.n_instructions())
                )
            if has_nan:
                raise PlantError(f"{what} contains NaN ({short_repr(e)}); {_MATH_HINT}")

    def with_params(self, **changes: float) -> "Plant":
        """A copy of this plant with some nominal parameter values changed.

        Examples
        --------
        >>> from mfpc_casadi import plants
        >>> plants.cstr().with_params(r=0.2149).params["r"]
        0.2149
        """
        unknown = [k for k in changes if k not in self.params]
        if unknown:
            raise PlantError(f"unknown parameter(s) {unknown} for plant {self.name!r}; known: {list(self.params)}")
        return Plant(
            self.name, self.state_names, self.input_names, {**self.params, **changes}, self._ode,
            outputs=self.output_names, units=self.units,
            bounds={k: (b.lower, b.upper) for k, b in self.bounds.items()},
            description=self.description,
        )

    def with_bounds(self, **changes: tuple[float, float]) -> "Plant":
        """A copy of this plant with some bounds changed (``name=(lower, upper)``).

        Parameters
        ----------
        **changes : (float, float)
            New ``(lower, upper)`` bounds of states or inputs (``-inf``/``inf`` for none).

        Examples
        --------
        >>> from mfpc_casadi import plants
        >>> b = plants.two_tanks().with_bounds(u=(0.0, 1.2)).bounds["u"]
        >>> b.lower, b.upper
        (0.0, 1.2)
        """
        known = set(self.state_names) | set(self.input_names)
        unknown = [k for k in changes if k not in known]
        if unknown:
            raise PlantError(f"unknown state or input(s) {unknown} for plant {self.name!r}; known: {sorted(known)}")
        bounds = {k: (b.lower, b.upper) for k, b in self.bounds.items()}
        return Plant(
            self.name, self.state_names, self.input_names, self.params, self._ode,
            outputs=self.output_names, units=self.units, bounds={**bounds, **changes},
            description=self.description,
        )

    # ------------------------------------------------------------------ conversions
    def _vector(self, kind: str, names: Sequence[str], value, defaults: Mapping[str, float] | None = None) -> np.ndarray:
        if value is None and defaults is not None:
            value = defaults
        if isinstance(value, Mapping):
            # Names of the plant's other kinds are ignored, so an operating point holding states
            # and inputs (as steady_state returns) can be passed for either.
            unknown = [k for k in value if k not in names and k not in self._all_names]
            if unknown:
                raise PlantError(f"unknown {kind} name(s) {unknown}; known: {list(names)}")
            full = dict(defaults or {})
            full.update({k: v for k, v in value.items() if k in names})
            missing = [n for n in names if n not in full]
            if missing:
                raise PlantError(f"missing {kind} value(s) for {missing}")
            arr = np.array([float(full[n]) for n in names])
        else:
            arr = np.asarray(value, dtype=float).reshape(-1)
            if arr.size != len(names):
                raise PlantError(f"expected {len(names)} {kind} values {list(names)}, got {arr.size}")
        if not np.all(np.isfinite(arr)):
            bad = [n for n, v in zip(names, arr) if not math.isfinite(v)]
            raise PlantError(f"{kind} value(s) for {bad} are not finite")
        return arr

    def state_vector(self, x) -> np.ndarray:
        """States as an array in ``state_names`` order (from a dict or an array)."""
        return self._vector("state", self.state_names, x)

    def input_vector(self, u) -> np.ndarray:
        """Inputs as an array in ``input_names`` order (from a dict or an array)."""
        return self._vector("input", self.input_names, u)

    def param_vector(self, p=None) -> np.ndarray:
        """Parameters as an array; a dict may give only some (the rest are nominal)."""
        return self._vector("param", self.param_names, p, defaults=self.params)

    def as_dict(self, kind: str, values) -> dict[str, float]:
        """Name the entries of a state (``kind="state"``), input or output array."""
        names = {"state": self.state_names, "input": self.input_names, "output": self.output_names}[kind]
        values = np.asarray(values, dtype=float).reshape(-1)
        return dict(zip(names, values.tolist()))

    @property
    def output_indices(self) -> list[int]:
        """Indices of the measured outputs in the state vector."""
        return [self.state_names.index(y) for y in self.output_names]

    def bounds_array(self, kind: str) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of all states (``"state"``) or inputs (``"input"``)."""
        names = self.state_names if kind == "state" else self.input_names
        lo = np.array([self.bounds.get(n, Bounds()).lower for n in names])
        hi = np.array([self.bounds.get(n, Bounds()).upper for n in names])
        return lo, hi

    # ------------------------------------------------------------------ numerics
    def rhs(self, x, u, p=None) -> np.ndarray:
        """Numeric ``dx/dt`` at ``(x, u)``; ``p`` defaults to the nominal parameters."""
        out = self.ode_function(self.state_vector(x), self.input_vector(u), self.param_vector(p))
        return np.asarray(out, dtype=float).reshape(-1)

    def stepper(self, dt: float, method: str = "rk4", substeps: int = 10, batch: int | None = None) -> ca.Function:
        """A compiled one-step map ``x_next = step(x, u, p)`` for a zero-order-hold input.

        Parameters
        ----------
        dt : float
            Step length (in the plant's time unit).
        method : {"rk4", "cvodes", "idas"}
            ``"rk4"``: fixed-step classical Runge–Kutta with ``substeps`` substeps, one CasADi
            expression graph (fast, a few microseconds a call). ``"cvodes"``/``"idas"``: CasADi's
            SUNDIALS integrators with adaptive steps (accurate, ~100x slower a call).
        substeps : int
            RK4 substeps per ``dt``, a positive integer (``2.5``, ``"10"`` or ``True`` are errors).
        batch : int, optional
            Step ``batch`` runs in one call: the step mapped over columns (``Function.map``), ``x``
            ``(n_states, batch)``, ``u`` ``(n_inputs, batch)``, ``p`` ``(n_params, batch)``; column
            ``b`` is exactly the one-run step of column ``b``. (The batched engine's compiled
            steps: :func:`mfpc_casadi.engine.kernels.compiled_stepper`.)
        """
        _check_step_length(dt)
        substeps = _check_substeps(substeps)
        if batch is not None:
            if isinstance(batch, (bool, np.bool_)) or not isinstance(batch, numbers.Integral) or batch < 1:
                raise PlantError(f"batch must be a positive integer (the number of runs), got {short_repr(batch)}")
            key = (float(dt), method, substeps, int(batch))
            if key not in self._steppers:
                self._steppers[key] = self.stepper(dt, method, substeps).map(int(batch))
            return self._steppers[key]
        key = (float(dt), method, substeps)
        if key in self._steppers:
            return self._steppers[key]
        x, u, p = self.x_sym, self.u_sym, self.p_sym
        if method == "rk4":
            h = dt / substeps
            xk = ca.SX.sym("xk", x.shape[0])
            f = self.ode_function
            k1 = f(xk, u, p)
            k2 = f(xk + h / 2 * k1, u, p)
            k3 = f(xk + h / 2 * k2, u, p)
            k4 = f(xk + h * k3, u, p)
            one = ca.Function("rk4_substep", [xk, u, p], [xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
            xs = x
            for _ in range(substeps):
                xs = one(xs, u, p)
            step = ca.Function(f"{self.name}_rk4", [x, u, p], [xs], ["x", "u", "p"], ["xf"])
        elif method in ("cvodes", "idas"):
            dae = {"x": x, "p": ca.vertcat(u, p), "ode": self.xdot_sym}
            opts = {"abstol": 1e-10, "reltol": 1e-10}
            integ = ca.integrator(f"{self.name}_{method}", method, dae, 0.0, dt, opts)
            res = integ(x0=x, p=ca.vertcat(u, p))
            step = ca.Function(f"{self.name}_{method}_step", [x, u, p], [res["xf"]], ["x", "u", "p"], ["xf"])
        else:
            raise PlantError(f"unknown integration method {method!r}; use 'rk4', 'cvodes' or 'idas'")
        self._steppers[key] = step
        return step

    def integrate(self, x0, u, dt: float, p=None, method: str = "cvodes", substeps: int | None = None) -> np.ndarray:
        """The state after ``dt`` with the input held constant (zero-order hold).

        Parameters
        ----------
        x0, u : mapping or sequence
            Initial state and the input held over the step.
        dt : float
            Step length.
        p : mapping or sequence, optional
            Parameters (default: nominal).
        method : {"cvodes", "idas", "rk4"}
            SUNDIALS's adaptive integrators, or fixed-step RK4 (:meth:`stepper`).
        substeps : int or None
            RK4 substeps. None (default): chosen as the closed-loop engine does, from the
            spectral radius ``rho`` of the Jacobian at ``(x0, u)`` so that ``rho * dt / substeps
            <= 0.2``, at least 10. A given number too coarse by that rule is used, with an
            :class:`IntegrationWarning`.

        Raises
        ------
        PlantError
            When the state does not stay finite over the step (a finite escape, or a singularity
            such as the square root of a level that went negative) or CVODES/IDAS fails: the
            message says which state stopped being finite and when, found by a fine RK4 march.

        Examples
        --------
        >>> from mfpc_casadi import plants
        >>> tanks = plants.two_tanks()
        >>> x1 = tanks.integrate({"h1": 1.0, "h2": 1.0}, {"u": 0.6}, dt=0.1)
        >>> stiff = Plant("stiff", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": -25.0 * x.x + u.u})
        >>> float(stiff.integrate([1.0], [0.0], dt=1.0, method="rk4")[0]) / math.exp(-25.0)  # 125 substeps
        1.0003...
        """
        _check_step_length(dt)
        x, uu, pp = self.state_vector(x0), self.input_vector(u), self.param_vector(p)
        if method == "rk4":
            substeps = rk4_substeps(self, dt, x, uu, pp, substeps, "substeps=None (automatic) or method='cvodes'")
            if substeps > MAX_RK4_SUBSTEPS:
                warnings.warn(f"{self.name!r} is stiff over dt = {dt:g}: RK4 needs {substeps} substeps; "
                              "method='cvodes' is faster and as accurate", IntegrationWarning, stacklevel=2)
        step = self.stepper(dt, method, 1 if substeps is None else substeps)
        try:
            out = np.asarray(step(x, uu, pp), dtype=float).reshape(-1)
        except RuntimeError as err:  # CVODES/IDAS gave up
            raise PlantError(f"{self.name!r}: {method.upper()} failed over dt = {dt:g}: {describe_integrator_error(err)}; "
                             f"{self.locate_blow_up(x, uu, pp, dt)}") from None
        if not np.all(np.isfinite(out)):
            raise PlantError(f"{self.name!r}: the state is not finite after dt = {dt:g} (RK4, {substeps} substeps): "
                             f"{self.locate_blow_up(x, uu, pp, dt)}")
        return out

    def locate_blow_up(self, x0, u, p, dt: float, t0: float = 0.0, steps: int = LOCATE_STEPS) -> str:
        """Where a state stops being finite over ``[t0, t0 + dt]`` from ``x0`` (input held), in words.

        A march of ``steps`` RK4 steps; for error messages (a run that went wrong, once).

        Examples
        --------
        >>> escape = Plant("escape", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": x.x ** 2 + u.u})
        >>> escape.locate_blow_up([1.0], [0.0], None, dt=2.0)[:51]  # x = 1 / (1 - t): RK4 overshoots a little
        'x became inf between t = 1.004 and 1.006, from x = '
        """
        x0 = self.state_vector(x0)
        t_last, x_last, x_bad = self.march_to_nonfinite(x0, u, p, dt, steps)
        if x_bad is None:
            return f"a {steps}-step RK4 march stays finite, from {_state_text(self, x0)} to {_state_text(self, x_last)}"
        went = ", ".join(f"{self.state_names[j]} became {x_bad[j]}" for j in np.flatnonzero(~np.isfinite(x_bad)))
        return (f"{went} between t = {t0 + t_last:g} and {t0 + t_last + dt / steps:g}, from {_state_text(self, x_last)}: "
                "a finite escape or a singularity (the square root or log of a value that went negative? "
                "write ca.sqrt(ca.fmax(h, 0)))")

    def march_to_nonfinite(self, x0, u, p, dt: float, steps: int = LOCATE_STEPS):
        """March ``steps`` RK4 steps over ``dt`` from ``x0`` (input held) to where a state stops
        being finite: ``(t_last, x_last, x_bad)``, the time and state of the last finite step and
        the state after it (``(dt, final state, None)`` if the march stays finite).

        Examples
        --------
        >>> escape = Plant("escape", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": x.x ** 2 + u.u})
        >>> t_last, x_last, x_bad = escape.march_to_nonfinite([1.0], [0.0], None, dt=2.0)
        >>> round(t_last, 3), bool(x_last[0] > 1e100), x_bad.tolist()
        (1.004, True, [inf])
        """
        one = self.stepper(dt / steps, "rk4", 1)
        x, u, p = self.state_vector(x0), self.input_vector(u), self.param_vector(p)
        with np.errstate(all="ignore"):
            for i in range(steps):
                nxt = np.asarray(one(x, u, p), dtype=float).reshape(-1)
                if not np.all(np.isfinite(nxt)):
                    return i * dt / steps, x, nxt
                x = nxt
        return dt, x, None

    def jacobians(self, x, u, p=None) -> tuple[np.ndarray, np.ndarray]:
        """``(df/dx, df/du)`` at ``(x, u)``, from CasADi's symbolic derivatives."""
        A, B = self._jacobians(self.state_vector(x), self.input_vector(u), self.param_vector(p))
        return np.asarray(A, dtype=float), np.asarray(B, dtype=float)

    def input_gain(self, output: str, input_name: str, x, u, p=None, rtol: float = 1e-9) -> tuple[int, float] | None:
        """How ``input_name`` first acts on ``output`` at ``(x, u)``: ``(r, g)`` with
        ``g = d y^(r) / d u``, the first time derivative of ``y`` that the input enters.

        ``g`` is the high-frequency gain of the pair, the ``alpha`` of an ultra-local model of
        order ``r`` (its sign is the sign a model-free loop needs). None when the input enters
        none of the first ``n_states`` derivatives at this point (a coefficient below ``rtol``
        times the size of the terms it is made of counts as zero).

        Examples
        --------
        >>> from mfpc_casadi import plants
        >>> tanks = plants.two_tanks()
        >>> r, g = tanks.input_gain("h2", "u", {"h1": 2.0, "h2": 3.0}, {"u": 0.8})
        >>> r, round(g, 6)          # d2h2/dt2 = k1 u / (2 s1 s2 sqrt(h1)) + ...
        (2, 0.212132)
        """
        if output not in self.state_names:
            raise PlantError(f"{output!r} is not a state of plant {self.name!r}; states: {list(self.state_names)}")
        if input_name not in self.input_names:
            raise PlantError(f"{input_name!r} is not an input of plant {self.name!r}; inputs: {list(self.input_names)}")
        j = self.input_names.index(input_name)
        xv, uv, pv = self.state_vector(x), self.input_vector(u), self.param_vector(p)
        lie = self.x_sym[self.state_names.index(output)]
        df_du = ca.fabs(ca.jacobian(self.xdot_sym, self.u_sym[j]))
        for order in range(1, len(self.state_names) + 1):
            scale = ca.mtimes(ca.fabs(ca.jacobian(lie, self.x_sym)), df_du)  # the terms the gain is made of
            lie = ca.jtimes(lie, self.x_sym, self.xdot_sym)
            gain_fn = ca.Function("input_gain", [self.x_sym, self.u_sym, self.p_sym],
                                  [ca.jacobian(lie, self.u_sym[j]), scale])
            g, size = (float(v) for v in gain_fn(xv, uv, pv))
            if math.isfinite(g) and abs(g) > rtol * size and g != 0.0:
                return order, g
        return None

    def linearize(self, x, u, p=None, *, allow_drift: bool = False, drift_tol: float = DRIFT_TOL):
        """The continuous-time linearization at ``(x, u)`` as a python-control ``StateSpace``.

        The outputs are the measured outputs, with named signals. Use :meth:`steady_state` to find
        the point: elsewhere the linear model leaves out the drift ``f(x, u)``.

        Parameters
        ----------
        x, u : mapping or array
            The point (an operating point holding states and inputs can be passed for both).
        p : mapping, optional
            Parameter values (default nominal).
        allow_drift : bool
            Linearize at a point that is not a steady state without warning (e.g. along a
            trajectory). Default ``False``: such a point warns.
        drift_tol : float
            The point is not steady when some ``|dx_i/dt| > drift_tol * max(1, |x_i|)``;
            default ``DRIFT_TOL = 1e-6``.

        Raises
        ------
        PlantError
            When the Jacobian is not finite at the point (e.g. a square root at 0).

        Warns
        -----
        NotSteadyStateWarning
            When the point is not steady and ``allow_drift`` is false.

        Examples
        --------
        >>> import control
        >>> from mfpc_casadi import plants
        >>> cstr = plants.cstr()
        >>> op = cstr.steady_state(u={"Tc": 300, "F": 0.1}, fix={"h": 0.659})
        >>> sysd = control.c2d(cstr.linearize(op, {"Tc": 300, "F": 0.1}), 1.0)
        """
        import control

        if not (_is_real(drift_tol) and drift_tol > 0):
            raise PlantError(f"drift_tol must be a positive number, got {short_repr(drift_tol)}")
        A, B = self.jacobians(x, u, p)
        self._check_finite_jacobians(A, B)
        if not allow_drift:
            self._warn_if_drifting(x, u, p, drift_tol)
        C = np.zeros((len(self.output_names), len(self.state_names)))
        for row, idx in enumerate(self.output_indices):
            C[row, idx] = 1.0
        D = np.zeros((len(self.output_names), len(self.input_names)))
        return control.ss(
            A, B, C, D, states=list(self.state_names), inputs=list(self.input_names),
            outputs=list(self.output_names), name=f"{self.name}_lin",
        )

    def _check_finite_jacobians(self, A: np.ndarray, B: np.ndarray) -> None:
        bad = [
            f"d(d{s}/dt)/d{v} = {M[i, j]:g}"
            for M, names in ((A, self.state_names), (B, self.input_names))
            for i, s in enumerate(self.state_names) for j, v in enumerate(names)
            if not math.isfinite(M[i, j])
        ]
        if bad:
            more = ", ..." if len(bad) > 4 else ""
            raise PlantError(
                f"the linearization of plant {self.name!r} is not finite at this point "
                f"({', '.join(bad[:4])}{more}): the model is not differentiable there "
                "(e.g. a square root at 0); linearize at another point"
            )

    def _warn_if_drifting(self, x, u, p, drift_tol: float, doing: str = "linearizing",
                          remedy: str = "pass allow_drift=True to linearize here on purpose") -> None:
        """A NotSteadyStateWarning when ``dx/dt`` at ``(x, u)`` exceeds ``drift_tol * max(1, |x|)``
        (``doing``/``remedy`` word it for the caller: linearize, tune_model_free)."""
        xv = self.state_vector(x)
        xdot = self.rhs(xv, u, p)
        if not np.all(np.isfinite(xdot)):
            raise PlantError(f"dx/dt of plant {self.name!r} is not finite at this point: {xdot.tolist()}")
        scale = np.maximum(1.0, np.abs(xv))
        worst = int(np.argmax(np.abs(xdot) / scale))
        if abs(xdot[worst]) > drift_tol * scale[worst]:
            s = self.state_names[worst]
            warnings.warn(
                f"{doing} plant {self.name!r} at a point that is not a steady state: "
                f"d{s}/dt = {xdot[worst]:.3g} there (> {drift_tol:g} * max(1, |{s}|)); the linear model "
                f"leaves this drift out: find the point with plant.steady_state(...), or {remedy}",
                NotSteadyStateWarning, stacklevel=3,
            )

    def steady_state(self, u=None, fix=None, guess=None, p=None, tol: float = 1e-9) -> dict[str, float]:
        """A steady state ``f(x, u, p) = 0`` within the plant's bounds.

        Parameters
        ----------
        u : mapping, optional
            Input values held fixed. Inputs not given become unknowns.
        fix : mapping, optional
            State values held fixed (e.g. the level of an integrating tank).
        guess : mapping, optional
            Initial guess of the unknowns; default: state bounds' midpoints or 1.
        p : mapping, optional
            Parameter values (default nominal).
        tol : float
            Largest accepted residual ``max |f|``.

        Returns
        -------
        dict
            All states and all inputs by name.

        Raises
        ------
        PlantError
            When a value in ``u``, ``fix`` or ``guess`` is not a finite number or lies outside its
            bounds, when the only steady state found lies outside the bounds, or when no point
            with ``max |f| <= tol`` is found (the residual is in the message).

        Warns
        -----
        NonUniqueSteadyStateWarning
            When the Jacobian of ``f`` with respect to the unknowns is singular at the point: it
            belongs to a family of steady states (fix one more variable).

        Notes
        -----
        The search is a least-squares problem (scipy ``least_squares``): Levenberg–Marquardt when
        no unknown has a finite bound, the bounded trust-region reflective method otherwise.

        Examples
        --------
        >>> from mfpc_casadi import plants
        >>> ss = plants.cstr().steady_state(u={"Tc": 300, "F": 0.1}, fix={"h": 0.659})
        >>> round(ss["c"], 5), round(ss["T"], 4)
        (0.87783, 324.4966)
        """
        u = dict(u or {})
        fix = dict(fix or {})
        for k in u:
            if k not in self.input_names:
                raise PlantError(f"unknown input {k!r} in u; inputs: {self.input_names}")
        for k in fix:
            if k not in self.state_names:
                raise PlantError(f"unknown state {k!r} in fix; states: {self.state_names}")
        free_x = [s for s in self.state_names if s not in fix]
        free_u = [s for s in self.input_names if s not in u]
        unknowns = free_x + free_u
        guess = dict(guess or {})
        for k in guess:
            if k not in unknowns:
                raise PlantError(f"guess given for {k!r}, which is not an unknown ({unknowns})")
        u, fix, guess = (self._checked_values(label, v) for label, v in (("u", u), ("fix", fix), ("guess", guess)))
        pv = self.param_vector(p)
        if not unknowns:
            raise PlantError("nothing to solve for: every state and input is fixed")

        z = ca.SX.sym("z", len(unknowns))
        xs = ca.vertcat(*[z[unknowns.index(s)] if s in free_x else fix[s] for s in self.state_names])
        us = ca.vertcat(*[z[unknowns.index(s)] if s in free_u else u[s] for s in self.input_names])
        res = self.ode_function(xs, us, pv)
        fun = ca.Function("res", [z], [res, ca.jacobian(res, z)])
        z0 = np.array([guess.get(n, self._default_guess(n)) for n in unknowns])
        zs = self._solve_steady(fun, z0, unknowns, tol)
        self._warn_if_not_unique(np.asarray(fun(zs)[1], dtype=float), unknowns, zs)
        out = {**fix, **u, **{n: float(v) for n, v in zip(unknowns, zs)}}
        return {n: out[n] for n in (*self.state_names, *self.input_names)}

    def _checked_values(self, label: str, values: Mapping) -> dict[str, float]:
        """``values`` as floats, each a finite number within its variable's bounds."""
        out = {}
        for k, v in values.items():
            if not _is_real(v) or not math.isfinite(v):
                raise PlantError(f"{label} value {k!r} = {short_repr(v)} is not a finite number")
            b = self.bounds.get(k, Bounds())
            if not b.lower <= v <= b.upper:
                raise PlantError(
                    f"{label} value {k!r} = {v:g} is outside its bounds {_fmt_bounds(b)} (plant {self.name!r})"
                )
            out[k] = float(v)
        return out

    def _default_guess(self, name: str) -> float:
        b = self.bounds.get(name, Bounds())
        if math.isfinite(b.lower) and math.isfinite(b.upper):
            return 0.5 * (b.lower + b.upper)
        return 1.0

    def _least_squares(self, fun: ca.Function, z0: np.ndarray, bounds=None):
        from scipy.optimize import least_squares

        method = "lm" if bounds is None and z0.size <= len(self.state_names) else "trf"
        return least_squares(
            lambda v: np.asarray(fun(v)[0]).ravel(), z0, jac=lambda v: np.asarray(fun(v)[1]),
            bounds=(-np.inf, np.inf) if bounds is None else bounds,
            xtol=1e-15, ftol=1e-15, gtol=1e-15, method=method,
        )

    def _solve_steady(self, fun: ca.Function, z0: np.ndarray, unknowns: list, tol: float) -> np.ndarray:
        """Unknowns with ``max |f| <= tol``, searched within their bounds."""
        bnds = [self.bounds.get(n, Bounds()) for n in unknowns]
        lb, ub = np.array([b.lower for b in bnds]), np.array([b.upper for b in bnds])
        bounded = bool(np.any(np.isfinite(lb)) or np.any(np.isfinite(ub)))
        sol = self._least_squares(fun, z0, (lb, ub) if bounded else None)
        resid = float(np.max(np.abs(sol.fun)))
        if np.isfinite(resid) and resid <= tol and np.all((lb <= sol.x) & (sol.x <= ub)):
            return sol.x
        if bounded:  # is there a steady state outside the bounds (or one the bounded search missed)?
            free = self._least_squares(fun, z0)
            if float(np.max(np.abs(free.fun))) <= tol:
                outside = [(n, v, b) for n, v, b in zip(unknowns, free.x, bnds) if not b.lower <= v <= b.upper]
                if not outside:
                    return free.x
                n, v, b = outside[0]
                side = f"below its lower bound {b.lower:g}" if v < b.lower else f"above its upper bound {b.upper:g}"
                raise PlantError(
                    f"the steady state of plant {self.name!r} found from this guess lies outside the bounds: "
                    f"{n!r} = {v:g} is {side} (bounds {_fmt_bounds(b)}); within them max |dx/dt| = {resid:.3g}: "
                    "change the fixed values (u=..., fix=...) or the guess"
                )
        where = " within the bounds" if bounded else ""
        raise PlantError(
            f"no steady state found{where} for plant {self.name!r} (max |dx/dt| = {resid:.3g} > {tol:g}); "
            f"try another guess or fix fewer variables"
        )

    def _warn_if_not_unique(self, J: np.ndarray, unknowns: list, z: np.ndarray) -> None:
        """Warn when ``df/dz`` is rank-deficient at the solution: a family of steady states."""
        if not np.all(np.isfinite(J)):
            return  # not differentiable there (e.g. an empty tank): nothing certain to say
        Js = J * np.maximum(1.0, np.abs(z))  # columns per relative change of each unknown
        n = len(unknowns)
        rank = _rank(Js)
        if rank >= n:
            return
        pins = [name for j, name in enumerate(unknowns) if n > 1 and _rank(np.delete(Js, j, axis=1)) == n - 1]
        hint = f"fixing one of {pins} makes it unique" if pins else "fix more variables"
        warnings.warn(
            f"the steady state of plant {self.name!r} is not unique: the Jacobian of dx/dt with respect "
            f"to the unknowns {unknowns} is singular there (rank {rank} < {n}), so it is one point of a "
            f"family of steady states (the one the search reached from the guess); {hint} "
            "(fix=... for a state, u=... for an input)",
            NonUniqueSteadyStateWarning, stacklevel=3,
        )

    # ------------------------------------------------------------------ pickling
    def serialize_expressions(self, expressions: Sequence[ca.SX]) -> str:
        """``expressions`` of this plant's symbols (and of any others) as CasADi serialized text.

        The text keeps the expressions' graphs node for node, shared subexpressions and the
        plant's symbols included: :meth:`deserialize_expressions` of a copy of this plant (an
        unpickled one) gives them back in terms of that copy's symbols. Objects that hold
        expressions of a plant (a flat system) pickle them this way.

        Parameters
        ----------
        expressions : sequence of casadi.SX
            Expressions of ``x_sym``, ``u_sym``, ``p_sym`` (other symbols travel with them).

        Examples
        --------
        >>> import pickle
        >>> from mfpc_casadi import plants
        >>> tanks = plants.two_tanks()
        >>> text = tanks.serialize_expressions([tanks.x.h1 * tanks.p.k1])
        >>> copy = pickle.loads(pickle.dumps(tanks))
        >>> [e] = copy.deserialize_expressions(text)
        >>> e, bool(ca.depends_on(e, copy.x_sym)), bool(ca.depends_on(e, tanks.x_sym))
        (SX((x_0*p_2)), True, False)
        """
        serializer = ca.StringSerializer()
        serializer.pack([self.x_sym, self.u_sym, self.p_sym, *[ca.SX(e) for e in expressions]])
        return serializer.encode()

    def deserialize_expressions(self, text: str) -> list[ca.SX]:
        """The expressions of :meth:`serialize_expressions` (of this plant or of a copy of it),
        in terms of this plant's ``x_sym``, ``u_sym``, ``p_sym``.

        Parameters
        ----------
        text : str
            What :meth:`serialize_expressions` returned.
        """
        x, u, p, *expressions = ca.StringDeserializer(text).unpack()
        if x.shape != self.x_sym.shape or u.shape != self.u_sym.shape or p.shape != self.p_sym.shape:
            raise PlantError(f"these expressions are of a plant with {x.numel()} states, {u.numel()} inputs and "
                             f"{p.numel()} parameters, not of plant {self.name!r}: deserialize them with their own plant")
        if not expressions:
            return []
        # the same operations on this plant's symbols (a substitution re-applies them, node for node)
        return list(ca.substitute(expressions, [x, u, p], [self.x_sym, self.u_sym, self.p_sym]))

    #: What a pickle of a plant leaves out: the CasADi objects (the expressions travel as CasADi's
    #: serialization, and the functions are derived from them again) and the cache of steppers.
    _REBUILT_ON_UNPICKLING = ("x_sym", "u_sym", "p_sym", "x", "u", "p", "xdot_sym", "ode_function", "_jacobians",
                              "_steppers", "_ode")

    def __getstate__(self) -> dict:
        # The ODE's expressions, not its Python function: a lambda or a local function does not
        # pickle, and the worker needs no import of the module that defined it.
        state = {k: v for k, v in self.__dict__.items() if k not in self._REBUILT_ON_UNPICKLING}
        serializer = ca.StringSerializer()
        serializer.pack([self.x_sym, self.u_sym, self.p_sym, self.xdot_sym])
        state["expressions"] = serializer.encode()
        return state

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        x, u, p, xdot = ca.StringDeserializer(state.pop("expressions")).unpack()
        self.__dict__.update(state)
        self.x_sym, self.u_sym, self.p_sym, self.xdot_sym = x, u, p, xdot
        self.x = Symbols(self.state_names, x)
        self.u = Symbols(self.input_names, u)
        self.p = Symbols(self.param_names, p)
        self._ode = _ExpressionODE(ca.Function("ode", [x, u, p], [xdot]))  # for with_params, with_bounds
        self._derive_functions()

    def __repr__(self) -> str:
        return (
            f"Plant({self.name!r}, states={list(self.state_names)}, inputs={list(self.input_names)}, "
            f"outputs={list(self.output_names)})"
        )


class _ExpressionODE:
    """``ode(x, u, p)`` of an unpickled plant: its ODE's expression graph applied to the symbols
    (a plant's ``with_params`` and ``with_bounds`` rebuild from it); it pickles as CasADi's
    serialization of the graph.

    Parameters
    ----------
    function : casadi.Function
        ``xdot = function(x, u, p)`` of column vectors.

    Examples
    --------
    >>> import pickle
    >>> stiff = Plant("stiff", ["x"], ["u"], {"a": 25.0}, ode=lambda x, u, p: {"x": -p.a * x.x + u.u})
    >>> copy = pickle.loads(pickle.dumps(stiff)).with_params(a=5.0)
    >>> copy.rhs([1.0], [0.0]).tolist()
    [-5.0]
    """

    def __init__(self, function: ca.Function):
        self.function = function

    def __call__(self, x: Symbols, u: Symbols, p: Symbols) -> ca.SX:
        return self.function(x._vector, u._vector, p._vector)


def _state_text(plant: Plant, x) -> str:
    """``h1 = 1.2, h3 = 1e-07``: a state in a message."""
    return ", ".join(f"{n} = {v:.3g}" for n, v in zip(plant.state_names, x))


def spectral_radius_at(plant: Plant, x, u, p=None) -> float:
    """The largest ``|eigenvalue|`` of ``df/dx`` at ``(x, u)`` (NaN where the Jacobian is not finite)."""
    A, _ = plant.jacobians(x, u, p)
    if not np.all(np.isfinite(A)):
        return math.nan
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0


def rk4_needed(plant: Plant, dt: float, x, u, p=None) -> tuple[int, float]:
    """``(needed, rho)``: the fewest RK4 substeps over ``dt`` with ``rho * h <= RK4_STEP_RATIO``
    at ``(x, u)`` (1 where ``rho`` is not finite), and the spectral radius ``rho``."""
    rho = spectral_radius_at(plant, x, u, p)
    return (1 if not math.isfinite(rho) else max(1, math.ceil(rho * dt / RK4_STEP_RATIO - 1e-9))), rho


def rk4_substeps(plant: Plant, dt: float, x, u, p, substeps: int | None, remedy: str, stacklevel: int = 4) -> int:
    """RK4 substeps over ``dt``: ``max(DEFAULT_RK4_SUBSTEPS, needed)`` for ``substeps=None``, else
    ``substeps``, warned (:class:`IntegrationWarning`, with ``remedy``) when too coarse by the rule.

    The one rule of the engine (:func:`~mfpc_casadi.engine.run.choose_integration`) and of
    :meth:`Plant.integrate`.

    Examples
    --------
    >>> stiff = Plant("stiff", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": -25.0 * x.x + u.u})
    >>> rk4_substeps(stiff, 1.0, [1.0], [0.0], None, None, "")
    125
    """
    needed, rho = rk4_needed(plant, dt, x, u, p)
    if substeps is None:
        return max(DEFAULT_RK4_SUBSTEPS, needed)
    substeps = _check_substeps(substeps)
    if needed > substeps:
        warnings.warn(
            f"RK4 with {substeps} substeps of {dt / substeps:g} is too coarse for {plant.name!r} (fastest mode "
            f"{rho:.3g} /time unit at the initial point): use substeps >= {needed}, {remedy}",
            IntegrationWarning, stacklevel=stacklevel)
    return substeps


def describe_integrator_error(err: BaseException) -> str:
    """A CasADi integrator's error in words: its SUNDIALS return code and what it means.

    Examples
    --------
    >>> describe_integrator_error(RuntimeError('... CVode returned "CV_TOO_MUCH_WORK". Consult CVODES documentation.'))
    'CV_TOO_MUCH_WORK: too many internal steps (a finite escape, or a very stiff stretch)'
    """
    text = str(err)
    match = re.search(r'returned "((?:CV|IDA)_([A-Z_]+))"', text)
    if match is None:
        lines = [line for line in text.splitlines() if line.strip() and not line.startswith("Error in Function")]
        return (lines[-1] if lines else text).strip()
    return f"{match.group(1)}: {_SUNDIALS_CODES.get(match.group(2), 'see the SUNDIALS documentation')}"

