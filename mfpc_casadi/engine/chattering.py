"""Chattering inputs: a loop that completes, status ``ok``, while its input flips across its range.

A model-free loop with too short an estimator window (or too high a gain) for its sensor's noise
passes the noise on to the input amplified: the Van der Pol oscillator with ``|u| <= 5``, an
order-2 loop of 3-sample window and measurement noise of std 0.002 ends with its input at ±5
for 85 % of the run, switching from one bound to the other every few samples. Its error figures
look merely "not great" (final error 0.06); :func:`detect_chattering` says what happened.

Definition, on the applied input ``u`` over a run's intervals (what the actuator does: the part of
a request beyond the bounds never reaches it; ``total_variation`` and ``saturation_fraction``
count the same intervals):

1. **moves**: the nonzero changes ``d = u_{k+1} - u_k`` (an exact hold is no move).
2. **control instants**: a loop with a control period of ``m`` samples moves only at multiples
   of ``m`` samples, so ``m`` is taken as the greatest common divisor of the distances between
   moves (``samples_per_period``), and the run has ``n // m`` control instants for ``n``
   intervals: the count is per control move, not per sample, so a held input is judged as often
   as it can move. (A slow limit cycle switches after irregular numbers of samples: divisor 1,
   one instant per sample. A switch after exactly the same number of samples every time looks
   like a held input flipping at each control instant, and is judged so.)
3. **large reversals**: a move that goes against the move before it (the input turns back) and
   is at least ``move_size`` (a quarter) of the input's ``span``: the bound span where both
   bounds are finite; with one finite bound, the farthest the input went from it; else the
   input's own range over the run (:func:`input_span`; a spike widens the last two, which can
   only hide chattering, never invent it). Without any bound, an input that only holds a level
   has a range made of its noise: give it bounds for a verdict against them.
4. **chattering** when the large reversals are more than ``max_fraction`` (a quarter) of the
   control instants and at least ``min_reversals``: ``chattering_fraction`` is that share.

Why there: the line sits between what the shipped experiments do and what the over-tuned loops
do, with a factor of 2 on either side. Measured (seed 0, ``mfpc-casadi list``): no shipped run
exceeds 0.12 (``cstr-mfpc2``'s ``Tc``, which rings for six control periods after the inlet-flow
step, 6 of 49 instants, then settles: a transient, not chattering); every other run is at 0.02
or less, including the busy pump of ``two_tanks-mfpc2`` (0.0005: input total variation 719 over
400 s, but its moves are noise of a few % of its range, which ``total_variation`` reports, not
bang-bang); the Van der Pol loop above is at 0.54 (0.48 with noise 0.0005). What the flag does
not call chattering: an input that rests on one bound and leaves it in spikes (an order-2 MFPC
of 1-s window on the noisy tanks: at 0 for 63 % of the run, spikes up to 12, fraction 0.09), which
``saturation_fraction`` and ``total_variation`` report; and a slow limit cycle between the bounds
(``van_der_pol-ip-order1``: 0.0001), which the oscillation flag reports. For white noise on
an input (no loop), the fraction passes 0.25 when its standard deviation reaches 0.17 of the
span (0.07 at 0.1, 0 at 0.05): an input that is mostly noise at the scale of its range.

Examples
--------
>>> import numpy as np
>>> bang_bang = np.where(np.arange(400) % 2 == 0, 5.0, -5.0)      # a bound-to-bound switch every sample
>>> ch = detect_chattering(bang_bang, bounds=(-5.0, 5.0))
>>> ch.chattering, round(ch.fraction, 4), ch.reversals             # the first move reverses nothing
(True, 0.9975, 398)
>>> steps = np.repeat([0.0, 2.0, 1.0, 3.0], 100)                    # set-point steps, held
>>> detect_chattering(steps, bounds=(-5.0, 5.0)).chattering
False
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

#: A change of the input smaller than this, relative to ``max(1, |u|)``, is rounding, not a move
#: (an MFPC recomputes the same held input to within 1e-13).
MOVE_TOL = 1e-12


class ChatteringError(ValueError):
    """A chattering-detector setting or signal is not usable (the message names it)."""


class ChatteringWarning(UserWarning):
    """A run completed while an input chattered: large moves that reverse at most control instants."""


@dataclass(frozen=True)
class ChatteringSettings:
    """When an input counts as chattering (see the module docstring).

    Parameters
    ----------
    move_size : float
        Smallest reversing move that counts, as a fraction of the input's span, in (0, 1].
    max_fraction : float
        Largest share of the control instants with such a reversal that is not chattering, in (0, 1).
    min_reversals : int
        Fewest large reversals for a verdict of chattering (``>= 1``: a short run's two flips are
        not a pattern).

    Examples
    --------
    >>> ChatteringSettings(move_size=0.5).max_fraction
    0.25
    """

    move_size: float = 0.25
    max_fraction: float = 0.25
    min_reversals: int = 5

    def __post_init__(self):
        if not (isinstance(self.move_size, (int, float)) and 0 < self.move_size <= 1):
            raise ChatteringError(f"move_size must lie in (0, 1] (a fraction of the input's span), "
                                  f"got {self.move_size!r}")
        if not (isinstance(self.max_fraction, (int, float)) and 0 < self.max_fraction < 1):
            raise ChatteringError(f"max_fraction must lie in (0, 1) (a share of the control instants), "
                                  f"got {self.max_fraction!r}")
        if isinstance(self.min_reversals, bool) or not isinstance(self.min_reversals, (int, np.integer)) \
                or self.min_reversals < 1:
            raise ChatteringError(f"min_reversals must be an integer >= 1, got {self.min_reversals!r}")


@dataclass(frozen=True)
class Chattering:
    """What :func:`detect_chattering` found.

    Attributes
    ----------
    chattering : bool
        Large reversals at more than ``max_fraction`` of the control instants (and enough of them).
    fraction : float
        Large reversals per control instant (``chattering_fraction`` in the metrics), in [0, 1].
    reversals : int
        Moves that reverse the previous one by at least ``move_size`` of the span.
    control_instants : int
        Intervals over ``samples_per_period``: how often the input could move.
    samples_per_period : int
        The greatest common divisor of the distances between moves, in samples (1 when the input
        moves at most once).
    span : float
        The size the moves are judged against, in the input's unit.
    min_move : float
        The smallest reversing move that counts (``move_size * span``), in the input's unit.
    """

    chattering: bool
    fraction: float
    reversals: int
    control_instants: int
    samples_per_period: int
    span: float
    min_move: float


def input_span(u, bounds: tuple[float, float] | None = None) -> float:
    """The size an input's moves are judged against.

    Its bound span where both bounds are finite; with one finite bound (a pump's ``u >= 0``) the
    farthest the input went from it over the run; without bounds its range over the run (0 for a
    constant input). (The range alone would make a noisy input that only holds a level look all
    noise: in a 10-s PI run of the tanks at their set-point the pump's range, 0.22, is its noise,
    and a quarter of its instants would count as chattering; it delivers up to 0.99 above its
    bound, and none do.)

    Parameters
    ----------
    u : array_like
        The applied input over the run (non-finite values are left out).
    bounds : (float, float), optional
        Its lower and upper bounds.

    Returns
    -------
    float

    Examples
    --------
    >>> u = [1.0, 3.0, 2.0]
    >>> input_span(u, (-5.0, 5.0)), input_span(u, (0.0, float("inf"))), input_span(u), input_span(u, (-math.inf, 4.0))
    (10.0, 3.0, 2.0, 3.0)
    """
    v = np.asarray(u, dtype=float)
    v = v[np.isfinite(v)]
    lo, hi = (-math.inf, math.inf) if bounds is None else (float(bounds[0]), float(bounds[1]))
    if math.isfinite(lo) and math.isfinite(hi) and hi > lo:
        return hi - lo
    if not v.size:
        return 0.0
    if math.isfinite(lo):
        return float(np.max(v) - lo)
    if math.isfinite(hi):
        return float(hi - np.min(v))
    return float(np.ptp(v))


def detect_chattering(u, bounds: tuple[float, float] | None = None,
                      settings: ChatteringSettings = ChatteringSettings()) -> Chattering | None:
    """Whether the applied input ``u`` (one value per interval of a run) chatters.

    Parameters
    ----------
    u : array_like, shape (n,)
        The applied input on each interval (``Result.u[:-1]`` of one input).
    bounds : (float, float), optional
        Its lower and upper bounds (infinite where there is none).
    settings : ChatteringSettings
        The thresholds.

    Returns
    -------
    Chattering or None
        None when ``u`` holds a non-finite value (a run that did not complete) or fewer than
        two samples.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> u = 1.0 + 0.05 * rng.standard_normal(2000)          # small noise on a held level, |u| <= 5
    >>> ch = detect_chattering(u, bounds=(-5.0, 5.0))
    >>> ch.chattering, ch.reversals
    (False, 0)
    >>> held = np.repeat(np.where(np.arange(50) % 2 == 0, 1.0, -1.0), 10)   # flips at each 10-sample period
    >>> ch = detect_chattering(held)
    >>> ch.samples_per_period, ch.control_instants, ch.chattering
    (10, 49, True)
    """
    u = np.asarray(u, dtype=float)
    if u.ndim != 1:
        raise ChatteringError(f"u must be a 1-D array (one input over a run), got shape {u.shape}")
    if u.size < 2 or not np.all(np.isfinite(u)):
        return None
    span = input_span(u, bounds)
    d = np.diff(u)
    moves = np.flatnonzero(np.abs(d) > MOVE_TOL * np.maximum(1.0, np.abs(u[:-1])))
    per = int(np.gcd.reduce(np.diff(moves))) if moves.size > 1 else 1
    instants = max(1, d.size // per)
    if moves.size < 2 or not span > 0:
        return Chattering(chattering=False, fraction=0.0, reversals=0, control_instants=instants,
                          samples_per_period=per, span=span, min_move=settings.move_size * span)
    dm = d[moves]
    turned = np.sign(dm[1:]) != np.sign(dm[:-1])
    reversals = int(np.sum(turned & (np.abs(dm[1:]) >= settings.move_size * span)))
    fraction = min(1.0, reversals / instants)
    flagged = fraction > settings.max_fraction and reversals >= settings.min_reversals
    return Chattering(chattering=bool(flagged), fraction=float(fraction), reversals=reversals,
                      control_instants=instants, samples_per_period=per, span=span,
                      min_move=settings.move_size * span)


def chattering_message(controller: str, plant: str, chattering: dict[str, Chattering],
                       saturation: dict[str, float | None] | None = None) -> str:
    """The text of a :class:`ChatteringWarning`: which inputs chatter, how much, and what to change.

    Parameters
    ----------
    controller, plant : str
        Names of the run's controller and plant.
    chattering : dict of str to Chattering
        The chattering inputs and what the detector found.
    saturation : dict of str to float, optional
        Input -> fraction of the run in which it was saturated.

    Examples
    --------
    >>> ch = Chattering(chattering=True, fraction=0.54, reversals=4300, control_instants=8000,
    ...                 samples_per_period=1, span=10.0, min_move=2.5)
    >>> chattering_message("MFPC", "van_der_pol", {"u": ch}, {"u": 0.85})[:76]
    'MFPC on van_der_pol: input u chatters (54% of its 8000 control instants turn'
    """
    parts = []
    for u, ch in chattering.items():
        sat = (saturation or {}).get(u)
        cut = f", saturated {sat:.0%} of the run" if sat else ""
        parts.append(f"input {u} chatters ({ch.fraction:.0%} of its {ch.control_instants} control instants turn it "
                     f"back by {ch.min_move:.3g} or more, of a span of {ch.span:.3g}{cut})")
    return (f"{controller} on {plant}: {'; '.join(parts)}, though the run completed: the loop turns measurement "
            "noise or too high a gain into bang-bang moves — lengthen the estimator window, lower the gain (or "
            "raise |alpha|), or give tune_model_free the sensor's noise_std")


def warn_if_chattering(result, stacklevel: int = 3) -> None:
    """One :class:`ChatteringWarning` for a run of ``result`` whose inputs chatter (none otherwise).

    Parameters
    ----------
    result : Result
        A run (:meth:`~mfpc_casadi.engine.result.Result.chattering` says which inputs chatter).
    stacklevel : int
        Passed to :func:`warnings.warn` (the frame the warning points at).
    """
    found = {u: c for u, c in result.chattering().items() if c is not None and c.chattering}
    if found:
        warnings.warn(chattering_message(result.controller_name, result.plant_name, found,
                                         result.saturation_fractions()), ChatteringWarning, stacklevel=stacklevel)
