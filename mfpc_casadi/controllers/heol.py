"""HEOL: flatness-based feedforward plus an iP on the homeostat of each flat output (paper Sect. 3).

``u = u* + du``: the nominal input ``u*(t)`` comes from the model's flat maps along a smooth
reference ``y*(t)`` (the input held on ``[t_k, t_k + Ts)`` is ``u*(t_k + Ts/2)``, the interval's
mean to second order); the correction of each loop acts on the *homeostat*

``d(dy)/dt = F + alpha(t) du``,   ``dy = y - y*``, ``du = u - u*``

with the intelligent-proportional law ``du = -(F_est + K dy) / alpha(t)``, which gives
``(d/dt + K) dy = 0`` when ``F_est = F``. ``alpha`` is the homeostat coefficient of the tangent
linear system (the decoupling matrix's diagonal, or the user's override in the
:class:`~mfpc_casadi.flatness.flat_system.FlatSystem`), evaluated along the reference (time-varying) or held
constant. ``F`` is estimated from ``(dy, du)`` by the algebraic estimator of each loop, fed with
the *applied* (saturated) ``du = u_applied - u*``.

A time-varying ``alpha`` enters the estimator (paper Eq. (11)) as the product ``alpha(t) du(t)``:
the FIR filter's input part is a dot product with the past ``alpha du`` values, so each loop's
:class:`~mfpc_casadi.model_free.estimation.AlgebraicEstimator` runs with ``alpha = 1`` and is fed
``alpha(t_j) du_j``.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from mfpc_casadi.controllers.base import (BatchController, Controller, ControllerError, ControlSetup,
                                          Observation, changed_settings, reference_setting, settings_from)
from mfpc_casadi.controllers.model_free import (STARTUP_POLICIES, BatchLoopEstimators, LoopEstimators, UltraLocalLoop,
                                                ip_law, same_across_runs)
from mfpc_casadi.core import signals
from mfpc_casadi.core.checks import check_alpha, per_name, short_repr
from mfpc_casadi.flatness.flat_system import FlatSystem
from mfpc_casadi.flatness.trajectories import PiecewiseReference, as_reference, nominal_trajectory

#: Samples of nominal trajectory computed at a time (one batched flat-map evaluation).
CHUNK_SAMPLES = 500

#: HEOL's ``update`` between control instants: ``"play"`` u*(t) + du (du held), ``"hold"`` u held.
HEOL_UPDATES = ("play", "hold")


def _per_output(what: str, value, outputs) -> dict[str, float]:
    """``{output: float}`` from one number for all, a sequence in ``outputs`` order or a mapping."""
    return dict(zip(outputs, per_name(f"HEOL {what}", value, outputs, error=ControllerError).tolist()))


@dataclass(frozen=True)
class HEOLSettings:
    """The settings of a :class:`HEOL` controller (its flat system apart).

    A number or a mapping ``{flat output: value}`` (or a sequence in the flat outputs' order)
    sets each loop's ``gain``, ``window``, ``transition`` and constant ``alpha``. What depends on
    the flat outputs (one value per output, positive gains and transitions, the smoothness
    against the relative degrees, one reference per output) is checked when the controller is
    built; the rest here, with the errors the controller raises.

    Attributes
    ----------
    gain : float or mapping
        ``K > 0`` per loop (1 / time unit). Default: 1.
    window : float or mapping
        Estimator window ``T`` per loop, a whole multiple (>= 2) of the sample time. Default: 1.
    references : mapping or None
        ``{output: Reference}`` for every flat output
        (:class:`~mfpc_casadi.flatness.trajectories.Reference`, e.g.
        :func:`~mfpc_casadi.flatness.trajectories.setpoint_reference`; a number is a constant), each at least
        as smooth as the output's relative degree. Default: None: built online from the scenario's
        set-points, a Bézier transition of ``transition`` starting at each step change
        (piecewise-constant set-points).
    transition : float, mapping or None
        Length of those transitions (time unit). Default: None (20 control periods).
    smoothness : int or None
        ``s`` of those transitions. Default: None (the largest relative degree, so that ``u*``
        starts and ends at rest).
    alpha : {"reference", "initial"}, float or mapping
        ``"reference"``: ``alpha(t)`` along the reference (from the flat system, including its
        user override); ``"initial"``: that value at the start, held; numbers: constants.
        Default: ``"reference"``.
    startup : {"steady", "wait"}
        Estimator start-up (see :class:`~mfpc_casadi.controllers.model_free.UltraLocalLoop`);
        without an estimate the controller applies ``u*``. Default: ``"steady"``.
    update : {"play", "hold"}
        Between control instants: ``"play"`` applies ``u*(t) + du`` with ``du`` held from the last
        control instant (the nominal input keeps moving); ``"hold"`` holds the input ``u``.
        Default: ``"play"``.
    guess : mapping or None
        Starting point of the flat maps' Newton solves. Default: None (the run's initial state
        and input).

    Examples
    --------
    >>> HEOLSettings(gain=0.1, window=2.0).update
    'play'
    >>> HEOLSettings(update="deviation")
    Traceback (most recent call last):
    ...
    mfpc_casadi.controllers.base.ControllerError: HEOL: unknown update 'deviation'; use one of ('play', 'hold')
    """

    #: The error raised for a bad setting (:func:`~mfpc_casadi.controllers.base.settings_from`).
    _error: ClassVar[type[ValueError]] = ControllerError
    #: A keyword the messages of :func:`~mfpc_casadi.controllers.base.settings_from` show.
    _example: ClassVar[str] = "gain=0.1"
    #: Names these settings had before, and what they are now.
    _renamed: ClassVar[Mapping[str, str]] = {"hold": "update ('deviation' -> 'play', 'input' -> 'hold')"}

    gain: float | Mapping[str, float] = 1.0
    window: float | Mapping[str, float] = 1.0
    references: Mapping | None = None
    transition: float | Mapping[str, float] | None = None
    smoothness: int | None = None
    alpha: str | float | Mapping[str, float] = "reference"
    startup: str = "steady"
    update: str = "play"
    guess: Mapping[str, float] | None = None

    def __post_init__(self):
        if self.startup not in STARTUP_POLICIES:
            raise ControllerError(f"HEOL: unknown startup {self.startup!r}; use one of {STARTUP_POLICIES}")
        if self.update not in HEOL_UPDATES:
            raise ControllerError(f"HEOL: unknown update {self.update!r}; use one of {HEOL_UPDATES}")
        if isinstance(self.alpha, str) and self.alpha not in ("reference", "initial"):
            raise ControllerError(f"unknown alpha mode {self.alpha!r}; use 'reference', 'initial' or numbers")
        object.__setattr__(self, "references", reference_setting(self.references, "HEOL"))
        if self.guess is not None and not isinstance(self.guess, Mapping):
            raise ControllerError(f"HEOL guess must be a mapping {{state or input: value}} or None, got "
                                  f"{type(self.guess).__name__} {short_repr(self.guess)}")


class HEOL(Controller):
    """HEOL controller: flat feedforward ``u*`` plus an iP per homeostat loop.

    Parameters
    ----------
    flat : FlatSystem
        Flat outputs of the controller's model; each flat output must be a measured output and
        is paired with ``flat.inputs``.
    settings : HEOLSettings, optional
        Gains, windows, references or their transitions, ``alpha``, start-up, update and the
        Newton solves' guess; default ``HEOLSettings()``.
    **fields
        Fields of :class:`HEOLSettings` replacing those of ``settings``, e.g.
        ``HEOL(flat, gain=0.1, window=2.0)``; an unknown one is an error naming the valid ones.

    Attributes
    ----------
    settings : HEOLSettings
        The settings in use. Per flat output: ``gains``, ``windows`` and ``transition`` (None:
        20 control periods) as ``{output: float}``; ``references`` as ``{output: Reference}``
        (None: built online); ``smoothness`` resolved; ``alpha_mode`` (``"reference"``,
        ``"initial"`` or ``"constant"``); ``startup``, ``update`` and ``guess``.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> flat = mc.FlatSystem(plants.two_tanks(), ["h2"], alpha={"h2": 1.0})
    >>> heol = mc.HEOL(flat, gain=0.1, window=2.0, transition=50.0)
    >>> res = mc.simulate(plants.two_tanks(), heol, plants.two_tanks_scenario(duration=20.0))
    >>> heol.settings == mc.controllers.HEOLSettings(gain=0.1, window=2.0, transition=50.0)
    True
    """

    name = "HEOL"
    knowledge = "model: flat maps (u*) and homeostat alpha"

    def __init__(self, flat: FlatSystem, settings: HEOLSettings | None = None, **fields):
        super().__init__()
        self.settings: HEOLSettings = settings_from(HEOLSettings, settings, fields, "HEOL")
        s = self.settings
        if not isinstance(flat, FlatSystem):
            raise ControllerError(f"HEOL needs a FlatSystem, got {type(flat).__name__}")
        self.flat = flat
        outs = flat.outputs
        self.gains = _per_output("gain", s.gain, outs)
        for o, k in self.gains.items():
            if not k > 0:
                raise ControllerError(f"HEOL loop {o}: the gain K must be positive (the error obeys (d/dt + K) dy = 0), got {k}")
        self.windows = _per_output("window", s.window, outs)
        startup = s.startup
        self.startup, self.update = startup, s.update
        self.references = None if s.references is None else self._checked_references(s.references)
        self.transition = None if s.transition is None else _per_output("transition", s.transition, outs)
        for o, d in (self.transition or {}).items():
            if not d > 0:
                raise ControllerError(f"HEOL transition of {o!r} must be a positive duration, got {d}")
        self.smoothness = self._checked_smoothness(s.smoothness)
        self.alpha_mode, self._alpha_const = self._checked_alpha(s.alpha)
        self.guess = dict(s.guess) if s.guess else None
        # alpha = 1 in the estimators: they are fed alpha(t) du (see the module docstring).
        self.loops = LoopEstimators([UltraLocalLoop(o, u, 1.0, self.windows[o], startup) for o, u in zip(outs, flat.inputs)])

    def _checked_references(self, references: Mapping) -> dict:
        outs = self.flat.outputs
        unknown = [k for k in references if k not in outs]
        missing = [o for o in outs if o not in references]
        if unknown or missing:
            raise ControllerError(f"HEOL references: one per flat output {list(outs)} (unknown {unknown}, missing {missing})")
        return {o: as_reference(references[o], f"HEOL reference of {o!r}", ControllerError) for o in outs}

    def _checked_smoothness(self, smoothness) -> int:
        degrees = self.flat.relative_degrees
        r_max = max(degrees.values())
        s = r_max if smoothness is None else int(smoothness)
        if s < r_max:
            low = [o for o, r in degrees.items() if r > s]
            raise ControllerError(f"HEOL smoothness {s} is below the relative degree of {low} "
                                  f"({degrees}): u* would jump; use smoothness >= {r_max}")
        return s

    def _checked_alpha(self, alpha) -> tuple[str, np.ndarray | None]:
        """``(alpha_mode, constants)``: ``"reference"``/``"initial"`` (constants None) or ``"constant"``."""
        if isinstance(alpha, str):  # a mode, checked by HEOLSettings
            return alpha, None
        values = _per_output("alpha", alpha, self.flat.outputs)
        return "constant", np.array([check_alpha(a, f"HEOL loop {o}", ControllerError) for o, a in values.items()])

    # ------------------------------------------------------------------ set-up
    def _reset(self, setup: ControlSetup) -> None:
        model, flat = setup.model, self.flat
        if model.state_names != flat.plant.state_names or model.input_names != flat.plant.input_names:
            raise ControllerError(f"the flat system is of plant {flat.plant.name!r}, the model is {model.name!r}")
        self.loops.reset(setup)
        self._out_idx = np.array(self.loops.output_indices)
        self._in_idx = np.array(self.loops.input_indices)
        self._gain = np.array([self.gains[o] for o in flat.outputs])
        self._ts = float(setup.sample_time)
        if self.transition is None:
            self._transition = {o: 20.0 * setup.control_period for o in flat.outputs}
        else:
            self._transition = {o: float(d) for o, d in self.transition.items()}
        self._guess = self.guess or {**dict(zip(model.state_names, setup.x0)), **dict(zip(model.input_names, setup.u0))}
        self.online_reference = self.references is None
        self._refs = None if self.online_reference else dict(self.references)
        self._last_sp = None
        self._cache_k0, self._cache_len = 0, 0
        self._du = np.zeros(len(flat.outputs))
        self._ustar_prev = self._alpha_prev = None
        if self.alpha_mode == "initial":  # the value at *this* run's start (not a previous run's)
            self._alpha_const = None
        self._signal_names = [(signals.reference(o), signals.alpha(o), signals.F_estimate(o), signals.missing(o))
                              for o in flat.outputs]
        self._missing_names = [names[3] for names in self._signal_names]
        self._nominal_names = [signals.nominal(u) for u in model.input_names]

    def _nominal_chunk(self, k: int) -> None:
        """Compute ``y*``, ``u*``, ``alpha`` on samples ``k .. k + CHUNK_SAMPLES`` (one batch)."""
        # Samples t_k (for y*) interleaved with mid-samples t_k + Ts/2: the input held on
        # [t_k, t_k + Ts) is u* at the midpoint, its mean over the interval to second order.
        t = (k + 0.5 * np.arange(2 * CHUNK_SAMPLES)) * self._ts
        nom = nominal_trajectory(self.flat, self._refs, t, guess=self._guess)
        model = self.setup.model
        self._ystar = np.column_stack([nom.outputs[o][0][0::2] for o in self.flat.outputs])
        self._ustar = np.column_stack([nom.inputs[u][1::2] for u in model.input_names])
        if self.alpha_mode == "reference":
            self._alpha = np.column_stack([nom.alpha[o][1::2] for o in self.flat.outputs])
        else:
            if self._alpha_const is None:  # "initial": alpha at the start of the run, then held
                self._alpha_const = np.array([nom.alpha[o][1] for o in self.flat.outputs])
            self._alpha = np.tile(self._alpha_const, (CHUNK_SAMPLES, 1))
        if np.any(self._alpha == 0) or not np.all(np.isfinite(self._alpha)):
            raise ControllerError(f"HEOL: the homeostat alpha vanishes or is not finite along the reference near t = {t[0]:g}")
        # Next chunk's Newton solves start from this chunk's end.
        self._guess = {**{s: v[-1] for s, v in nom.states.items()}, **dict(zip(model.input_names, self._ustar[-1]))}
        self._cache_k0, self._cache_len = k, CHUNK_SAMPLES

    def _track_setpoints(self, t: float, setpoint: np.ndarray) -> None:
        sp = setpoint[self._out_idx]
        if self._last_sp is None:
            if not np.all(np.isfinite(sp)):
                missing = [o for o, v in zip(self.flat.outputs, sp) if not math.isfinite(v)]
                raise ControllerError(f"HEOL needs a set-point or a reference for flat output(s) {missing}")
            self._refs = {o: PiecewiseReference(float(v)) for o, v in zip(self.flat.outputs, sp)}
            self._last_sp = sp.copy()
            return
        changed = np.flatnonzero(np.isfinite(sp) & (sp != self._last_sp))
        if changed.size:
            for i in changed:
                o = self.flat.outputs[i]
                self._refs[o] = self._refs[o].with_step(t, float(sp[i]), self._transition[o], self.smoothness)
            self._last_sp = np.where(np.isfinite(sp), sp, self._last_sp)
            self._cache_len = 0  # the nominal trajectory changes from now on

    # ------------------------------------------------------------------ the loop
    def nominal(self, k: int, t: float, setpoint: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``y*``, ``u*`` and ``alpha`` at sample ``k`` (after ``reset``; the references are built online
        from the set-points when none were given: ``online_reference``). Calls must come in sample order.

        Parameters
        ----------
        k : int
            Sample index.
        t : float
            Its time.
        setpoint : numpy.ndarray
            The scenario's set-points at ``t`` (all outputs).
        """
        if self.online_reference:
            self._track_setpoints(t, setpoint)
        i = k - self._cache_k0
        if not 0 <= i < self._cache_len:
            self._nominal_chunk(k)
            i = 0
        return self._ystar[i], self._ustar[i], self._alpha[i]

    def step(self, obs: Observation) -> np.ndarray | None:
        obs = self.screen(obs)  # an implausible measurement is a dropout
        k = obs.k
        ystar, ustar, alpha = self.nominal(k, obs.t, obs.setpoint)
        u_star_loops = ustar[self._in_idx]
        dy = obs.y[self._out_idx] - ystar
        if self._ustar_prev is None:  # k = 0: the input held before the run, relative to u*(0)
            self._ustar_prev, self._alpha_prev = u_star_loops, alpha
        du_applied = obs.u_applied[self._in_idx] - self._ustar_prev
        F = self.loops.update(k, dy, self._alpha_prev * du_applied)
        self._ustar_prev, self._alpha_prev = u_star_loops, alpha
        if obs.control_instant:
            if all(f is not None for f in F) and np.all(np.isfinite(dy)):
                self._du = ip_law(np.array(F, dtype=float), self._gain, dy, alpha)
            elif not np.all(np.isfinite(dy)):
                pass  # a missing measurement: keep the last correction
            else:
                self._du = np.zeros_like(self._du)  # no estimate yet: the nominal input alone
        elif self.update == "hold":
            self._record(ystar, ustar, alpha, F)
            return None
        u = ustar.copy()
        u[self._in_idx] += self._du
        self._record(ystar, ustar, alpha, F)
        return u

    def _record(self, ystar, ustar, alpha, F) -> None:
        sig = self.signals
        for n, (ref, alp, est, miss) in enumerate(self._signal_names):
            sig[ref] = ystar[n]
            sig[alp] = alpha[n]
            sig[est] = np.nan if F[n] is None else F[n]
        for miss, count in zip(self._missing_names, self.loops.missing_samples):
            sig[miss] = float(count)
        for j, name in enumerate(self._nominal_names):
            sig[name] = ustar[j]

    def __repr__(self) -> str:
        changed = changed_settings(self.settings)  # the keywords that build it
        return f"HEOL(outputs={list(self.flat.outputs)}{', ' + changed if changed else ''})"

    def _nominal_settings(self):
        """What makes two runs' nominal trajectories the same, given the same set-points."""
        refs = None if self.references is None else tuple(id(r) for r in self.references.values())
        alpha = None if self._alpha_const is None else tuple(self._alpha_const.tolist())
        return (id(self.flat), refs, tuple(sorted(self._transition.items())), self.smoothness, self.alpha_mode, alpha,
                tuple(sorted(self._guess.items())), self._ts)

    @classmethod
    def batched(cls, controllers) -> "BatchHEOL":
        """The runs of ``controllers`` (each reset for its run) as one batch.

        Parameters
        ----------
        controllers : sequence of HEOL
            One per run, with the same flat outputs, windows, start-up and ``update`` (gains may
            differ). Runs whose controllers share one :class:`~mfpc_casadi.flatness.flat_system.FlatSystem`
            and settings and see the same set-points share one nominal trajectory.
        """
        return BatchHEOL(controllers)


