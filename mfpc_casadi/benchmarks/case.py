"""One benchmark plant of the suite: its model, operating point, loops, scenarios and source.

A :class:`Benchmark` is everything the suite needs to ask "is model-free control good enough here?"
of one plant: the nominal model with its **published** parameters and operating point, the
``(output, input)`` loops that decentralized controllers close (the MPCs control the same outputs
with every input), one closed-loop task (set-point steps, an unmeasured disturbance, measurement
noise), a **mismatch grid** (true plants whose parameters are off the model's), HEOL's flat
outputs where the plant is flat in them, and the reference the numbers come from.

The scenarios are built from these fields, the same for every controller:

- :meth:`Benchmark.scenario` -- the task on a given true plant (the nominal model by default):
  it starts at the operating point, follows ``setpoints``, takes ``disturbance`` unmeasured and
  measures the outputs with ``noise_std``;
- :meth:`Benchmark.grid` -- that task on the nominal plant and on every true plant of
  ``mismatch`` (``{label: {parameter: factor}}``: the true plant's parameter is the nominal one
  times ``factor``).

Examples
--------
>>> from mfpc_casadi.benchmarks import cases
>>> bench = cases.get("two_tanks")
>>> sorted(bench.grid())
['nabla +0.2', 'nabla -0.2', 'nominal']
>>> bench.scenario().x0["h2"] == bench.operating_point["h2"]
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

from mfpc_casadi.core.plant import Plant
from mfpc_casadi.core.scenario import Disturbance, Scenario

#: The label of the nominal true plant in :meth:`Benchmark.grid`.
NOMINAL = "nominal"


class BenchmarkError(ValueError):
    """A benchmark's definition does not fit its plant (names, operating point, scenario)."""


