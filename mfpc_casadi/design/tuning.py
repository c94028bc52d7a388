"""Automatic tuning of model-free loops with a gain margin, from a plant and an operating point.

Per loop ``output <- input``, :func:`tune_model_free` proposes what a model-free controller
needs, from nothing but the plant's equations at the operating point:

- the **order** of the ultra-local model: the relative degree ``r`` of ``output`` in ``input``
  (:meth:`~mfpc_casadi.core.plant.Plant.input_gain`); 1 or 2 (an output of a higher relative degree,
  or one the input does not reach, is refused: a clear :class:`TuningError`);
- **alpha**: the high-frequency gain ``d y^(r) / du`` there, the pair's entry of the decoupling
  matrix (the other loops' inputs act on ``F``: each loop is tuned on its own);
- the estimator **window** ``T = N Ts`` and the closed-loop rate ``mu``: the loop's law is the iP
  ``u = -(F_est + mu e) / alpha`` (order 1) or the iPD with ``K_P = mu^2, K_D = sqrt(2) mu``
  (order 2, both roots at ``mu (-1 +- i)/sqrt(2)``), computed at each control instant and held
  over the control period ``Delta``; it is the first move of the infinite-horizon MFPC with
  ``r = 1`` and ``q = mu^2 / alpha^2`` (order 1) or ``q = mu^4 / alpha^2`` (order 2).

The loops checked
-----------------
Both are the controller's: its held law and its FIR estimator over the last ``N`` intervals,
``M = Delta / Ts`` samples per period, facing a true gain ``alpha_true = c alpha``.

1. On the **ultra-local model** ``y^(r) = F + alpha_true u`` (``F`` constant), the loop of
   :mod:`mfpc_casadi.model_free.stability` (update ``"hold"``). Only ``c`` matters (with ``w = alpha u`` the
   law and the estimator are free of ``alpha``; the plant is ``y^(r) = F + c w``), and the state
   ``s = [y_c, (v_c), w_{c-1} .. w_{c-P}]``, ``P = ceil(N / M)`` (the output, its rate for order 2,
   the inputs held over the last ``P`` periods) suffices: every window sample is an exact linear
   function of it (the ZOH plant integrated backwards), so one period maps ``s`` linearly
   (:func:`period_map`). The stability module's map acts on the ``2 N + 1`` (``2 N + 2``) raw
   window samples; its other eigenvalues are 0 (a window the dynamics did not generate is
   flushed after ``P + 1`` periods): the same spectral radius (tests/design/test_tuning.py: to 1e-9)
   from a matrix of ``r + P`` rows instead of ``2 N + r``.
2. On the **plant's linearization** at the operating point (``check_linearization``, default):
   the ``input -> output`` channel in a minimal realization (only the modes the input reaches and
   the output shows), sampled exactly under the zero-order hold, its input column scaled by
   ``c``; the state is the channel's at the window's first sample and the held inputs (the window
   integrated forwards). There the plant's own dynamics, which the ultra-local model lumps into
   ``F``, show. Tuned on the ultra-local model alone, the CSTR's concentration loop (``mu`` =
   0.37 /min, margin 2.07 there) is unstable at ``c = 2`` on the linearization (radius 1.34 per
   period: the reactor's thermal mode, ``-1.06 +- 0.54 i`` /min, is as fast as the 1-min hold) and
   diverges in simulation at 2x; with both checks (``mu`` = 0.24 /min, a 2-min window) it holds
   at 0.5x and 2x. The tanks' own damping works the other way: margin 2.45 on the
   linearization, 2.02 on the ultra-local model.

Exact facts the search uses (ultra-local model): with ``c = 1`` the estimator is exact and the
radius is the ideal sampled law's whatever the window (order 1: ``|1 - mu Delta|``), so the
nominal settling time depends on ``mu`` only and falls as ``mu`` grows on the scanned range
(``mu Delta <= 1``); all windows within one held period (``N <= M``) are the same loop (they see
one held input and estimate ``F + (c - 1) alpha u`` exactly), of which ``N = M`` has the least
noise, and that loop has the mode ``w_next ~ -(c - 1) w``: unstable at ``c = 2`` however low the
rate, so a margin of 2 needs a window spanning more than one control period.

The choice
----------
Rates are scanned from the fastest down, ``mu Delta`` on :data:`RATE_GRID`. A rate is skipped
when its first move on a set-point step, ``K step / |alpha|`` (``K_P`` for order 2), does not fit
between the operating input and its nearer finite bound (``setpoint_step``). For the rate, every
window of :data:`WINDOW_GRID` and :data:`WINDOW_PERIODS` times ``M`` (at least ``r + 1``
intervals) is tried whose

- ``T mu <= 2`` (:data:`MAX_WINDOW_RATE`): the estimate of a varying ``F`` lags ``T / 2``, here at
  most one closed-loop time constant. The ultra-local model cannot see this (its nominal loop
  does not depend on the window), the plants do: on the tanks, a 20-s window at ``mu`` = 0.27 /s
  (``T mu`` = 5.5) had an IAE of 174 on the paper's run against 150 for a 10-s one at 0.21 /s,
  and a final error of 0.16 m with the pump's gain halved against 0.03 m;
- the input's noise from white measurement noise of ``noise_std`` on every sample is at most
  ``input_noise`` (below).

The input's noise is predicted in the **closed loop** on the plant's linearization at the
nominal gain: with ``V = (v_{c-N} .. v_c)`` the noise on the window's outputs and ``g`` the law's
weights on them, the input is ``w_c = law s_c + g V_c`` and one period maps ``[s, V]`` linearly
(the channel map's ``s`` fed by ``g V`` through the held input, ``V`` shifted by ``M`` samples,
``M`` new white ones); the stationary covariance of that system, from a discrete Lyapunov
equation, gives the held input's standard deviation exactly for the linear loop (a Monte Carlo
of the raw sampled loop, 4000 runs, agrees to 2 %, tests/design/test_tuning.py). The plants: the tanks (noise
0.1 m) 0.119 predicted, 0.97 to 1.04 of it simulated at rest over 3 seeds; the Van der Pol
oscillator (noise 0.002) 0.121 predicted, 0.115 simulated. Without ``check_linearization`` it is
the open-loop figure ``noise_std ||g|| / |alpha|`` (the feedback through the inputs' weights
ignored: 0.128 on the tanks, 7 % above the closed loop's; 0.42 to 0.97 of it on the test's
loops). Only windows whose open-loop figure is within :data:`OPEN_LOOP_SCREEN` times the limit
are solved for (for speed: the screen loses a window only where the closed loop's figure is
below 0.8 of the open loop's; the least measured, 0.93, is the tanks').

A window passes when the spectral radius per period is below 1 for ``c`` on a geometric grid of
``[1 / margin, margin]`` (:data:`MARGIN_POINTS`, ends included, so ``c = 1`` too) on both loops.
The first rate with a passing window wins: the fastest predicted (nominal) settling; among its
passing windows, the one with the smallest worst radius on the grid (the best-damped ends). The
proposal reports, on the ultra-local model, the nominal radius and 2 % settling time
(:func:`~mfpc_casadi.model_free.stability.settling_time`), the worst radius over the requested interval
and its settling time, and the **margin**: the largest ``m`` (a bisection to 0.1 %, at most
:data:`MARGIN_CAP`) with the loop stable on ``[1 / m, m]`` (the upper end bisected, the lower one
when it fails first, the grid of the part beyond the requested interval checked); and the same
nominal radius, settling time and margin on the linearization.

The loops' coupling: each loop is tuned on its channel alone (the other inputs held); with
several loops, all of them are then checked together on the linearization (the coupled radius and
margin, and the pairing's relative gains: :mod:`mfpc_casadi.design.coupling`), a
:class:`~mfpc_casadi.design.loop_interaction.CouplingWarning` when they fail together. What is not checked:
the plant's nonlinearity away from the point, saturation (the set-point-step rule only keeps one
step linear). A disturbance that moves the plant moves ``alpha`` with it: the CSTR's +10 %
inlet-flow step raises the concentration loop's by 9 % at the new steady state (24 % in the
transient, the reactor hotter), so 2x the coolant gain is 2.18x to 2.5x there, beyond the margin
of 2.04, and the loop's period-2 mode grows by 1.066 per period in simulation (1.057 on the
linearization at the new steady state); with a step too small to move the point it decays by
0.987, as the check says (tests/design/test_tuning.py). At the margin's ends the loop may be lightly damped: the tuned tanks loop at 2x has
a damping ratio of 0.06 on the linearization (period 5.0 s), which the 0.1-m noise keeps ringing
(period 5.1 s in simulation).

Defaults, measured
------------------
``input_noise``: the smaller of :data:`INPUT_NOISE_FRACTION` (2 %) of the input's bound span
(both bounds finite) and the input's headroom at the operating point (to its nearer finite
bound) over ``3 margin``: three standard deviations of noise fit in the headroom that is left
when the true gain is ``margin`` times the tuned one (an input acting as ``b u`` with its bound
at 0, like the tanks' pump, has its equilibrium at ``u / b``); without a finite bound, 5 % of
``max(|u|, 1)``. The tanks (``u >= 0``, the headroom rule): 0.144 m^3/s, a 6-s window at ``mu`` =
0.32 /s, IAE 87 on the paper's run (noise 0.1 m). The previous default (5 % of ``max(|u|, 1)``,
0.05) gave a 10-s window at 0.21 /s, IAE 150; a third of the headroom (0.29) IAE 71, but final
errors of 0.19 m at 2x, the noise clipping the pump at 0 (0.06 m for the default). The Van der
Pol oscillator (``|u| <= 5``, span 10, its scenario with noise 0.002, MFPC, IAE over 80 time
units): the headroom rule alone (0.83) gave a 20-sample window at ``mu`` = 6.5, input std 0.59
(0.61 simulated), IAE 3.32, the input saturated 5.6 % of the run; limits of 1, 2, 3 % of the span (0.1, 0.2, 0.3)
IAE 2.82, 2.66, 2.90, saturated 1.1, 2.5, 3.6 % (at the set-point steps); 0.5 % (0.05) IAE
3.20. With noise 0.01, 2 % gives IAE 4.3 (1 %: 8.7, 5 %: 3.0): the limit buys a calm input, not
the least IAE, where the noise is large.

``noise_std``: without it the loops are tuned for an assumed noise,
:data:`ASSUMED_NOISE_FRACTION` (0.1 %) of the output's bound range (both bounds finite), else of
``max(|y|, 1)`` at the operating point, and a :class:`NoiseAssumptionWarning` says so: tuned for a
noise-free sensor (the former default), the Van der Pol loop took a 3-sample window whose input
sat at +-5 for 85 % of a run with noise 0.002 (IAE 10.8, final errors 0.07 to 0.22); tuned for
the assumed 0.001, a 25-sample window at ``mu`` = 5.6, saturated 4.3 %, IAE 3.06, final errors
below 0.001. ``noise_std=0`` is the noise-free sensor (no noise requirement).

``setpoint_step``: 10 % of the output's bound range, else ``0.1 max(|y|, 1)``. On the Van der Pol
oscillator it caps ``K_P`` at 50 (``|u| <= 5``, step 0.1), which settles the scenario; with a step
of 0.01 (``K_P`` = 422) the loop passes both checks but saturates into a limit cycle.

Cost: the search stops at the first passing rate, evaluates the cheap ends of the grid first,
and uses the reduced maps: 0.1 s per plant for the tanks, the CSTR (two loops) and the Van der
Pol oscillator (a failing search, every rate and window, 0.7 s). Maps of over about 100 rows
(windows beyond about 100 intervals with ``M = 1``) dominate: 3 ms per eigenvalue problem with
one BLAS thread, 0.1 to 0.35 s on a loaded 2-core machine with numpy's threaded OpenBLAS. With
measurement noise, each window that passes the stability checks at a rate costs one Lyapunov
solve (``N + P + 1`` more states; 1 ms at 7 states, tens of ms at 240) until one is within the
limit: 0.1 s for the tanks and the Van der Pol oscillator (noise 0.002) at the default limits,
up to 5 s where a strict limit fails rate after rate (the Van der Pol oscillator, noise 0.01,
``input_noise=0.05``).

Examples
--------
>>> import mfpc_casadi as mc
>>> from mfpc_casadi import plants
>>> tanks = plants.two_tanks()
>>> point = tanks.steady_state(fix={"h2": 3.0})
>>> tuning = mc.tune_model_free(tanks, point, [("h2", "u")], sample_time=0.1, control_period=0.1,
...                             noise_std=0.1)
>>> loop = tuning.loops[0]
>>> loop.order, loop.margin >= 2.0, loop.input_noise <= point["u"] / 6   # 3 std within half the headroom
(2, True, True)
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING, Mapping

import numpy as np
from scipy.linalg import solve_discrete_lyapunov

from mfpc_casadi.core.checks import loop_pairs, point_vectors, positive, whole_multiple
from mfpc_casadi.core.plant import DRIFT_TOL, PlantError
from mfpc_casadi.design.coupling import analyse_coupling, coupled_plant
from mfpc_casadi.model_free.estimation import estimator_weights
from mfpc_casadi.model_free.stability import settling_time

if TYPE_CHECKING:
    from mfpc_casadi.design.loop_interaction import Interaction

#: Rates ``mu`` scanned, relative to ``1 / control_period`` (a geometric grid, ratio 1.155).
RATE_GRID = np.geomspace(1e-3, 1.0, 49)

#: Estimator windows scanned, as counts of sample intervals (plus ``M``, the period's).
WINDOW_GRID = (3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50, 60, 80, 100, 120)

#: Windows scanned as multiples of the control period (for long periods: ``M`` above the grid).
WINDOW_PERIODS = (1.5, 2, 3, 4, 6, 8)

#: Points of the ``alpha_true / alpha`` grid on which the margin is checked (odd: 1 is one).
MARGIN_POINTS = 9

#: Largest ``T mu``: the estimate of a varying ``F`` lags ``T / 2``, here at most one closed-loop
#: time constant ``1 / mu`` (module docstring).
MAX_WINDOW_RATE = 2.0

#: Windows whose open-loop input noise exceeds this multiple of the limit are not solved for their
#: closed-loop figure (a screen for speed: the closed loop's was 0.93 to 2.4 times the open loop's
#: on the tanks, the Van der Pol oscillator and the test's loops, module docstring).
OPEN_LOOP_SCREEN = 1.25

#: Largest gain margin reported.
MARGIN_CAP = 100.0


#: Default largest input noise std, as a fraction of the input's bound span (both bounds finite).
INPUT_NOISE_FRACTION = 0.02

#: Measurement noise std assumed without ``noise_std``: this fraction of the output's bound range
#: (both bounds finite), else of ``max(|y|, 1)`` at the operating point (a sensor's 0.1 % class).
ASSUMED_NOISE_FRACTION = 1e-3


class TuningError(ValueError):
    """A loop cannot be tuned (the reason and the fix in the message)."""


class NoiseAssumptionWarning(UserWarning):
    """:func:`tune_model_free` was not given ``noise_std``: it tuned for an assumed measurement
    noise (the value and the rule in the message) rather than for a noise-free sensor."""


@dataclass(frozen=True)
class LoopTuning:
    """The proposal for one loop.

    Parameters
    ----------
    output : str
        Controlled output.
    input : str
        Input closing the loop.
    order : int
        Order of the ultra-local model (the relative degree).
    alpha : float
        The ultra-local model's ``alpha`` (the high-frequency gain at the operating point).
    window : float
        Estimator window (plant time unit).
    rate : float
        ``mu``, the closed-loop rate on the ultra-local model (1 / time unit).
    gain : float
        ``K = mu`` (order 1) or ``K_P = mu^2`` (order 2).
    derivative_gain : float or None
        ``K_D = sqrt(2) mu`` (order 2), None for order 1.
    q : float
        The infinite-horizon MFPC weight of ``(y - y_sp)^2`` with the same first move (``r = 1``).
    radius : float
        Predicted spectral radius per control period at the nominal ``alpha``.
    settling_time : float
        Predicted 2 % settling time at the nominal ``alpha`` (plant time unit).
    worst_radius : float
        The largest spectral radius for ``alpha_true / alpha`` on the grid of the requested
        interval ``[1 / margin, margin]``.
    worst_settling_time : float
        The 2 % settling time of that slowest mode.
    margin : float
        Predicted gain margin: the loop stays stable for ``alpha_true / alpha`` in
        ``[1 / margin, margin]`` (at least the requested one).
    input_noise : float or None
        Predicted standard deviation of the input from the measurement noise (None without
        noise): the stationary one of the closed loop on the plant's linearization at the nominal
        gain (``check_linearization``), else the open-loop figure ``noise_std ||g|| / |alpha|``.
    plant_radius : float or None
        Spectral radius per control period on the plant's linearization at the operating point
        (the nominal gain); None without ``check_linearization``.
    plant_settling_time : float or None
        Its 2 % settling time.
    plant_margin : float or None
        The gain margin on the linearization (the input's column scaled), at least the requested
        one.
    """

    output: str
    input: str
    order: int
    alpha: float
    window: float
    rate: float
    gain: float
    derivative_gain: float | None
    q: float
    radius: float
    settling_time: float
    worst_radius: float
    worst_settling_time: float
    margin: float
    input_noise: float | None
    plant_radius: float | None
    plant_settling_time: float | None
    plant_margin: float | None

    def ip_loop(self, startup: str = "wait"):
        """This proposal as an :class:`~mfpc_casadi.controllers.ip.IPLoop` (iP or iPD).

        Parameters
        ----------
        startup : {"wait", "steady"}
            The estimator's start-up.
        """
        from mfpc_casadi.controllers.ip import IPLoop

        return IPLoop(self.output, self.input, self.alpha, self.window, startup, self.order, gain=self.gain,
                      derivative_gain=self.derivative_gain)

    def mfpc_loop(self, startup: str = "wait"):
        """This proposal as an infinite-horizon :class:`~mfpc_casadi.controllers.mfpc.MFPCLoop`
        (its first move is :meth:`ip_loop`'s law).

        Parameters
        ----------
        startup : {"wait", "steady"}
            The estimator's start-up.
        """
        from mfpc_casadi.controllers.mfpc import MFPCLoop

        return MFPCLoop(self.output, self.input, self.alpha, self.window, startup, self.order, horizon=math.inf,
                        q=self.q, r=1.0)


@dataclass(frozen=True)
class ModelFreeTuning:
    """What :func:`tune_model_free` proposes: one :class:`LoopTuning` per loop.

    Parameters
    ----------
    loops : tuple of LoopTuning
        In the order asked.
    sample_time : float
        The sample time tuned for.
    control_period : float
        The control period tuned for.
    requested_margin : float
        The gain margin asked for.
    coupled_radius : float or None
        Spectral radius per control period of all the loops together on the plant's
        linearization at the nominal gains (:mod:`mfpc_casadi.design.coupling`); None for one loop or
        without ``check_linearization``.
    coupled_worst_radius : float or None
        The largest radius there at the nominal gains and at the corners ``{1/margin, margin}^L``
        of the requested margin (>= 1: the loops are unstable together).
    coupled_margin : float or None
        The largest ``m`` with the loops together stable at every corner of ``[1/m, m]^L``; 0
        when unstable at the nominal gains.
    interaction : Interaction or None
        The pairing's relative gains, Niederlinski index and zeros (several loops; None for one
        loop or when the steady-state gain matrix is singular).
    """

    loops: tuple[LoopTuning, ...]
    sample_time: float
    control_period: float
    requested_margin: float
    coupled_radius: float | None = None
    coupled_worst_radius: float | None = None
    coupled_margin: float | None = None
    interaction: Interaction | None = None

    def ip_loops(self, startup: str = "wait") -> list:
        """The loops of an :class:`~mfpc_casadi.controllers.ip.IntelligentP`.

        Parameters
        ----------
        startup : {"wait", "steady"}
            The estimators' start-up.
        """
        return [lp.ip_loop(startup) for lp in self.loops]

    def mfpc_loops(self, startup: str = "wait") -> list:
        """The loops of an :class:`~mfpc_casadi.controllers.mfpc.MFPC` (infinite horizon).

        Parameters
        ----------
        startup : {"wait", "steady"}
            The estimators' start-up.
        """
        return [lp.mfpc_loop(startup) for lp in self.loops]

    def table(self) -> str:
        """One line per loop: order, alpha, window, gains; margin and settling times on the
        ultra-local model (nominal, worst over the requested interval), then on the linearization;
        the predicted input noise std (with measurement noise)."""
        lines = []
        for lp in self.loops:
            gains = f"K = {lp.gain:.4g}" if lp.order == 1 else f"K_P = {lp.gain:.4g}, K_D = {lp.derivative_gain:.4g}"
            plant = "" if lp.plant_margin is None else (f"; linearization: margin {lp.plant_margin:.3g}, settling "
                                                        f"{lp.plant_settling_time:.4g}")
            noise = "" if lp.input_noise is None else f"; input std {lp.input_noise:.3g}"
            lines.append(f"{lp.output}<-{lp.input}: order {lp.order}, alpha {lp.alpha:.4g}, window {lp.window:g}, "
                         f"{gains}; margin {lp.margin:.3g}, settling {lp.settling_time:.4g} "
                         f"(worst {lp.worst_settling_time:.4g}){plant}{noise}")
        if self.coupled_radius is not None:
            together = (f"margin {self.coupled_margin:.3g}" if self.coupled_margin > 0
                        else "unstable at the nominal gains")
            lines.append(f"all loops together on the linearization: {together}, radius {self.coupled_radius:.4g} "
                         f"per period (worst {self.coupled_worst_radius:.4g} at the corners of margin "
                         f"{self.requested_margin:g})")
        if self.interaction is not None:
            lams = ", ".join(f"{o}<-{u} {v:.3g}" for (o, u), v in zip(self.interaction.loops,
                                                                     self.interaction.relative_gains))
            lines.append(f"relative gains {lams}; Niederlinski index {self.interaction.niederlinski:.3g}")
        return "\n".join(lines)


def tune_model_free(plant, operating_point, loops, sample_time: float, control_period: float, *,
                    margin: float = 2.0, noise_std: float | None = None, input_noise: float | Mapping | None = None,
                    setpoint_step: float | Mapping | None = None, check_linearization: bool = True,
                    strict: bool = False) -> ModelFreeTuning:
    """Propose the order, ``alpha``, window and gains of model-free loops (module docstring).

    Parameters
    ----------
    plant : Plant
        The plant's equations: its input gains, its bounds and (``check_linearization``) its
        Jacobians at the operating point are used.
    operating_point : mapping or tuple
        The states and inputs at the operating point, as :meth:`Plant.steady_state` returns them,
        or an ``(x, u)`` pair (dicts or arrays).
    loops : sequence of (str, str) or mapping
        The ``(output, input)`` pairs, or ``{output: input}``; each output and each input once.
    sample_time : float
        ``Ts`` of the measurements and estimators.
    control_period : float
        ``Delta``, a whole multiple of ``sample_time``.
    margin : float
        The gain margin: stable for a true ``alpha`` in ``[alpha / margin, margin alpha]``
        (> 1). Default: 2.
    noise_std : float, optional
        Standard deviation of the output's measurement noise (output unit; the same for every
        loop), >= 0; 0 for a noise-free sensor (no noise requirement). Default: assumed per loop,
        :data:`ASSUMED_NOISE_FRACTION` (0.1 %) of the output's bound range where both bounds are
        finite, else of ``max(|y|, 1)`` at the operating point, with a
        :class:`NoiseAssumptionWarning` saying so.
    input_noise : float or mapping, optional
        Largest standard deviation of the input from that noise (input unit; ``{input: value}``
        per loop), predicted in the closed loop on the plant's linearization (module docstring).
        Default with noise: the smaller of :data:`INPUT_NOISE_FRACTION` (2 %) of the input's
        bound span (both bounds finite) and the distance from the operating input to its nearer
        finite bound over ``3 margin``; without a finite bound, 5 % of ``max(|u|, 1)``.
    setpoint_step : float or mapping, optional
        A set-point step the loop must take without saturating its input at once (output unit;
        ``{output: value}`` per loop): the first move ``K step / |alpha|`` (``K_P`` for order 2)
        must fit between the operating input and its nearer finite bound. Default: 10 % of the
        output's bound range where both bounds are finite, else ``0.1 max(|y|, 1)``; no
        requirement for an input without finite bounds.
    check_linearization : bool
        Also require the margin on the plant's own linearization at the operating point (the
        loop's input-to-output channel, its input scaled by ``alpha_true / alpha``): the
        dynamics the ultra-local model lumps into ``F`` are then accounted for near the point.
        Default: True (False: the ultra-local model alone, e.g. where the Jacobian is not finite).
        With several loops it also checks all of them together on the linearization
        (:mod:`mfpc_casadi.design.coupling`: the coupled radius and margin).
    strict : bool
        Raise a :class:`TuningError` instead of the :class:`~mfpc_casadi.design.loop_interaction.CouplingWarning`.
        Default: False.

    Returns
    -------
    ModelFreeTuning

    Raises
    ------
    TuningError
        For an output of relative degree above 2, an input that does not act on the output at
        the operating point, unknown or repeated names, a margin <= 1, a Jacobian that is not
        finite (with ``check_linearization``), or when no scanned setting meets the margin (and
        the noise and step limits); with ``strict``, for coupled loops (below).

    Warns
    -----
    CouplingWarning
        Several loops that are stable one by one but not together on the linearization, or a
        pairing with a relative gain ``lambda <= 0`` or a negative Niederlinski index
        (:func:`~mfpc_casadi.design.loop_interaction.interaction`): the pairs, the figures and the remedies.
    NotSteadyStateWarning
        At an operating point that is not a steady state (as :meth:`Plant.linearize`).

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> reactor = plants.cstr()
    >>> tuning = mc.tune_model_free(reactor, plants.cstr_operating_point(), {"c": "Tc", "h": "F"},
    ...                             sample_time=0.1, control_period=1.0, noise_std=0.0)
    >>> [(lp.order, lp.window > 1.0, lp.margin > 2.0) for lp in tuning.loops]   # windows beyond one period
    [(2, True, True), (1, True, True)]
    """
    pairs = loop_pairs(plant, loops, TuningError)
    ts = positive("sample_time", sample_time, TuningError)
    m = whole_multiple(control_period, ts, "control_period", "sample_time", TuningError)
    if isinstance(margin, bool) or not (isinstance(margin, (int, float)) and math.isfinite(margin) and margin > 1.0):
        raise TuningError(f"margin must be a finite number > 1 (the loop must stand alpha_true / alpha in "
                          f"[1/margin, margin]), got {margin!r}")
    if noise_std is not None and (isinstance(noise_std, bool) or not (
            isinstance(noise_std, (int, float)) and math.isfinite(noise_std) and noise_std >= 0)):
        raise TuningError(f"noise_std must be a finite number >= 0 (0 for a noise-free sensor), got {noise_std!r}")
    x, u = point_vectors(plant, operating_point, TuningError)
    # the margins below come from the plant's slopes at this point: at a drifting one they describe
    # a moment of a transient, not the loop around an equilibrium (Plant.linearize's check)
    plant._warn_if_drifting(x, u, None, DRIFT_TOL, doing="tuning model-free loops of",
                            remedy="accept that the margins hold only near this moment of a transient")
    noises = _noise_stds(plant, [y for y, _ in pairs], x, noise_std)
    tuned = []
    for (output, input_name), noise in zip(pairs, noises):
        order, alpha = _order_and_alpha(plant, output, input_name, x, u)
        limit = _input_noise_limit(plant, input_name, u, noise, input_noise, float(margin))
        headroom = _headroom(plant, output, input_name, x, u, setpoint_step)
        channel = _linear_channel(plant, output, input_name, x, u, order, alpha, ts) if check_linearization else None
        loop = _Loop(output, input_name, order, alpha, ts, m, float(margin), channel)
        tuned.append(_tune_loop(loop, noise, limit, headroom))
    tuning = ModelFreeTuning(tuple(tuned), ts, float(control_period), float(margin))
    if len(tuned) < 2:
        return tuning
    return analyse_coupling(tuning, plant, x, u, strict, TuningError, MARGIN_CAP)


def _order_and_alpha(plant, output: str, input_name: str, x, u) -> tuple[int, float]:
    """The relative degree and the high-frequency gain of the pair at the operating point."""
    try:
        found = plant.input_gain(output, input_name, x, u)
    except PlantError as err:
        raise TuningError(f"loop {output}<-{input_name}: {err}") from None
    if found is None:
        raise TuningError(f"{input_name!r} has no effect on {output!r} at the operating point (no derivative of "
                          f"{output} up to the state dimension depends on it): pair {output!r} with another input")
    degree, alpha = found
    if degree > 2:
        raise TuningError(f"{output!r} has relative degree {degree} in {input_name!r}: model-free loops here have "
                          f"order 1 or 2; control an output of lower degree (a flat output) or use HEOL")
    return degree, float(alpha)


def _bound(plant, name: str) -> tuple[float, float]:
    bound = plant.bounds.get(name)
    return (bound.lower, bound.upper) if bound is not None else (-math.inf, math.inf)


def _input_headroom(plant, input_name: str, u) -> float | None:
    """The distance from the operating input to its nearer finite bound (None: no finite bound
    away from it)."""
    lo, hi = _bound(plant, input_name)
    u_op = float(u[plant.input_names.index(input_name)])
    sides = [d for d in (u_op - lo, hi - u_op) if math.isfinite(d) and d > 0]
    return min(sides) if sides else None


def _noise_stds(plant, outputs: list[str], x, noise_std: float | None) -> list[float]:
    """Each loop's measurement noise std: ``noise_std``, or (None) the assumed one, warned."""
    if noise_std is not None:
        return [float(noise_std)] * len(outputs)
    found, said = [], []
    for output in outputs:
        lo, hi = _bound(plant, output)
        if math.isfinite(hi - lo):
            value, rule = ASSUMED_NOISE_FRACTION * (hi - lo), f"of its bound range [{lo:g}, {hi:g}]"
        else:
            scale = max(abs(float(x[plant.state_names.index(output)])), 1.0)
            value, rule = ASSUMED_NOISE_FRACTION * scale, f"of max(|{output}|, 1) = {scale:g}"
        found.append(value)
        said.append(f"{value:.3g} on {output!r} ({ASSUMED_NOISE_FRACTION:.1%} {rule})")
    warnings.warn(f"tune_model_free: no noise_std given, so the loops are tuned for an assumed measurement noise "
                  f"std of {'; '.join(said)}; pass noise_std=... (the sensor's noise std, 0 for a noise-free "
                  f"sensor) to tune for the real one", NoiseAssumptionWarning, stacklevel=3)
    return found


