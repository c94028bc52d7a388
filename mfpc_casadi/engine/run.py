"""What both engines share: a run's set-up, its log, its checks and its assembly into a :class:`Result`.

:func:`~mfpc_casadi.engine.simulate.simulate` (one run) and
:func:`~mfpc_casadi.engine.batch.simulate_batch` (many runs in one pass) set a run up the same way
(:func:`set_up_run`: validation, the integrator, event tables, noise; :func:`run_control_setup`: what
the controller is told), judge its states the same way (:func:`check_state`: a bound left, a
divergence, with the same status texts), read a controller's command the same way
(:func:`command_vector`) and assemble the same :class:`~mfpc_casadi.engine.result.Result`
(:func:`assemble_result` from a :class:`RunLog`). :class:`BufferedStep` calls a plant's step through
CasADi's zero-copy buffers, the same evaluation as a plain call at a fraction of its cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import casadi as ca
import numpy as np

from mfpc_casadi.controllers.base import Controller, ControlSetup
from mfpc_casadi.core import signals as sig
from mfpc_casadi.core.checks import short_repr
from mfpc_casadi.core.limits import magnitude_limits, plausible_range
from mfpc_casadi.core.plant import MAX_RK4_SUBSTEPS, Plant, describe_integrator_error, rk4_substeps
from mfpc_casadi.core.scenario import InputBias, ParameterStep, Scenario, ScenarioError
from mfpc_casadi.engine.result import Outcome, Result

#: What ``simulate`` does when the controller raises or returns an unusable input.
ON_ERROR = ("raise", "record")


class SimulationError(RuntimeError):
    """The closed loop could not be simulated (e.g. the controller returned a non-finite input).

    ``err.result`` holds the run up to the failure.
    """


def _event_tables(true: Plant, scenario: Scenario, times: np.ndarray):
    """Per-sample parameter vectors and input biases; an event acts from the first sample >= its time."""
    p = np.tile(true.param_vector(), (times.size, 1))
    bias = np.zeros((times.size, len(true.input_names)))
    eps = 1e-9 * scenario.sample_time
    for d in sorted(scenario.disturbances, key=lambda d: d.time):
        on = times >= d.time - eps
        if isinstance(d, ParameterStep):
            p[on, true.param_names.index(d.name)] = d.value
        elif isinstance(d, InputBias):
            bias[on, true.input_names.index(d.name)] += d.value
    return p, bias


def choose_integration(true: Plant, scenario: Scenario, x0, u0, p0) -> tuple[str, int]:
    """``(method, substeps)`` for the run: RK4 fine enough for the fastest mode at the start.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> stiff = mc.Plant("stiff", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": -1000.0 * x.x + u.u})
    >>> sc = mc.Scenario(duration=1.0, sample_time=0.1, x0={"x": 1.0}, u0={"u": 0.0})
    >>> choose_integration(stiff, sc, [1.0], [0.0], None)
    ('cvodes', 0)
    """
    if scenario.integrator != "rk4":
        return scenario.integrator, 0
    substeps = rk4_substeps(true, scenario.sample_time, x0, u0, p0, scenario.substeps,
                            "substeps=None (automatic) or integrator='cvodes'", stacklevel=5)
    if scenario.substeps is None and substeps > MAX_RK4_SUBSTEPS:  # the automatic choice: RK4 is the wrong tool
        return "cvodes", 0
    return "rk4", substeps


def check_seed(seed) -> int:
    if seed is None:
        return int(np.random.SeedSequence().entropy)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ScenarioError(f"seed must be a non-negative integer or None (drawn and recorded), got {seed!r}")
    return int(seed)


@dataclass
class Run:
    """Everything a run needs, fixed before the first sample."""

    plant: Plant
    scenario: Scenario
    seed: int
    step: Callable
    integration: str
    params: np.ndarray
    bias: np.ndarray
    noise: np.ndarray
    setpoints: np.ndarray
    u_bounds: tuple[np.ndarray, np.ndarray]
    plausible: tuple[np.ndarray, np.ndarray]
    x0: np.ndarray
    u0: np.ndarray
    watch: tuple[np.ndarray, np.ndarray]  # no bound left, no divergence (:func:`_watch_range`)
    bound_range: tuple[np.ndarray, np.ndarray]  # no bound left (:func:`_bound_range`)
    method: str = "rk4"
    substeps: int = 1


def run_noise(plant: Plant, scenario: Scenario, seed: int) -> np.ndarray:
    """The run's measurement noise, ``(n_samples + 1, n_outputs)``, drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    return rng.standard_normal((scenario.n_samples + 1, len(plant.output_names))) * scenario.noise_vector(plant)


def set_up_run(plant: Plant, scenario: Scenario, seed, build_step: bool = True) -> Run:
    """Everything a run needs; ``build_step=False`` leaves ``step`` None (the batched engine maps
    one stepper over many runs, :mod:`mfpc_casadi.engine.batch`)."""
    scenario.validate(plant)
    seed = check_seed(seed)
    true = scenario.true_plant or plant
    times = scenario.times
    u_lo, u_hi = plant.bounds_array("input")
    params, bias = _event_tables(true, scenario, times)
    x0 = true.state_vector(scenario.x0)
    u0 = np.clip(plant.input_vector(scenario.u0), u_lo, u_hi)
    method, substeps = choose_integration(true, scenario, x0, u0, params[0])
    step = None
    if build_step:
        step = true.stepper(scenario.sample_time, method=method, substeps=max(substeps, 1))
        if method == "rk4":  # CVODES/IDAS report a failure by raising, which only a plain call does
            step = BufferedStep(step, len(true.state_names), len(true.input_names), len(true.param_names))
    noise = run_noise(plant, scenario, seed)
    x_lo, x_hi = true.bounds_array("state")
    limit = magnitude_limits(x_lo, x_hi, x0)
    given = scenario.divergence_limits(true)
    if given is not None:
        limit = np.where(np.isnan(given), limit, given)
    # A run may start outside the bounds on purpose (a recovery test): the range then covers x0.
    plausible = plausible_range(np.fmin(x_lo, x0), np.fmax(x_hi, x0), limit)
    bound_range = _bound_range(x_lo, x_hi, x0)
    return Run(
        plant=plant, scenario=scenario, seed=seed, step=step,
        integration=f"rk4, {substeps} substeps" if method == "rk4" else method,
        params=params, bias=bias, noise=noise, setpoints=scenario.setpoint_vector(plant, times),
        u_bounds=(u_lo, u_hi), plausible=plausible, x0=x0, u0=u0, method=method, substeps=max(substeps, 1),
        watch=_watch_range(bound_range, plausible), bound_range=bound_range,
    )


def run_control_setup(run: Run) -> ControlSetup:
    """What the controller is told before the run (:class:`ControlSetup`)."""
    plant, scenario = run.plant, run.scenario
    return ControlSetup(
        model=plant, sample_time=scenario.sample_time, control_period=scenario.control_period,
        x0=run.x0.copy(), u0=run.u0.copy(), input_lower=run.u_bounds[0], input_upper=run.u_bounds[1],
        setpoint_preview=scenario.setpoint_preview(plant),
    )


class RunLog:
    """The arrays a run fills, sample by sample."""

    def __init__(self, n: int, nx: int, nu: int, ny: int):
        self.x = np.full((n + 1, nx), np.nan)
        self.u = np.full((n + 1, nu), np.nan)
        self.u_requested = np.full((n + 1, nu), np.nan)
        self.y_meas = np.full((n + 1, ny), np.nan)
        self.signals: dict[str, np.ndarray] = {}
        self.step_times: list[float] = []
        self.n = n

    @classmethod
    def of(cls, x, u, u_requested, y_meas, signals: dict, step_times) -> "RunLog":
        """A log holding given arrays (the batched engine's slice of one run)."""
        log = cls.__new__(cls)
        log.x, log.u, log.u_requested, log.y_meas = x, u, u_requested, y_meas
        log.signals, log.step_times, log.n = signals, step_times, x.shape[0] - 1
        return log

    def record_signals(self, k: int, values: dict) -> None:
        signals = self.signals
        for name, value in values.items():
            if name not in signals:
                signals[name] = np.full(self.n + 1, np.nan)
            signals[name][k] = value

    def close(self, k: int, u_applied: np.ndarray, u_requested: np.ndarray) -> None:
        """The last instant ``k`` with data: the held input and the last signals carry to it."""
        self.u[k], self.u_requested[k] = u_applied, u_requested
        health = set(sig.SOLVER_HEALTH)
        for name, values in self.signals.items():
            if k > 0 and name not in health:  # no controller call at the last instant
                values[k] = values[k - 1]


#: Roundoff a bound allows, relative to ``max(1, |bound|)``: a level at -1e-15 has not left 0.
BOUND_TOL = 1e-9


def _bound_range(x_lo: np.ndarray, x_hi: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per state, the range outside which it has left a bound (beyond :data:`BOUND_TOL`).

    A side that ``x0`` already violates (a recovery test) is not watched (infinite)."""
    lo = np.where(x0 >= x_lo, x_lo - BOUND_TOL * np.maximum(1.0, np.abs(x_lo)), -np.inf)
    hi = np.where(x0 <= x_hi, x_hi + BOUND_TOL * np.maximum(1.0, np.abs(x_hi)), np.inf)
    return lo, hi


def _watch_range(bound_range, plausible) -> tuple[np.ndarray, np.ndarray]:
    """The range inside which a state has neither left a bound nor diverged: the bound range
    clipped to the plausible range (the loop's fast path checks only this range)."""
    return np.maximum(bound_range[0], plausible[0]), np.minimum(bound_range[1], plausible[1])


@dataclass(frozen=True)
class BoundExit:
    """The first true state of a run to leave its bounds (recorded; it does not end the run).

    Attributes
    ----------
    t : float
        The first sample instant at which the state was outside its bounds (in a step that
        ended non-finite, the instant inside it where a fine march found it outside).
    state : str
        Which state.
    value : float
        Its value then.
    bound : float
        The bound it left.
    side : {"lower", "upper"}
        Which bound.

    Examples
    --------
    >>> BoundExit(t=205.3, state="h3", value=-1.2e-05, bound=0.0, side="lower").describe()
    'state h3 = -1.2e-05 fell below its lower bound 0 at t = 205.3'
    >>> BoundExit(t=11.1, state="h1", value=10.0000213, bound=10.0, side="upper").describe()
    'state h1 = 10.0000213 rose above its upper bound 10 at t = 11.1'
    """

    t: float
    state: str
    value: float
    bound: float
    side: str

    def describe(self, same_instant: bool = False) -> str:
        """``state h3 = -1.2e-05 fell below its lower bound 0 at t = 205.3`` (no time if ``same_instant``)."""
        verb = "fell below its lower" if self.side == "lower" else "rose above its upper"
        when = "" if same_instant else f" at t = {self.t:g}"
        # as few digits as show the value beyond its bound (10.0000213, not 10, for a bound of 10)
        value = next(text for text in (f"{self.value:.{d}g}" for d in (3, 6, 10, 17)) if float(text) != self.bound)
        return f"state {self.state} = {value} {verb} bound {self.bound:g}{when}"


def _bound_exit(run: Run, x: np.ndarray, t: float) -> BoundExit | None:
    """The first state of ``x`` that has left its bounds at ``t`` (a finite value), or None."""
    lo, hi = run.bound_range
    with np.errstate(invalid="ignore"):
        below, above = x < lo, x > hi
    out = np.flatnonzero(below | above)
    if not out.size:
        return None
    i = int(out[0])
    x_lo, x_hi = (run.scenario.true_plant or run.plant).bounds_array("state")
    side, bound = ("lower", x_lo[i]) if below[i] else ("upper", x_hi[i])
    return BoundExit(t=t, state=run.plant.state_names[i], value=float(x[i]), bound=float(bound), side=side)


def check_state(run: Run, x: np.ndarray, t: float, first: BoundExit | None,
                 start: tuple | None = None) -> tuple[BoundExit | None, str | None]:
    """The run's first bound exit (``first``, or one found in ``x`` at ``t``) and why ``x`` ends
    the run (None if it does not); shared by both engines so their status texts agree.

    ``start``, ``(x, u, p, t)`` where the step began, lets a state that went non-finite within
    one step be traced inside it (``_inside_the_step``)."""
    lo, hi = run.watch
    if ((x >= lo) & (x <= hi)).all():  # the usual case, fast (NaN fails it)
        return first, None
    if first is None:
        first = _bound_exit(run, x, t)
    why = _implausible(run, x, t, first)
    if why is not None and start is not None and not np.isfinite(x).all():
        return _inside_the_step(run, x, t, first, start)
    return first, why


#: How near a bound (relative to ``max(1, span)``) a state "sits at" it, just before a NaN.
AT_BOUND_TOL = 1e-6


def _inside_the_step(run: Run, x: np.ndarray, t: float, first: BoundExit | None, start: tuple):
    """A step that ended non-finite, marched finely (once per run, :meth:`Plant.march_to_nonfinite`):
    a bound left inside it becomes the culprit (unless one was left before the step); else a
    state sitting at a bound just before (a tank at 1e-11 above its floor, the argument of an
    unsafe square root) is named first. The reason ends with the last finite state."""
    x_prev, u, p, t_prev = start
    true = run.scenario.true_plant or run.plant
    t_last, x_last, x_bad = true.march_to_nonfinite(x_prev, u, p, t - t_prev)
    if x_bad is None:  # the fine march stays finite: nothing more to say
        return first, _implausible(run, x, t, first)
    if first is None or first.t == t:
        first = _bound_exit(run, x_last, t_prev + t_last) or first
    x_lo, x_hi = true.bounds_array("state")
    span = np.where(np.isfinite(x_hi - x_lo), x_hi - x_lo, 0.0)
    with np.errstate(invalid="ignore"):
        near = np.fmin(np.abs(x_last - x_lo), np.abs(x_hi - x_last)) <= AT_BOUND_TOL * np.maximum(1.0, span)
    at = np.flatnonzero(near & ~np.isfinite(x_bad))
    why = _implausible(run, x, t, first, prefer=int(at[0]) if at.size else -1)
    last = ", ".join(f"{n} = {v:.3g}" + (" (at its bound)" if near[j] else "")
                     for j, (n, v) in enumerate(zip(true.state_names, x_last)))
    return first, f"{why}; last finite at t = {t_prev + t_last:g}: {last}"


def _implausible(run: Run, x: np.ndarray, t: float, first: BoundExit | None = None, prefer: int = -1) -> str | None:
    """Why ``x`` ends the run at ``t`` (non-finite or outside its plausible range), or None.

    The reason starts with the run's first bound exit ``first`` when there was one. Among the
    states that end the run, it names the one that left its bounds first, else the state
    ``prefer`` (one at its bound before a NaN), else a finite value out of range before a
    non-finite one (NaN spreads from the state that went wrong).
    """
    lo, hi = run.plausible
    names = run.plant.state_names
    bad = ~((x >= lo) & (x <= hi))  # NaN is bad too
    if not bad.any():
        return None
    culprit = names.index(first.state) if first is not None else prefer
    finite = np.flatnonzero(bad & np.isfinite(x))
    i = culprit if culprit >= 0 and bad[culprit] else int(finite[0] if finite.size else np.flatnonzero(bad)[0])
    if not math.isfinite(x[i]):
        end = f"state {names[i]} = {x[i]}"
    else:
        end = f"state {names[i]} = {x[i]:.6g} left its plausible range [{lo[i]:.6g}, {hi[i]:.6g}]"
    others = [names[j] for j in np.flatnonzero(bad) if j != i]
    if others:
        end += f" (also {', '.join(others)})"
    if first is None or (first.state == names[i] and first.t == t):
        return end
    if first.t == t:
        return f"{first.describe(same_instant=True)}, and {end}"
    return f"{first.describe()}, then {end}"


def controller_failure(controller, err: BaseException, t: float) -> Outcome:
    """The outcome of a run whose controller raised ``err`` at ``t``."""
    return Outcome(failed_at=t, reason=f"{type(err).__name__} in {controller.name}: {err}", end_time=t)


def integration_failure(run: Run, t: float, t_next: float, err: BaseException, x, u, p) -> Outcome:
    """The outcome of a run whose integrator gave up on ``[t, t_next]`` from ``x`` (input ``u``,
    parameters ``p``): the integrator's reason and where a state stopped being finite."""
    true = run.scenario.true_plant or run.plant
    why = (f"the integrator ({run.integration}) failed on [{t:g}, {t_next:g}]: {describe_integrator_error(err)}; "
           f"{true.locate_blow_up(x, u, p, t_next - t, t0=t)}")
    return Outcome(diverged_at=t, reason=why, end_time=t)


def command_vector(controller: Controller, command, inputs: Sequence[str], t: float) -> tuple[np.ndarray | None, str]:
    """The controller's command as a vector, or None and the reason it is unusable."""
    nu = len(inputs)
    if not isinstance(command, np.ndarray) and isinstance(command, (Mapping, str, bytes)):  # numpy would read
        # "0.5" as 0.5, a dict as an object (the array test first: the ABC test costs a microsecond)
        return None, _unusable(controller, command, inputs)
    try:
        command = np.asarray(command, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return None, _unusable(controller, command, inputs)
    if command.size != nu:
        return None, f"{controller.name} returned {command.size} inputs, the plant has {nu} {list(inputs)}"
    if not np.all(np.isfinite(command)):
        return None, f"{controller.name} returned a non-finite input {command.tolist()} at t = {t:g}"
    return command, ""


def _unusable(controller: Controller, command, inputs: Sequence[str]) -> str:
    """Why a command that is not an array of numbers cannot be applied (off the fast path)."""
    expected = f"step() must return an array of the {len(inputs)} inputs {list(inputs)} (in that order), or None to hold"
    if isinstance(command, Mapping):
        return f"{controller.name} returned a dict {short_repr(command)}; {expected}"
    if isinstance(command, (str, bytes)):
        return f"{controller.name} returned {short_repr(command)} ({type(command).__name__}); {expected}"
    return f"{controller.name} returned {short_repr(command)}, not numbers; {expected}"


def signal_problem(controller: Controller, values) -> str:
    """Why the controller's ``signals`` cannot be logged (each must be one number), or ""."""
    if not isinstance(values, Mapping):
        return f"{controller.name}.signals is {short_repr(values)}; it must be a dict of signal name -> number"
    for name, value in values.items():
        if isinstance(value, (str, bytes)) or np.ndim(value) != 0:
            return (f"{controller.name} logged signal {name!r} = {short_repr(value)}; a signal is one number per "
                    "sample (log the components of a vector as separate signals, e.g. 'name[0]')")
        try:
            float(value)
        except (TypeError, ValueError):
            return f"{controller.name} logged signal {name!r} = {short_repr(value)}, not a number"
    return ""


def assemble_result(run: Run, controller: Controller, log: RunLog, outcome: Outcome) -> Result:
    plant, sc = run.plant, run.scenario
    true = sc.true_plant or plant
    events = tuple((float(d.time), f"{d.name} {'=' if isinstance(d, ParameterStep) else '+='} {d.value:g}")
                   for d in sc.disturbances)
    return Result(
        t=sc.times, x=log.x, u=log.u, y_true=log.x[:, plant.output_indices], y_meas=log.y_meas,
        setpoints=run.setpoints, state_names=plant.state_names, input_names=plant.input_names,
        output_names=plant.output_names, signals=log.signals, step_times=np.array(log.step_times),
        state_bounds=true.bounds_array("state"), input_bounds=run.u_bounds,
        plant_name=plant.name, controller_name=controller.name, scenario_name=sc.name,
        units=dict(plant.units), outcome=outcome, knowledge=controller.knowledge,
        u_requested=log.u_requested, seed=run.seed, events=events, integration=run.integration,
    )




class BufferedStep:
    """A plant step ``x_next = step(x, u, p)`` called through CasADi's zero-copy buffers.

    The step's inputs and output live in numpy arrays bound once to the function's buffer, so a
    call copies the values in, evaluates and copies the result out: the same evaluation as
    ``step(x, u, p)`` (the same numbers, bit for bit) without its conversions to and from ``DM``
    (a two-tank RK4 step: about 5 µs instead of 90). With ``size`` the arrays are ``(size, n)``:
    row ``b`` is column ``b`` of CasADi's column-major ``(n, size)`` matrix, a mapped step's run ``b``.

    Parameters
    ----------
    function : casadi.Function
        The step, inputs ``(x, u, p)`` and one output (:meth:`~mfpc_casadi.core.plant.Plant.stepper`);
        an RK4 step (a CVODES/IDAS step reports failure by raising, which only a plain call does).
    n_states, n_inputs, n_params : int
        The plant's sizes.
    size : int, optional
        The runs of a mapped step (``stepper(..., batch=size)``); None: one run, 1-D arrays.

    Examples
    --------
    >>> import numpy as np
    >>> from mfpc_casadi import plants
    >>> tanks = plants.two_tanks()
    >>> f = tanks.stepper(0.1, "rk4", 10)
    >>> step = BufferedStep(f, 2, 1, len(tanks.param_names))
    >>> x, u, p = np.array([3.0, 3.0]), np.array([0.9]), tanks.param_vector()
    >>> bool(np.array_equal(step(x, u, p), np.asarray(f(x, u, p)).reshape(-1)))
    True
    """

    def __init__(self, function: ca.Function, n_states: int, n_inputs: int, n_params: int, size: int | None = None):
        self.function = function
        shape = (lambda n: (n,)) if size is None else (lambda n: (size, n))
        self._x, self._u, self._p = (np.zeros(shape(n)) for n in (n_states, n_inputs, n_params))
        self._out = np.zeros(shape(n_states))
        self._buffer, self._call = function.buffer()  # the buffer keeps views of the arrays: keep them
        for i, array in enumerate((self._x, self._u, self._p)):
            self._buffer.set_arg(i, memoryview(array))
        self._buffer.set_res(0, memoryview(self._out))

    def __call__(self, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The next state(s), a new array.

        Parameters
        ----------
        x : numpy.ndarray
            The state(s) at the start of the step.
        u : numpy.ndarray
            The input(s) held over the step.
        p : numpy.ndarray
            The parameters.
        """
        self._x[...] = x
        self._u[...] = u
        self._p[...] = p
        self._call()
        return self._out.copy()


def usable_command(command, n_inputs: int) -> bool:
    """Whether ``command`` is, as it is, a usable input: a float64 vector of ``n_inputs`` finite
    values (what the built-in controllers return). Anything else goes through :func:`command_vector`.

    Parameters
    ----------
    command : object
        What a controller's ``step`` returned (not None).
    n_inputs : int
        The plant's inputs.

    Examples
    --------
    >>> import numpy as np
    >>> usable_command(np.array([0.5]), 1), usable_command(np.array([np.nan]), 1), usable_command([0.5], 1)
    (True, False, False)
    """
    if type(command) is not np.ndarray or command.shape != (n_inputs,) or command.dtype != np.float64:
        return False
    # x * 0 is 0 for a finite x and NaN for an infinite or NaN one: a dot product checks them all at once
    return math.isfinite(command.dot(np.zeros(n_inputs)))


def saturate(u: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """``u`` saturated to ``[lower, upper]``, exactly as ``np.clip(u, lower, upper)`` (a tie gives
    the bound, a NaN stays NaN), without ``np.clip``'s Python overhead (a few microseconds a call).

    Parameters
    ----------
    u : numpy.ndarray
        The input(s).
    lower, upper : numpy.ndarray
        The bounds (broadcast against ``u``).

    Examples
    --------
    >>> import numpy as np
    >>> saturate(np.array([-1.0, 0.5, 2.0]), np.zeros(3), np.ones(3))
    array([0. , 0.5, 1. ])
    """
    # on a tie (0.0 and -0.0) np.maximum/np.minimum return their second argument, as np.clip
    # returns the bound: the bounds second (tests/engine/test_simulate.py checks the signed zeros)
    return np.minimum(np.maximum(u, lower), upper)

