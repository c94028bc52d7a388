"""The closed-loop engine: one plant, one controller, one scenario -> a :class:`Result`.

A run is set up (:func:`_set_up`: validation, the integrator, event tables, noise), looped
(:func:`_loop`: measure, control, integrate, check) and assembled (:func:`_assemble`). It
ends in one of three ways, recorded in ``result.outcome``:

- it completes;
- it **diverges**: a true state becomes non-finite or leaves its plausible range (its bounds
  widened by their span, or a magnitude limit; :mod:`mfpc_casadi.core.limits`), or the integrator
  fails; the run stops there and the result holds everything up to that instant. A state
  that leaves its *bounds* (a level below 0) does not end the run, but the first to do so is
  recorded, and the reason of a later divergence starts with it (the culprit is often not
  the state that went NaN: ``state h3 = -1.2e-05 fell below its lower bound 0 at t = 205.3,
  then state h1 = nan``); ``diverged_at`` stays the instant the run ended;
- it **fails**: the controller raises or returns an unusable input. With ``on_error="raise"``
  (default) the exception propagates with the partial result attached as ``err.result``;
  with ``on_error="record"`` the partial result is returned with ``outcome.failed_at`` set.

Ctrl-C always stops a run (``KeyboardInterrupt`` propagates, with ``err.result`` attached),
even inside CasADi, which would otherwise swallow it (:mod:`mfpc_casadi.core.interrupts`).
"""

from __future__ import annotations

import math
import time
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np

from mfpc_casadi.controllers.base import Controller, ControlSetup, Observation
from mfpc_casadi.core import signals as sig
from mfpc_casadi.core.interrupts import interrupt_guard, raise_if_interrupted
from mfpc_casadi.core.limits import magnitude_limits, plausible_range
from mfpc_casadi.core.plant import (DEFAULT_RK4_SUBSTEPS, MAX_RK4_SUBSTEPS, RK4_STEP_RATIO,  # noqa: F401
                                    IntegrationWarning, Plant, _short, describe_integrator_error, rk4_substeps,
                                    spectral_radius_at)
from mfpc_casadi.core.scenario import InputBias, ParameterStep, Scenario, ScenarioError
from mfpc_casadi.engine.chattering import warn_if_chattering
from mfpc_casadi.engine.oscillation import warn_if_oscillating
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


def _check_seed(seed) -> int:
    if seed is None:
        return int(np.random.SeedSequence().entropy)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ScenarioError(f"seed must be a non-negative integer or None (drawn and recorded), got {seed!r}")
    return int(seed)


@dataclass
class _Run:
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


