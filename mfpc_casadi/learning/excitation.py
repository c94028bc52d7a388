"""Excitation signals within input bounds, and data collection from any plant.

An :class:`Excitation` is ``n`` input samples at a uniform ``sample_time``, ``u[k]`` held over
``[k Ts, (k + 1) Ts)`` (zero-order hold, as the closed-loop engine applies inputs). Three
generators, each for one or several inputs (bounds per input, or a mapping by input name):

- :func:`random_steps`: levels drawn uniformly in ``[lower, upper]``, each held for a random
  dwell time of whole samples between ``dwell[0]`` and ``dwell[1]`` (the last one cut by the
  end of the record).
- :func:`prbs`: a pseudo-random binary sequence, the two levels ``lower`` and ``upper``,
  switching only at multiples of ``dwell``: a maximum-length sequence of a linear feedback
  shift register of ``m`` bits (period ``2**m - 1`` clock periods, the smallest ``m`` whose
  period covers the record), ``a_j = a_{j - t_1} xor ... xor a_{j - t_r}`` with the taps of a
  primitive polynomial. The seed picks the starting point; several inputs play the same
  sequence shifted by evenly spaced offsets of the period, so no two are equal.
- :func:`multisine`: ``s(t) = sum_i cos(2 pi f_i t + phi_i)`` with independent uniform random
  phases ``phi_i``, mapped affinely so its minimum is ``lower`` and its maximum ``upper``.
  With ``band=(f_lo, f_hi)`` the frequencies are those of the record's grid ``i / duration``
  in the band (the signal is then periodic over the record).

:func:`collect` runs :func:`mfpc_casadi.engine.simulate` with a controller that plays the excitation
(open loop, :class:`PlayedInput`), or, given ``controller=``, adds it to that controller's
input as a dither (closed loop, :class:`Dithered`), and returns the measured
:class:`~mfpc_casadi.learning.dataset.Dataset`. The run lasts exactly the excitation: the scenario's own
``duration`` is replaced by the excitation's (its true plant, noise, ``x0``, ``u0``,
disturbances and sample time are used as given).

Examples
--------
>>> from mfpc_casadi import plants
>>> from mfpc_casadi.learning.excitation import collect, random_steps
>>> ex = random_steps(20.0, 0.1, 0.2, 0.8, dwell=(1.0, 3.0), seed=1)
>>> ex.u.shape, ex.kind, bool(ex.u.min() >= 0.2 and ex.u.max() <= 0.8)
((200, 1), 'random_steps', True)
>>> data = collect(plants.two_tanks(), ex, plants.two_tanks_scenario(), seed=0)
>>> len(data), data.input_names, data.output_names
(200, ('u',), ('h2',))
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Mapping, Sequence, Union

import numpy as np

from mfpc_casadi.controllers.base import Controller, ControllerError, ControlSetup, Observation, input_index
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.core.scenario import Scenario
from mfpc_casadi.engine.simulate import simulate
from mfpc_casadi.learning.dataset import Dataset

#: Relative tolerance of "a whole multiple of the sample time" (durations, dwell times).
MULTIPLE_RTOL = 1e-9

#: Taps of primitive polynomials ``x^m + ... + 1`` over GF(2), by register length ``m``: the
#: recurrence ``a_j = xor of a_{j - t}`` over the taps has the maximal period ``2**m - 1``.
PRBS_TAPS: dict[int, tuple[int, ...]] = {
    2: (2, 1), 3: (3, 2), 4: (4, 3), 5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4), 9: (9, 5),
    10: (10, 7), 11: (11, 9), 12: (12, 11, 10, 4), 13: (13, 12, 11, 8), 14: (14, 13, 12, 2), 15: (15, 14),
    16: (16, 15, 13, 4), 17: (17, 14), 18: (18, 11), 19: (19, 18, 17, 14), 20: (20, 17),
}

Bound = Union[float, Sequence[float], Mapping[str, float]]


class ExcitationError(ValueError):
    """An excitation that cannot be built or played as asked (bounds, durations, names)."""


@dataclass(frozen=True, eq=False)
class Excitation:
    """Input samples to play on a plant, ``u[k]`` held over ``[k Ts, (k + 1) Ts)``.

    Parameters
    ----------
    u : array_like
        ``(n, n_inputs)`` values (a 1-D array is one input).
    sample_time : float
        Type: float > 0. Time between samples, in the plant's time unit.
    input_names : sequence of str
        The plant inputs the columns drive.
    kind : str
        How it was made (``"random_steps"``, ``"prbs"``, ``"multisine"``, or your label).
    seed : int, optional
        The seed of the random generator that made it (recorded in collected data).

    Examples
    --------
    >>> ex = Excitation(u=[0.0, 1.0, 1.0], sample_time=0.5, input_names=["u"], kind="manual")
    >>> ex.duration, ex.u.shape
    (1.5, (3, 1))
    """

    u: np.ndarray
    sample_time: float
    input_names: tuple[str, ...]
    kind: str
    seed: int | None = None

    def __post_init__(self):
        u = np.array(self.u, dtype=float)
        if u.ndim == 1:
            u = u[:, None]
        if u.ndim != 2 or u.shape[0] == 0:
            raise ExcitationError(f"an excitation needs (n_samples, n_inputs) values, got shape {u.shape}")
        if not np.isfinite(u).all():
            raise ExcitationError("an excitation's values must be finite; it holds NaN or infinite values")
        _positive("sample_time", self.sample_time)
        names = (self.input_names,) if isinstance(self.input_names, str) else tuple(self.input_names)
        if len(names) != u.shape[1] or len(set(names)) != len(names):
            raise ExcitationError(f"{u.shape[1]} input column(s) need as many distinct names, got {list(names)}")
        u.setflags(write=False)
        object.__setattr__(self, "u", u)
        object.__setattr__(self, "sample_time", float(self.sample_time))
        object.__setattr__(self, "input_names", tuple(str(n) for n in names))

    def __len__(self) -> int:
        return len(self.u)

    @property
    def duration(self) -> float:
        """``n * sample_time``: the length of a run that plays it."""
        return len(self.u) * self.sample_time

    @property
    def t(self) -> np.ndarray:
        """Sample instants ``k * sample_time``."""
        return self.sample_time * np.arange(len(self.u))

    def __repr__(self) -> str:
        return (f"Excitation({self.kind}: {len(self)} samples every {self.sample_time:g}, "
                f"inputs {list(self.input_names)}, seed {self.seed})")


# ---------------------------------------------------------------------- checks
def _positive(label: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) or value <= 0:
        raise ExcitationError(f"{label} must be a finite number > 0, got {value!r}")
    return float(value)


def _samples(label: str, value: float, sample_time: float) -> int:
    """``value / sample_time`` as a whole number (an error naming the nearest valid values otherwise)."""
    n = _positive(label, value) / sample_time
    if abs(n - round(n)) > MULTIPLE_RTOL * max(1.0, n) or round(n) < 1:
        lower = max(1, math.floor(n)) * sample_time
        raise ExcitationError(f"{label} = {value!r} is not a whole multiple of the sample time {sample_time:g}; "
                              f"use e.g. {lower:g} or {lower + sample_time:g}")
    return int(round(n))


def _grid(duration, sample_time) -> tuple[int, float]:
    ts = _positive("sample_time", sample_time)
    return _samples("duration", duration, ts), ts


def _seed(seed) -> int:
    if seed is None:
        return int(np.random.SeedSequence().entropy)
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ExcitationError(f"seed must be a non-negative integer or None (drawn and recorded), got {seed!r}")
    return int(seed)


def _bounds(lower: Bound, upper: Bound, input_names: Sequence[str] | None):
    """``(names, lower array, upper array)`` from scalars, sequences or mappings by input name."""
    keyed = [b for b in (lower, upper) if isinstance(b, Mapping)]
    if keyed:
        names = tuple(keyed[0])
        if len(keyed) == 2 and set(lower) != set(upper):
            raise ExcitationError(f"lower and upper name different inputs: {sorted(lower)} and {sorted(upper)}")
        if input_names is not None and set(input_names) != set(names):
            raise ExcitationError(f"input_names {list(input_names)} differ from the bounds' names {list(names)}")
        lower, upper = ([b[n] for n in names] if isinstance(b, Mapping) else b for b in (lower, upper))
    try:
        lo, hi = np.atleast_1d(np.asarray(lower, dtype=float)), np.atleast_1d(np.asarray(upper, dtype=float))
        lo, hi = np.broadcast_arrays(lo, hi)
    except (TypeError, ValueError):
        raise ExcitationError(f"bounds must be numbers, one per input (or one for all), got lower={lower!r}, "
                              f"upper={upper!r}") from None
    if lo.ndim != 1:
        raise ExcitationError(f"bounds must be one number per input, got shape {lo.shape}")
    if not keyed:
        names = tuple(input_names) if input_names is not None else (
            ("u",) if lo.size == 1 else tuple(f"u{i + 1}" for i in range(lo.size)))
    if len(names) != lo.size or len(set(names)) != len(names):
        raise ExcitationError(f"{lo.size} input(s) need as many distinct names, got input_names={list(names)}")
    for n, a, b in zip(names, lo, hi):
        if not (math.isfinite(a) and math.isfinite(b)):
            raise ExcitationError(f"input {n!r}: bounds must be finite, got [{a}, {b}]")
        if not a < b:
            raise ExcitationError(f"input {n!r}: lower {a:g} must be < upper {b:g}")
    return tuple(str(n) for n in names), lo.astype(float), hi.astype(float)


# ---------------------------------------------------------------------- generators
def random_steps(duration: float, sample_time: float, lower: Bound, upper: Bound, *,
                 dwell: tuple[float, float], seed: int | None = None,
                 input_names: Sequence[str] | None = None) -> Excitation:
    """Random steps: levels uniform in ``[lower, upper]``, each held for a random dwell time.

    Parameters
    ----------
    duration, sample_time : float
        Record length (a whole multiple of ``sample_time``) and sample time, > 0.
    lower, upper : float, sequence of float or mapping of str to float
        Bounds per input (a scalar applies to all; a mapping names the inputs).
    dwell : (float, float)
        Shortest and longest hold, in time units; the holds are whole numbers of samples drawn
        uniformly between ``ceil(dwell[0] / Ts)`` and ``floor(dwell[1] / Ts)``. The last hold
        is cut by the end of the record.
    seed : int, optional
        Seed of the levels and holds (None: drawn, recorded in ``Excitation.seed``).
    input_names : sequence of str, optional
        Names of the inputs when the bounds are not a mapping. Default ``u`` (or ``u1, u2, ...``).

    Returns
    -------
    Excitation

    Examples
    --------
    >>> ex = random_steps(10.0, 1.0, {"Tc": 290.0, "F": 0.08}, {"Tc": 310.0, "F": 0.12}, dwell=(2.0, 4.0), seed=3)
    >>> ex.input_names, ex.u.shape
    (('Tc', 'F'), (10, 2))
    """
    n, ts = _grid(duration, sample_time)
    names, lo, hi = _bounds(lower, upper, input_names)
    shortest, longest = _dwell_range(dwell, ts)
    seed = _seed(seed)
    rng = np.random.default_rng(seed)
    u = np.empty((n, len(names)))
    for j in range(len(names)):
        k = 0
        while k < n:
            hold = int(rng.integers(shortest, longest + 1))
            u[k:k + hold, j] = rng.uniform(lo[j], hi[j])
            k += hold
    return Excitation(u=u, sample_time=ts, input_names=names, kind="random_steps", seed=seed)


def _dwell_range(dwell, ts: float) -> tuple[int, int]:
    try:
        short, long_ = (float(d) for d in dwell)
    except (TypeError, ValueError):
        raise ExcitationError(f"dwell must be a (shortest, longest) pair of times, got {dwell!r}") from None
    _positive("dwell[0]", short)
    _positive("dwell[1]", long_)
    shortest = max(1, math.ceil(short / ts - MULTIPLE_RTOL))
    longest = math.floor(long_ / ts + MULTIPLE_RTOL)
    if longest < shortest:
        raise ExcitationError(f"dwell {tuple(dwell)} holds no whole number of samples of {ts:g} (it would need "
                              f"{shortest} to {longest}); widen it or shorten the sample time")
    return shortest, longest


def prbs(duration: float, sample_time: float, lower: Bound, upper: Bound, *, dwell: float,
         seed: int | None = None, input_names: Sequence[str] | None = None) -> Excitation:
    """A pseudo-random binary sequence between ``lower`` and ``upper``, switching at multiples of ``dwell``.

    Parameters
    ----------
    duration, sample_time : float
        Record length (a whole multiple of ``sample_time``) and sample time, > 0.
    lower, upper : float, sequence of float or mapping of str to float
        The two levels per input.
    dwell : float
        The clock period (shortest hold), a whole multiple of ``sample_time``.
    seed : int, optional
        Picks the sequence's starting point (None: drawn, recorded).
    input_names : sequence of str, optional
        Names of the inputs when the bounds are not a mapping.

    Returns
    -------
    Excitation
        A maximum-length sequence (see the module docstring); several inputs are shifted copies.

    Examples
    --------
    >>> ex = prbs(8.0, 0.5, 0.0, 1.0, dwell=1.0, seed=0)
    >>> sorted(set(ex.u[:, 0].tolist())), ex.u[::2, 0].size
    ([0.0, 1.0], 8)
    """
    n, ts = _grid(duration, sample_time)
    names, lo, hi = _bounds(lower, upper, input_names)
    per_clock = _samples("dwell", dwell, ts)
    seed = _seed(seed)
    clocks = math.ceil(n / per_clock)
    if clocks < 3:
        raise ExcitationError(f"a PRBS needs at least 3 clock periods (duration >= 3 * dwell); duration {n * ts:g} "
                              f"holds {clocks} of dwell {dwell:g}: shorten dwell or lengthen the record")
    m = next((m for m in sorted(PRBS_TAPS) if 2 ** m - 1 >= max(clocks, len(names))), None)
    if m is None:
        raise ExcitationError(f"a PRBS of {clocks} clock periods needs more than {max(PRBS_TAPS)} register bits; "
                              "use a longer dwell")
    sequence = maximum_length_sequence(m)
    period = sequence.size
    start = int(np.random.default_rng(seed).integers(period))
    u = np.empty((n, len(names)))
    for j in range(len(names)):
        bits = sequence[(start + j * period // len(names) + np.arange(clocks)) % period]
        u[:, j] = np.repeat(np.where(bits, hi[j], lo[j]), per_clock)[:n]
    return Excitation(u=u, sample_time=ts, input_names=names, kind="prbs", seed=seed)


def maximum_length_sequence(m: int) -> np.ndarray:
    """One period (``2**m - 1`` bits) of the maximum-length LFSR sequence of ``m`` bits.

    Parameters
    ----------
    m : int
        Register length, a key of :data:`PRBS_TAPS`.

    Examples
    --------
    >>> maximum_length_sequence(3).astype(int).tolist()
    [1, 1, 1, 0, 0, 1, 0]
    """
    if m not in PRBS_TAPS:
        raise ExcitationError(f"no primitive polynomial stored for {m} bits; use one of {sorted(PRBS_TAPS)}")
    taps = PRBS_TAPS[m]
    period = 2 ** m - 1
    a = [1] * m  # any non-zero start: every non-zero state lies on the one maximal cycle
    for j in range(m, period):
        bit = 0
        for t in taps:
            bit ^= a[j - t]
        a.append(bit)
    return np.array(a, dtype=bool)


def multisine(duration: float, sample_time: float, lower: Bound, upper: Bound, *,
              frequencies: Sequence[float] | None = None, band: tuple[float, float] | None = None,
              seed: int | None = None, input_names: Sequence[str] | None = None) -> Excitation:
    """A random-phase multisine scaled into ``[lower, upper]`` (it reaches both).

    Parameters
    ----------
    duration, sample_time : float
        Record length (a whole multiple of ``sample_time``) and sample time, > 0.
    lower, upper : float, sequence of float or mapping of str to float
        Bounds per input.
    frequencies : sequence of float, optional
        Frequencies in cycles per time unit (Hz for seconds), in ``(0, 1 / (2 Ts))``.
    band : (float, float), optional
        Instead of ``frequencies``: every frequency ``i / duration`` in ``[band[0], band[1]]``.
    seed : int, optional
        Seed of the phases (independent per input; None: drawn, recorded).
    input_names : sequence of str, optional
        Names of the inputs when the bounds are not a mapping.

    Returns
    -------
    Excitation

    Examples
    --------
    >>> ex = multisine(100.0, 1.0, 2.0, 4.0, band=(0.01, 0.1), seed=0)
    >>> float(ex.u.min()), float(ex.u.max())
    (2.0, 4.0)
    """
    n, ts = _grid(duration, sample_time)
    names, lo, hi = _bounds(lower, upper, input_names)
    f = _frequencies(frequencies, band, n * ts, ts)
    seed = _seed(seed)
    rng = np.random.default_rng(seed)
    t = ts * np.arange(n)
    u = np.empty((n, len(names)))
    for j in range(len(names)):
        s = np.cos(2 * np.pi * np.outer(t, f) + rng.uniform(0, 2 * np.pi, f.size)).sum(axis=1)
        spread = s.max() - s.min()
        if spread <= 1e-9 * f.size:
            raise ExcitationError(f"the multisine at {f.tolist()} is constant on this sample grid; "
                                  "choose frequencies below the Nyquist frequency")
        u[:, j] = np.clip(lo[j] + (s - s.min()) / spread * (hi[j] - lo[j]), lo[j], hi[j])
    return Excitation(u=u, sample_time=ts, input_names=names, kind="multisine", seed=seed)


def _frequencies(frequencies, band, duration: float, ts: float) -> np.ndarray:
    nyquist = 0.5 / ts
    if (frequencies is None) == (band is None):
        raise ExcitationError("give the frequencies (frequencies=[...]) or a band (band=(f_lo, f_hi)), one of them")
    if band is not None:
        f_lo, f_hi = (float(b) for b in band)
        if not (0 <= f_lo <= f_hi):
            raise ExcitationError(f"band must be (f_lo, f_hi) with 0 <= f_lo <= f_hi, got {tuple(band)}")
        i = np.arange(max(1, math.ceil(f_lo * duration - 1e-9)), math.floor(f_hi * duration + 1e-9) + 1)
        f = i / duration
        f = f[f < nyquist]
        if f.size == 0:
            raise ExcitationError(f"band {tuple(band)} holds no frequency of the record's grid 1/{duration:g} "
                                  f"below the Nyquist frequency {nyquist:g}; widen it or lengthen the record")
        return f
    f = np.atleast_1d(np.asarray(frequencies, dtype=float))
    bad = f[~((f > 0) & (f < nyquist))]
    if f.size == 0 or bad.size:
        raise ExcitationError(f"frequencies must lie in (0, {nyquist:g}) (the Nyquist frequency of sample time "
                              f"{ts:g}), got {bad.tolist() or 'none'}")
    return f


# ---------------------------------------------------------------------- controllers
def _columns(excitation: Excitation, setup: ControlSetup) -> list[int]:
    """The plant input index of each excitation column (a clear error for an unknown input)."""
    try:
        return [input_index(setup.model, n) for n in excitation.input_names]
    except ControllerError as err:
        raise ExcitationError(f"excitation inputs {list(excitation.input_names)} do not fit: {err}") from None


def _at(excitation: Excitation, table: np.ndarray, k: int) -> np.ndarray:
    if k >= len(table):
        raise ExcitationError(f"the {excitation.kind} excitation has {len(table)} samples, the run asks for "
                              f"sample {k}; make the scenario's duration at most {excitation.duration:g}")
    return table[k]


class PlayedInput(Controller):
    """Open loop: plays an excitation, one sample per measurement sample (not per control period).

    Inputs the excitation does not name are held at the scenario's ``u0``. The values must lie
    within the plant's input bounds (so the input applied is exactly the one played).

    Parameters
    ----------
    excitation : Excitation
        What to play; its sample time must be the scenario's.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> ex = Excitation(u=[0.5, 0.7, 0.6], sample_time=0.1, input_names=["u"], kind="manual")
    >>> res = mc.simulate(plants.two_tanks(), PlayedInput(ex), plants.two_tanks_scenario(duration=0.3))
    >>> res.u[:3, 0].tolist()
    [0.5, 0.7, 0.6]
    """

    name = "played input"
    knowledge = "nothing (open loop)"

    def __init__(self, excitation: Excitation):
        super().__init__()
        self.excitation = excitation

    def _reset(self, setup: ControlSetup) -> None:
        ex = self.excitation
        _same_sample_time(ex, setup.sample_time)
        cols = _columns(ex, setup)
        lo, hi = setup.input_lower[cols], setup.input_upper[cols]
        outside = (ex.u < lo) | (ex.u > hi)
        if outside.any():
            k, j = np.argwhere(outside)[0]
            raise ExcitationError(
                f"the excitation plays {ex.input_names[j]} = {ex.u[k, j]:g} at sample {k}, outside the plant's "
                f"bounds [{lo[j]:g}, {hi[j]:g}] (the engine would saturate it); build it within the bounds")
        self._table = np.tile(setup.u0, (len(ex), 1))
        self._table[:, cols] = ex.u

    def step(self, obs: Observation) -> np.ndarray:
        return _at(self.excitation, self._table, obs.k).copy()

    def __repr__(self) -> str:
        return f"PlayedInput({self.excitation!r})"


class Dithered(Controller):
    """Closed loop: a controller's input plus an excitation (a dither), added at every sample.

    The dither is the excitation's values themselves, so build it around zero
    (``prbs(..., -0.05, 0.05, ...)``). The inner controller sees the applied input minus the
    dither it did not command, so a velocity-form controller (PI, iP, MFPC) does not integrate
    the dither; its command is held between its updates, the dither moves at every sample. The
    sum is saturated by the engine to the plant's bounds like any input.

    Parameters
    ----------
    controller : Controller
        The feedback controller.
    excitation : Excitation
        The dither; its sample time must be the scenario's. Inputs it does not name get none.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> dither = prbs(2.0, 0.1, -0.05, 0.05, dwell=0.2, seed=0)
    >>> ctrl = Dithered(mc.PI([mc.PILoop("h2", "u", kp=0.5, ti=20.0)]), dither)
    >>> res = mc.simulate(plants.two_tanks(), ctrl, plants.two_tanks_scenario(duration=2.0))
    >>> ctrl.name
    'PI + prbs dither'
    """

    def __init__(self, controller: Controller, excitation: Excitation):
        super().__init__()
        self.controller, self.excitation = controller, excitation
        self.name = f"{controller.name} + {excitation.kind} dither"
        self.knowledge = controller.knowledge

    def _reset(self, setup: ControlSetup) -> None:
        _same_sample_time(self.excitation, setup.sample_time)
        cols = _columns(self.excitation, setup)
        self._dither = np.zeros((len(self.excitation), len(setup.u0)))
        self._dither[:, cols] = self.excitation.u
        self._names = [setup.model.input_names[j] for j in cols]
        self._cols = cols
        self._command = setup.u0.copy()
        self.controller.reset(setup)

    def step(self, obs: Observation) -> np.ndarray:
        d = _at(self.excitation, self._dither, obs.k)
        if obs.k > 0:
            obs = dataclasses.replace(obs, u_applied=obs.u_applied - self._dither[obs.k - 1])
        command = self.controller.step(obs)
        if command is not None:
            self._command = np.asarray(command, dtype=float).reshape(-1)
        dither = {f"{n}_dither": float(d[j]) for n, j in zip(self._names, self._cols)}
        self.signals = {**self.controller.signals, **dither}
        return self._command + d

    def __repr__(self) -> str:
        return f"Dithered({self.controller!r}, {self.excitation!r})"


def _same_sample_time(excitation: Excitation, sample_time: float) -> None:
    if abs(excitation.sample_time - sample_time) > MULTIPLE_RTOL * sample_time:
        raise ExcitationError(f"the excitation's sample time {excitation.sample_time:g} differs from the "
                              f"scenario's {sample_time:g}; build it with sample_time={sample_time:g}")


# ---------------------------------------------------------------------- data collection
def collect(plant: Plant, excitation: Excitation, scenario: Scenario, *, controller: Controller | None = None,
            seed: int | None = None) -> Dataset:
    """Measured input–output data from a run of ``plant`` driven by ``excitation``.

    Parameters
    ----------
    plant : Plant
        The model run by the engine (names, input bounds); the scenario's ``true_plant``, if
        any, is the one simulated.
    excitation : Excitation
        Played open loop, or added as a dither when ``controller`` is given.
    scenario : Scenario
        True plant, noise, ``x0``, ``u0``, disturbances, sample time (the excitation's). Its
        ``duration`` is replaced by the excitation's: the run plays the whole excitation, no more.
    controller : Controller, optional
        Closed loop: this controller, with the excitation added to its input (:class:`Dithered`).
    seed : int, optional
        Seed of the measurement noise (None: drawn, recorded in the data's ``source``).

    Returns
    -------
    Dataset
        ``n = len(excitation)`` samples: the inputs applied and the noisy measured outputs at
        ``t_k``, named after the plant; ``source`` names plant, excitation kind and seeds.

    Raises
    ------
    ExcitationError
        Sample times that differ, an input the plant lacks, an open-loop value outside the
        plant's input bounds, or a run that did not complete (diverged or failed).

    Examples
    --------
    >>> from mfpc_casadi import plants
    >>> ex = prbs(40.0, 0.1, 0.3, 0.9, dwell=2.0, seed=7)
    >>> data = collect(plants.two_tanks(), ex, plants.two_tanks_scenario(), seed=1)
    >>> data.source
    'simulated: two_tanks, prbs excitation (seed 7), open loop, noise seed 1'
    """
    if not isinstance(excitation, Excitation):
        raise ExcitationError(f"collect needs an Excitation (random_steps, prbs, multisine), got "
                              f"{type(excitation).__name__}")
    if len(excitation) < 2:
        raise ExcitationError("collect needs an excitation of at least 2 samples (a dataset's sample time is "
                              "read off its time axis)")
    _same_sample_time(excitation, scenario.sample_time)
    run = dataclasses.replace(scenario, duration=excitation.duration)
    played = PlayedInput(excitation) if controller is None else Dithered(controller, excitation)
    # an excitation switches across its range on purpose (a PRBS is bang-bang): no chattering verdict
    result = simulate(plant, played, run, seed=seed, chattering_warning=False)
    if not result.outcome.completed:
        raise ExcitationError(f"the data-collection run of {plant.name!r} did not complete: {result.status}; "
                              "narrow the excitation's range or shorten it")
    loop = "open loop" if controller is None else f"closed loop with {controller.name}"
    data = Dataset.from_result(result)
    return dataclasses.replace(
        data, name=f"{plant.name}-{excitation.kind}",
        source=f"simulated: {plant.name}, {excitation.kind} excitation (seed {excitation.seed}), {loop}, "
               f"noise seed {result.seed}")
