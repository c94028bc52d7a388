"""HEOL: flatness-based feedforward plus an iP on the homeostat of each flat output (paper Sect. 3).

``u = u* + du``: the nominal input ``u*(t)`` comes from the model's flat maps along a smooth
reference ``y*(t)`` (the input held on ``[t_k, t_k + Ts)`` is ``u*(t_k + Ts/2)``, the interval's
mean to second order); the correction of each loop acts on the *homeostat*

``d(dy)/dt = F + alpha(t) du``,   ``dy = y - y*``, ``du = u - u*``

with the intelligent-proportional law ``du = -(F_est + K dy) / alpha(t)``, which gives
``(d/dt + K) dy = 0`` when ``F_est = F``. ``alpha`` is the homeostat coefficient of the tangent
linear system (the decoupling matrix's diagonal, or the user's override in the
:class:`~mfpc_casadi.flatness.FlatSystem`), evaluated along the reference (time-varying) or held
constant. ``F`` is estimated from ``(dy, du)`` by the algebraic estimator of each loop, fed with
the *applied* (saturated) ``du = u_applied - u*``.

A time-varying ``alpha`` enters the estimator (paper Eq. (11)) as the product ``alpha(t) du(t)``:
the FIR filter's input part is a dot product with the past ``alpha du`` values, so each loop's
:class:`~mfpc_casadi.estimation.AlgebraicEstimator` runs with ``alpha = 1`` and is fed
``alpha(t_j) du_j``.
"""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from .. import signals
from ..flatness import FlatSystem
from ..trajectories import ConstantReference, PiecewiseReference, nominal_trajectory
from .base import ControlSetup, Controller, ControllerError, Observation
from .model_free import STARTUP_POLICIES, ModelFreeLoop, ModelFreeLoops

#: Samples of nominal trajectory computed at a time (one batched flat-map evaluation).
CHUNK_SAMPLES = 500


def _per_output(value, outputs, what: str) -> dict:
    if isinstance(value, Mapping):
        unknown = [k for k in value if k not in outputs]
        missing = [o for o in outputs if o not in value]
        if unknown or missing:
            raise ControllerError(f"HEOL {what}: give one value per flat output {list(outputs)} "
                                  f"(unknown {unknown}, missing {missing})")
        return {o: value[o] for o in outputs}
    return {o: value for o in outputs}