class BatchHEOL(BatchController):
    """:class:`HEOL` over the rows of a batch: ``step`` is its ``step`` on every row.

    The nominal ``y*``, ``u*``, ``alpha`` come from the per-run controllers' own machinery
    (``HEOL._nominal``), once per group of rows with the same nominal settings and set-points so
    far (a group splits when its set-points part); the loops (estimators, iP law) run over rows.

    Parameters
    ----------
    controllers : sequence of HEOL
        The per-run controllers, reset.
    """

    _rows = ("_gain", "_du", "_ustar_prev", "_alpha_prev", "_group")
    _parts = ("loops",)

    def __init__(self, controllers):
        super().__init__(controllers)
        same_across_runs(controllers, "loops (flat outputs, inputs, windows, start-up, update)",
                         lambda c: (c.loops.output_indices, c.loops.input_indices, tuple(c.windows.items()),
                                    c.startup, c.update))
        first = controllers[0]
        self.update = first.update
        self.loops = BatchLoopEstimators([c.loops for c in controllers])
        self._out_idx, self._in_idx = first._out_idx, first._in_idx
        self._gain = np.array([c._gain for c in controllers], dtype=float)
        self._du = np.array([c._du for c in controllers], dtype=float)
        self._ustar_prev = self._alpha_prev = None
        keys: dict = {}
        self._group = np.array([keys.setdefault(c._nominal_settings(), len(keys)) for c in controllers])
        self._trackers = [None] * len(keys)  # per group: the controller whose nominal machinery it uses
        for c, g in zip(controllers, self._group):
            if self._trackers[g] is None:
                self._trackers[g] = c
        self._signal_names = first._signal_names
        self._nominal_names = first._nominal_names

    def _split_groups(self, sp: np.ndarray) -> None:
        """Split the groups whose rows see different set-points (each part goes on from a copy of
        the group's nominal state: their pasts were the same)."""
        for g in range(len(self._trackers)):
            rows = np.flatnonzero(self._group == g)
            if rows.size < 2:
                continue
            spg = sp[rows]
            same = np.all((spg == spg[0]) | (np.isnan(spg) & np.isnan(spg[0])), axis=1)
            if same.all():
                continue
            tracker = self._trackers[g]
            for r in rows[~same]:
                if self._group[r] != g:
                    continue
                part = rows[np.all((spg == sp[r]) | (np.isnan(spg) & np.isnan(sp[r])), axis=1)]
                clone = copy.copy(tracker)
                clone._refs = None if tracker._refs is None else dict(tracker._refs)
                clone._last_sp = None if tracker._last_sp is None else tracker._last_sp.copy()
                self._group[part] = len(self._trackers)
                self._trackers.append(clone)

    def _nominals(self, obs: Observation):
        """Per row ``y*``, ``u*``, ``alpha``; a group whose nominal trajectory fails fails its rows."""
        sp = obs.setpoint[:, self._out_idx]
        if len(self._group) > 1:
            self._split_groups(sp)
        present = np.unique(self._group)
        values = {}
        for g in present:
            row = int(np.flatnonzero(self._group == g)[0])
            try:
                values[g] = self._trackers[g].nominal(obs.k, obs.t, obs.setpoint[row])
            except Exception as err:  # noqa: BLE001 - each run of the group would raise it
                for b in np.flatnonzero(self._group == g):
                    self.failures.setdefault(int(b), err)
        if len(values) == 1 and len(present) == 1:
            ystar, ustar, alpha = values[present[0]]
            B = len(self._group)
            return (np.broadcast_to(ystar, (B, ystar.size)), np.broadcast_to(ustar, (B, ustar.size)),
                    np.broadcast_to(alpha, (B, alpha.size)))
        first = next(iter(values.values()), None)
        if first is None:
            return None
        out = [np.full((len(self._group), v.size), np.nan) for v in first]
        for g, vals in values.items():
            rows = self._group == g
            for arr, v in zip(out, vals):
                arr[rows] = v
        return out

    def step(self, obs: Observation):
        obs = self.screen(obs)  # an implausible measurement is a dropout
        self.failures = {}
        nominal = self._nominals(obs)
        if nominal is None:  # every group failed
            return None, None
        ystar, ustar, alpha = nominal
        u_star_loops = ustar[:, self._in_idx]
        dy = obs.y[:, self._out_idx] - ystar
        if self._ustar_prev is None:  # k = 0: the input held before the run, relative to u*(0)
            self._ustar_prev, self._alpha_prev = u_star_loops, alpha
        du_applied = obs.u_applied[:, self._in_idx] - self._ustar_prev
        F = self.loops.update(dy, self._alpha_prev * du_applied)
        for b, err in self.loops.failures.items():
            self.failures.setdefault(b, err)
        self.loops.failures = {}
        self._ustar_prev, self._alpha_prev = u_star_loops, np.asarray(alpha)
        if obs.control_instant:
            finite = np.isfinite(dy).all(axis=1)
            act = self.loops.ready & finite
            new = ip_law(F, self._gain, dy, alpha)
            # no estimate yet: the nominal input alone; a missing measurement: keep the last correction
            self._du = np.where(act[:, None], new, np.where(finite[:, None], 0.0, self._du))
        elif self.update == "hold":
            self._record(ystar, ustar, alpha, F)
            return None, None
        u = np.array(ustar)
        u[:, self._in_idx] += self._du
        self._record(ystar, ustar, alpha, F)
        return u, np.ones(len(u), dtype=bool)

    def _record(self, ystar, ustar, alpha, F) -> None:
        sig = self.signals
        for n, (ref, alp, est, miss) in enumerate(self._signal_names):
            sig[ref] = ystar[:, n]
            sig[alp] = alpha[:, n]
            sig[est] = F[:, n]
        for miss, est in zip((names[3] for names in self._signal_names), self.loops.estimators):
            sig[miss] = est.missing_samples.astype(float)
        for j, name in enumerate(self._nominal_names):
            sig[name] = ustar[:, j]
