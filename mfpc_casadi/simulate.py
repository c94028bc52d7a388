"""The closed-loop engine: one plant, one controller, one scenario -> a :class:`Result`."""

from __future__ import annotations

import time
from concurrent.futures import Executor
from typing import Callable, Sequence

import numpy as np

from .controllers.base import ControlSetup, Controller, Observation
from .plant import Plant
from .result import Result
from .scenario import InputBias, ParameterStep, Scenario

#: A state beyond this magnitude (or not finite) ends the run as diverged.
DIVERGENCE_LIMIT = 1e8


class SimulationError(RuntimeError):
    """The closed loop could not be simulated (e.g. the controller returned a non-finite input)."""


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


def simulate(plant: Plant, controller: Controller, scenario: Scenario, seed: int | None = 0) -> Result:
    """Run ``controller`` in closed loop on the scenario's true plant.

    At each sample ``t_k = k Ts`` the engine measures the true outputs plus noise, calls
    ``controller.step`` and applies the returned input (saturated to the model's input bounds,
    plus any :class:`~mfpc_casadi.scenario.InputBias`) on ``[t_k, t_k + Ts)``.

    Parameters
    ----------
    plant : Plant
        The controller's model; it also names outputs, inputs and bounds.
    controller : Controller
        Any object following the :class:`~mfpc_casadi.controllers.base.Controller` protocol.
    scenario : Scenario
        Time grid, set-points, disturbances, noise and the true plant.
    seed : int or None
        Seed of the measurement noise.

    Returns
    -------
    Result
        Time series, metrics and plots. A run whose state diverges stops there, with
        ``result.status`` saying when; the samples after are NaN.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> res = mc.simulate(plants.cstr(), mc.ConstantInput(), plants.cstr_scenario())
    >>> sorted(res.metrics()["outputs"])
    ['c', 'h']
    """
    scenario.validate(plant)
    true = scenario.true_plant or plant
    times = scenario.times
    n = scenario.n_samples
    nx, nu, ny = len(plant.state_names), len(plant.input_names), len(plant.output_names)
    out_idx = np.array(plant.output_indices)
    u_lo, u_hi = plant.bounds_array("input")

    step = true.stepper(scenario.sample_time, method=scenario.integrator, substeps=scenario.substeps)
    params, bias = _event_tables(true, scenario, times)
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal((n + 1, ny)) * scenario.noise_vector(plant)
    setpoints = scenario.setpoint_vector(plant, times)

    x_log = np.full((n + 1, nx), np.nan)
    u_log = np.full((n + 1, nu), np.nan)
    y_meas = np.full((n + 1, ny), np.nan)
    signal_log: dict[str, np.ndarray] = {}
    step_times: list[float] = []

    x = true.state_vector(scenario.x0)
    u_applied = np.clip(plant.input_vector(scenario.u0), u_lo, u_hi)
    controller.reset(
        ControlSetup(
            model=plant, sample_time=scenario.sample_time, control_period=scenario.control_period,
            x0=x.copy(), u0=u_applied.copy(), input_lower=u_lo, input_upper=u_hi,
            setpoint_preview=lambda t: scenario.setpoint_vector(plant, np.atleast_1d(t)),
        )
    )
    hold = scenario.hold_samples
    status = "ok"
    for k in range(n + 1):
        x_log[k] = x
        y_meas[k] = x[out_idx] + noise[k]
        if k == n:
            u_log[k] = u_applied
            break
        obs = Observation(
            k=k, t=float(times[k]), y=y_meas[k].copy(), u_applied=u_applied.copy(),
            setpoint=setpoints[k].copy(), control_instant=(k % hold == 0),
        )
        start = time.perf_counter()
        command = controller.step(obs)
        elapsed = time.perf_counter() - start
        if command is not None:
            step_times.append(elapsed)
            command = np.asarray(command, dtype=float).reshape(-1)
            if command.size != nu:
                raise SimulationError(f"{controller.name} returned {command.size} inputs, the plant has {nu}")
            if not np.all(np.isfinite(command)):
                raise SimulationError(
                    f"{controller.name} returned a non-finite input {command.tolist()} at t = {times[k]:g}"
                )
            u_applied = np.clip(command, u_lo, u_hi)
        u_log[k] = u_applied
        for name, value in controller.signals.items():
            signal_log.setdefault(name, np.full(n + 1, np.nan))[k] = value
        x = np.asarray(step(x, u_applied + bias[k], params[k]), dtype=float).reshape(-1)
        if not np.all(np.isfinite(x)) or np.max(np.abs(x)) > DIVERGENCE_LIMIT:
            status = f"diverged at t = {times[k + 1]:g}"
            u_log[k + 1:] = np.nan
            break

    # No controller call at the last instant: its signals keep their last value there.
    for values in signal_log.values():
        values[-1] = values[-2]
    y_true = x_log[:, out_idx]
    return Result(
        t=times, x=x_log, u=u_log, y_true=y_true, y_meas=y_meas, setpoints=setpoints,
        state_names=plant.state_names, input_names=plant.input_names, output_names=plant.output_names,
        signals=signal_log, step_times=np.array(step_times),
        state_bounds=true.bounds_array("state"), input_bounds=(u_lo, u_hi),
        plant_name=plant.name, controller_name=controller.name, scenario_name=scenario.name,
        units=dict(plant.units), status=status, knowledge=controller.knowledge,
    )


def _run_one(args):
    plant, make_controller, scenario, seed = args
    return simulate(plant, make_controller(), scenario, seed=seed)


def simulate_many(
    plant: Plant,
    make_controller: Callable[[], Controller],
    scenarios: Sequence[Scenario],
    seeds: Sequence[int] | None = None,
    executor: Executor | None = None,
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
    jobs = [(plant, make_controller, sc, sd) for sc, sd in zip(scenarios, seeds)]
    if executor is None:
        return [_run_one(job) for job in jobs]
    return list(executor.map(_run_one, jobs))