class HEOL(Controller):
    """HEOL controller: flat feedforward ``u*`` plus an iP per homeostat loop.

    Parameters
    ----------
    flat : FlatSystem
        Flat outputs of the controller's model; each flat output must be a measured output and
        is paired with ``flat.inputs``.
    gain : float or mapping
        ``K > 0`` per loop (1 / time unit).
    window : float or mapping
        Estimator window ``T`` per loop, a whole multiple (>= 2) of the sample time.
    references : mapping, optional
        ``{output: reference}`` (objects with ``derivatives(t, order)`` and ``smoothness``, e.g.
        :func:`~mfpc_casadi.trajectories.setpoint_reference`, or numbers). Default: built online
        from the scenario's set-points, a Bézier transition of ``transition`` starting at each
        step change (piecewise-constant set-points).
    transition : float or mapping, optional
        Duration of those transitions (time unit); default 20 control periods.
    smoothness : int, optional
        ``s`` of those transitions; default the largest relative degree (so ``u*`` starts and
        ends at rest).
    alpha : {"reference", "initial"} or float or mapping
        ``"reference"``: ``alpha(t)`` along the reference (from the flat system, including its
        user override); ``"initial"``: that value at the start, held; numbers: constants.
    startup : {"steady", "hold"}
        Estimator start-up (see :class:`~mfpc_casadi.controllers.model_free.ModelFreeLoop`);
        without an estimate the controller applies ``u*``.
    hold : {"deviation", "input"}
        Between control instants: play ``u*(t) + du`` with ``du`` held (default), or hold ``u``.
    guess : mapping, optional
        Starting point of the flat maps' Newton solves; default the run's initial state and input.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> flat = mc.FlatSystem(plants.two_tanks(), ["h2"], alpha={"h2": 1.0})
    >>> heol = mc.HEOL(flat, gain=0.1, window=2.0, transition=50.0)
    >>> res = mc.simulate(plants.two_tanks(), heol, plants.two_tanks_scenario(duration=20.0))
    """

    name = "HEOL"
    knowledge = "model: flat maps (u*) and homeostat alpha"

    def __init__(self, flat: FlatSystem, gain=1.0, window=1.0, references: Mapping | None = None,
                 transition=None, smoothness: int | None = None, alpha="reference", startup: str = "steady",
                 hold: str = "deviation", guess: Mapping[str, float] | None = None):
        super().__init__()
        if not isinstance(flat, FlatSystem):
            raise ControllerError(f"HEOL needs a FlatSystem, got {type(flat).__name__}")
        self.flat = flat
        outs = flat.outputs
        self.gains = {o: float(k) for o, k in _per_output(gain, outs, "gain").items()}
        for o, k in self.gains.items():
            if not (math.isfinite(k) and k > 0):
                raise ControllerError(f"HEOL loop {o}: the gain K must be positive (the error obeys (d/dt + K) dy = 0), got {k}")
        self.windows = {o: float(w) for o, w in _per_output(window, outs, "window").items()}
        if startup not in STARTUP_POLICIES:
            raise ControllerError(f"unknown startup policy {startup!r}; use one of {STARTUP_POLICIES}")
        if hold not in ("deviation", "input"):
            raise ControllerError(f"unknown hold mode {hold!r}; use 'deviation' or 'input'")
        self.startup, self.hold = startup, hold
        self.references = None if references is None else dict(references)
        if self.references is not None:
            unknown = [k for k in self.references if k not in outs]
            missing = [o for o in outs if o not in self.references]
            if unknown or missing:
                raise ControllerError(f"HEOL references: one per flat output {list(outs)} (unknown {unknown}, missing {missing})")
        self.transition = None if transition is None else _per_output(transition, outs, "transition")
        for o, d in (self.transition or {}).items():
            if not (math.isfinite(float(d)) and float(d) > 0):
                raise ControllerError(f"HEOL transition of {o!r} must be a positive duration, got {d}")
        r_max = max(flat.relative_degrees.values())
        self.smoothness = r_max if smoothness is None else int(smoothness)
        if self.smoothness < r_max:
            low = [o for o, r in flat.relative_degrees.items() if r > self.smoothness]
            raise ControllerError(f"HEOL smoothness {self.smoothness} is below the relative degree of {low} "
                                  f"({flat.relative_degrees}): u* would jump; use smoothness >= {r_max}")
        if isinstance(alpha, str):
            if alpha not in ("reference", "initial"):
                raise ControllerError(f"unknown alpha mode {alpha!r}; use 'reference', 'initial' or numbers")
            self.alpha_mode, self._alpha_const = alpha, None
        else:
            self.alpha_mode = "constant"
            self._alpha_const = np.array([float(a) for a in _per_output(alpha, outs, "alpha").values()])
            if not np.all(np.isfinite(self._alpha_const)) or np.any(self._alpha_const == 0):
                raise ControllerError(f"HEOL alpha must be finite and non-zero, got {alpha}")
        self.guess = dict(guess) if guess else None
        # alpha = 1 in the estimators: they are fed alpha(t) du (see the module docstring).
        self.loops = ModelFreeLoops([ModelFreeLoop(o, u, 1.0, self.windows[o], startup) for o, u in zip(outs, flat.inputs)])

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
        self._online = self.references is None
        self._refs = None if self._online else {
            o: ConstantReference(float(r)) if isinstance(r, (int, float)) else r for o, r in self.references.items()}
        self._last_sp = None
        self._cache_k0, self._cache_len = 0, 0
        self._du = np.zeros(len(flat.outputs))
        self._ustar_prev = self._alpha_prev = None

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

    def _track_setpoints(self, obs: Observation) -> None:
        sp = obs.setpoint[self._out_idx]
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
                self._refs[o] = self._refs[o].with_step(obs.t, float(sp[i]), self._transition[o], self.smoothness)
            self._last_sp = np.where(np.isfinite(sp), sp, self._last_sp)
            self._cache_len = 0  # the nominal trajectory changes from now on

    # ------------------------------------------------------------------ the loop
    def step(self, obs: Observation) -> np.ndarray | None:
        obs = self.screen(obs)  # an implausible measurement is a dropout
        k = obs.k
        if self._online:
            self._track_setpoints(obs)
        i = k - self._cache_k0
        if not 0 <= i < self._cache_len:
            self._nominal_chunk(k)
            i = 0
        ystar, ustar, alpha = self._ystar[i], self._ustar[i], self._alpha[i]
        u_star_loops = ustar[self._in_idx]
        dy = obs.y[self._out_idx] - ystar
        if self._ustar_prev is None:  # k = 0: the input held before the run, relative to u*(0)
            self._ustar_prev, self._alpha_prev = u_star_loops, alpha
        du_applied = obs.u_applied[self._in_idx] - self._ustar_prev
        F = self.loops.update(k, dy, self._alpha_prev * du_applied)
        self._ustar_prev, self._alpha_prev = u_star_loops, alpha
        if obs.control_instant:
            if all(f is not None for f in F) and np.all(np.isfinite(dy)):
                self._du = -(np.array(F, dtype=float) + self._gain * dy) / alpha
            elif not np.all(np.isfinite(dy)):
                pass  # a missing measurement: keep the last correction
            else:
                self._du = np.zeros_like(self._du)  # no estimate yet: the nominal input alone
        elif self.hold == "input":
            self._record(ystar, ustar, alpha, F)
            return None
        u = ustar.copy()
        u[self._in_idx] += self._du
        self._record(ystar, ustar, alpha, F)
        return u

    def _record(self, ystar, ustar, alpha, F) -> None:
        sig = self.signals
        for n, o in enumerate(self.flat.outputs):
            sig[f"{o}_ref"] = ystar[n]
            sig[f"alpha_{o}"] = alpha[n]
            sig[f"F_est_{o}"] = np.nan if F[n] is None else F[n]
        for o, count in zip(self.flat.outputs, self.loops.missing_samples):
            sig[signals.missing(o)] = float(count)
        for j, name in enumerate(self.setup.model.input_names):
            sig[f"{name}_nominal"] = ustar[j]

    def __repr__(self) -> str:
        return f"HEOL(outputs={list(self.flat.outputs)}, gain={self.gains}, window={self.windows}, alpha={self.alpha_mode!r})"
