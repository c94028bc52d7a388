"""The batched closed-loop engine: ``B`` runs of one controller in one pass -> ``B`` :class:`Result` s.

:func:`simulate_batch` gives, run by run, what :func:`~mfpc_casadi.engine.simulate.simulate` gives (the
same inputs and states to rounding, the same outcome, signals, seeds and metrics), for many runs
at the cost of a few: at every sample the true plants of all runs are stepped by ONE CasADi call
(the step mapped over the runs, :meth:`~mfpc_casadi.core.plant.Plant.stepper` with ``batch=B``,
JIT-compiled for long batches), and the controllers of all runs are updated by numpy over the batch
axis (:meth:`~mfpc_casadi.controllers.base.Controller.batched`, which shares each controller's
maths with its per-run code).

It mirrors :mod:`mfpc_casadi.engine.simulate`: a set-up (the per-run ``set_up_run``, ``run_control_setup`` and
each controller's own ``reset``), a loop (``_loop``: measure, control, integrate, check) and
an assembly (the per-run ``assemble_result``, from each run's slice of the batch's arrays). Per run, it
ends as ``simulate`` would: a run that diverges, whose integrator fails or whose controller
raises (or returns a non-finite input) stops there, with the same outcome, while the others go on.

Batches and groups: runs must have equal time grids (``duration``, ``sample_time``,
``control_period``) to share a pass; runs with different grids, or true plants of a different
structure (another ODE, another integrator or substep count), are split into groups, one pass
each, and the results come back in the order of the scenarios. The true plants of a group may
differ in their parameters (parameter mismatch, ``two_tanks(nabla=...)``), and the runs in their
noise, seeds, set-points and disturbances. The controllers of a batch must be of one class that
has a batched version (iP, MFPC, HEOL, PI, ConstantInput) with the same loop structure;
:class:`~mfpc_casadi.controllers.base.BatchError` names any other (NMPC, LinearMPC, a controller
of your own): run those with ``simulate``/``simulate_many`` or ``compare``.

Timing: each controller call of the batch is timed once and shared equally by the runs it
updated (``result.step_times``: the per-run cost in the batch, with the count of the per-run
engine).
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Callable, Sequence

import numpy as np

from mfpc_casadi.controllers.base import BatchError, Controller, Observation, batch_class
from mfpc_casadi.core.interrupts import interrupt_guard, raise_if_interrupted
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.core.scenario import Scenario
from mfpc_casadi.engine.chattering import warn_if_chattering
from mfpc_casadi.engine.kernels import compiled_stepper, is_compiled
from mfpc_casadi.engine.oscillation import warn_if_oscillating
from mfpc_casadi.engine.result import Outcome, Result
from mfpc_casadi.engine.run import (ON_ERROR, BufferedStep, Run, RunLog, SimulationError, assemble_result,
                                    check_seed, check_state, command_vector, controller_failure, integration_failure,
                                    run_control_setup, run_noise, set_up_run)

__all__ = ["BatchError", "simulate_batch", "supports_batch"]

#: Column-steps (runs x samples) from which an automatic ``jit`` compiles the mapped RK4 step.
JIT_MIN_WORK = 500_000
#: Largest step (SX instructions) an automatic ``jit`` compiles: about 2 s of C compiler here (the
#: two tanks' step has 793: 0.4 s; compile times grow faster than the step).
JIT_MAX_INSTRUCTIONS = 5_000


def supports_batch(controller) -> bool:
    """Whether :func:`simulate_batch` can run ``controller`` (its class has a batched version).

    Parameters
    ----------
    controller : Controller
        A controller, e.g. what a study's factory returns.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> supports_batch(mc.PI([mc.PILoop("h2", "u", kp=0.5, ti=20.0)])), supports_batch(mc.NMPC())
    (True, False)
    """
    try:
        batch_class(controller)
    except ValueError:
        return False
    return True


def simulate_batch(plant: Plant, make_controller: Callable[[], Controller], scenarios: Scenario | Sequence[Scenario],
                   seeds: Sequence[int | None] | None = None, on_error: str = "raise",
                   jit: bool | None = None, oscillation_warning: bool = True,
                   chattering_warning: bool = True) -> list[Result]:
    """Run one fresh controller per scenario, all runs in one pass; the results in the scenarios' order.

    The same runs as :func:`~mfpc_casadi.engine.simulate.simulate_many` (the same inputs and states to
    rounding, outcomes, signals and metrics; see the module docstring), for iP, MFPC, HEOL, PI
    and ConstantInput: the plant step is one CasADi call per sample for all runs, the
    controllers are updated with numpy over the runs.

    Parameters
    ----------
    plant : Plant
        The controllers' model (a scenario's ``true_plant`` is what is simulated).
    make_controller : callable
        Makes a fresh controller for each run (called once per run); all of one class with a
        batched version and the same loop structure (gains, ``alpha``, weights may differ).
    scenarios : Scenario or sequence of Scenario
        One run each; one scenario is repeated once per seed. Runs with different time grids or
        true-plant structures are run in separate passes (groups).
    seeds : sequence of int, optional
        Noise seed per run (default ``0, 1, 2, ...``; None in the list draws one, recorded in
        ``result.seed``).
    on_error : {"raise", "record"}
        When a run's controller raises or returns an unusable input: ``"raise"`` raises the
        first such error (the earliest in time) with that run's partial result as
        ``err.result``; ``"record"`` ends that run as failed and goes on with the others.
    jit : bool, optional
        Compile the mapped RK4 step to C: a kernel vectorized across the runs
        (:func:`~mfpc_casadi.engine.kernels.batch_kernel`, else :func:`~mfpc_casadi.engine.kernels.jit_compiled`); default: when
        the batch is long enough to pay for the compilation (``runs x samples`` >=
        :data:`JIT_MIN_WORK`, for a step of at most :data:`JIT_MAX_INSTRUCTIONS`) or the step is
        already compiled. Without a C compiler the step runs uncompiled; the results are the same
        either way.
    oscillation_warning : bool
        Warn once for each run that completes with an output in a sustained oscillation (as
        :func:`~mfpc_casadi.engine.simulate.simulate` does).
    chattering_warning : bool
        Warn once for each run that completes with a chattering input (as
        :func:`~mfpc_casadi.engine.simulate.simulate` does).

    Returns
    -------
    list of Result
        One per scenario, as ``simulate`` returns it.

    Raises
    ------
    BatchError
        For a controller without a batched version (NMPC, LinearMPC, your own), naming it.

    Examples
    --------
    >>> import functools
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> make = functools.partial(mc.PI, [mc.PILoop("h2", "u", kp=0.5, ti=20.0)])
    >>> runs = mc.simulate_batch(plants.two_tanks(), make, plants.two_tanks_scenario(duration=10.0), seeds=[0, 1])
    >>> [r.seed for r in runs], runs[1].status
    ([0, 1], 'ok')
    """
    if on_error not in ON_ERROR:
        raise ValueError(f"on_error must be one of {ON_ERROR}, got {on_error!r}")
    if not callable(make_controller):
        raise TypeError(f"make_controller must be callable (it makes one controller per run), got {make_controller!r}")
    if isinstance(scenarios, Scenario):
        scenarios = [scenarios] * (1 if seeds is None else len(seeds))
    scenarios = list(scenarios)
    for sc in scenarios:
        if not isinstance(sc, Scenario):
            raise TypeError(f"scenarios must be Scenario objects, got {sc!r}")
    seeds = list(range(len(scenarios))) if seeds is None else list(seeds)
    if len(seeds) != len(scenarios):
        raise ValueError(f"{len(seeds)} seeds for {len(scenarios)} scenarios")
    if not scenarios:
        return []
    controllers = [make_controller() for _ in scenarios]
    providers = [batch_class(c) for c in controllers]  # a BatchError names a controller that cannot
    runs = _set_up_runs(plant, scenarios, seeds)
    for run, controller in zip(runs, controllers):
        controller.reset(run_control_setup(run))
    results: list[Result | None] = [None] * len(runs)
    for rows in _groups(plant, runs, providers):
        done = _run_group([runs[i] for i in rows], [controllers[i] for i in rows], providers[rows[0]], on_error, jit)
        for i, result in zip(rows, done):
            results[i] = result
    for result in results:  # once per run, in the scenarios' order, as simulate_many would
        if oscillation_warning and result.outcome.completed:
            warn_if_oscillating(result, stacklevel=3)
        if chattering_warning and result.outcome.completed:
            warn_if_chattering(result, stacklevel=3)
    return results


def _set_up_runs(plant: Plant, scenarios: list[Scenario], seeds: list) -> list[Run]:
    """Each run's :func:`~mfpc_casadi.engine.run.set_up_run`, done once per scenario object (its runs
    differ only in their seed and noise)."""
    first: dict[int, Run] = {}
    runs = []
    for sc, seed in zip(scenarios, seeds):
        base = first.get(id(sc))
        if base is None:
            run = first[id(sc)] = set_up_run(plant, sc, seed, build_step=False)
        else:
            seed = check_seed(seed)
            run = replace(base, seed=seed, noise=run_noise(plant, sc, seed))
        runs.append(run)
    return runs


def _groups(plant: Plant, runs: list[Run], providers: list[type]) -> list[list[int]]:
    """Run indices grouped by what one pass needs in common: the time grid, the true plant's
    structure (its ODE as a serialized CasADi function) and integration, the controller class."""
    structure: dict[int, str] = {}
    groups: dict[tuple, list[int]] = {}
    for i, (run, provider) in enumerate(zip(runs, providers)):
        sc = run.scenario
        true = sc.true_plant or plant
        if id(true) not in structure:
            structure[id(true)] = true.ode_function.serialize()
        key = (sc.n_samples, float(sc.sample_time), float(sc.control_period), structure[id(true)], run.method,
               run.substeps, provider)
        groups.setdefault(key, []).append(i)
    return list(groups.values())


class _Ends:
    """How and where each run of a pass ended: ``(k, u_applied, u_requested, outcome, error, steps)``,
    ``steps`` the number of successful controller calls (samples with signals)."""

    def __init__(self, n: int):
        self.by_run: list[tuple | None] = [None] * n

    def end(self, b: int, k: int, ua, ur, outcome: Outcome, error=None, steps: int | None = None) -> None:
        self.by_run[b] = (k, np.array(ua), np.array(ur), outcome, error, k if steps is None else steps)


class _BatchLog:
    """The arrays a pass fills, sample by sample, ``(n + 1, B, ...)``; :meth:`run_log` slices one run."""

    def __init__(self, n: int, B: int, nx: int, nu: int, ny: int):
        self.x = np.full((n + 1, B, nx), np.nan)
        self.u = np.full((n + 1, B, nu), np.nan)
        self.u_requested = np.full((n + 1, B, nu), np.nan)
        self.y_meas = np.full((n + 1, B, ny), np.nan)
        self.moved = np.zeros((n + 1, B), dtype=bool)  # the controller returned an input (timed)
        self.cost = np.zeros(n + 1)  # seconds per run of that call
        self.signals: dict[str, np.ndarray] = {}
        self.emitted: dict[str, np.ndarray] = {}  # per sample: recorded by every run still going
        self.recorded: dict[str, np.ndarray] = {}  # per sample and run, for signals only some runs record
        self.n, self.B = n, B

    def record_signals(self, k: int, rows, values: dict, masks: dict, ok: np.ndarray | None) -> None:
        for name, value in values.items():
            log = self.signals.get(name)
            if log is None:
                log = self.signals[name] = np.full((self.n + 1, self.B), np.nan)
                self.emitted[name] = np.zeros(self.n + 1, dtype=bool)
            mask = masks.get(name)
            if mask is not None and ok is None and mask.all():
                mask = None
            if mask is None and ok is None:
                log[k, rows] = value
                self.emitted[name][k] = True
                continue
            mask = ok if mask is None else (mask if ok is None else mask & ok)
            where = rows[mask] if isinstance(rows, np.ndarray) else np.flatnonzero(mask)
            log[k, where] = np.asarray(value)[mask]
            rec = self.recorded.get(name)
            if rec is None:
                rec = self.recorded[name] = np.zeros((self.n + 1, self.B), dtype=bool)
            rec[k, where] = True

    def finish(self) -> None:
        """Turn the arrays run-major, ``(B, n + 1, ...)``, so that each run's slice is contiguous."""
        self.x, self.u, self.u_requested, self.y_meas, self.moved = (
            np.ascontiguousarray(a.swapaxes(0, 1)) for a in (self.x, self.u, self.u_requested, self.y_meas, self.moved))
        self.signals = {name: np.ascontiguousarray(v.T) for name, v in self.signals.items()}
        n = self.n + 1
        # the first sample at which each run recorded each signal
        self._first = {}
        for name in self.signals:
            emitted = self.emitted[name]
            first = np.full(self.B, int(np.argmax(emitted)) if emitted.any() else n)
            rec = self.recorded.get(name)
            if rec is not None:
                first = np.minimum(first, np.where(rec.any(axis=0), rec.argmax(axis=0), n))
            self._first[name] = first
        self._finished = True

    def run_log(self, b: int, steps: int) -> RunLog:
        """Run ``b``'s :class:`~mfpc_casadi.engine.run.RunLog` (``steps``: its successful controller calls);
        after :meth:`finish` its arrays are views of the batch's."""
        if getattr(self, "_finished", False):
            order = sorted((int(self._first[name][b]), rank, name) for rank, name in enumerate(self.signals)
                           if self._first[name][b] < steps)  # the order in which the run first recorded them
            signals = {name: self.signals[name][b] for _, _, name in order}
            return RunLog.of(self.x[b], self.u[b], self.u_requested[b], self.y_meas[b], signals,
                           self.cost[self.moved[b]])
        order = []
        for rank, (name, values) in enumerate(self.signals.items()):
            seen = self.emitted[name][:steps].copy()
            if name in self.recorded:
                seen |= self.recorded[name][:steps, b]
            if seen.any():
                order.append((int(np.argmax(seen)), rank, name))
        signals = {name: self.signals[name][:, b].copy() for _, _, name in sorted(order)}
        return RunLog.of(self.x[:, b].copy(), self.u[:, b].copy(), self.u_requested[:, b].copy(),
                       self.y_meas[:, b].copy(), signals, self.cost[self.moved[:, b]])


