"""The learned model of the suite's "NMPC learned" family: ARX models fitted on open-loop records.

For each loop ``y <- u`` of a benchmark, the nominal plant is driven open loop by random steps of
``u`` alone (:func:`~mfpc_casadi.learning.excitation.random_steps`, around the operating input by
as much as moves ``y`` by its set-point span, at most :data:`EXCITATION_FRACTION` of the input's
scale; holds of half to three times the loop's time scale; the other inputs at their operating
values) for :data:`RECORD_SAMPLES`
control periods, measured with the benchmark's sensor noise (seed :data:`RECORD_SEED`); an ARX model
of ``y`` from ``u`` is chosen on it by :func:`~mfpc_casadi.learning.arx.arx_order_search` (orders
1..3, realizable) and realized in continuous time. The loops' models are stacked into one plant
(their states side by side): a learned model that knows no coupling between the loops, which is
what a practitioner gets from one identification experiment per input. An NMPC on it tracks
without offset through its disturbance model despite the model's errors.

An open-loop unstable plant cannot be recorded this way (its open-loop record diverges), nor an
integrating loop (its record drifts away); the family then says so (:func:`learning_obstacle`), as it does when the record or the fit fails.

Examples
--------
>>> m = learned_model("two_tanks")
>>> m.plant.output_names, m.samples
(('h2',), 1500)
"""

from __future__ import annotations

import dataclasses
import functools
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from mfpc_casadi.benchmarks import cases
from mfpc_casadi.benchmarks.scales import input_scale, output_scale, scales_of
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.learning.arx import ArxFit, LinearModelError, arx_order_search
from mfpc_casadi.learning.dataset import Dataset
from mfpc_casadi.learning.excitation import Excitation, ExcitationError, collect, random_steps

#: Control periods of each loop's record.
RECORD_SAMPLES = 1500
#: The seed of the records' steps and noise.
RECORD_SEED = 7
#: How far the excitation moves an input, as a fraction of its scale (either side).
EXCITATION_FRACTION = 0.1
#: The ARX orders tried (na = nb, nk = 1).
ORDERS = ((1, 1), (2, 2), (3, 3))
#: Real part (relative to the mode's size) above which an operating point is open-loop unstable.
UNSTABLE_TOL = 1e-9


@dataclass(frozen=True)
class LearnedModel:
    """The stacked ARX model of a benchmark and what it cost.

    Attributes
    ----------
    plant : Plant
        The learned model (states ``<y>``, ``<y>_2``, ... per loop; the benchmark's inputs; the
        loops' outputs).
    fits : dict
        ``{output: ArxFit}``.
    samples : int
        Samples of data per loop.
    fit_s : float
        CPU seconds of the records and fits.
    """

    plant: Plant
    fits: dict
    samples: int
    fit_s: float


class _StackedODE:
    """The loops' realized models side by side (a class, so the plant it defines pickles)."""

    def __init__(self, parts: list[Plant]):
        self.parts = parts

    def __call__(self, x, u, p):
        out = []
        for part in self.parts:
            xs = ca.vertcat(*[x[s] for s in part.state_names])
            us = ca.vertcat(*[u[n] for n in part.input_names])
            dx = part.ode_function(xs, us, part.param_vector())
            out += [dx[i] for i in range(len(part.state_names))]
        return out


def _amplitude(name: str, output: str, input_name: str) -> float:
    """How far the record moves the input: enough for the output to move by its set-point span
    (``output_scale / |K|``), at most :data:`EXCITATION_FRACTION` of the input's scale."""
    bench = cases.get(name)
    cap = EXCITATION_FRACTION * input_scale(bench, input_name)
    gain = scales_of(name)[output].static_gain
    return cap if not gain else min(cap, output_scale(bench, output) / abs(gain))


