"""Sustained oscillations (limit cycles) in a sampled signal: the end-of-run diagnostic of a loop.

A loop can complete, with status ``ok``, inside a limit cycle: a model-free loop of order 1 on a
plant of relative degree 2, or a gain too high for the input bounds, ends in a bang-bang
oscillation that the error integrals only show as "large". :func:`detect_oscillation` says so.

On a signal ``e(t_k)`` (the noise-free error ``y - y_sp`` of one output over the final part of a
run), with ``r = e - mean(e)`` and ``A0 = (P95(r) - P5(r)) / 2`` its robust half-range:

1. **crossings**: a Schmitt trigger counts a crossing of the mean each time ``r`` goes from below
   ``-h`` to above ``+h`` or back, ``h = hysteresis * A0``; each is timed at the last zero of
   ``r`` before it (linear interpolation). Noise smaller than ``h`` riding on a cycle adds none,
   and a slow drift crosses its mean once or twice: no cycles. (The mean, not a fitted line: a
   line fitted to ``k`` cycles of a sine is tilted by them and skews alternate periods by up to
   ``12 / (2 pi k)^2``, 1 % for 5 cycles; the price is that a drift larger than an oscillation
   on top of it hides the oscillation.)
2. **cycles**: every stretch between a crossing and the next-but-one in the same direction is a
   cycle (``c`` crossings give ``c - 2`` overlapping cycles, ``(c - 1) // 2`` disjoint ones). Its
   period is ``t_{i+2} - t_i``, its amplitude ``(p_i + p_{i+1}) / 2`` with ``p_i = max |r|`` over the
   half-cycle ``i`` (half the peak-to-peak of an asymmetric cycle, ``A`` for ``A sin``). Full
   periods, not half-periods: a bang-bang cycle spends different times above and below its mean.
3. **sustained** when all of: at least ``min_cycles`` disjoint cycles; regular periods (coefficient
   of variation ``std/mean <= max_period_cv = 0.15``: a limit cycle repeats, CV below 0.02 for
   those of tests/engine/test_oscillation.py, while noise gives crossings at random intervals, CV 0.18 to
   0.6 measured for white noise and for noise through loops of damping ratio 0.05 to 0.3: the
   band drops the crossings of the cycles that noise makes small); an amplitude that does not
   decay (mean amplitude of the last third of
   the cycles at least ``1 - max_decay`` times that of the first third: a damped transient fails
   this) and that is not negligible (median amplitude ``> amplitude_tol * scale``).

``scale`` is the size the amplitude is judged against; for a run (:func:`oscillation_scale`) the
set-point span (or the output's bound span, its set-point level, its range over the run). The
default ``amplitude_tol = 0.01``, 1 % of the span: the paper's loops end their steps closer than
that (two-tank MFPC: final errors of 0.01-0.02 m on steps of 2-4 m), so a cycle below it is no
worse than what the error figures already report, while the limit cycles this diagnostic is for
are far larger (the issue's ±5 bang-bang cycle of an iP on a Van der Pol plant: amplitude 0.9 to
2 on a span of 2; an iP of gain 1 on the two tanks: 0.95 m on 4 m). Noise-driven jitter may
exceed 1 % (0.12 m on the noisy tanks): it is the irregular periods that rule it out.

Everything is vectorized numpy: 0.3 ms for ``10**4`` samples of a cycle, 0.8 ms for noise (its
many crossings), so it runs after every run.

Examples
--------
>>> import numpy as np
>>> t = np.linspace(0.0, 50.0, 5001)
>>> osc = detect_oscillation(t, 0.8 * np.sin(2 * np.pi * t / 12.0))
>>> osc.oscillating, round(osc.amplitude, 3), round(osc.period, 3), osc.cycles   # 4.2 periods, 3 between crossings
(True, 0.8, 12.0, 3)
>>> detect_oscillation(t, np.exp(-t / 8.0) * np.sin(2 * np.pi * t / 5.0)).oscillating   # it decays
False
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np


class OscillationError(ValueError):
    """An oscillation-detector setting or signal is not usable (the message names it)."""


class OscillationWarning(UserWarning):
    """A run ended in a sustained oscillation (a limit cycle) of a controlled output."""


#: Fewest samples per cycle the detector needs: a window of fewer than ``min_cycles`` times this
#: (plus one) samples is too short to tell (``detect_oscillation`` returns None).
SAMPLES_PER_CYCLE = 8

#: Part of the final constant-set-point segment skipped before the analysis (the step's transient).
TRANSIENT_FRACTION = 1.0 / 3.0


@dataclass(frozen=True)
class OscillationSettings:
    """When a signal counts as a sustained oscillation (see the module docstring).

    Parameters
    ----------
    min_cycles : int
        Fewest disjoint cycles (``>= 2``).
    hysteresis : float
        Half-width of the Schmitt trigger as a fraction of the robust half-range ``A0``, in (0, 1).
    max_period_cv : float
        Largest coefficient of variation of the cycle periods (regularity), > 0.
    max_decay : float
        Largest relative drop of the amplitude from the first to the last third of the cycles, in (0, 1).
    amplitude_tol : float
        Smallest amplitude that counts, as a fraction of the scale, >= 0.

    Examples
    --------
    >>> OscillationSettings(min_cycles=4).max_period_cv
    0.15
    """

    min_cycles: int = 3
    hysteresis: float = 0.25
    max_period_cv: float = 0.15
    max_decay: float = 0.2
    amplitude_tol: float = 0.01

    def __post_init__(self):
        if isinstance(self.min_cycles, bool) or not isinstance(self.min_cycles, (int, np.integer)) \
                or self.min_cycles < 2:
            raise OscillationError(f"min_cycles must be an integer >= 2 (regularity needs two periods), "
                                   f"got {self.min_cycles!r}")
        for name, lo, hi in (("hysteresis", 0.0, 1.0), ("max_decay", 0.0, 1.0)):
            value = getattr(self, name)
            if not lo < value < hi:
                raise OscillationError(f"{name} must lie in ({lo:g}, {hi:g}), got {value!r}")
        if not self.max_period_cv > 0 or not math.isfinite(self.max_period_cv):
            raise OscillationError(f"max_period_cv must be a positive finite number, got {self.max_period_cv!r}")
        if not 0 <= self.amplitude_tol < math.inf:
            raise OscillationError(f"amplitude_tol must be a finite number >= 0, got {self.amplitude_tol!r}")


@dataclass(frozen=True)
class Oscillation:
    """What :func:`detect_oscillation` found.

    Attributes
    ----------
    oscillating : bool
        A sustained oscillation: enough regular, non-decaying, non-negligible cycles.
    amplitude : float
        Median cycle amplitude (half the peak-to-peak; the robust half-range ``A0`` when there
        is no cycle), in the signal's unit.
    period : float or None
        Median cycle period in the time unit of ``t`` (None: fewer than one cycle).
    cycles : int
        Disjoint cycles seen.
    period_cv : float or None
        Coefficient of variation of the periods (None: fewer than two cycles).
    decay_ratio : float or None
        Mean amplitude of the last third of the cycles over that of the first third.
    """

    oscillating: bool
    amplitude: float
    period: float | None
    cycles: int
    period_cv: float | None = None
    decay_ratio: float | None = None


def _as_signal(t, e) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    if t.ndim != 1 or t.shape != e.shape:
        raise OscillationError(f"t and e must be 1-D arrays of one length, got shapes {t.shape} and {e.shape}")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise OscillationError("t must be strictly increasing (sample instants, oldest first)")
    return t, e


def _crossings(t: np.ndarray, r: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Schmitt-trigger crossings of zero (band ``±h``): their interpolated times and the index of
    the first sample after each."""
    state = (r > h).view(np.int8) - (r < -h).view(np.int8)
    nz = np.flatnonzero(state)
    if nz.size < 2:
        return np.zeros(0), np.zeros(0, dtype=int)
    flips = nz[1:][state[nz[1:]] != state[nz[:-1]]]
    pos = r > 0
    zc = np.flatnonzero(pos[:-1] != pos[1:])  # r[k] and r[k+1] on either side of zero, r[k] != r[k+1]
    k = zc[np.searchsorted(zc, flips) - 1]  # the last zero before each flip (one lies between its states)
    times = t[k] + (t[k + 1] - t[k]) * r[k] / (r[k] - r[k + 1])
    return times, k + 1