def _input_noise_limit(plant, input_name: str, u, noise_std: float, input_noise, margin: float) -> float | None:
    """The largest input noise std allowed (module docstring), None without measurement noise."""
    if noise_std == 0:
        return None
    if isinstance(input_noise, Mapping):
        input_noise = input_noise.get(input_name)
    if input_noise is not None:
        return positive(f"input_noise of {input_name!r}", input_noise, TuningError)
    lo, hi = _bound(plant, input_name)
    headroom = _input_headroom(plant, input_name, u)
    # 3 standard deviations of noise within the headroom left with a gain error of the margin,
    # and at most a fraction of the input's range (module docstring: the measurements)
    limits = [INPUT_NOISE_FRACTION * (hi - lo)] if math.isfinite(hi - lo) else []
    limits += [headroom / (3.0 * margin)] if headroom is not None else []
    return min(limits) if limits else 0.05 * max(abs(float(u[plant.input_names.index(input_name)])), 1.0)


def _headroom(plant, output: str, input_name: str, x, u, setpoint_step) -> float | None:
    """The largest ``gain / |alpha|`` a set-point step leaves: input headroom over the step."""
    headroom = _input_headroom(plant, input_name, u)
    if headroom is None:
        return None
    if isinstance(setpoint_step, Mapping):
        setpoint_step = setpoint_step.get(output)
    if setpoint_step is None:
        ylo, yhi = _bound(plant, output)
        y_op = float(x[plant.state_names.index(output)])
        setpoint_step = 0.1 * (yhi - ylo) if math.isfinite(yhi - ylo) else 0.1 * max(abs(y_op), 1.0)
    step = positive(f"setpoint_step of {output!r}", setpoint_step, TuningError)
    return headroom / step


