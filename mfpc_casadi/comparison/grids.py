"""Scenario grids for robustness studies: a base scenario varied along named axes.

An :class:`Axis` is a name, a few values and how a value changes a scenario. The helpers build
the usual ones — the true plant's mismatch (:func:`true_plant_axis`, :func:`param_axis`), the
measurement noise (:func:`noise_axis`), a disturbance's size or time (:func:`disturbance_axis`),
the set-point schedule (:func:`setpoint_axis`) — and :func:`scenario_grid` takes their product,
with readable names such as ``"nabla=+0.20,noise=0.10"``.

Examples
--------
>>> from mfpc_casadi import plants
>>> grid = scenario_grid(plants.two_tanks_scenario(duration=10.0),
...                      true_plant_axis("nabla", [-0.2, 0.2], lambda v: plants.two_tanks(nabla=v)),
...                      noise_axis([0.0, 0.1]))
>>> list(grid)
['nabla=-0.20,noise=0.00', 'nabla=-0.20,noise=0.10', 'nabla=+0.20,noise=0.00', 'nabla=+0.20,noise=0.10']
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

from mfpc_casadi.core.plant import Plant
from mfpc_casadi.core.scenario import InputBias, ParameterStep, Scenario, ScenarioError


@dataclass(frozen=True)
class Axis:
    """One dimension of a scenario grid.

    Attributes
    ----------
    name : str
        Label in the scenario names (``name=value``).
    values : tuple
        The values taken along the axis.
    apply : callable
        ``apply(scenario, value) -> Scenario``: the scenario with this value.
    fmt : str
        Format of a value in the names (default ``"{:+.2f}"`` for numbers).
    labels : tuple of str, optional
        Labels of the values, instead of ``fmt`` (e.g. the names of set-point schedules).
    """

    name: str
    values: tuple
    apply: Callable[[Scenario, Any], Scenario]
    fmt: str = "{:+.2f}"
    labels: tuple[str, ...] | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name or "," in self.name or "=" in self.name:
            raise ScenarioError(f"axis name must be a non-empty string without ',' or '=', got {self.name!r}")
        object.__setattr__(self, "values", tuple(self.values))
        if not self.values:
            raise ScenarioError(f"axis {self.name!r} has no values")
        if self.labels is not None and len(self.labels) != len(self.values):
            raise ScenarioError(f"axis {self.name!r}: {len(self.labels)} labels for {len(self.values)} values")
        if len(set(self.value_labels)) != len(self.values):
            raise ScenarioError(f"axis {self.name!r}: values {self.value_labels} do not have distinct labels")

    @property
    def value_labels(self) -> tuple[str, ...]:
        """How each value is written in scenario names."""
        if self.labels is not None:
            return tuple(self.labels)
        return tuple(self.fmt.format(v) if isinstance(v, (int, float)) else str(v) for v in self.values)


def true_plant_axis(name: str, values: Sequence, make_plant: Callable[[Any], Plant], fmt: str = "{:+.2f}") -> Axis:
    """The simulated (true) plant made by ``make_plant(value)``: mismatch with the controllers' model.

    Parameters
    ----------
    name : str
        Axis label, e.g. ``"nabla"``.
    values : sequence
        Values passed to ``make_plant``.
    make_plant : callable
        ``make_plant(value) -> Plant`` (same states and inputs as the model), e.g.
        ``lambda v: plants.two_tanks(nabla=v)``.
    fmt : str
        Format of the values in names.
    """
    return Axis(name, tuple(values), lambda sc, v: dataclasses.replace(sc, true_plant=make_plant(v)), fmt)


def param_axis(param: str, values: Sequence[float], model: Plant, fmt: str = "{:.4g}") -> Axis:
    """The true plant is ``model.with_params(param=value)`` (or the base scenario's true plant so changed).

    Parameters
    ----------
    param : str
        A parameter of ``model``.
    values : sequence of float
        Its values in the true plant.
    model : Plant
        The controllers' model (used when the base scenario has no true plant of its own).
    fmt : str
        Format of the values in names.
    """
    if param not in model.params:
        raise ScenarioError(f"{param!r} is not a parameter of {model.name!r}; parameters: {list(model.params)}")
    return Axis(param, tuple(values),
                lambda sc, v: dataclasses.replace(sc, true_plant=(sc.true_plant or model).with_params(**{param: v})), fmt)


def noise_axis(values: Sequence[float], fmt: str = "{:.2f}") -> Axis:
    """The measurement-noise standard deviation (one value for every output).

    Parameters
    ----------
    values : sequence of float
        Standard deviations, >= 0.
    fmt : str
        Format of the values in names.
    """
    return Axis("noise", tuple(values), lambda sc, v: dataclasses.replace(sc, noise_std=v), fmt)


def disturbance_axis(name: str, values: Sequence[float], index: int = 0, field: str = "value",
                     fmt: str = "{:+.3g}") -> Axis:
    """The value (or the time, ``field="time"``) of the base scenario's disturbance number ``index``.

    Parameters
    ----------
    name : str
        Axis label, e.g. ``"F0_step"``.
    values : sequence of float
        The disturbance's values (or times).
    index : int
        Which of the base scenario's disturbances.
    field : {"value", "time"}
        What the axis changes.
    fmt : str
        Format of the values in names.
    """
    if field not in ("value", "time"):
        raise ScenarioError(f"disturbance_axis field must be 'value' or 'time', got {field!r}")

    def apply(sc: Scenario, v) -> Scenario:
        if not 0 <= index < len(sc.disturbances):
            raise ScenarioError(f"the base scenario has {len(sc.disturbances)} disturbance(s); no index {index}")
        events = list(sc.disturbances)
        if not isinstance(events[index], (ParameterStep, InputBias)):  # pragma: no cover - Scenario checks
            raise ScenarioError(f"disturbance {events[index]!r} cannot be varied")
        events[index] = dataclasses.replace(events[index], **{field: float(v)})
        return dataclasses.replace(sc, disturbances=sorted(events, key=lambda d: d.time))

    return Axis(name, tuple(values), apply, fmt)


def setpoint_axis(schedules: Mapping[str, Mapping[str, Any]], name: str = "setpoints") -> Axis:
    """Named set-point schedules: ``{"steps": {"h2": [(0, 3), (100, 5)]}, ...}``.

    Parameters
    ----------
    schedules : mapping
        Label -> the scenario's ``setpoints`` mapping.
    name : str
        Axis label.
    """
    labels = tuple(schedules)
    return Axis(name, tuple(schedules.values()), lambda sc, v: dataclasses.replace(sc, setpoints=v), labels=labels)


def scenario_grid(base: Scenario, *axes: Axis) -> dict[str, Scenario]:
    """Every combination of the axes' values applied to ``base``, by name.

    Parameters
    ----------
    base : Scenario
        The scenario varied.
    *axes : Axis
        The dimensions, in the order of the names (``"nabla=+0.20,noise=0.10"``).

    Returns
    -------
    dict of str to Scenario
        In the order of the product (the last axis varies fastest); each scenario's ``name``
        is its key.
    """
    if not isinstance(base, Scenario):
        raise ScenarioError(f"scenario_grid needs a Scenario as its base, got {type(base).__name__}")
    names = [a.name for a in axes]
    if len(set(names)) != len(names):
        raise ScenarioError(f"axis names must differ, got {names}")
    if not axes:
        return {base.name or "base": base}
    grid = {}
    for combo in itertools.product(*(list(zip(a.value_labels, a.values)) for a in axes)):
        sc = base
        for axis, (_, value) in zip(axes, combo):
            sc = axis.apply(sc, value)
        key = ",".join(f"{axis.name}={label}" for axis, (label, _) in zip(axes, combo))
        grid[key] = dataclasses.replace(sc, name=key)
    return grid


def _is_zero(label: str) -> bool:
    try:
        return float(label.strip().rstrip("%")) == 0.0
    except ValueError:
        return False


def nominal_scenario(names: Sequence[str]) -> str:
    """The grid's nominal scenario: the name with the most axis values at zero.

    In :func:`scenario_grid`'s names (``"nabla=+0.00,noise=0.00"``, ``"F0_step=+0%,k0=+0%"``) a
    zero is the unperturbed case: the exact model, no noise, no extra step. Between names with as
    many zeros, the one with zeros on the earlier axes (the grid's first axis is its main one);
    then the first in order, so names that are not ``axis=value`` pairs give the first one.

    Parameters
    ----------
    names : sequence of str
        Scenario names, e.g. the keys of a grid.

    Returns
    -------
    str
        One of ``names``.

    Examples
    --------
    >>> nominal_scenario(["nabla=-0.40,noise=0.00", "nabla=+0.00,noise=0.10", "nabla=+0.00,noise=0.00"])
    'nabla=+0.00,noise=0.00'
    >>> nominal_scenario(["step", "ramp"])
    'step'
    """
    names = list(names)
    if not names:
        raise ScenarioError("nominal_scenario needs at least one scenario name, got none")

    def zeros(name: str) -> tuple[int, tuple[bool, ...]]:
        flags = tuple(_is_zero(part.split("=", 1)[1]) for part in str(name).split(",") if "=" in part)
        return sum(flags), flags

    best = max(zeros(n) for n in names)
    return next(n for n in names if zeros(n) == best)