def _event_changes(runs: list[Run]) -> dict[int, list[int]]:
    """Samples ``k > 0`` at which a run's parameters or input bias change: ``{k: [runs]}``."""
    changes: dict[int, list[int]] = {}
    known: dict[tuple[int, int], np.ndarray] = {}  # runs of one scenario share their event tables
    for b, run in enumerate(runs):
        key = (id(run.params), id(run.bias))
        if key not in known:
            known[key] = np.flatnonzero(np.any(run.params[1:] != run.params[:-1], axis=1)
                                        | np.any(run.bias[1:] != run.bias[:-1], axis=1)) + 1
        for k in known[key]:
            changes.setdefault(int(k), []).append(b)
    return changes


def _mapped_step(true: Plant, run: Run, size: int, jit: bool) -> BufferedStep:
    """The true plant's step mapped over ``size`` runs (:meth:`~mfpc_casadi.core.plant.Plant.stepper`
    with ``batch``), called through CasADi's zero-copy buffers (rows of ``(size, n)`` arrays)."""
    args = (run.scenario.sample_time, run.method, run.substeps)
    function = compiled_stepper(true, *args, batch=size) if jit else true.stepper(*args, batch=size)
    return BufferedStep(function, len(true.state_names), len(true.input_names), len(true.param_names), size=size)