@dataclass(frozen=True)
class _Channel:
    """The loop's linearization at the operating point, input to output, in a minimal
    realization (only the modes the input reaches and the output shows)."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    ad: np.ndarray  # e^{A Ts}
    bd: np.ndarray  # the zero-order hold's input column over Ts


@dataclass(frozen=True)
class _Loop:
    """What one loop's search needs."""

    output: str
    input: str
    order: int
    alpha: float
    ts: float
    m: int  # samples per control period
    margin: float
    channel: _Channel | None  # None: no check on the plant's linearization

    @property
    def delta(self) -> float:
        return self.m * self.ts


def _law(order: int, rate: float) -> tuple[float, float | None]:
    """``(K, None)`` or ``(K_P, K_D)`` of the rate ``mu``."""
    return (rate, None) if order == 1 else (rate**2, math.sqrt(2.0) * rate)


def period_map(order: int, ratio: float, gain: float, derivative_gain: float | None, n_intervals: int,
               samples_per_period: int, sample_time: float) -> np.ndarray:
    """One control period of the held iP / iPD loop on the reduced state (module docstring).

    The state is ``s = [y_c, (v_c), w_{c-1} .. w_{c-P}]`` with ``w = alpha u`` the scaled held
    inputs, ``P = ceil(N / M)``; the plant is ``y^(order) = c w`` (deviations, ``F`` constant).
    Its spectral radius is that of :func:`~mfpc_casadi.model_free.stability.closed_loop_matrix` with
    ``update="hold"`` and ``alpha_true = ratio * alpha``.

    Parameters
    ----------
    order : {1, 2}
        The ultra-local model's order.
    ratio : float
        ``c = alpha_true / alpha``.
    gain : float
        ``K`` (order 1) or ``K_P`` (order 2).
    derivative_gain : float or None
        ``K_D`` (order 2), None for order 1.
    n_intervals : int
        ``N``, the estimator window in sample intervals (>= 2, order 2: >= 3).
    samples_per_period : int
        ``M = Delta / Ts``.
    sample_time : float
        ``Ts``.

    Returns
    -------
    numpy.ndarray, shape (order + P, order + P)

    Examples
    --------
    >>> from mfpc_casadi.model_free.stability import spectral_radius
    >>> phi = period_map(2, 1.5, 1.0, 1.4, n_intervals=12, samples_per_period=5, sample_time=0.1)
    >>> phi.shape          # [y, v] and three held inputs, against 26 x 26 for the raw window
    (5, 5)
    >>> rho = max(abs(np.linalg.eigvals(phi)))
    >>> bool(abs(rho - spectral_radius(2.0, 1.0, 1.2, 0.1, 0.5, alpha_true=3.0, order=2, derivative_gain=1.4)) < 1e-9)
    True
    """
    n, m, ts, c = int(n_intervals), int(samples_per_period), float(sample_time), float(ratio)
    w = estimator_weights(n, ts, order=order)
    rows_y, rows_u = _window_rows(order, c, n, m, ts)
    law = -(w.y_weights @ rows_y + w.u_weights @ rows_u + gain * rows_y[-1])
    if order == 2:
        law -= derivative_gain * (w.ydot_y_weights @ rows_y + w.ydot_u_weights @ rows_u)
    dim = rows_y.shape[1]
    eye = np.eye(dim)
    delta = m * ts
    phi = np.zeros((dim, dim))
    if order == 1:
        phi[0] = eye[0] + delta * c * law
    else:
        phi[0] = eye[0] + delta * eye[1] + delta**2 / 2 * c * law
        phi[1] = eye[1] + delta * c * law
    phi[order] = law
    phi[order + 1:] = eye[order:dim - 1]  # the older held inputs shift by one period
    return phi