@dataclass(frozen=True)
class Benchmark:
    """A plant of the benchmark suite (module docstring).

    Attributes
    ----------
    name : str
        The registry key (``"quadruple_tank_nmp"``), ``[a-z0-9_]``.
    title : str
        A title for tables and figures.
    reference : str
        Where the model, parameters and operating point are published (authors, venue, year,
        equation or table).
    model : callable
        ``model() -> Plant``: the nominal plant (a module-level function, so it pickles).
    operating_point : mapping
        Every state and input of the plant at the published operating point (a steady state).
    loops : sequence of (str, str)
        The ``(output, input)`` pairs of the decentralized controllers (PI, iP, MFPC), each output
        and input once; their outputs are the controlled outputs of every controller.
    setpoints : mapping
        ``{output: ((time, value), ...)}`` for every controlled output (absolute values, the
        first at time 0, usually the operating point's).
    duration : float
        Length of the task (plant time unit).
    sample_time : float
        Measurement period.
    control_period : float
        Time between control moves (a whole multiple of ``sample_time``).
    disturbance : ParameterStep, InputBias or None
        The unmeasured disturbance of the task.
    noise_std : mapping
        Measurement-noise standard deviation per measured output (output unit).
    mismatch : mapping
        ``{label: {parameter: factor}}``: the true plants of the mismatch grid.
    flat_outputs : sequence of str or None
        HEOL's flat outputs (one per input) when the plant is flat in outputs that are the
        controlled ones; None when HEOL does not apply, ``not_flat`` then says why.
    not_flat : str
        Why HEOL does not apply (a row of the leaderboard says it), when ``flat_outputs`` is None.
    quick_duration : float or None
        The shorter task of ``--quick`` (default: ``duration``).
    what_it_tests : str
        One sentence: the difficulty this plant puts to a controller.
    """

    name: str
    title: str
    reference: str
    model: Callable[[], Plant]
    operating_point: Mapping[str, float]
    loops: Sequence[tuple[str, str]]
    setpoints: Mapping[str, Sequence[tuple[float, float]]]
    duration: float
    sample_time: float
    control_period: float
    disturbance: Disturbance | None = None
    noise_std: Mapping[str, float] = field(default_factory=dict)
    mismatch: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    flat_outputs: Sequence[str] | None = None
    not_flat: str = ""
    quick_duration: float | None = None
    what_it_tests: str = ""

    def __post_init__(self):
        object.__setattr__(self, "loops", tuple(tuple(pair) for pair in self.loops))
        object.__setattr__(self, "setpoints", {y: tuple(tuple(c) for c in v) for y, v in self.setpoints.items()})
        if self.flat_outputs is not None:
            object.__setattr__(self, "flat_outputs", tuple(self.flat_outputs))
        elif not self.not_flat:
            raise BenchmarkError(f"benchmark {self.name!r}: give flat_outputs, or not_flat (why HEOL does not apply)")
        if not self.name.replace("_", "").isalnum() or self.name.lower() != self.name:
            raise BenchmarkError(f"benchmark name {self.name!r}: use lower-case letters, digits and '_'")

    @property
    def outputs(self) -> tuple[str, ...]:
        """The controlled outputs, in the loops' order."""
        return tuple(y for y, _ in self.loops)

    @property
    def inputs(self) -> tuple[str, ...]:
        """The inputs of the loops, in the loops' order."""
        return tuple(u for _, u in self.loops)

    def plant(self) -> Plant:
        """The nominal model (``model()``)."""
        return self.model()

    def true_plant(self, label: str = NOMINAL) -> Plant:
        """The true plant of the mismatch grid called ``label`` (the nominal model for ``"nominal"``)."""
        nominal = self.model()
        if label == NOMINAL:
            return nominal
        if label not in self.mismatch:
            raise BenchmarkError(f"benchmark {self.name!r} has no mismatch {label!r}; "
                                 f"it has {[NOMINAL, *self.mismatch]}")
        return nominal.with_params(**{p: f * nominal.params[p] for p, f in self.mismatch[label].items()})

    def scenario(self, label: str = NOMINAL, *, quick: bool = False, duration: float | None = None) -> Scenario:
        """The task on the true plant ``label`` (``quick``: the shorter ``quick_duration``).

        Parameters
        ----------
        label : str
            ``"nominal"`` or a key of ``mismatch``.
        quick : bool
            Use ``quick_duration``; set-point changes and the disturbance after it are dropped.
        duration : float, optional
            Another length (overrides ``quick``).
        """
        if duration is None:
            duration = (self.quick_duration or self.duration) if quick else self.duration
        x_names = self.model().state_names
        op = self.operating_point
        setpoints = {y: [(t, v) for t, v in changes if t < duration] for y, changes in self.setpoints.items()}
        disturbances = [self.disturbance] if self.disturbance is not None and self.disturbance.time < duration else []
        return Scenario(
            duration=duration, sample_time=self.sample_time, control_period=self.control_period,
            x0={k: op[k] for k in x_names}, u0={k: op[k] for k in self.model().input_names},
            setpoints=setpoints, disturbances=disturbances, noise_std=dict(self.noise_std),
            true_plant=self.true_plant(label), name=f"{self.name}-{label.replace(' ', '')}",
        )

    def grid(self, *, quick: bool = False, labels: Sequence[str] | None = None) -> dict[str, Scenario]:
        """``{label: scenario}`` for the nominal plant and every mismatch (or only ``labels``)."""
        labels = [NOMINAL, *self.mismatch] if labels is None else list(labels)
        return {label: self.scenario(label, quick=quick) for label in sorted(labels)}

    def check(self, tol: float = 1e-6) -> None:
        """Check the definition against its plant (names, bounds, steady operating point).

        Raises
        ------
        BenchmarkError
            Naming what does not fit.
        """
        plant = self.model()
        missing = [k for k in (*plant.state_names, *plant.input_names) if k not in self.operating_point]
        if missing:
            raise BenchmarkError(f"benchmark {self.name!r}: the operating point misses {missing}")
        for y, u in self.loops:
            if y not in plant.output_names or u not in plant.input_names:
                raise BenchmarkError(f"benchmark {self.name!r}: loop ({y!r}, {u!r}) needs a measured output of "
                                     f"{list(plant.output_names)} and an input of {list(plant.input_names)}")
        if sorted(self.setpoints) != sorted(self.outputs):
            raise BenchmarkError(f"benchmark {self.name!r}: set-points for {sorted(self.setpoints)}, "
                                 f"but the loops control {sorted(self.outputs)}")
        x = [self.operating_point[k] for k in plant.state_names]
        u = [self.operating_point[k] for k in plant.input_names]
        drift = plant.rhs(x, u)
        scale = [max(1.0, abs(v)) for v in x]
        worst = max(abs(d) / s for d, s in zip(drift, scale))
        if not math.isfinite(worst) or worst > tol:
            raise BenchmarkError(f"benchmark {self.name!r}: the operating point is not a steady state "
                                 f"(largest |dx/dt| / max(1, |x|) = {worst:.3g} > {tol:g})")
        for label, changes in self.mismatch.items():
            unknown = [p for p in changes if p not in plant.params]
            if unknown:
                raise BenchmarkError(f"benchmark {self.name!r}: mismatch {label!r} changes unknown parameter(s) "
                                     f"{unknown}; the plant has {list(plant.params)}")

    def uncertain_parameters(self, most: int = 1) -> dict[str, list[float]]:
        """For multi-stage NMPC: the first ``most`` parameters of the mismatch grid (in the order they
        appear), each with its smallest, nominal and largest value over the grid (a tree of at
        most ``3 ** most`` scenarios: every parameter of a large grid would make it too slow).

        Parameters
        ----------
        most : int
            How many parameters. Default: 1 (three scenarios: a tree of nine took 3 to 10 times
            longer per update on the quadruple tank and the Van de Vusse reactor).
        """
        nominal = self.model().params
        factors: dict[str, set[float]] = {}
        for changes in self.mismatch.values():
            for p, f in changes.items():
                if p in factors or len(factors) < most:
                    factors.setdefault(p, {1.0}).add(float(f))
        return {p: [nominal[p] * min(fs), nominal[p], nominal[p] * max(fs)] for p, fs in factors.items()}