def _noise(plant: Plant, scenario: Scenario, seed: int) -> np.ndarray:
    """The run's measurement noise, ``(n_samples + 1, n_outputs)``, drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    return rng.standard_normal((scenario.n_samples + 1, len(plant.output_names))) * scenario.noise_vector(plant)


def _set_up(plant: Plant, scenario: Scenario, seed, build_step: bool = True) -> _Run:
    """Everything a run needs; ``build_step=False`` leaves ``step`` None (the batched engine maps
    one stepper over many runs, :mod:`mfpc_casadi.engine.batch`)."""
    scenario.validate(plant)
    seed = _check_seed(seed)
    true = scenario.true_plant or plant
    times = scenario.times
    u_lo, u_hi = plant.bounds_array("input")
    params, bias = _event_tables(true, scenario, times)
    x0 = true.state_vector(scenario.x0)
    u0 = np.clip(plant.input_vector(scenario.u0), u_lo, u_hi)
    method, substeps = choose_integration(true, scenario, x0, u0, params[0])
    step = true.stepper(scenario.sample_time, method=method, substeps=max(substeps, 1)) if build_step else None
    noise = _noise(plant, scenario, seed)
    x_lo, x_hi = true.bounds_array("state")
    limit = magnitude_limits(x_lo, x_hi, x0)
    given = scenario.divergence_limits(true)
    if given is not None:
        limit = np.where(np.isnan(given), limit, given)
    # A run may start outside the bounds on purpose (a recovery test): the range then covers x0.
    plausible = plausible_range(np.fmin(x_lo, x0), np.fmax(x_hi, x0), limit)
    bound_range = _bound_range(x_lo, x_hi, x0)
    return _Run(
        plant=plant, scenario=scenario, seed=seed, step=step,
        integration=f"rk4, {substeps} substeps" if method == "rk4" else method,
        params=params, bias=bias, noise=noise, setpoints=scenario.setpoint_vector(plant, times),
        u_bounds=(u_lo, u_hi), plausible=plausible, x0=x0, u0=u0, method=method, substeps=max(substeps, 1),
        watch=_watch_range(bound_range, plausible), bound_range=bound_range,
    )


def _control_setup(run: _Run) -> ControlSetup:
    """What the controller is told before the run (:class:`ControlSetup`)."""
    plant, scenario = run.plant, run.scenario
    return ControlSetup(
        model=plant, sample_time=scenario.sample_time, control_period=scenario.control_period,
        x0=run.x0.copy(), u0=run.u0.copy(), input_lower=run.u_bounds[0], input_upper=run.u_bounds[1],
        setpoint_preview=scenario.setpoint_preview(plant),
    )


def control_setup(plant: Plant, scenario: Scenario) -> ControlSetup:
    """What a controller is told at ``reset`` in a run of ``scenario`` on ``plant`` (validated).

    Parameters
    ----------
    plant : Plant
        The controller's model.
    scenario : Scenario
        The run's scenario.

    Examples
    --------
    >>> from mfpc_casadi import plants
    >>> setup = control_setup(plants.two_tanks(), plants.two_tanks_scenario(duration=10.0))
    >>> setup.sample_time, setup.control_period
    (0.1, 0.1)
    """
    return _control_setup(_set_up(plant, scenario, 0, build_step=False))


class _Log:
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
    def of(cls, x, u, u_requested, y_meas, signals: dict, step_times) -> "_Log":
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


def _bound_exit(run: _Run, x: np.ndarray, t: float) -> BoundExit | None:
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


def _check_state(run: _Run, x: np.ndarray, t: float, first: BoundExit | None,
                 start: tuple | None = None) -> tuple[BoundExit | None, str | None]:
    """The run's first bound exit (``first``, or one found in ``x`` at ``t``) and why ``x`` ends
    the run (None if it does not); shared by both engines so their status texts agree.

    ``start``, ``(x, u, p, t)`` where the step began, lets a state that went non-finite within
    one step be traced inside it (:func:`_inside_the_step`)."""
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


def _inside_the_step(run: _Run, x: np.ndarray, t: float, first: BoundExit | None, start: tuple):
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


def _implausible(run: _Run, x: np.ndarray, t: float, first: BoundExit | None = None, prefer: int = -1) -> str | None:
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


def _controller_failure(controller, err: BaseException, t: float) -> Outcome:
    """The outcome of a run whose controller raised ``err`` at ``t``."""
    return Outcome(failed_at=t, reason=f"{type(err).__name__} in {controller.name}: {err}", end_time=t)


def _integration_failure(run: _Run, t: float, t_next: float, err: BaseException, x, u, p) -> Outcome:
    """The outcome of a run whose integrator gave up on ``[t, t_next]`` from ``x`` (input ``u``,
    parameters ``p``): the integrator's reason and where a state stopped being finite."""
    true = run.scenario.true_plant or run.plant
    why = (f"the integrator ({run.integration}) failed on [{t:g}, {t_next:g}]: {describe_integrator_error(err)}; "
           f"{true.locate_blow_up(x, u, p, t_next - t, t0=t)}")
    return Outcome(diverged_at=t, reason=why, end_time=t)


def _command(controller: Controller, command, inputs: Sequence[str], t: float) -> tuple[np.ndarray | None, str]:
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
        return f"{controller.name} returned a dict {_short(command)}; {expected}"
    if isinstance(command, (str, bytes)):
        return f"{controller.name} returned {_short(command)} ({type(command).__name__}); {expected}"
    return f"{controller.name} returned {_short(command)}, not numbers; {expected}"


def _signal_problem(controller: Controller, values) -> str:
    """Why the controller's ``signals`` cannot be logged (each must be one number), or ""."""
    if not isinstance(values, Mapping):
        return f"{controller.name}.signals is {_short(values)}; it must be a dict of signal name -> number"
    for name, value in values.items():
        if isinstance(value, (str, bytes)) or np.ndim(value) != 0:
            return (f"{controller.name} logged signal {name!r} = {_short(value)}; a signal is one number per "
                    "sample (log the components of a vector as separate signals, e.g. 'name[0]')")
        try:
            float(value)
        except (TypeError, ValueError):
            return f"{controller.name} logged signal {name!r} = {_short(value)}, not a number"
    return ""