def _cycle_stats(times: np.ndarray, starts: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Periods and amplitudes of the overlapping cycles between a crossing and the next-but-one."""
    half_peaks = np.maximum.reduceat(np.abs(r), starts)[:-1]  # the last stretch is not a whole half-cycle
    periods = times[2:] - times[:-2]
    amplitudes = (half_peaks[:-1] + half_peaks[1:]) / 2
    return periods, amplitudes


def detect_oscillation(t, e, scale: float = 1.0,
                       settings: OscillationSettings = OscillationSettings()) -> Oscillation | None:
    """Whether the sampled signal ``e(t)`` is a sustained oscillation (a limit cycle).

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample instants, strictly increasing (uniform or not).
    e : array_like, shape (n,)
        The signal, e.g. the noise-free error ``y - y_sp`` over the final part of a run.
    scale : float
        The size the amplitude is judged against (the set-point span for a run,
        :func:`oscillation_scale`): an amplitude up to ``settings.amplitude_tol * scale`` is negligible.
    settings : OscillationSettings
        The thresholds.

    Returns
    -------
    Oscillation or None
        None when the signal is too short to tell (fewer than
        ``SAMPLES_PER_CYCLE * min_cycles + 1`` samples) or holds a non-finite value.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> t = np.arange(0.0, 100.0, 0.1)
    >>> detect_oscillation(t, 0.05 * rng.standard_normal(t.size)).oscillating     # noise: irregular
    False
    >>> detect_oscillation(t[:10], np.sin(t[:10])) is None                          # too short to tell
    True
    """
    t, e = _as_signal(t, e)
    if not (math.isfinite(scale) and scale > 0):
        raise OscillationError(f"scale must be a positive finite number, got {scale!r}")
    if t.size < SAMPLES_PER_CYCLE * settings.min_cycles + 1 or not np.all(np.isfinite(e)):
        return None
    r = e - e.mean()
    ranks = [int(0.05 * (r.size - 1)), int(math.ceil(0.95 * (r.size - 1)))]  # P5 and P95, nearest rank
    lo, hi = np.partition(r, ranks)[ranks]
    a0 = float(hi - lo) / 2
    floor = settings.amplitude_tol * scale
    if not a0 > floor:  # also a constant signal: no band to trigger on
        return Oscillation(oscillating=False, amplitude=a0, period=None, cycles=0)
    times, starts = _crossings(t, r, settings.hysteresis * a0)
    cycles = max(0, (times.size - 1) // 2)
    if times.size < 3:
        return Oscillation(oscillating=False, amplitude=a0, period=None, cycles=cycles)
    periods, amplitudes = _cycle_stats(times, starts, r)
    third = max(1, amplitudes.size // 3)
    decay = float(np.mean(amplitudes[-third:]) / np.mean(amplitudes[:third]))
    cv = float(np.std(periods) / np.mean(periods)) if periods.size > 1 else None
    amplitude = float(np.median(amplitudes))
    oscillating = (cycles >= settings.min_cycles and cv is not None and cv <= settings.max_period_cv
                   and decay >= 1.0 - settings.max_decay and amplitude > floor)
    return Oscillation(oscillating=bool(oscillating), amplitude=amplitude, period=float(np.median(periods)),
                       cycles=cycles, period_cv=cv, decay_ratio=decay)


# ---------------------------------------------------------------------------- runs


def final_window(t, setpoint, events=()) -> int:
    """Index of the first sample of a run's final part, where a limit cycle is looked for.

    The final part is the last constant-set-point segment, from the later of its start and the
    last disturbance event in it, without its first :data:`TRANSIENT_FRACTION` (the response to
    the step or the event, which a detector would otherwise take for a decaying oscillation).

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample instants.
    setpoint : array_like, shape (n,)
        The output's set-point at each instant.
    events : sequence of float
        Disturbance times.

    Returns
    -------
    int
        The index into ``t``.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(0.0, 400.05, 0.1)
    >>> k = final_window(t, np.where(t < 300.0, 5.0, 6.0))
    >>> round(float(t[k]), 6)                   # 300 + 100 / 3
    333.4
    """
    t = np.asarray(t, dtype=float)
    sp = np.asarray(setpoint, dtype=float)
    changed = (sp[1:] != sp[:-1]) & ~(np.isnan(sp[1:]) & np.isnan(sp[:-1]))
    changes = np.flatnonzero(changed)
    start = float(t[changes[-1] + 1]) if changes.size else float(t[0])
    late = [float(e) for e in events if start < float(e) <= float(t[-1])]
    start = max([start, *late])
    return int(np.searchsorted(t, start + TRANSIENT_FRACTION * (float(t[-1]) - start)))


def oscillation_scale(setpoint, y, bounds: tuple[float, float] | None = None) -> float:
    """The size an output's oscillation is judged against (:func:`detect_oscillation`'s ``scale``).

    The set-point span over the run; for a constant set-point the output's bound span (both
    bounds finite), else the set-point's magnitude, else the output's range over the run, else 1.

    Parameters
    ----------
    setpoint : array_like
        The output's set-point over the run.
    y : array_like
        The output over the run (noise-free).
    bounds : (float, float), optional
        The output's lower and upper bounds.

    Returns
    -------
    float
        A positive scale.

    Examples
    --------
    >>> oscillation_scale([3.0, 5.0, 2.0, 6.0], [3.0, 6.0]), oscillation_scale([0.0, 0.0], [0.1, -0.3])
    (4.0, 0.4)
    """
    sp = np.asarray(setpoint, dtype=float)
    sp = sp[np.isfinite(sp)]
    if sp.size and np.ptp(sp) > 0:
        return float(np.ptp(sp))
    if bounds is not None and all(math.isfinite(b) for b in bounds) and bounds[1] > bounds[0]:
        return float(bounds[1] - bounds[0])
    if sp.size and np.max(np.abs(sp)) > 0:
        return float(np.max(np.abs(sp)))
    yv = np.asarray(y, dtype=float)
    yv = yv[np.isfinite(yv)]
    if yv.size and np.ptp(yv) > 0:
        return float(np.ptp(yv))
    return 1.0


def oscillation_message(controller: str, plant: str, output: str, oscillation: Oscillation, time_unit: str = "",
                        saturation: dict[str, float] | None = None) -> str:
    """The text of an :class:`OscillationWarning`: what oscillates, how much, and what to change.

    Parameters
    ----------
    controller, plant : str
        Names of the run's controller and plant.
    output : str
        The output that oscillates.
    oscillation : Oscillation
        What the detector found.
    time_unit : str
        The plant's time unit (``"s"``; empty or ``"-"`` for none).
    saturation : dict of str to float, optional
        Input -> fraction of the run in which it was saturated.

    Examples
    --------
    >>> osc = Oscillation(oscillating=True, amplitude=0.8, period=12.0, cycles=4)
    >>> oscillation_message("iP", "two_tanks", "h2", osc, "s")[:70]
    'iP on two_tanks: h2 ends in a sustained oscillation (amplitude 0.8, pe'
    """
    unit = f" {time_unit}" if time_unit and time_unit != "-" else ""
    cut = ", ".join(f"{u} saturated {f:.0%} of the run" for u, f in (saturation or {}).items() if f and f > 0.05)
    return (f"{controller} on {plant}: {output} ends in a sustained oscillation "
            f"(amplitude {oscillation.amplitude:.3g}, period {oscillation.period:.3g}{unit}{'; ' + cut if cut else ''}): "
            "a limit cycle, though the run "
            "completed — lower the gain (or raise |alpha|), shorten the control period, check alpha against "
            "Plant.input_gain (sign and size), and use an order-2 loop for a relative degree of 2 "
            "(Plant.input_gain gives it)")


def warn_if_oscillating(result, stacklevel: int = 3) -> None:
    """One :class:`OscillationWarning` per output of ``result`` that ends in a sustained oscillation.

    Parameters
    ----------
    result : Result
        A run (:meth:`~mfpc_casadi.engine.result.Result.oscillations` says which outputs oscillate).
    stacklevel : int
        Passed to :func:`warnings.warn` (the frame the warning points at).
    """
    found = {y: o for y, o in result.oscillations().items() if o is not None and o.oscillating}
    if not found:
        return
    saturation = result.saturation_fractions()
    for y, osc in found.items():
        warnings.warn(oscillation_message(result.controller_name, result.plant_name, y, osc,
                                          result.units.get("time", ""), saturation),
                      OscillationWarning, stacklevel=stacklevel)
