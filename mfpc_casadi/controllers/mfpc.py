"""Model-free predictive control (paper §2): the closed-form Euler–Lagrange optimum, re-planned.

Per loop, at each control instant ``t_c``: ``F`` in ``dy/dt = F + alpha u`` is frozen at the
latest algebraic estimate ``a = F_est(t_c)``, and ``J = int q (y - y_sp)^2 + r u^2`` is minimized
over the horizon with ``y(t_c) = y`` measured and ``y(t_c + H) = y_sp``
(:func:`~mfpc_casadi.model_free.optimal.mfpc_closed_form`). How the optimum is applied until the next
control instant (``update``):

- ``"hold"``: ``u*(0)`` held for the control period (the paper's scheme). ``u*(0)`` is exactly an
  iP with gain ``K = lambda coth(lambda H)``, so with a control period ``Delta`` the ultra-local
  loop is stable only for ``K Delta < 2`` (see :mod:`mfpc_casadi.model_free.stability`).
- ``"play"``: ``u*(t)`` played open loop inside the period (sample-averaged: the zero-order-hold
  input that puts ``y`` on ``y*`` at the samples if the model holds).
- ``"feedback"``: the closed-form feedback ``u = -(a + K (y - y_sp)) / alpha`` recomputed at
  every sample, ``a`` refreshed each control period (stable for ``K Ts < 2``).

A moving reference ``y*(t)`` (``references={output: Reference}``) is tracked the way ``F`` is
handled: frozen to first order over the horizon. At ``t_c`` the reference is taken as the ramp
``y*(t_c) + dy*/dt(t_c) tau``, and the problem is posed on the error ``e = y - y*``, whose
ultra-local model is ``de/dt = (a - dy*/dt(t_c)) + alpha u``: minimize ``int q e^2 + r u^2``
with ``e(H) = 0`` -- the plan ends on the extrapolated reference at ``t_c + H``. Its closed form
is :func:`~mfpc_casadi.model_free.optimal.mfpc_closed_form` with ``y_sp = y*(t_c)`` and
``a - dy*/dt(t_c)`` for ``a``, so the first move is the iP's, with its feedforward:
``u*(0) = -(a - dy*/dt + K (y - y*)) / alpha`` (``"hold"``; ``"feedback"`` takes ``y*`` and
``dy*/dt`` at every sample; ``"play"`` plays ``u*`` plus the ramp's ``dy*/dt / alpha``). On the
ultra-local model the error obeys ``de/dt = -K e`` and vanishes on any ramp. Taking
``y_sp = y*(t_c + H)`` instead would leave a steady error on a ramp: ``H dy*/dt`` with the
feedforward, ``(H - 1/K) dy*/dt`` without it.

Horizons: ``"receding"`` (a fixed ``H`` per loop) or ``"shrinking"`` (towards fixed final
times: ``H(t) = t_f - t``, never below the loop's ``horizon``, which becomes a receding horizon
after the last final time).

Order 2 (``MFPCLoop(order=2)``, for an output of relative degree 2): ``d2y/dt2 = F + alpha u``
with ``e(0), de/dt(0)`` from the estimator and ``e(H) = de/dt(H) = 0``
(:func:`~mfpc_casadi.model_free.optimal.mfpc_closed_form` with ``order=2``). The first move is an iPD,
``u*(0) = -(a - d2y*/dt2 + K_P e + K_D de/dt) / alpha`` with ``(K_P, K_D)`` from
:func:`~mfpc_casadi.model_free.optimal.mfpc_pd_gains` (``(mu^2, sqrt(2) mu)`` for ``H = inf``); updates
``"hold"`` and ``"feedback"``.

Constraints (``MFPCLoop(constrained=True, rate_limit=...)``, update ``"hold"``): the input bounds
of the run and a rate limit inside the optimization. At each move the closed-form optimum is
sampled at the starts of the plan's pieces (the first one control period long, the next ones
growing to fill the horizon); when it respects the bounds and the rate limit there it is taken
as the constrained optimum (the problem is convex) and its first move is applied, the same as
the unconstrained MFPC's. Otherwise the piecewise-constant problem with the bounds is solved
as a QP built once per loop (:class:`~mfpc_casadi.model_free.constrained.ConstrainedUltraLocalQP`) and its
first piece applied. A failed QP solve applies the unconstrained move clipped to the bounds and
to the rate limit's step from the input applied, counted in the run's solver health (a fallback).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Mapping, Sequence

import numpy as np

from mfpc_casadi.controllers.base import (ControllerError, ControlSetup, Observation, changed_settings,
                                          settings_from)
from mfpc_casadi.controllers.ip import MODEL_FREE_FIELDS_DOC, check_model_free_settings
from mfpc_casadi.controllers.model_free import (BatchModelFreeController, ModelFreeController, UltraLocalLoop,
                                                ip_law, order_options, same_across_runs)
from mfpc_casadi.core import signals
from mfpc_casadi.model_free import optimal
from mfpc_casadi.model_free.constrained import (ConstrainedDesign, ConstrainedProblemError, ConstrainedUltraLocalQP,
                                                InputConstraints, graded_pieces)
from mfpc_casadi.model_free.optimal import OptimalControlError, decay_shape, mfpc_closed_form, mfpc_gain
from mfpc_casadi.model_free.stability import UPDATE_MODES

HORIZON_MODES = ("receding", "shrinking")


def played_input(y_start, y_end, a, alpha, sample_time: float):
    """The zero-order-hold input that takes ``dy/dt = a + alpha u`` from ``y_start`` to ``y_end``
    in one sample: ``((y_end - y_start) / Ts - a) / alpha``, the sample average of the plan's
    ``u*`` (``update="play"``; scalars or arrays with a leading batch axis).

    Parameters
    ----------
    y_start : float or numpy.ndarray
        The plan's output at the start of the sample.
    y_end : float or numpy.ndarray
        The plan's output one sample later.
    a : float or numpy.ndarray
        The plan's frozen ``F`` (minus the reference's slope when one is tracked).
    alpha : float or numpy.ndarray
        The ultra-local model's ``alpha``.
    sample_time : float
        ``Ts``.

    Examples
    --------
    >>> played_input(1.0, 1.25, 0.5, 2.0, 0.25)   # ((0.25 / 0.25) - 0.5) / 2
    0.25
    """
    return ((y_end - y_start) / sample_time - a) / alpha


@dataclass(frozen=True, kw_only=True)
class MFPCLoop(UltraLocalLoop):
    """One MFPC loop: the settings of :class:`~mfpc_casadi.controllers.model_free.UltraLocalLoop`
    (``output``, ``input``, ``alpha``, ``window``, ``startup``) plus the optimal-control problem.

    Parameters
    ----------
    output : str
        Measured output name.
    input : str
        Input name.
    alpha : float
        The ultra-local model's ``alpha``, finite and non-zero.
    window : float
        Estimator window ``T``, a whole multiple (>= 2) of the sample time.
    startup : {"wait", "steady"}
        Estimator start-up (see :class:`~mfpc_casadi.controllers.model_free.UltraLocalLoop`).
    order : {1, 2}
        Order of the ultra-local model (module docstring). Default: 1.
    horizon : float
        ``H > 0`` (plant time unit), or ``inf``; with a shrinking horizon, the shortest horizon
        used. Keyword-only, like ``q`` and ``r``.
    q : float
        Weight of ``(y - y_sp)^2`` (>= 0; > 0 for an infinite horizon).
    r : float
        Weight of ``u^2`` (> 0).
    constrained : bool
        Whether the run's input bounds and ``rate_limit`` are inside the optimization (module
        docstring; a finite horizon, a whole multiple of the control period). Default: False
        (the unconstrained optimum, clipped by the plant's bounds).
    rate_limit : float
        With ``constrained``: the largest ``|du/dt|`` (input unit per time unit), ``> 0``;
        ``|u_k - u_(k-1)| <= rate_limit * h_k`` into each piece ``k`` of the plan, from the input
        applied now to the first (one control period: between two moves). Default: ``inf``.
    n_intervals : int
        With ``constrained``: the pieces of the horizon on which the QP's input is constant,
        >= 2: the first lasts one control period (what is applied), the next ones grow
        geometrically to fill ``H`` (:func:`~mfpc_casadi.model_free.constrained.graded_pieces`; ``H``
        / control period pieces of one period when that is fewer). Default: 20 (on the tanks the
        first move is within 2e-3 of a 50-piece plan's, a QP solve about 0.13 ms; see
        ``benchmarks/bench_constrained.py``).
    """

    horizon: float
    q: float = 1.0
    r: float = 1.0
    constrained: bool = False
    rate_limit: float = math.inf
    n_intervals: int = 20

    def __post_init__(self):
        super().__post_init__()
        name = f"MFPC loop {self.output}<-{self.input}"
        try:
            self.gain  # validates the problem
        except OptimalControlError as err:
            raise ControllerError(f"{name}: {err}") from err
        if not isinstance(self.constrained, (bool, np.bool_)):
            raise ControllerError(f"{name}: constrained must be True or False, got {self.constrained!r}")
        if not (isinstance(self.rate_limit, (int, float)) and self.rate_limit > 0):  # inf: no limit
            raise ControllerError(f"{name}: rate_limit must be > 0 (inf for none), got {self.rate_limit!r}")
        if self.constrained and math.isinf(self.horizon):
            raise ControllerError(f"{name}: a constrained loop needs a finite horizon (the QP's pieces), got inf")
        if isinstance(self.n_intervals, (bool, np.bool_)) or not isinstance(self.n_intervals, (int, np.integer)) \
                or self.n_intervals < 2:
            raise ControllerError(f"{name}: n_intervals must be a whole number >= 2, got {self.n_intervals!r}")
        if not self.constrained and math.isfinite(self.rate_limit):
            raise ControllerError(f"{name}: rate_limit {self.rate_limit} acts only inside the optimization; "
                                  f"set constrained=True")

    @property
    def gain(self) -> float:
        """The equivalent iP gain ``K = lambda coth(lambda H)`` of the first optimal move (order 2:
        ``K_P`` of the iPD, :func:`~mfpc_casadi.model_free.optimal.mfpc_pd_gains`)."""
        if self.order == 2:
            return optimal.mfpc_pd_gains(self.alpha, self.horizon, self.q, self.r)[0]
        return mfpc_gain(self.alpha, self.horizon, self.q, self.r)

    @property
    def derivative_gain(self) -> float | None:
        """``K_D`` of the order-2 first move (None for order 1)."""
        if self.order == 1:
            return None
        return optimal.mfpc_pd_gains(self.alpha, self.horizon, self.q, self.r)[1]


def loop_gains(loop: MFPCLoop, horizon: float) -> tuple[float, float]:
    """``(K, K_D)`` of a loop's first optimal move for the horizon ``horizon`` (``K_D = 0`` for order 1).

    Parameters
    ----------
    loop : MFPCLoop
        The loop (its order, ``alpha``, ``q``, ``r``).
    horizon : float
        The horizon in use (a shrinking horizon's current one).
    """
    if loop.order == 2:
        return optimal.mfpc_pd_gains(loop.alpha, horizon, loop.q, loop.r)
    return mfpc_gain(loop.alpha, horizon, loop.q, loop.r), 0.0


@dataclass(frozen=True)
class MFPCSettings:
    __doc__ = """The controller-level settings of an :class:`MFPC` (each loop's are its :class:`MFPCLoop`).

    Validated on construction with the errors the controller raises; what depends on the loops
    (an order-2 loop and ``"play"``, a constrained loop's update and horizon, the
    ``references``' outputs) is checked when the controller is built.

    Attributes
    ----------
    update : {"hold", "play", "feedback"}
        How the optimum is applied between control instants (module docstring). Default: ``"hold"``.
    horizon_mode : {"receding", "shrinking"}
        A fixed horizon per loop, or one shrinking towards ``final_time``. Default: ``"receding"``.
    final_time : float, sequence of float or None
        With ``horizon_mode="shrinking"`` (and only then): the final time(s) ``t_f`` (plant time
        unit), finite; at ``t`` the horizon is ``t_f - t`` for the next ``t_f > t``, never below
        the loop's ``horizon``. Kept as a sorted tuple of floats (``()`` for none). Default: None.""" \
        + MODEL_FREE_FIELDS_DOC + """

    Examples
    --------
    >>> MFPCSettings(horizon_mode="shrinking", final_time=[30.0, 15.0]).final_time
    (15.0, 30.0)
    >>> MFPCSettings(horizon_mode="shrinking")
    Traceback (most recent call last):
    ...
    mfpc_casadi.controllers.base.ControllerError: horizon_mode='shrinking' needs final_time
    """

    #: The error raised for a bad setting (:func:`~mfpc_casadi.controllers.base.settings_from`).
    _error: ClassVar[type[ValueError]] = ControllerError
    #: A keyword the messages of :func:`~mfpc_casadi.controllers.base.settings_from` show.
    _example: ClassVar[str] = "update='play'"
    #: Names these settings had before, and what they are now.
    _renamed: ClassVar[Mapping[str, str]] = {"final_times": "final_time"}

    update: str = "hold"
    horizon_mode: str = "receding"
    final_time: float | Sequence[float] | None = None
    references: Mapping | None = None
    check_stability: bool = True
    alpha_true: Mapping[str, float] | None = None

    def __post_init__(self):
        if self.update not in UPDATE_MODES:
            raise ControllerError(f"MFPC: unknown update {self.update!r}; use one of {UPDATE_MODES}")
        if self.horizon_mode not in HORIZON_MODES:
            raise ControllerError(f"unknown horizon mode {self.horizon_mode!r}; use one of {HORIZON_MODES}")
        final_time = self.final_time
        finals = () if final_time is None else tuple(sorted(np.atleast_1d(np.asarray(final_time, float)).tolist()))
        if self.horizon_mode == "shrinking" and not finals:
            raise ControllerError("horizon_mode='shrinking' needs final_time")
        if self.horizon_mode == "receding" and finals:
            raise ControllerError("final_time is only used with horizon_mode='shrinking'")
        if not all(math.isfinite(t) for t in finals):
            raise ControllerError(f"final_time must be finite, got {final_time}")
        object.__setattr__(self, "final_time", finals)
        check_model_free_settings(self, MFPC.name)


class ConstrainedMove:
    """The constrained first move of one loop (module docstring): the closed-form optimum where it
    respects the bounds over the horizon, else the QP's.

    Parameters
    ----------
    loop : MFPCLoop
        A loop with ``constrained=True``.
    lower, upper : float
        The run's bounds of the loop's input.
    control_period : float
        The first piece of the plan (what is applied before the next move); the others grow
        geometrically to fill the horizon (:func:`~mfpc_casadi.model_free.constrained.graded_pieces`).

    Attributes
    ----------
    qp : ConstrainedUltraLocalQP
        The loop's QP, built once.
    steps : numpy.ndarray
        The largest move into each piece (``rate_limit`` times the piece's length).
    e0_coefficients, v0_coefficients : numpy.ndarray
        The unconstrained plan's input at the pieces' starts is
        ``u_k = (e0 c_k + v0 d_k - a) / alpha``: ``c`` and ``d`` (``d = 0`` for order 1).
    """

    def __init__(self, loop: MFPCLoop, lower: float, upper: float, control_period: float):
        self.loop = loop
        try:
            constraints = InputConstraints(lower=float(lower), upper=float(upper), rate_limit=loop.rate_limit)
            pieces = graded_pieces(loop.horizon, float(control_period), loop.n_intervals)
            design = ConstrainedDesign(order=loop.order, alpha=loop.alpha, horizon=loop.horizon, q=loop.q, r=loop.r,
                                       piece_time=pieces, constraints=constraints)
            self.qp = ConstrainedUltraLocalQP(design)
        except (ConstrainedProblemError, OptimalControlError) as err:
            raise ControllerError(f"MFPC loop {loop.output}<-{loop.input}: {err}") from err
        self.constraints = constraints
        n = self.qp.n_pieces
        self.steps = loop.rate_limit * np.asarray(design.piece_times)  # the move into each piece
        # the unconstrained plan's input at the pieces' starts is linear in (e0, v0, a):
        # u_k = (e0 c_k + v0 d_k - a) / alpha (order 1: c_k = s'(t_k), d_k = 0), computed once
        times = np.asarray(design.piece_starts)
        if loop.order == 1:
            ds = decay_shape(abs(loop.alpha) * math.sqrt(loop.q / loop.r), loop.horizon)[1]
            self.e0_coefficients, self.v0_coefficients = ds(times), np.zeros(n)
        else:
            p, v = optimal.pd_decay_shapes(optimal.pd_decay_rate(loop.alpha, loop.q, loop.r), loop.horizon)
            self.e0_coefficients, self.v0_coefficients = p(times)[2], v(times)[2]
        self.active = False
        self.failed = False  # the last QP solve failed (the clipped unconstrained move was applied)

    def __call__(self, e0: float, a: float, u_prev: float, v0: float, u_free: float) -> float:
        """The move for the error ``e0`` (and ``de/dt = v0``), the frozen ``a`` (minus the
        reference's derivative) and the input applied now ``u_prev``: ``u_free``, the
        unconstrained first move, where the unconstrained plan respects the bounds; ``active``
        says whether a bound shaped it.

        Parameters
        ----------
        e0 : float
            ``y - y*``.
        a : float
            The error's ultra-local ``F``.
        u_prev : float
            The input applied before this move.
        v0 : float
            ``de/dt`` (order 2; ignored for order 1).
        u_free : float
            The unconstrained first move (:func:`~mfpc_casadi.controllers.model_free.ip_law`).
        """
        c = self.constraints
        u = (e0 * self.e0_coefficients + v0 * self.v0_coefficients - a) / self.loop.alpha
        inside = c.lower <= u.min() and u.max() <= c.upper
        if inside and math.isfinite(self.loop.rate_limit):
            inside = bool(np.all(np.abs(np.diff(u, prepend=u_prev)) <= self.steps))
        self.active = not inside
        self.failed = False
        if inside:  # the unconstrained optimum respects the bounds: it is the constrained one
            return u_free
        plan = self.qp.solve(e0, a, u_prev, v0 if self.loop.order == 2 else 0.0)
        self.failed = not (plan.success and math.isfinite(plan.u0))
        if self.failed:  # the QP failed (logged as a fallback): the unconstrained move clipped into
            # u_0's feasible interval, the bounds and the rate limit's step from u_prev (as in the QP)
            step = self.steps[0]
            lo = min(max(c.lower, u_prev - step), c.upper)
            hi = max(min(c.upper, u_prev + step), c.lower)
            return float(min(max(u_free, lo), hi))
        return float(plan.u0)


class MFPC(ModelFreeController):
    """Model-free predictive controller, one loop per output/input pair.

    Parameters
    ----------
    loops : sequence of MFPCLoop
        One loop per output/input pair (the per-loop settings).
    settings : MFPCSettings, optional
        The controller-level settings (``update``, ``horizon_mode``, ``final_time``,
        ``references``: the reference extrapolated linearly over the horizon, its slope fed
        forward; ``check_stability``, ``alpha_true``); default ``MFPCSettings()``.
    **fields
        Fields of :class:`MFPCSettings` replacing those of ``settings``, e.g.
        ``MFPC(loops, update="play")``; an unknown one is an error naming the valid ones.

    Attributes
    ----------
    settings : MFPCSettings
        The settings in use; ``update``, ``horizon_mode``, ``final_times`` (the sorted
        ``final_time``), ``references`` (``{output: Reference}``), ``check_stability`` and
        ``alpha_true`` are also attributes of the controller.

    Notes
    -----
    Until every estimator window is full the controller holds ``u0``. A NaN measurement is
    skipped by the estimator (its last estimate is kept); at a control instant with a NaN
    measurement the input is held. ``<y>_ref`` (:func:`~mfpc_casadi.core.signals.reference`) logs the
    ``y*`` of each move, ``<y>_plan`` (``"play"``) the planned output.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> ctrl = mc.MFPC([mc.MFPCLoop("h2", "u", alpha=5.0, horizon=5.0, window=3.0, q=1e-4)])
    >>> res = mc.simulate(plants.two_tanks(), ctrl, plants.two_tanks_scenario(duration=20.0))
    >>> mc.MFPC(ctrl.loops, update="play").settings.update
    'play'
    """

    name = "MFPC"
    knowledge = "nothing (alpha, horizon, weights, estimator window)"
    loop_type = MFPCLoop

    def __init__(self, loops: Sequence[MFPCLoop], settings: MFPCSettings | None = None, **fields):
        self.settings: MFPCSettings = settings_from(MFPCSettings, settings, fields, "MFPC")
        s = self.settings
        super().__init__(loops, s.references, s.check_stability, s.alpha_true)
        update, horizon_mode = s.update, s.horizon_mode
        self.update, self.horizon_mode, self.final_times = update, horizon_mode, s.final_time
        for lp in self.loops:
            where = f"MFPC loop {lp.output}<-{lp.input}"
            if lp.order == 2 and update == "play":
                raise ControllerError(f"{where}: order-2 loops use update 'hold' or 'feedback', not 'play'")
            if lp.constrained and (update != "hold" or horizon_mode != "receding"):
                raise ControllerError(f"{where}: a constrained loop uses update 'hold' with a receding horizon "
                                      f"(got update {update!r}, horizon_mode {horizon_mode!r})")

    def __repr__(self) -> str:
        changed = changed_settings(self.settings)  # the keywords that build it
        return f"MFPC({list(self.loops)!r}{', ' + changed if changed else ''})"

    def _stability_options(self, loop) -> dict:
        # with a shrinking horizon the shortest horizon (the largest gain) is checked
        return {"update": self.update, "horizon": loop.horizon, "q": loop.q, "r": loop.r, **order_options(loop)}

    def _unbatchable(self) -> str | None:
        if any(lp.constrained for lp in self.loops):
            return "its constrained loops solve a QP per run and move"
        return None

    def _reset(self, setup: ControlSetup) -> None:
        self._reset_loops(setup)  # receding-horizon gains computed once, in self._gain
        self._ts = float(setup.sample_time)
        self._a = None  # F frozen at the last control instant, per loop
        self._plans = None  # "play": the trajectories planned at the last control instant
        self._t_plan = 0.0
        self._no_slope = np.zeros(len(self.loops))
        self._plan_slope = self._no_slope  # "play": dy*/dt at the last control instant
        self._plan_names = [signals.plan(lp.output) for lp in self.loops]
        self._constrained = [(n, ConstrainedMove(lp, setup.input_lower[j], setup.input_upper[j], setup.control_period))
                             for n, (lp, j) in enumerate(zip(self.loops, self._u_idx)) if lp.constrained]
        self._plain_moves = self._plain and self.horizon_mode == "receding" and not self._constrained

    def horizons(self, t: float) -> np.ndarray:
        """The horizon of each loop at time ``t``.

        Parameters
        ----------
        t : float
            Time (plant time unit).
        """
        base = np.array([lp.horizon for lp in self.loops], dtype=float)
        if self.horizon_mode == "receding":
            return base
        later = [tf for tf in self.final_times if tf > t + 1e-9 * self._ts]
        return base if not later else np.maximum(later[0] - t, base)

    def _gains(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Per loop, ``K`` and ``K_D`` (0 for order 1) at ``t``: computed once for a receding horizon."""
        if self.horizon_mode == "receding":
            return self._gain, self._derivative_gain
        gains = np.array([loop_gains(lp, h) for lp, h in zip(self.loops, self.horizons(t))], dtype=float)
        return gains[:, 0], gains[:, 1]

    def _setpoints(self, obs: Observation) -> tuple[np.ndarray, np.ndarray | None]:
        """``y*`` of each loop and ``dy*/dt`` (None when no loop tracks a reference: 0)."""
        if not self._tracked:
            return obs.setpoint[self._y_idx], None
        return self._targets(obs)

    def step(self, obs: Observation) -> np.ndarray | None:
        obs = self.screen(obs)  # an implausible measurement is a dropout
        F = self._mf.update_from(obs)
        self.signals = self._mf.signals()
        if None in F:
            return None  # start-up: hold u0 until every window is full
        if obs.control_instant:  # the Python floats themselves for the moves on floats
            self._a = F if self._plain_moves else np.array(F, dtype=float)
        if self._a is None:
            return None  # ready between two control instants: wait for the next one
        if self.update == "play":
            return self._play(obs)
        if self.update == "hold" and not obs.control_instant:
            return None
        if self._plain_moves:  # order-1 loops on set-points, fixed gains: the law on Python floats
            return self._first_order_moves(obs, self._a, self._gain_list, None)
        sp, slope = self._setpoints(obs)
        e = obs.y[self._y_idx] - sp
        if not np.all(np.isfinite(e)):
            return None  # a missing measurement: hold rather than act on NaN
        u = obs.u_applied.copy()  # with a reference, the error's ultra-local F is a - dy*/dt
        if self._second_order:  # order-2 loops: the iPD first move (order-1 loops keep the iP's)
            dref = np.zeros(len(self.loops)) if slope is None else slope
            slope, _, rate_error = self._second_order_terms(obs, sp, dref)
            gain, derivative_gain = self._gains(obs.t)
            u[self._u_idx] = ip_law(self._a, gain, e, self._alpha, slope, derivative_gain, rate_error)
        else:
            u[self._u_idx] = ip_law(self._a, self._gains(obs.t)[0], e, self._alpha, slope)
            rate_error = None
        if self._constrained:
            self._constrained_moves(obs, u, e, slope, rate_error)
        self._log_references(sp)
        return u

    def _constrained_moves(self, obs: Observation, u: np.ndarray, e: np.ndarray, slope, rate_error) -> None:
        """Replace the constrained loops' moves in ``u``; log the QPs' health (solver signals)."""
        for n, move in self._constrained:
            j = self._u_idx[n]
            a = self._a[n] - (0.0 if slope is None else slope[n])
            v0 = 0.0 if rate_error is None else rate_error[n]
            u[j] = move(e[n], a, obs.u_applied[j], v0, u[j])
        failed = any(move.failed for _, move in self._constrained)
        self.signals[signals.SOLVER_SUCCESS] = 0.0 if failed else 1.0
        self.signals[signals.FALLBACK] = 1.0 if failed else 0.0

    def _play(self, obs: Observation) -> np.ndarray | None:
        """``update="play"``: plan at a control instant, then play the plan's sample averages."""
        if obs.control_instant:
            y = obs.y[self._y_idx]
            if not np.all(np.isfinite(y)):
                self._plans = None
                return None
            sp, slope = self._setpoints(obs)
            a = self._a if slope is None else self._a - slope  # the error's ultra-local F
            self._plan_slope = self._no_slope if slope is None else slope
            self._plans = [mfpc_closed_form(y[n], sp[n], a[n], lp.alpha, h, lp.q, lp.r)
                           for n, (lp, h) in enumerate(zip(self.loops, self.horizons(obs.t)))]
            self._t_plan = obs.t
            self._log_references(sp)
        if self._plans is None:
            return None
        u = obs.u_applied.copy()
        tau = obs.t - self._t_plan
        for n, plan in enumerate(self._plans):
            # sample average of u* over [tau, tau + Ts]; y* stays at the set-point after H. With a
            # reference, plan.a is a - dy*/dt: the ramp's slope is in the input.
            t0, t1 = min(tau, plan.horizon), min(tau + self._ts, plan.horizon)
            y0 = plan.y(t0)
            u[self._u_idx[n]] = played_input(y0, plan.y(t1), plan.a, plan.alpha, self._ts)
            self.signals[self._plan_names[n]] = float(y0) + self._plan_slope[n] * tau
        return u

    def _log_references(self, sp: np.ndarray) -> None:
        for name, value in zip(self._ref_names, sp):
            self.signals[name] = float(value)

    def _batch_settings(self):
        """What the rows of a batch may share a plan's shape and gains by."""
        return self.loops, self.final_times

    @classmethod
    def batched(cls, controllers: Sequence["MFPC"]) -> "BatchMFPC":
        """The runs of ``controllers`` (each reset for its run) as one batch.

        Parameters
        ----------
        controllers : sequence of MFPC
            One per run, with the same loop structure, ``update`` and ``horizon_mode``
            (``alpha``, horizons and weights may differ).
        """
        return BatchMFPC(controllers)


class BatchMFPC(BatchModelFreeController):
    """:class:`MFPC` over the rows of a batch: ``step`` is its ``step`` on every row.

    The moves are :func:`~mfpc_casadi.controllers.model_free.ip_law` (``"hold"``, ``"feedback"``) and
    :func:`played_input` on the plans' ``y*(t) = y_sp + e0 s(t)`` (``"play"``, ``s`` from
    :func:`~mfpc_casadi.model_free.optimal.decay_shape`, the shape of
    :func:`~mfpc_casadi.model_free.optimal.mfpc_closed_form`), per group of rows with the same loop settings.

    Parameters
    ----------
    controllers : sequence of MFPC
        The per-run controllers, reset.
    """

    _rows = BatchModelFreeController._rows + ("_a", "_has_a", "_group", "_plan_sp", "_plan_e0", "_plan_a",
                                              "_has_plan", "_plan_slope")

    def __init__(self, controllers: Sequence[MFPC]):
        super().__init__(controllers)
        same_across_runs(controllers, "update and horizon mode", lambda c: (c.update, c.horizon_mode))
        first = controllers[0]
        self.update, self.horizon_mode = first.update, first.horizon_mode
        self._ts = first._ts
        B, L = len(controllers), len(first.loops)
        # rows with the same loops and final times share horizons, gains and plan shapes
        keys: dict = {}
        self._group = np.array([keys.setdefault(c._batch_settings(), len(keys)) for c in controllers])
        self._representatives = [None] * len(keys)
        for c, g in zip(controllers, self._group):
            if self._representatives[g] is None:
                self._representatives[g] = c
        self._a = np.zeros((B, L))
        self._has_a = np.zeros(B, dtype=bool)
        self._plan_sp, self._plan_e0, self._plan_a = np.zeros((B, L)), np.zeros((B, L)), np.zeros((B, L))
        self._has_plan = np.zeros(B, dtype=bool)
        self._plan_slope = np.zeros((B, L))
        self._t_plan = 0.0
        self._plan_shapes: list = [None] * len(keys)  # per group: per loop, (horizon, shape)
        self._plan_names = [signals.plan(lp.output) for lp in first.loops]

    def _groups(self):
        """``(group, representative, rows)`` per group with rows (rows: a slice or a boolean mask)."""
        if len(self._representatives) == 1:
            return [(0, self._representatives[0], slice(None))]
        out = []
        for g, rep in enumerate(self._representatives):
            rows = self._group == g
            if rows.any():
                out.append((g, rep, rows))
        return out

    def _gains(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Per row and loop, ``K`` and ``K_D`` (:meth:`MFPC._gains`, once per group of rows)."""
        if self.horizon_mode == "receding":
            return self._gain, self._derivative_gain
        gains, derivative_gains = np.empty_like(self._gain), np.empty_like(self._derivative_gain)
        for _, rep, rows in self._groups():
            gains[rows], derivative_gains[rows] = rep._gains(t)
        return gains, derivative_gains

    def _setpoints(self, obs: Observation):
        if not self._tracked:
            return obs.setpoint[:, self._y_idx], None
        return self._targets(obs)

    def step(self, obs: Observation):
        obs = self.screen(obs)  # an implausible measurement is a dropout
        F = self._mf.update_from(obs)
        self.failures, self._mf.failures = self._mf.failures, {}
        self.signals, self.signal_rows = self._mf.signals(), {}
        ready = self._mf.ready  # start-up: hold u0 until every window is full
        if obs.control_instant:
            self._a = np.where(ready[:, None], F, self._a)
            self._has_a = self._has_a | ready
        moved = ready & self._has_a  # ready between two control instants: wait for the next one
        if not moved.any():
            return None, None
        if self.update == "play":
            return self._play(obs, moved)
        if self.update == "hold" and not obs.control_instant:
            return None, None
        sp, slope = self._setpoints(obs)
        e = obs.y[:, self._y_idx] - sp
        moved = moved & np.isfinite(e).all(axis=1)  # a missing measurement: hold rather than act on NaN
        u = obs.u_applied.copy()
        if self._second_order:  # order-2 loops: the iPD first move
            dref = np.zeros_like(e) if slope is None else slope
            slope, _, rate_error = self._second_order_terms(obs, sp, dref)
            gain, derivative_gain = self._gains(obs.t)
            u[:, self._u_idx] = ip_law(self._a, gain, e, self._alpha, slope, derivative_gain, rate_error)
        else:
            u[:, self._u_idx] = ip_law(self._a, self._gains(obs.t)[0], e, self._alpha, slope)
        self._log_references(sp, moved)
        return u, moved

    def _play(self, obs: Observation, moved: np.ndarray):
        """``update="play"`` (:meth:`MFPC._play` on every row)."""
        if obs.control_instant:
            y = obs.y[:, self._y_idx]
            planning = moved & np.isfinite(y).all(axis=1)
            self._has_plan = planning  # a missing measurement drops the plan
            if planning.any():
                sp, slope = self._setpoints(obs)
                a = self._a if slope is None else self._a - slope  # the error's ultra-local F
                self._plan_slope = np.zeros_like(a) if slope is None else slope
                self._plan_sp, self._plan_e0, self._plan_a = sp, y - sp, a
                self._t_plan = obs.t
                self._check_plans(planning, obs.t, y)
                self._log_references(sp, planning)
        moved = moved & self._has_plan
        if not moved.any():
            return None, None
        u = obs.u_applied.copy()
        tau = obs.t - self._t_plan
        for g, _, sel in self._groups():
            if self._plan_shapes[g] is None or not moved[sel].any():
                continue
            for n, (horizon, shape) in enumerate(self._plan_shapes[g]):
                # sample average of u* over [tau, tau + Ts], y*(t) = y_sp + e0 s(t) (mfpc_closed_form)
                t0, t1 = min(tau, horizon), min(tau + self._ts, horizon)
                s0, s1 = shape(np.asarray(t0)), shape(np.asarray(t1))
                sp, e0 = self._plan_sp[sel, n], self._plan_e0[sel, n]
                y0 = sp + e0 * s0
                u[sel, self._u_idx[n]] = played_input(y0, sp + e0 * s1, self._plan_a[sel, n], self._alpha[sel, n],
                                                      self._ts)
                self.signals.setdefault(self._plan_names[n], np.full(len(u), np.nan))[sel] = (
                    y0 + self._plan_slope[sel, n] * tau)
        for name in self._plan_names:
            self.signal_rows[name] = moved
        return u, moved

    def _check_plans(self, planning: np.ndarray, t: float, y: np.ndarray) -> None:
        """The plans' shapes per group; a row whose plan :func:`mfpc_closed_form` would refuse fails."""
        for g, rep in enumerate(self._representatives):
            rows = planning if len(self._representatives) == 1 else planning & (self._group == g)
            if not rows.any():
                continue
            horizons = rep.horizons(t)
            try:
                shapes = [(h, decay_shape(abs(lp.alpha) * math.sqrt(lp.q / lp.r), h)[0])
                          for lp, h in zip(rep.loops, horizons)]
                gains = np.array([mfpc_gain(lp.alpha, h, lp.q, lp.r) for lp, h in zip(rep.loops, horizons)])
            except OptimalControlError as err:
                for b in np.flatnonzero(rows):
                    self.failures.setdefault(int(b), err)
                continue
            self._plan_shapes[g] = shapes
            a, e0, sp = self._plan_a[rows], self._plan_e0[rows], self._plan_sp[rows]
            u_bound = (np.abs(a) + gains * np.abs(e0)) / np.abs(self._alpha[rows])
            ok = np.isfinite(sp) & np.isfinite(a) & np.isfinite(e0) & np.isfinite(u_bound)
            for b, row_ok in zip(np.flatnonzero(rows), ok):
                if not row_ok.all():  # mfpc_closed_form raises the error the run would end with
                    try:
                        for n, (lp, h) in enumerate(zip(rep.loops, horizons)):
                            mfpc_closed_form(y[b, n], self._plan_sp[b, n],
                                             self._plan_a[b, n], lp.alpha, h, lp.q, lp.r)
                    except OptimalControlError as err:
                        self.failures.setdefault(int(b), err)