def _loop(run: _Run, controller: Controller, log: _Log) -> tuple[Outcome, BaseException | None]:
    """Run the samples; the outcome and the controller's exception (if it raised)."""
    sc, plant = run.scenario, run.plant
    times, n = sc.times, sc.n_samples
    out_idx = np.array(plant.output_indices)
    per_period = sc.samples_per_period
    x, u_applied, u_requested = run.x0.copy(), run.u0.copy(), run.u0.copy()
    first_exit, (watch_lo, watch_hi) = None, run.watch
    for k in range(n + 1):
        t = float(times[k])
        log.x[k] = x
        log.y_meas[k] = x[out_idx] + run.noise[k]
        if k == n:
            break
        obs = Observation(k=k, t=t, y=log.y_meas[k].copy(), u_applied=u_applied.copy(),
                          setpoint=run.setpoints[k].copy(), control_instant=(k % per_period == 0))
        start = time.perf_counter()
        try:
            command = controller.step(obs)
        except Exception as err:  # noqa: BLE001 - recorded in the outcome, re-raised by simulate
            log.close(k, u_applied, u_requested)
            return _controller_failure(controller, err, t), err
        elapsed = time.perf_counter() - start
        raise_if_interrupted()
        if command is not None:
            log.step_times.append(elapsed)
            command, why = _command(controller, command, plant.input_names, t)
            if command is None:
                log.close(k, u_applied, u_requested)
                return Outcome(failed_at=t, reason=why, end_time=t), SimulationError(why)
            u_requested = command
            u_applied = np.clip(command, *run.u_bounds)
        log.u[k], log.u_requested[k] = u_applied, u_requested
        try:
            log.record_signals(k, controller.signals)
        except (TypeError, ValueError):  # named here, off the fast path
            why = _signal_problem(controller, controller.signals) or "its signals could not be logged"
            log.close(k, u_applied, u_requested)
            return Outcome(failed_at=t, reason=why, end_time=t), SimulationError(why)
        u_plant = u_applied + run.bias[k]
        try:
            x_next = np.asarray(run.step(x, u_plant, run.params[k]), dtype=float).reshape(-1)
        except RuntimeError as err:  # CVODES/IDAS gave up: the plant could not be integrated further
            log.close(k, u_applied, u_requested)
            return _integration_failure(run, t, float(times[k + 1]), err, x, u_plant, run.params[k]), None
        raise_if_interrupted()
        why = None
        if not ((x_next >= watch_lo) & (x_next <= watch_hi)).all():  # rare (NaN too): a bound left, or divergence
            first_exit, why = _check_state(run, x_next, float(times[k + 1]), first_exit, (x, u_plant, run.params[k], t))
            if first_exit is not None:  # recorded: from now on only a divergence needs a look
                watch_lo, watch_hi = run.plausible
        x = x_next
        if why is not None:
            log.x[k + 1] = x
            log.close(k + 1, u_applied, u_requested)
            return Outcome(diverged_at=float(times[k + 1]), reason=why, end_time=float(times[k + 1])), None
    log.close(n, u_applied, u_requested)
    return Outcome(end_time=float(times[n])), None


def _assemble(run: _Run, controller: Controller, log: _Log, outcome: Outcome) -> Result:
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


