"""The closed-loop engine: one plant, one controller, one scenario -> a :class:`Result`.

A run is set up (:func:`set_up_run`: validation, the integrator, event tables, noise), looped
(``_loop``: measure, control, integrate, check) and assembled (:func:`assemble_result`). It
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

import time
from concurrent.futures import Executor
from typing import Callable, Sequence

import numpy as np

from mfpc_casadi.controllers.base import Controller, ControlSetup, Observation, within
from mfpc_casadi.core.interrupts import interrupt_guard, raise_if_interrupted
from mfpc_casadi.core.plant import (DEFAULT_RK4_SUBSTEPS, MAX_RK4_SUBSTEPS, RK4_STEP_RATIO,  # noqa: F401
                                    IntegrationWarning, Plant, spectral_radius_at)
from mfpc_casadi.core.scenario import Scenario
from mfpc_casadi.engine.chattering import warn_if_chattering
from mfpc_casadi.engine.oscillation import warn_if_oscillating
from mfpc_casadi.engine.result import Outcome, Result
from mfpc_casadi.engine.run import (ON_ERROR, BoundExit, BufferedStep, Run, RunLog,  # noqa: F401
                                    SimulationError, assemble_result, check_state, choose_integration,
                                    command_vector, controller_failure, integration_failure, run_control_setup,
                                    saturate, set_up_run, signal_problem, usable_command)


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
    return run_control_setup(set_up_run(plant, scenario, 0, build_step=False))


def _loop(run: Run, controller: Controller, log: RunLog) -> tuple[Outcome, BaseException | None]:
    """Run the samples; the outcome and the controller's exception (if it raised).

    The usual sample is kept cheap (the controller's update is a few microseconds): times as
    Python floats, a usable command recognized without conversions (:func:`usable_command`),
    the states checked against their watch range as Python floats."""
    sc, plant = run.scenario, run.plant
    times, n = sc.times.tolist(), sc.n_samples
    out_idx = np.array(plant.output_indices)
    per_period = sc.samples_per_period
    u_lo, u_hi = run.u_bounds
    noise, setpoints, params, bias, step = run.noise, run.setpoints, run.params, run.bias, run.step
    plain = not isinstance(step, BufferedStep)  # CVODES/IDAS: a DM back
    nu = len(plant.input_names)
    x, u_applied, u_requested = run.x0.copy(), run.u0.copy(), run.u0.copy()
    first_exit, watch = None, (run.watch[0].tolist(), run.watch[1].tolist())
    for k in range(n + 1):
        t = times[k]
        log.x[k] = x
        y = x[out_idx] + noise[k]
        log.y_meas[k] = y
        if k == n:
            break
        obs = Observation(k=k, t=t, y=y, u_applied=u_applied.copy(), setpoint=setpoints[k].copy(),
                          control_instant=(k % per_period == 0))  # y: a fresh array, the log has its copy
        start = time.perf_counter()
        try:
            command = controller.step(obs)
        except Exception as err:  # noqa: BLE001 - recorded in the outcome, re-raised by simulate
            log.close(k, u_applied, u_requested)
            return controller_failure(controller, err, t), err
        elapsed = time.perf_counter() - start
        raise_if_interrupted()
        if command is not None:
            log.step_times.append(elapsed)
            if not usable_command(command, nu):
                command, why = command_vector(controller, command, plant.input_names, t)
                if command is None:
                    log.close(k, u_applied, u_requested)
                    return Outcome(failed_at=t, reason=why, end_time=t), SimulationError(why)
            u_requested = command
            u_applied = saturate(command, u_lo, u_hi)
        log.u[k], log.u_requested[k] = u_applied, u_requested
        try:
            log.record_signals(k, controller.signals)
        except (TypeError, ValueError):  # named here, off the fast path
            why = signal_problem(controller, controller.signals) or "its signals could not be logged"
            log.close(k, u_applied, u_requested)
            return Outcome(failed_at=t, reason=why, end_time=t), SimulationError(why)
        u_plant = u_applied + bias[k]
        try:
            x_next = step(x, u_plant, params[k])
        except RuntimeError as err:  # CVODES/IDAS gave up: the plant could not be integrated further
            log.close(k, u_applied, u_requested)
            return integration_failure(run, t, times[k + 1], err, x, u_plant, params[k]), None
        if plain:
            x_next = np.asarray(x_next, dtype=float).reshape(-1)
        raise_if_interrupted()
        why = None
        if not within(x_next.tolist(), *watch):  # rare (NaN too): a bound left, or divergence
            first_exit, why = check_state(run, x_next, times[k + 1], first_exit, (x, u_plant, params[k], t))
            if first_exit is not None:  # recorded: from now on only a divergence needs a look
                watch = (run.plausible[0].tolist(), run.plausible[1].tolist())
        x = x_next
        if why is not None:
            log.x[k + 1] = x
            log.close(k + 1, u_applied, u_requested)
            return Outcome(diverged_at=times[k + 1], reason=why, end_time=times[k + 1]), None
    log.close(n, u_applied, u_requested)
    return Outcome(end_time=times[n]), None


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
    run = set_up_run(plant, scenario, seed)
    log = RunLog(scenario.n_samples, len(plant.state_names), len(plant.input_names), len(plant.output_names))
    controller.reset(run_control_setup(run))
    try:
        with interrupt_guard():
            outcome, error = _loop(run, controller, log)
    except KeyboardInterrupt as err:
        filled = np.flatnonzero(np.all(np.isfinite(log.x), axis=1))
        t_last = float(scenario.times[filled[-1]]) if filled.size else 0.0
        err.result = assemble_result(run, controller, log, Outcome(failed_at=t_last, reason="interrupted", end_time=t_last))
        raise
    result = assemble_result(run, controller, log, outcome)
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