def _use_jit(true: Plant, run: Run, B: int, jit: bool | None) -> bool:
    """Whether to compile the mapped step: as asked, else when it pays (long batches of a step
    small enough to compile in about a second) or is compiled already."""
    if jit is not None or run.method != "rk4":
        return bool(jit) and run.method == "rk4"
    step = true.stepper(run.scenario.sample_time, method=run.method, substeps=run.substeps)
    if is_compiled(step):
        return True  # compiled already: free
    return B * run.scenario.n_samples >= JIT_MIN_WORK and step.n_instructions() <= JIT_MAX_INSTRUCTIONS


def _run_group(runs: list[Run], controllers: list[Controller], provider: type, on_error: str,
               jit: bool | None) -> list[Result]:
    """One pass over the runs of a group (same grid, plant structure, controller class)."""
    batch = provider.batched(controllers)
    sc = runs[0].scenario
    plant = runs[0].plant
    log = _BatchLog(sc.n_samples, len(runs), len(plant.state_names), len(plant.input_names), len(plant.output_names))
    ends = _Ends(len(runs))
    try:
        with interrupt_guard(), np.errstate(all="ignore"):  # per-run warnings belong to the runs
            _loop(runs, controllers, batch, log, ends, on_error, jit)
    except _RaisedFailure as failure:
        b, err = failure.args
        err.result = _assemble_run(runs, controllers, log, ends, b)
        raise err from None
    log.finish()
    return [_assemble_run(runs, controllers, log, ends, b) for b in range(len(runs))]