def _window_rows(order: int, c: float, n: int, m: int, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """The window's outputs ``y_{c-N} .. y_c`` and scaled inputs ``w_{c-N} .. w_{c-1}`` (oldest
    first) as rows of coefficients on the reduced state: the ZOH plant integrated backwards."""
    p = -(-n // m)
    dim = order + p
    back = np.arange(1, n + 1)  # sample c - i, i = 1 .. N, was held from period ceil(i / M)
    u_rows = np.zeros((n, dim))
    u_rows[back - 1, order + (back - 1) // m] = 1.0
    cum = np.vstack([np.zeros(dim), np.cumsum(u_rows, axis=0)])  # S_k = sum_{l <= k} w_{c-l}
    k = np.arange(n + 1)[:, None]
    y_rows = np.zeros((n + 1, dim))
    y_rows[:, 0] = 1.0
    if order == 1:
        y_rows -= ts * c * cum
    else:
        # v_{c-k} = v_c - Ts c S_k; y_{c-k} = y_c - k Ts v_c + Ts^2 c (sum_{j<k} S_j + S_k / 2)
        partial = np.vstack([np.zeros(dim), np.cumsum(cum[:-1], axis=0)])
        y_rows[:, 1] = -ts * k[:, 0]
        y_rows += ts**2 * c * (partial + cum / 2)
    return y_rows[::-1], u_rows[::-1]


def _linear_channel(plant, output: str, input_name: str, x, u, order: int, alpha: float, ts: float) -> _Channel:
    """The minimal SISO realization of ``input -> output`` linearized at ``(x, u)`` (Kalman
    decomposition by orthonormal Krylov bases: the controllable part, then its observable part)."""
    A, B = plant.jacobians(x, u)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise TuningError(f"loop {output}<-{input_name}: the plant's Jacobian is not finite at the operating point "
                          f"(e.g. a square root at 0): move the point or pass check_linearization=False")
    b = B[:, plant.input_names.index(input_name)]
    c = np.eye(len(plant.state_names))[plant.state_names.index(output)]
    channel = coupled_plant(A, b[:, None], c[None, :], ts)  # the one minimal realization, one column
    a2, b2, c2 = channel.a, channel.b[:, 0], channel.c[0]
    markov = c2 @ np.linalg.matrix_power(a2, order - 1) @ b2 if a2.size else 0.0
    if not math.isclose(float(markov), alpha, rel_tol=1e-6, abs_tol=1e-12 * abs(alpha)):
        raise TuningError(f"loop {output}<-{input_name}: the linearization's gain d y^({order}) / du = {markov:.6g} "
                          f"differs from alpha {alpha:.6g} (the input's effect is not linear at the operating point): "
                          f"pass check_linearization=False")
    return _Channel(a2, b2, c2, channel.ad, channel.bd[:, 0])


def _channel_map(channel: _Channel, order: int, ratio: float, alpha: float, gain: float, kd: float | None, n: int,
                 m: int, ts: float) -> np.ndarray:
    """One held period of the loop on the plant's linearization ``x' = A x + ratio b u``, on
    ``s = [x_{c-N}, w_{c-1} .. w_{c-P}]`` (``w = alpha u``): the window's outputs integrated
    forwards from its first sample (no growing ``e^{-A T}`` for stiff plants), exact under the
    zero-order hold."""
    return _channel_parts(channel, order, ratio, alpha, gain, kd, n, m, ts)[0]


def _channel_parts(channel: _Channel, order: int, ratio: float, alpha: float, gain: float, kd: float | None, n: int,
                   m: int, ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_channel_map`'s ``(phi, law, lift)``: the law's row ``w_c = law s_c`` and the
    column ``lift = d s_{c+1} / d w_c`` through which a change of the new input (noise) acts."""
    nx, p = channel.a.shape[0], -(-n // m)
    dim = nx + p
    ad, bd = channel.ad, channel.bd * (ratio / alpha)
    w = estimator_weights(n, ts, order=order)
    columns = nx + (np.arange(n, 0, -1) - 1) // m  # the held input of samples c-N .. c-1
    held = np.eye(dim)[columns]
    states = [np.eye(nx, dim)]
    for k in range(n):
        states.append(ad @ states[-1] + np.outer(bd, held[k]))
    rows_y = np.array([channel.c @ xk for xk in states])
    law = -(w.y_weights @ rows_y + w.u_weights @ held + gain * rows_y[-1])
    if order == 2:
        law -= kd * (w.ydot_y_weights @ rows_y + w.ydot_u_weights @ held)
    start = states[m] if m <= n else states[n]
    lift = np.zeros(dim)
    for _ in range(max(m - n, 0)):  # a window shorter than the period: the new input acts too
        start = ad @ start + np.outer(bd, law)
        lift[:nx] = ad @ lift[:nx] + bd
    phi = np.zeros((dim, dim))
    phi[:nx] = start
    phi[nx] = law
    phi[nx + 1:] = np.eye(dim)[nx:dim - 1]
    lift[nx] = 1.0
    return phi, law, lift


def _radii(loop: _Loop, rate: float, n: int, ratios, plant: bool = False) -> np.ndarray:
    """Spectral radii per period for each ``alpha_true / alpha`` in ``ratios``: on the ultra-local
    model, or (``plant``) on the plant's linearization with its input scaled by the ratio."""
    gain, kd = _law(loop.order, rate)
    if plant:
        maps = [_channel_map(loop.channel, loop.order, c, loop.alpha, gain, kd, n, loop.m, loop.ts) for c in ratios]
    else:
        maps = [period_map(loop.order, c, gain, kd, n, loop.m, loop.ts) for c in ratios]
    return np.max(np.abs(np.linalg.eigvals(np.array(maps))), axis=1)


def _worst_radius(loop: _Loop, rate: float, n: int, ratios: np.ndarray, plant: bool = False) -> float:
    """The largest radius on the margin grid; stops at the first unstable end (the upper end
    first: a gain above the assumed one is what destabilizes a loop at a high rate)."""
    worst = 0.0
    for part in (ratios[-1:], ratios[:1], ratios[1:-1]):
        worst = max(worst, float(_radii(loop, rate, n, part, plant).max()))
        if worst >= 1.0:
            break
    return worst


class _NoiseGains:
    """``||g|| / |alpha|`` for any rate, from the window's weight products (``O(1)`` per rate)."""

    def __init__(self, order: int, n: int, ts: float):
        w = estimator_weights(n, ts, order=order)
        wy = w.y_weights
        wd = w.ydot_y_weights if order == 2 else np.zeros_like(wy)
        self.terms = (wy @ wy, wy @ wd, wd @ wd, wy[-1], wd[-1])

    def __call__(self, gain: float, kd: float | None, alpha: float) -> float:
        yy, yd, dd, y_last, d_last = self.terms
        kd = 0.0 if kd is None else kd
        # g = y_weights + K e_N + K_D ydot_y_weights
        sq = yy + gain**2 + kd**2 * dd + 2 * gain * y_last + 2 * kd * yd + 2 * gain * kd * d_last
        return math.sqrt(max(sq, 0.0)) / abs(alpha)


def _closed_loop_input_std(loop: _Loop, rate: float, n: int, noise_std: float) -> float:
    """The stationary standard deviation of the held input of the loop on the plant's
    linearization (the nominal gain) under white measurement noise of ``noise_std`` on every
    sample (module docstring); inf for a loop unstable there.

    The state is ``[s, V]``: the channel map's ``s`` and ``V = (v_{c-N} .. v_c)``, the noise on
    the window's outputs. The input is ``w_c = law s_c + g V_c`` (``g`` the law's weights on the
    window's outputs); one period maps ``s`` by ``phi s + lift (g V)`` and shifts ``V`` by ``M``
    samples, ``M`` new white ones entering: a linear system whose stationary covariance solves a
    discrete Lyapunov equation.
    """
    gain, kd = _law(loop.order, rate)
    phi, law, lift = _channel_parts(loop.channel, loop.order, 1.0, loop.alpha, gain, kd, n, loop.m, loop.ts)
    if max(abs(np.linalg.eigvals(phi))) >= 1.0:
        return math.inf
    w = estimator_weights(n, loop.ts, order=loop.order)
    g = -(w.y_weights + (kd * w.ydot_y_weights if loop.order == 2 else 0.0))
    g[-1] -= gain
    dim, nv, m = phi.shape[0], n + 1, loop.m
    a = np.zeros((dim + nv, dim + nv))
    a[:dim, :dim], a[:dim, dim:] = phi, np.outer(lift, g)
    kept = np.arange(max(nv - m, 0))  # V_{c+1}[i] = V_c[i + M]; the last min(M, N + 1) are new
    a[dim + kept, dim + kept + m] = 1.0
    fresh = np.zeros(dim + nv)
    fresh[dim + kept.size:] = 1.0
    cov = solve_discrete_lyapunov(a, np.diag(fresh), method="bilinear")  # "direct" (kron) is ill-conditioned here
    row = np.concatenate([law, g])
    return noise_std * math.sqrt(max(float(row @ cov @ row), 0.0)) / abs(loop.alpha)


def _windows(order: int, m: int) -> list[int]:
    """The scanned windows (intervals): :data:`WINDOW_GRID` and :data:`WINDOW_PERIODS` times ``M``,
    at least ``order + 1``; those within one period are all ``N = M`` (the same loop, the least
    noise)."""
    found = {max(n, m) for n in WINDOW_GRID} | {round(k * m) for k in WINDOW_PERIODS}
    return sorted(n for n in found if n >= order + 1)


def _tune_loop(loop: _Loop, noise_std: float, limit: float | None, headroom: float | None) -> LoopTuning:
    """The fastest rate with a passing window (module docstring), its best-damped window."""
    ratios = np.geomspace(1.0 / loop.margin, loop.margin, MARGIN_POINTS)
    windows = _windows(loop.order, loop.m)
    noise = {n: _NoiseGains(loop.order, n, loop.ts) for n in windows} if noise_std > 0 else {}
    # the open-loop figure screens windows (OPEN_LOOP_SCREEN); the closed loop's is the one kept
    screen = 1.0 if loop.channel is None else OPEN_LOOP_SCREEN
    for rate in RATE_GRID[::-1] / loop.delta:
        gain, kd = _law(loop.order, float(rate))
        if headroom is not None and gain / abs(loop.alpha) > headroom:
            continue  # a set-point step would saturate the input at once
        tried = [n for n in windows if n * loop.ts * rate <= MAX_WINDOW_RATE
                 and (limit is None or noise_std * noise[n](gain, kd, loop.alpha) <= screen * limit)]
        passing = []
        for n in tried:
            worst = _worst_radius(loop, float(rate), n, ratios)
            if worst < 1.0 and loop.channel is not None:
                worst = max(worst, _worst_radius(loop, float(rate), n, ratios, plant=True))
            if worst < 1.0:
                passing.append((worst, n))
        for _, n in sorted(passing):  # the best-damped window whose input noise is within the limit
            input_noise = _input_std(loop, float(rate), n, noise_std, noise.get(n))
            if limit is None or input_noise <= limit:
                return _proposal(loop, float(rate), n, input_noise)
    why = f" with an input noise below {limit:.3g}" if limit is not None else ""
    why += " and set-point steps within the input's headroom" if headroom is not None else ""
    where = " (on the ultra-local model and the plant's linearization)" if loop.channel is not None else ""
    raise TuningError(f"loop {loop.output}<-{loop.input}: no scanned window and rate keeps the sampled loop stable "
                      f"for alpha_true/alpha in [1/{loop.margin:g}, {loop.margin:g}]{where}{why}; shorten the "
                      f"control period, accept a smaller margin, more input noise or a smaller setpoint_step")


def _input_std(loop: _Loop, rate: float, n: int, noise_std: float, gains: _NoiseGains | None) -> float | None:
    """The predicted input noise std: the closed loop's on the linearization, else the open-loop
    FIR figure ``noise_std ||g|| / |alpha|``; None without measurement noise."""
    if noise_std == 0:
        return None
    if loop.channel is not None:
        return _closed_loop_input_std(loop, rate, n, noise_std)
    gain, kd = _law(loop.order, rate)
    return noise_std * gains(gain, kd, loop.alpha)


def _proposal(loop: _Loop, rate: float, n: int, input_noise: float | None) -> LoopTuning:
    gain, kd = _law(loop.order, rate)
    ratios = np.geomspace(1.0 / loop.margin, loop.margin, MARGIN_POINTS)
    radii = _radii(loop, rate, n, ratios)
    rho, worst = float(radii[MARGIN_POINTS // 2]), float(radii.max())
    q = rate**2 / loop.alpha**2 if loop.order == 1 else rate**4 / loop.alpha**2
    if loop.channel is None:
        plant_rho = plant_margin = None
    else:
        plant_rho, plant_margin = float(_radii(loop, rate, n, [1.0], plant=True)[0]), _margin(loop, rate, n, True)
    return LoopTuning(loop.output, loop.input, loop.order, loop.alpha, n * loop.ts, rate, float(gain),
                      None if kd is None else float(kd), float(q), rho, settling_time(rho, loop.delta), worst,
                      settling_time(worst, loop.delta), _margin(loop, rate, n), input_noise, plant_rho,
                      None if plant_rho is None else settling_time(plant_rho, loop.delta), plant_margin)


def _margin(loop: _Loop, rate: float, n: int, plant: bool = False, rtol: float = 1e-3) -> float:
    """The largest ``m`` in ``[requested, MARGIN_CAP]`` with the loop stable on ``[1/m, m]``: the
    upper end bisected on a geometric scale, the lower one only when ``1 / m`` is unstable; the
    grid of the part of the interval beyond the requested one checked."""
    def stable(c):
        return bool(_radii(loop, rate, n, [c], plant)[0] < 1.0)

    def edge(flip, lo: float, cap: float) -> float:
        """The largest ``m`` in ``[lo, cap]`` with ``flip(m)`` stable (``flip(lo)`` is)."""
        hi = min(2.0 * lo, cap)
        while stable(flip(hi)):  # bracket the first unstable ratio
            if hi >= cap:
                return cap
            lo, hi = hi, min(2.0 * hi, cap)
        while hi / lo > 1.0 + rtol:
            mid = math.sqrt(lo * hi)
            lo, hi = (mid, hi) if stable(flip(mid)) else (lo, mid)
        return lo

    found = edge(lambda m: m, loop.margin, MARGIN_CAP)
    if not stable(1.0 / found):
        found = edge(lambda m: 1.0 / m, loop.margin, found)
    if found > loop.margin:
        beyond = np.geomspace(loop.margin, found, MARGIN_POINTS // 2 + 1)[1:-1]
        if beyond.size and _radii(loop, rate, n, np.concatenate([beyond, 1.0 / beyond]), plant).max() >= 1.0:
            return loop.margin  # not one interval beyond the requested one: claim only what was checked
    return found
