"""Symbolic plants: one CasADi definition feeds simulation, steady states and linearization.

A :class:`Plant` is written once as a Python function of CasADi symbols. Everything else in
the toolkit (closed-loop simulation, flatness maps, homeostat coefficients, NMPC, linear MPC)
derives from that single definition, so no derivative is ever written by hand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import casadi as ca
import numpy as np

ArrayLike = "Mapping[str, float] | Sequence[float] | np.ndarray"


class PlantError(ValueError):
    """A plant definition or a value given to a plant is not usable."""


class Symbols:
    """Namespace of named CasADi symbols: ``x.c`` and ``x["c"]`` are the same symbol."""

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
    """Lower and upper bound of one variable (``-inf``/``inf`` when unbounded)."""

    lower: float = -math.inf
    upper: float = math.inf

    def __post_init__(self):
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
        self._ode = ode
        self.bounds: dict[str, Bounds] = {}
        for var, b in (bounds or {}).items():
            if var not in self.state_names and var not in self.input_names:
                raise PlantError(f"bound given for {var!r}, which is neither a state nor an input")
            self.bounds[var] = Bounds(float(b[0]), float(b[1]))

        self.x_sym = ca.SX.sym("x", len(self.state_names))
        self.u_sym = ca.SX.sym("u", len(self.input_names))
        self.p_sym = ca.SX.sym("p", len(self.param_names))
        self.x = Symbols(self.state_names, self.x_sym)
        self.u = Symbols(self.input_names, self.u_sym)
        self.p = Symbols(self.param_names, self.p_sym)
        self.xdot_sym = self._build_ode()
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
        try:
            rhs = self._ode(self.x, self.u, self.p)
        except (AttributeError, KeyError) as err:
            raise PlantError(f"plant {self.name!r}: the ODE uses an unknown name: {err}") from None
        if isinstance(rhs, Mapping):
            missing = [s for s in self.state_names if s not in rhs]
            extra = [s for s in rhs if s not in self.state_names]
            if missing:
                raise PlantError(f"plant {self.name!r}: the ODE gives no derivative for state(s) {missing}")
            if extra:
                raise PlantError(f"plant {self.name!r}: the ODE names unknown state(s) {extra}")
            rhs = [rhs[s] for s in self.state_names]
        rhs = list(rhs)
        if len(rhs) != len(self.state_names):
            raise PlantError(
                f"plant {self.name!r}: the ODE returns {len(rhs)} derivatives for "
                f"{len(self.state_names)} states"
            )
        expr = ca.vertcat(*[ca.SX(e) if not isinstance(e, ca.SX) else e for e in rhs])
        if expr.shape != (len(self.state_names), 1):
            raise PlantError(f"plant {self.name!r}: each derivative must be a scalar expression")
        return expr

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

    def stepper(self, dt: float, method: str = "rk4", substeps: int = 10) -> ca.Function:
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
            RK4 substeps per ``dt``.
        """
        if not (dt > 0 and math.isfinite(dt)):
            raise PlantError(f"step length must be positive and finite, got {dt}")
        key = (float(dt), method, int(substeps))
        if key in self._steppers:
            return self._steppers[key]
        x, u, p = self.x_sym, self.u_sym, self.p_sym
        if method == "rk4":
            if substeps < 1:
                raise PlantError("substeps must be at least 1")
            h = dt / substeps
            xk = ca.SX.sym("xk", x.shape[0])
            f = self.ode_function
            k1 = f(xk, u, p)
            k2 = f(xk + h / 2 * k1, u, p)
            k3 = f(xk + h / 2 * k2, u, p)
            k4 = f(xk + h * k3, u, p)
            one = ca.Function("rk4_substep", [xk, u, p], [xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
            xs = x
            for _ in range(int(substeps)):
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

    def integrate(self, x0, u, dt: float, p=None, method: str = "cvodes", substeps: int = 10) -> np.ndarray:
        """The state after ``dt`` with the input held constant (zero-order hold).

        Examples
        --------
        >>> from mfpc_casadi import plants
        >>> tanks = plants.two_tanks()
        >>> x1 = tanks.integrate({"h1": 1.0, "h2": 1.0}, {"u": 0.6}, dt=0.1)
        """
        step = self.stepper(dt, method, substeps)
        out = step(self.state_vector(x0), self.input_vector(u), self.param_vector(p))
        return np.asarray(out, dtype=float).reshape(-1)

    def jacobians(self, x, u, p=None) -> tuple[np.ndarray, np.ndarray]:
        """``(df/dx, df/du)`` at ``(x, u)``, from CasADi's symbolic derivatives."""
        A, B = self._jacobians(self.state_vector(x), self.input_vector(u), self.param_vector(p))
        return np.asarray(A, dtype=float), np.asarray(B, dtype=float)

    def linearize(self, x, u, p=None):
        """The continuous-time linearization at ``(x, u)`` as a python-control ``StateSpace``.

        The outputs are the measured outputs, with named signals. ``(x, u)`` need not be a
        steady state; use :meth:`steady_state` to find one.

        Examples
        --------
        >>> import control
        >>> from mfpc_casadi import plants
        >>> cstr = plants.cstr()
        >>> op = cstr.steady_state(u={"Tc": 300, "F": 0.1}, fix={"h": 0.659})
        >>> sysd = control.c2d(cstr.linearize(op, {"Tc": 300, "F": 0.1}), 1.0)
        """
        import control

        A, B = self.jacobians(x, u, p)
        C = np.zeros((len(self.output_names), len(self.state_names)))
        for row, idx in enumerate(self.output_indices):
            C[row, idx] = 1.0
        D = np.zeros((len(self.output_names), len(self.input_names)))
        return control.ss(
            A, B, C, D, states=list(self.state_names), inputs=list(self.input_names),
            outputs=list(self.output_names), name=f"{self.name}_lin",
        )

    def steady_state(self, u=None, fix=None, guess=None, p=None, tol: float = 1e-9) -> dict[str, float]:
        """A steady state ``f(x, u, p) = 0``.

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
            When no point with ``max |f| <= tol`` is found (the residual is in the message).

        Examples
        --------
        >>> from mfpc_casadi import plants
        >>> ss = plants.cstr().steady_state(u={"Tc": 300, "F": 0.1}, fix={"h": 0.659})
        >>> round(ss["c"], 5), round(ss["T"], 4)
        (0.87783, 324.4966)
        """
        from scipy.optimize import least_squares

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
        pv = self.param_vector(p)
        if not unknowns:
            raise PlantError("nothing to solve for: every state and input is fixed")

        def default_guess(name):
            b = self.bounds.get(name, Bounds())
            if math.isfinite(b.lower) and math.isfinite(b.upper):
                return 0.5 * (b.lower + b.upper)
            return 1.0

        z = ca.SX.sym("z", len(unknowns))
        xs = ca.vertcat(*[z[unknowns.index(s)] if s in free_x else float(fix[s]) for s in self.state_names])
        us = ca.vertcat(*[z[unknowns.index(s)] if s in free_u else float(u[s]) for s in self.input_names])
        res = self.ode_function(xs, us, pv)
        fun = ca.Function("res", [z], [res, ca.jacobian(res, z)])
        z0 = np.array([float(guess.get(n, default_guess(n))) for n in unknowns])
        sol = least_squares(
            lambda v: np.asarray(fun(v)[0]).ravel(),
            z0, jac=lambda v: np.asarray(fun(v)[1]),
            xtol=1e-15, ftol=1e-15, gtol=1e-15, method="lm" if len(unknowns) <= len(self.state_names) else "trf",
        )
        resid = float(np.max(np.abs(sol.fun)))
        if not np.isfinite(resid) or resid > tol:
            raise PlantError(
                f"no steady state found for plant {self.name!r} (max |dx/dt| = {resid:.3g} > {tol:g}); "
                f"try another guess or fix fewer variables"
            )
        out = {**{k: float(v) for k, v in fix.items()}, **{k: float(v) for k, v in u.items()}}
        out.update({n: float(v) for n, v in zip(unknowns, sol.x)})
        return {n: out[n] for n in (*self.state_names, *self.input_names)}

    def __reduce__(self):
        # Rebuild from the definition (CasADi objects are re-derived), so plants whose ODE is a
        # module-level function can be sent to worker processes (simulate_many).
        return (Plant, (
            self.name, self.state_names, self.input_names, self.params, self._ode, self.output_names,
            self.units, {k: (b.lower, b.upper) for k, b in self.bounds.items()}, self.description,
        ))

    def __repr__(self) -> str:
        return (
            f"Plant({self.name!r}, states={list(self.state_names)}, inputs={list(self.input_names)}, "
            f"outputs={list(self.output_names)})"
        )