class _RaisedFailure(Exception):
    """A run failed under ``on_error="raise"``: ``(run index, its error)``."""


def _assemble_run(runs, controllers, log: _BatchLog, ends: _Ends, b: int) -> Result:
    k, ua, ur, outcome, _, steps = ends.by_run[b]
    run_log = log.run_log(b, steps)
    run_log.close(k, ua, ur)
    return assemble_result(runs[b], controllers[b], run_log, outcome)


def _loop(runs: list[Run], controllers: list[Controller], batch, log: _BatchLog, ends: _Ends, on_error: str,
          jit: bool | None) -> None:
    """The samples of a pass (``simulate._loop`` on every run): measure, control, integrate, check.

    One function on purpose: the hot loop keeps the pass's arrays in local names (splitting its rare
    paths into helpers measured 7-25 % slower in ``benchmarks/bench_engine.py``, within the noise
    of this machine but never faster, so it stays whole)."""
    run0 = runs[0]
    sc, plant = run0.scenario, run0.plant
    times, n = sc.times, sc.n_samples
    out_idx = np.array(plant.output_indices)
    per_period = sc.samples_per_period
    u_lo, u_hi = run0.u_bounds
    true = sc.true_plant or plant
    B = len(runs)
    use_jit = _use_jit(true, run0, B, jit)
    noise = np.stack([r.noise for r in runs], axis=1)
    setpoints = np.stack([r.setpoints for r in runs], axis=1)
    changes = _event_changes(runs)
    params = np.array([r.params[0] for r in runs])
    bias = np.array([r.bias[0] for r in runs])
    lo = np.array([r.watch[0] for r in runs])  # inside: no bound left, no divergence (run.check_state)
    hi = np.array([r.watch[1] for r in runs])
    first_exits: dict = {}  # per run, its first bound exit (run.BoundExit)
    x = np.array([r.x0 for r in runs])
    u_applied = np.array([r.u0 for r in runs])
    u_requested = u_applied.copy()
    active = np.arange(B)  # the runs still going, by row
    rows = slice(None)  # active, as an index of the log (a slice while every run goes on)
    step = _mapped_step(true, run0, B, use_jit)

    def stop(keep: np.ndarray) -> None:
        nonlocal x, u_applied, u_requested, params, bias, lo, hi, active, rows, step
        x, u_applied, u_requested = x[keep], u_applied[keep], u_requested[keep]
        params, bias, lo, hi, active = params[keep], bias[keep], lo[keep], hi[keep], active[keep]
        rows = active
        batch.keep(keep)
        if active.size:
            step = _mapped_step(true, run0, active.size, use_jit)

    for k in range(n + 1):
        t = float(times[k])
        log.x[k, rows] = x
        y_meas = x[:, out_idx] + noise[k, rows]
        log.y_meas[k, rows] = y_meas
        if k == n:
            break
        for b in changes.get(k, ()):
            where = np.searchsorted(active, b)
            if where < active.size and active[where] == b:
                params[where], bias[where] = runs[b].params[k], runs[b].bias[k]
        obs = Observation(k=k, t=t, y=y_meas, u_applied=u_applied.copy(), setpoint=setpoints[k, rows],
                               control_instant=(k % per_period == 0))
        start = time.perf_counter()
        try:
            command, moved = batch.step(obs)
            failures = {pos: (controller_failure(batch, err, t), err) for pos, err in batch.failures.items()}
        except Exception as err:  # noqa: BLE001 - every run's controller would have raised it
            command = moved = None
            failures = {pos: (controller_failure(batch, err, t), err) for pos in range(active.size)}
        batch.failures = {}
        elapsed = time.perf_counter() - start
        raise_if_interrupted()
        failed = None
        if failures:
            failed = np.zeros(active.size, dtype=bool)
            failed[list(failures)] = True
        if moved is not None:
            if failed is not None:
                moved = moved & ~failed
            everyone = bool(moved.all())
            if everyone or moved.any():
                log.moved[k, rows if everyone else active[moved]] = True
                log.cost[k] = elapsed / active.size
                usable = np.isfinite(command).all(axis=1)
                if not usable.all():
                    unusable = moved & ~usable
                    for pos in np.flatnonzero(unusable):
                        _, why = command_vector(batch, command[pos], plant.input_names, t)
                        failures[int(pos)] = (Outcome(failed_at=t, reason=why, end_time=t), SimulationError(why))
                    if unusable.any():
                        failed = unusable if failed is None else failed | unusable
                        moved, everyone = moved & ~unusable, False
                if everyone:
                    u_requested = command
                    u_applied = np.clip(command, u_lo, u_hi)
                else:
                    u_requested[moved] = command[moved]
                    u_applied[moved] = np.clip(command[moved], u_lo, u_hi)
        log.u[k, rows], log.u_requested[k, rows] = u_applied, u_requested
        log.record_signals(k, active if failed is not None or isinstance(rows, np.ndarray) else rows,
                           batch.signals, batch.signal_rows, None if failed is None else ~failed)
        if failures:
            for pos in sorted(failures):
                outcome, err = failures[pos]
                ends.end(int(active[pos]), k, u_applied[pos], u_requested[pos], outcome, err)
            if on_error == "raise":
                pos = min(failures)
                raise _RaisedFailure(int(active[pos]), failures[pos][1])
            stop(~failed)
            if not active.size:
                return
        try:
            x_next = step(x, u_applied + bias, params)
            gave_up = {}
        except RuntimeError:  # CVODES/IDAS gave up on a run: step them one by one to find which
            x_next, gave_up = _step_one_by_one(runs, active, x, u_applied + bias, params)
        raise_if_interrupted()
        ended = None
        if gave_up:
            ended = np.zeros(active.size, dtype=bool)
            for pos, err in gave_up.items():
                b = int(active[pos])
                ends.end(b, k, u_applied[pos], u_requested[pos],
                         integration_failure(runs[b], t, float(times[k + 1]), err, x[pos],
                                              u_applied[pos] + bias[pos], params[pos]), steps=k + 1)
                ended[pos] = True
        inside = (x_next >= lo) & (x_next <= hi)  # NaN is outside
        if not inside.all():  # rare: a bound left (recorded) or a divergence (the run ends)
            outside = ~inside.all(axis=1)
            if ended is not None:
                outside[ended] = False
            t_next = float(times[k + 1])
            diverged = np.zeros(active.size, dtype=bool)
            for pos in np.flatnonzero(outside):
                b = int(active[pos])
                start = (x[pos], u_applied[pos] + bias[pos], params[pos], t)
                first_exits[b], why = check_state(runs[b], x_next[pos], t_next, first_exits.get(b), start)
                if first_exits[b] is not None:  # recorded: from now on only a divergence needs a look
                    lo[pos], hi[pos] = runs[b].plausible
                if why is not None:
                    log.x[k + 1, b] = x_next[pos]
                    ends.end(b, k + 1, u_applied[pos], u_requested[pos],
                             Outcome(diverged_at=t_next, reason=why, end_time=t_next))
                    diverged[pos] = True
            if diverged.any():
                ended = diverged if ended is None else ended | diverged
        x = x_next
        if ended is not None:
            stop(~ended)
            if not active.size:
                return
    for pos, b in enumerate(active):
        ends.end(int(b), n, u_applied[pos], u_requested[pos], Outcome(end_time=float(times[n])))


def _step_one_by_one(runs, active, x, u, params) -> tuple[np.ndarray, dict]:
    """Each active run stepped alone (its own stepper); ``(x_next, {row: error})`` for those whose
    integrator failed."""
    x_next = np.full_like(x, np.nan)
    gave_up = {}
    for pos, b in enumerate(active):
        run = runs[b]
        true = run.scenario.true_plant or run.plant
        one = true.stepper(run.scenario.sample_time, method=run.method, substeps=run.substeps)
        try:
            x_next[pos] = np.asarray(one(x[pos], u[pos], params[pos]), dtype=float).reshape(-1)
        except RuntimeError as err:
            gave_up[pos] = err
    return x_next, gave_up
