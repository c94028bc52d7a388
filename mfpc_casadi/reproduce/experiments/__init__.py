"""Named experiments: ready (plant, controller, scenario) triples, found by ``mfpc-casadi list``.

Each module of this package registers its experiments with :func:`register` when imported; the
registry imports every module here on first use. To add an experiment, copy
:mod:`mfpc_casadi.reproduce.experiments.pi` into a new module of this package and edit it.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass
from typing import Callable

from mfpc_casadi.controllers.base import Controller
from mfpc_casadi.core.panels import Panel, plot_panels
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.core.scenario import Scenario
from mfpc_casadi.engine.result import Result
from mfpc_casadi.engine.simulate import simulate


class UnknownExperimentError(KeyError):
    """No experiment has that name."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it one readable line
        return str(self.args[0])


@dataclass(frozen=True)
class Experiment:
    """A named, ready-to-run case.

    Attributes
    ----------
    name : str
        ``<plant>-<controller>[-variant]``, e.g. ``"cstr-mfpc"``, ``"two_tanks-nmpc"``.
    plant : Plant
        The experiment's plant (the controller's model); its ``name`` is the key of
        ``mfpc-casadi compare PLANT`` (``"cstr"``, ``"two_tanks"``).
    description : str
        One line for ``mfpc-casadi list``.
    build : callable
        ``build() -> (model, controller, scenario)``; called afresh for every run.
    panels : callable
        ``panels(result) -> list of Panel``: the paper-style figure layout.
    title : str
        Figure title.
    in_comparison : bool
        Whether ``compare`` includes it (variants such as paper-literal settings do not).
    model_info : callable or None
        ``model_info() -> dict``: columns a comparison table adds for a controller whose model
        was learned from data (samples, training time, parameters, check RMSE).
    train : callable or None
        ``train()``: fits the model the experiment learns into the fit cache
        (:mod:`mfpc_casadi.learning.cache`), so that ``build`` then loads it. ``mfpc-casadi
        reproduce`` calls it first, on a worker process of its own, so that the training overlaps
        the other experiments and the studies, and runs the experiment once it is done. It must
        pickle (a module-level function, or a ``functools.partial`` of one): it is sent to the
        worker, which does not see this process's registry.
    """

    name: str
    plant: Plant
    description: str
    build: Callable[[], tuple[Plant, Controller, Scenario]]
    panels: Callable[[Result], list[Panel]]
    title: str = ""
    in_comparison: bool = True
    model_info: Callable[[], dict] | None = None
    train: Callable[[], object] | None = None

    def __post_init__(self):
        if not isinstance(self.plant, Plant):
            raise TypeError(f"experiment {self.name!r}: plant must be a Plant, got {self.plant!r}")
        if not self.name.startswith(f"{self.plant.name}-"):
            raise ValueError(f"experiment {self.name!r} must be named '{self.plant.name}-<controller>[-variant]'")

    @property
    def plant_key(self) -> str:
        """The plant's name, the key ``mfpc-casadi compare`` takes."""
        return self.plant.name

    def run(self, seed: int = 0) -> Result:
        """Build and simulate it; the result carries the experiment's name."""
        model, controller, scenario = self.build()
        result = simulate(model, controller, scenario, seed=seed)
        result.experiment_name = self.name
        return result

    def figure(self, result: Result):
        """The paper-style figure of a result of this experiment."""
        return plot_panels(result, self.panels(result), title=self.title or self.name)


_REGISTRY: dict[str, Experiment] = {}
_DISCOVERED = False


def register(experiment: Experiment) -> Experiment:
    """Add an experiment to the registry (a name may be registered once)."""
    if experiment.name in _REGISTRY:
        raise ValueError(f"experiment {experiment.name!r} is registered twice")
    _REGISTRY[experiment.name] = experiment
    return experiment


def _discover() -> None:
    global _DISCOVERED
    if not _DISCOVERED:
        _DISCOVERED = True
        for module in pkgutil.iter_modules(__path__):
            importlib.import_module(f"{__name__}.{module.name}")


def names() -> list[str]:
    """All experiment names, sorted."""
    _discover()
    return sorted(_REGISTRY)


def get(name: str) -> Experiment:
    """The experiment called ``name`` (a clear error listing the names otherwise)."""
    _discover()
    if name not in _REGISTRY:
        raise UnknownExperimentError(f"unknown experiment {name!r}; known: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name]


def for_plant(plant: str) -> list[Experiment]:
    """The experiments of one plant (by its name) that take part in comparisons."""
    _discover()
    found = [e for e in _REGISTRY.values() if e.plant_key == plant and e.in_comparison]
    if not found:
        plants = sorted({e.plant_key for e in _REGISTRY.values()})
        raise UnknownExperimentError(f"no experiments for plant {plant!r}; plants: {', '.join(plants)}")
    return sorted(found, key=lambda e: e.name)


def comparison_rows(results: list[Result]) -> list[dict]:
    """Summary rows of experiment runs, with the learned models' columns where an experiment has them."""
    from mfpc_casadi.comparison.tables import summary_rows

    rows = summary_rows(results)
    for row, res in zip(rows, results):
        exp = _REGISTRY.get(res.experiment_name)
        if exp is not None and exp.model_info is not None:
            row.update(exp.model_info())
    return rows


def run(name: str, seed: int = 0) -> Result:
    """Run the experiment called ``name``."""
    return get(name).run(seed=seed)