def simulate(plant: Plant, controller: Controller, scenario: Scenario, seed: int | None = 0,
             on_error: str = "raise", oscillation_warning: bool = True, chattering_warning: bool = True) -> Result:
    """Run ``controller`` in closed loop on the scenario's true plant.

    At each sample ``t_k = k Ts`` the engine measures the true outputs plus noise, calls
    ``controller.step`` and applies the returned input (saturated to the model's input bounds,
    plus any :class:`~mfpc_casadi.core.scenario.InputBias`) on ``[t_k, t_k + Ts)``.

    Parameters
    ----------
    plant : Plant
        The controller's model; it also names outputs, inputs and bounds.
    controller : Controller
        Any object following the :class:`~mfpc_casadi.controllers.base.Controller` protocol.
    scenario : Scenario
        Time grid, set-points, disturbances, noise and the true plant.
    seed : int or None
        Seed of the measurement noise (a non-negative integer). None draws one from the
        operating system; it is recorded in ``result.seed`` either way.
    on_error : {"raise", "record"}
        When the controller raises or returns an unusable input: ``"raise"`` re-raises (a
        :class:`SimulationError` for an unusable input) with the partial result attached as
        ``err.result``; ``"record"`` returns the partial result, ``result.outcome.failed_at``
        set (for studies that must go on).
    oscillation_warning : bool
        Warn (:class:`~mfpc_casadi.engine.oscillation.OscillationWarning`) when the run completes with
        a controlled output in a sustained oscillation, a limit cycle that ``status`` (``"ok"``)
        does not show (:meth:`Result.oscillations <mfpc_casadi.engine.result.Result.oscillations>`;
        ``metrics().outputs[y].oscillating`` says it either way).
    chattering_warning : bool
        Warn (:class:`~mfpc_casadi.engine.chattering.ChatteringWarning`) when the run completes with an
        input that chatters (:meth:`Result.chattering <mfpc_casadi.engine.result.Result.chattering>`;
        ``status`` and ``metrics().inputs[u].chattering`` say it either way).

    Returns
    -------
    Result
        Time series, metrics and plots. A run that diverges stops there, with
        ``result.outcome`` and ``result.status`` saying when and why; the samples after are NaN.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> res = mc.simulate(plants.cstr(), mc.ConstantInput(), plants.cstr_scenario())
    >>> sorted(res.metrics().outputs), res.status, res.seed
    (['c', 'h'], 'ok', 0)
    """
    if on_error not in ON_ERROR:
        raise ValueError(f"on_error must be one of {ON_ERROR}, got {on_error!r}")
    run = _set_up(plant, scenario, seed)
    log = _Log(scenario.n_samples, len(plant.state_names), len(plant.input_names), len(plant.output_names))
    controller.reset(_control_setup(run))
    try:
        with interrupt_guard():
            outcome, error = _loop(run, controller, log)
    except KeyboardInterrupt as err:
        filled = np.flatnonzero(np.all(np.isfinite(log.x), axis=1))
        t_last = float(scenario.times[filled[-1]]) if filled.size else 0.0
        err.result = _assemble(run, controller, log, Outcome(failed_at=t_last, reason="interrupted", end_time=t_last))
        raise
    result = _assemble(run, controller, log, outcome)
    if error is not None and on_error == "raise":
        error.result = result
        raise error
    if oscillation_warning and outcome.completed:
        warn_if_oscillating(result, stacklevel=3)  # points at the caller of simulate
    if chattering_warning and outcome.completed:
        warn_if_chattering(result, stacklevel=3)
    return result


def _run_one(args):
    plant, make_controller, scenario, seed, warn = args
    return simulate(plant, make_controller(), scenario, seed=seed, oscillation_warning=warn, chattering_warning=warn)


def simulate_many(
    plant: Plant,
    make_controller: Callable[[], Controller],
    scenarios: Sequence[Scenario],
    seeds: Sequence[int] | None = None,
    executor: Executor | None = None,
    oscillation_warning: bool = True,
    chattering_warning: bool = True,
) -> list[Result]:
    """Run one fresh controller per scenario; results come back in the scenarios' order.

    Parameters
    ----------
    plant : Plant
        The controller's model.
    make_controller : callable
        Makes a fresh controller for each run (a module-level function or ``functools.partial``
        when the executor is a process pool, so it can be pickled).
    scenarios : sequence of Scenario
        One run each (repeat a scenario with different ``seeds`` for noise realizations).
    seeds : sequence of int, optional
        Noise seed per run (default ``0, 1, 2, ...``).
    executor : concurrent.futures.Executor, optional
        Where to run (default: sequentially here). ``ProcessPoolExecutor()`` spreads runs over
        cores; any executor with ``map`` (e.g. a distributed one) plugs in the same way.
    oscillation_warning : bool
        Warn for each run that ends in a sustained oscillation (see :func:`simulate`), here
        once the runs are back (also for runs made in a process pool).
    chattering_warning : bool
        Warn for each run with a chattering input (see :func:`simulate`), also once the runs are back.

    Examples
    --------
    >>> import functools
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> make = functools.partial(mc.PI, [mc.PILoop("h2", "u", kp=0.5, ti=20.0)])
    >>> runs = mc.simulate_many(plants.two_tanks(), make, [plants.two_tanks_scenario(duration=10.0)] * 2, seeds=[0, 1])
    """
    scenarios = list(scenarios)
    seeds = list(range(len(scenarios))) if seeds is None else list(seeds)
    if len(seeds) != len(scenarios):
        raise ValueError(f"{len(seeds)} seeds for {len(scenarios)} scenarios")
    jobs = [(plant, make_controller, sc, sd, False) for sc, sd in zip(scenarios, seeds)]
    results = [_run_one(job) for job in jobs] if executor is None else list(executor.map(_run_one, jobs))
    for result in results:  # here, not in the workers: the warnings point at the caller
        if oscillation_warning and result.outcome.completed:
            warn_if_oscillating(result, stacklevel=3)
        if chattering_warning and result.outcome.completed:
            warn_if_chattering(result, stacklevel=3)
    return results
