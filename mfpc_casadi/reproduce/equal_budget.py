"""The equal-budget studies: every controller family tuned with the same budget, then the mismatch grid.

The robustness studies of :mod:`mfpc_casadi.reproduce.robustness` run the shipped experiments' hand tunings,
made once, by hand, with unequal effort. Here every family of :mod:`mfpc_casadi.reproduce.families` (MFPC,
iP, HEOL, NMPC, LinearMPC, PI) is tuned by :func:`~mfpc_casadi.tune_controller` with the same
budget of trials, the same sampler seed, the same scenarios and the same seeds, starting from its
hand tuning (``initial``, one of the budget's trials, so a tuned controller is never worse than the
hand-tuned one on the scenarios it was tuned on); then the winners run on the study's mismatch
grid, with other noise seeds.

What the tuning sees, and what it does not:

``two_tanks-tuned``
    Tuned on the exact model (``nabla = 0``) at every noise level of the grid, with the noise seeds
    ``TUNING_SEED, TUNING_SEED + 1, ...`` (as many as the study has); evaluated on the whole
    ``nabla`` grid with the study's seeds ``0, 1, ...``: the model mismatch and the noise
    realizations are held out.
``cstr-tuned``
    Tuned on the exact model (``k0`` and ``dH`` as in the controllers' model) for every F0 step of
    the grid (noise-free: one seed); evaluated on the whole grid: the mismatch of ``k0`` and ``dH``
    is held out.

The objective is ``tune_controller``'s ``"iae"``: the mean over the runs of the IAE of each
controlled output over its scale (the set-point span, or the set-point's magnitude in a regulation
scenario like the CSTR's), summed over the outputs; a diverged or failed run ranks a trial last.

Examples
--------
>>> from mfpc_casadi.reproduce import equal_budget
>>> from mfpc_casadi.reproduce import robustness
>>> tiny = robustness.Size(nabla=(0.0, 0.2), noise=(0.0,), seeds=1, f0_step=(0.1,), mismatch=(0.0,), budget=2)
>>> cmp = equal_budget.run_cstr_tuned(tiny, progress=False)              # doctest: +SKIP
>>> sorted(cmp.tunings)                                                  # doctest: +SKIP
['HEOL', 'LinearMPC', 'MFPC', 'NMPC', 'PI', 'iP']
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Mapping, Sequence

from mfpc_casadi import plants
from mfpc_casadi.comparison.runner import Comparison
from mfpc_casadi.comparison.controller_tuning import ControllerTuning, tune_controller
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.reproduce.families import families
from mfpc_casadi.reproduce.robustness import cstr_grid, cstr_medians, run_grid, tanks_grid, tanks_medians

#: The first noise seed of the tunings (the evaluations use 0, 1, ...: held out).
TUNING_SEED = 1000


@dataclass
class TunedComparison(Comparison):
    """A :class:`~mfpc_casadi.comparison.runner.Comparison` of tuned controllers, with their tunings.

    Attributes
    ----------
    tunings : dict
        ``{family: ControllerTuning}``: the search behind each controller of the table.
    """

    tunings: dict = field(default_factory=dict)


def tune_families(plant: Plant, scenarios: Mapping, *, budget: int, seeds: Sequence[int], executor=None,
                  progress: bool | None = None, store=None) -> dict[str, ControllerTuning]:
    """Tune every family of ``plant`` with the same budget, scenarios and seeds.

    Parameters
    ----------
    plant : Plant
        The controllers' model, ``plants.cstr()`` or ``plants.two_tanks()`` (its name picks the
        families: :func:`~mfpc_casadi.reproduce.families.families`).
    scenarios : mapping of str to Scenario
        What every trial runs.
    budget : int
        Trials per family.
    seeds : sequence of int
        The noise seeds of every trial.
    executor, progress, store
        As in :func:`~mfpc_casadi.tune_controller` (a store is shared by the families: a rerun
        reuses every run).

    Returns
    -------
    dict
        ``{family: ControllerTuning}``, in the families' order.
    """
    return {name: tune_controller(fam.make, fam.space, plant, scenarios, budget=budget, seeds=list(seeds),
                                  executor=executor, store=store, progress=progress, sampler_seed=0,
                                  initial=fam.hand)
            for name, fam in families(plant.name).items()}


def _with_tunings(cmp: Comparison, tunings: dict[str, ControllerTuning]) -> TunedComparison:
    return TunedComparison(**{f.name: getattr(cmp, f.name) for f in dataclasses.fields(Comparison)},
                           tunings=tunings)


def _winners(tunings: dict[str, ControllerTuning]) -> dict:
    return {name: t.factory() for name, t in tunings.items()}


def _noise_of(scenario) -> float:
    return scenario.noise_std


def run_two_tanks_tuned(size, seeds: Sequence[int] | None = None, **compare_kwargs) -> TunedComparison:
    """``two_tanks-tuned`` at ``size`` (its ``budget``; ``seeds`` default ``0 .. size.seeds - 1``).

    ``compare_kwargs`` go to the tunings and to the evaluation (``executor``, ``progress``, ``store``).
    """

    grid, axes = tanks_grid(size.nabla, size.noise)
    seeds = list(range(size.seeds)) if seeds is None else list(seeds)
    nominal = {k: sc for k, sc in grid.items() if axes[k]["nabla"] == 0}
    tunings = tune_families(plants.two_tanks(), nominal, budget=size.budget,
                            seeds=[TUNING_SEED + i for i in range(len(seeds))], **compare_kwargs)
    cmp = run_grid(plants.two_tanks(), _winners(tunings), grid, axes, seeds, _noise_of, **compare_kwargs)
    return _with_tunings(cmp, tunings)


def run_cstr_tuned(size, seeds: Sequence[int] | None = None, **compare_kwargs) -> TunedComparison:
    """``cstr-tuned`` at ``size`` (its ``budget``); noise-free, so one seed."""

    grid, axes = cstr_grid(size.f0_step, size.mismatch)
    seeds = [0] if seeds is None else list(seeds)
    nominal = {k: sc for k, sc in grid.items() if axes[k]["k0_error"] == 0 and axes[k]["dH_error"] == 0}
    tunings = tune_families(plants.cstr(), nominal, budget=size.budget, seeds=[TUNING_SEED], **compare_kwargs)
    cmp = run_grid(plants.cstr(), _winners(tunings), grid, axes, seeds, _noise_of, **compare_kwargs)
    return _with_tunings(cmp, tunings)


def tunings_markdown(cmp: TunedComparison) -> str:
    """The tunings as Markdown: per family, the hand tuning's score (the first trial) and the tuned
    score on the tuning scenarios, the trials with diverged or failed runs, the tuned parameters."""
    lines = ["| family | hand-tuned score | tuned score | trials with bad runs | tuned parameters |",
             "|---|---|---|---|---|"]
    for name, t in cmp.tunings.items():
        hand = t.trials.iloc[0]["value"]
        bad = int(((t.trials["diverged"] + t.trials["failed"]) > 0).sum())
        params = ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in t.params.items())
        lines.append(f"| {name} | {hand:.4g} | {t.value:.4g} | {bad} of {t.budget} | {params} |")
    return "\n".join(lines) + "\n"


def tanks_tuned_medians(cmp: TunedComparison) -> str:
    """The two-tank median table of the tuned controllers, then their tunings."""

    return f"{tanks_medians(cmp)}\n### the tunings (on nabla = 0, seeds {TUNING_SEED}..)\n\n{tunings_markdown(cmp)}"


def cstr_tuned_medians(cmp: TunedComparison) -> str:
    """The CSTR median table of the tuned controllers, then their tunings."""

    return f"{cstr_medians(cmp)}\n### the tunings (on the exact model, every F0 step)\n\n{tunings_markdown(cmp)}"
