"""A controller family ready for equal-budget tuning: a builder, its search space, its starting point.

:func:`~mfpc_casadi.comparison.controller_tuning.tune_controller` tunes one family; a comparison of
tuned controllers is fair when every family's space is made by the same rule around its starting
point (:func:`family_around`) and every family gets the same budget. The equal-budget studies
(:mod:`mfpc_casadi.reproduce.families`) and the benchmark suite (:mod:`mfpc_casadi.benchmarks.families`)
build their families here.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

from mfpc_casadi.controllers.base import Controller


@dataclass(frozen=True)
class Family:
    """One controller family on one plant, ready for :func:`~mfpc_casadi.tune_controller`.

    Attributes
    ----------
    name : str
        The family's name in comparisons (``"PI"``, ``"NMPC"``, ...).
    make : callable
        ``make(**params) -> Controller``, a module-level function (picklable with
        :func:`functools.partial`, so process and dask executors can run it).
    space : mapping
        Parameter -> ``(low, high, "log" | "linear")`` or a list of choices.
    hand : mapping
        The starting point of the search, in the space's terms (inside the space): a shipped
        experiment's hand tuning, or a rule's (:mod:`mfpc_casadi.benchmarks.scales`).
    """

    name: str
    make: Callable[..., Controller]
    space: Mapping[str, object]
    hand: Mapping[str, object] = field(default_factory=dict)

    def factory(self, **params) -> Callable[[], Controller]:
        """A picklable ``() -> Controller`` for ``params`` (the hand tuning when none are given)."""
        return functools.partial(self.make, **(params or dict(self.hand)))


#: How far each continuous parameter is searched: from its hand value divided by this to the hand
#: value times this, on a log scale (the same for every parameter of every family).
SPAN = 4.0


def family_around(name: str, make: Callable[..., Controller], hand: Mapping[str, float],
                  horizons: Sequence[str] = (), span: float = SPAN) -> Family:
    """The family whose space is the same rule for everyone, around its starting point ``hand``.

    Every continuous parameter from ``hand / span`` to ``hand * span`` (log scale); a parameter
    ending in ``_samples`` (an estimator window, a whole number of samples) the same on the
    integers (at least 2); every MPC horizon named in ``horizons`` among ``hand / 2, hand, 2 hand``.

    Parameters
    ----------
    name : str
        The family's name.
    make : callable
        ``make(**params) -> Controller``.
    hand : mapping
        The starting point (positive values: signs belong in ``make``).
    horizons : sequence of str
        The integer horizons (searched among three choices).
    span : float
        The factor either side (> 1). Default :data:`SPAN`.

    Examples
    --------
    >>> fam = family_around("PI", dict, {"kp": 2.0, "window_samples": 20, "n_horizon": 10}, ["n_horizon"])
    >>> fam.space
    {'kp': (0.5, 8.0, 'log'), 'window_samples': (5, 80, 'log'), 'n_horizon': [5, 10, 20]}
    """
    if not span > 1:
        raise ValueError(f"span must be > 1, got {span!r}")
    bad = {k: v for k, v in hand.items() if k not in horizons and not v > 0}
    if bad:
        raise ValueError(f"family {name!r}: starting values must be positive (signs belong in make), got {bad}")

    def dimension(key, value):
        if key in horizons:
            return [max(1, value // 2), value, 2 * value]
        if key.endswith("_samples"):
            return (max(2, round(value / span)), round(value * span), "log")
        return (value / span, value * span, "log")
    return Family(name, make, {k: dimension(k, v) for k, v in hand.items()}, hand)