def _record(name: str, output: str, input_name: str) -> Dataset:
    bench = cases.get(name)
    plant, op = bench.plant(), bench.operating_point[input_name]
    lows, highs = plant.bounds_array("input")
    j = plant.input_names.index(input_name)
    amplitude = _amplitude(name, output, input_name)
    lower, upper = max(op - amplitude, lows[j]), min(op + amplitude, highs[j])
    T = scales_of(name)[output].time_scale
    period, ts = bench.control_period, bench.sample_time
    per = int(round(period / ts))
    steps = random_steps(RECORD_SAMPLES * period, period, {input_name: lower}, {input_name: upper},
                         dwell=(max(T / 2, period), max(3 * T, 2 * period)), seed=RECORD_SEED)
    # held for whole control periods and simulated at the benchmark's sample time (a coarse RK4
    # step would not integrate a fast reactor), then read once per control period: the ARX model's
    # sample time is the controller's; the other inputs stay at the operating point
    excitation = Excitation(u=np.repeat(steps.u, per, axis=0), sample_time=ts, input_names=[input_name],
                            kind=steps.kind, seed=steps.seed)
    scenario = dataclasses.replace(bench.scenario(), disturbances=(), setpoints={})
    data = collect(plant, excitation, scenario, seed=RECORD_SEED)
    i = data.output_names.index(output)
    return Dataset(u=data.u[::per, [data.input_names.index(input_name)]], y=data.y[::per, [i]], sample_time=period,
                   input_names=[input_name], output_names=[output], units=dict(data.units),
                   name=f"{name}-{output}", source=data.source)


def _fit(name: str, output: str, input_name: str) -> ArxFit:
    return arx_order_search(_record(name, output, input_name), ORDERS, realizable=True).best_fit


@functools.lru_cache(maxsize=None)
def learned_model(name: str) -> LearnedModel:
    """The stacked ARX model of the benchmark ``name`` (module docstring), once per process.

    Raises
    ------
    ExcitationError, LinearModelError
        When a record does not complete or no realizable ARX model fits it.
    """
    bench = cases.get(name)
    start = time.process_time()
    fits = {y: _fit(name, y, u) for y, u in bench.loops}
    parts = [fit.realize([y] + [f"{y}_{k}" for k in range(2, fit.order + 1)], u, y, name=f"arx_{y}")
             for (y, u), fit in zip(bench.loops, fits.values())]
    states = [s for part in parts for s in part.state_names]
    units = {k: v for part in parts for k, v in part.units.items()}
    inputs = bench.plant().input_names
    bounds = {u: (b.lower, b.upper) for u, b in bench.plant().bounds.items() if u in inputs}
    plant = Plant(f"{name}_arx", states, list(inputs), {}, _StackedODE(parts),
                  outputs=list(bench.outputs), units=units, bounds=bounds,
                  description=f"ARX models of {name}'s loops, fitted on open-loop records")
    return LearnedModel(plant, fits, RECORD_SAMPLES, time.process_time() - start)


@functools.lru_cache(maxsize=None)
def learning_obstacle(name: str) -> str | None:
    """Why no model can be learned for the benchmark ``name`` this way, or None."""
    bench = cases.get(name)
    lin = bench.plant().linearize(bench.operating_point, bench.operating_point)
    lam = np.linalg.eigvals(np.asarray(lin.A))
    unstable = lam[lam.real > UNSTABLE_TOL * np.maximum(1.0, np.abs(lam))]
    if unstable.size:
        return (f"the plant is open-loop unstable at the operating point (eigenvalue {unstable[0]:.3g}): an "
                "open-loop record diverges, and closed-loop identification is not in the suite")
    drifting = [f"{y}<-{u}" for (y, u) in bench.loops if scales_of(name)[y].static_gain is None]
    if drifting:
        return (f"the loop {', '.join(drifting)} integrates (no static gain): an open-loop record drifts away, and "
                "closed-loop identification is not in the suite")
    try:
        learned_model(name)
    except (ExcitationError, LinearModelError) as err:
        return f"no model could be learned: {err}"
    return None
