"""The intelligent proportional controller (iP) of model-free control, and its order-2 iPD.

Per loop, with the ultra-local model ``dy/dt = F + alpha u`` and ``F_est`` from the algebraic
estimator: ``u = -(F_est - dy*/dt + K e) / alpha``, ``e = y - y*``. Then ``de/dt = -K e`` on the
ultra-local model. With the order-2 model ``d2y/dt2 = F + alpha u`` (``IPLoop(order=2)``, for
an output of relative degree 2) the loop is an intelligent PD:
``u = -(F_est - d2y*/dt2 + K_P e + K_D de/dt) / alpha`` with ``de/dt = dy_est/dt - dy*/dt`` from
the same estimator, so that ``e'' + K_D e' + K_P e = 0`` on the ultra-local model (``K_P = mu^2``,
``K_D = sqrt(2) mu``: both roots at ``mu (-1 +- i) / sqrt(2)``, the infinite-horizon MFPC's). ``y*`` is the scenario's set-point (``dy*/dt = 0``) or a smooth
:class:`~mfpc_casadi.flatness.trajectories.Reference` (``y*`` and ``dy*/dt`` from ``derivatives(t, 1)``).
The estimator is fed the input *actually applied* (after saturation), so a saturated loop does
not wind up: ``F_est`` absorbs what the input could not do.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar, Sequence

import numpy as np

from mfpc_casadi.controllers.base import (ControllerError, ControlSetup, Observation, changed_settings,
                                          reference_setting, settings_from)
from mfpc_casadi.controllers.model_free import (BatchModelFreeController, ModelFreeController, UltraLocalLoop,
                                                ip_law)
from mfpc_casadi.core.checks import check_alpha, positive, short_repr

#: The numpydoc entries of the settings iP and MFPC share (each settings class's docstring includes them).
MODEL_FREE_FIELDS_DOC = """
    references : mapping or None
        ``{output: Reference}`` (:class:`~mfpc_casadi.flatness.trajectories.Reference`, e.g.
        :func:`~mfpc_casadi.flatness.trajectories.setpoint_reference`; a number is a constant) for loops
        tracking a smooth reference ``y*(t)``; the other loops track the scenario's set-point
        (``dy*/dt = 0``). Each output must have a loop (checked when the controller is built).
        Default: None (every loop on the scenario's set-point).
    check_stability : bool
        Warn (:class:`~mfpc_casadi.model_free.stability.UnstableLoopWarning`) at ``reset`` when a loop is
        predicted unstable on its ultra-local model with the run's periods. Default: True.
    alpha_true : mapping or None
        ``{output: true high-frequency gain}`` for that check, where it is known (e.g. an
        experiment on a known plant), each finite and non-zero. Default: None (the loop's own
        ``alpha``: no gain error)."""


def check_model_free_settings(settings, owner: str) -> None:
    """Validate (and copy, so a later change of the caller's dict does not reach them) the
    ``references``, ``check_stability`` and ``alpha_true`` of an iP's or an MFPC's settings.

    Parameters
    ----------
    settings : IPSettings or MFPCSettings
        The settings being built (frozen: the copies are set with ``object.__setattr__``).
    owner : str
        The controller's ``name`` (``"iP"``, ``"MFPC"``), in the messages.
    """
    object.__setattr__(settings, "references", reference_setting(settings.references, owner))
    if not isinstance(settings.check_stability, (bool, np.bool_)):
        raise ControllerError(f"{owner} check_stability must be True or False, "
                              f"got {short_repr(settings.check_stability)}")
    if settings.alpha_true is not None:
        if not isinstance(settings.alpha_true, Mapping):
            raise ControllerError(f"{owner} alpha_true must be a mapping {{output: true alpha}} or None, got "
                                  f"{type(settings.alpha_true).__name__} {short_repr(settings.alpha_true)}")
        for output, value in settings.alpha_true.items():
            check_alpha(value, f"{owner} alpha_true of {output!r}", ControllerError)
        object.__setattr__(settings, "alpha_true", dict(settings.alpha_true))


@dataclass(frozen=True)
class IPSettings:
    __doc__ = """The controller-level settings of an :class:`IntelligentP` (each loop's are its :class:`IPLoop`).

    Validated on construction with the errors the controller raises; that every ``references``
    output has a loop is checked when the controller is built.

    Attributes
    ----------""" + MODEL_FREE_FIELDS_DOC + """

    Examples
    --------
    >>> IPSettings(check_stability=False).references is None
    True
    >>> IPSettings(references={"h2": lambda t: 3.0})  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    mfpc_casadi.controllers.base.ControllerError: iP reference of 'h2' must be a Reference ...
    """

    #: The error raised for a bad setting (:func:`~mfpc_casadi.controllers.base.settings_from`).
    _error: ClassVar[type[ValueError]] = ControllerError
    #: A keyword the messages of :func:`~mfpc_casadi.controllers.base.settings_from` show.
    _example: ClassVar[str] = "check_stability=False"
    #: Names these settings had before, and what they are now.
    _renamed: ClassVar[Mapping[str, str]] = {}

    references: Mapping | None = None
    check_stability: bool = True
    alpha_true: Mapping[str, float] | None = None

    def __post_init__(self):
        check_model_free_settings(self, IntelligentP.name)


@dataclass(frozen=True, kw_only=True)
class IPLoop(UltraLocalLoop):
    """One iP loop: the settings of :class:`~mfpc_casadi.controllers.model_free.UltraLocalLoop`
    (``output``, ``input``, ``alpha``, ``window``, ``startup``) plus its gain.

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
        Order of the ultra-local model (2: an iPD on ``d2y/dt2 = F + alpha u``). Default: 1.
    gain : float
        ``K > 0``, the closed-loop rate on the ultra-local model (1 / time unit of the plant);
        for order 2, ``K_P > 0`` (1 / time unit squared). Keyword-only.
    derivative_gain : float, optional
        ``K_D > 0`` of an order-2 loop (1 / time unit), required there and refused for order 1;
        ``K_P = mu^2, K_D = sqrt(2) mu`` puts both closed-loop roots at ``mu (-1 +- i)/sqrt(2)``
        (:func:`~mfpc_casadi.design.tuning.tune_model_free` chooses ``mu``).
    """

    gain: float
    derivative_gain: float | None = None

    def __post_init__(self):
        super().__post_init__()
        name = f"iP loop {self.output}<-{self.input}"
        positive(f"{name}: gain", self.gain, ControllerError)
        if self.order == 2:
            if self.derivative_gain is None:
                raise ControllerError(f"{name}: an order-2 loop (an iPD) needs derivative_gain K_D > 0 "
                                      f"(e.g. K_P = mu**2, K_D = sqrt(2) * mu)")
            positive(f"{name}: derivative_gain", self.derivative_gain, ControllerError)
        elif self.derivative_gain is not None:
            raise ControllerError(f"{name}: derivative_gain {self.derivative_gain!r} is for order-2 loops; "
                                  f"set order=2 (d2y/dt2 = F + alpha u) or drop it")


class IntelligentP(ModelFreeController):
    """Intelligent proportional controller, one loop per output/input pair.

    Updated at every control instant and held in between; until every loop's estimator window
    is full it holds the input applied before the run (``u0``).

    Parameters
    ----------
    loops : sequence of IPLoop
        One loop per output/input pair (the per-loop settings).
    settings : IPSettings, optional
        The controller-level settings (``references``: ``y*`` and ``dy*/dt`` from
        ``derivatives(t, 1)``; ``check_stability``; ``alpha_true``); default ``IPSettings()``.
    **fields
        Fields of :class:`IPSettings` replacing those of ``settings``, e.g.
        ``IntelligentP(loops, check_stability=False)``; an unknown one is an error naming the
        valid ones.

    Attributes
    ----------
    settings : IPSettings
        The settings in use; ``references``, ``check_stability`` and ``alpha_true`` are also
        attributes of the controller (``references`` as ``{output: Reference}``).

    Notes
    -----
    ``<y>_ref`` (:func:`~mfpc_casadi.core.signals.reference`) logs the ``y*`` of each move.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> ip = mc.IntelligentP([mc.IPLoop("h2", "u", alpha=5.0, gain=0.2, window=3.0)])
    >>> res = mc.simulate(plants.two_tanks(), ip, plants.two_tanks_scenario(duration=20.0))
    >>> ramp = mc.flatness.setpoint_reference([(0.0, 3.0), (10.0, 3.5)], transition=20.0)
    >>> ip = mc.IntelligentP([mc.IPLoop("h2", "u", alpha=5.0, gain=0.2, window=3.0)], references={"h2": ramp})
    >>> ip.settings == mc.controllers.IPSettings(references={"h2": ramp})
    True
    """

    name = "iP"
    knowledge = "nothing (alpha, gain, estimator window)"
    loop_type = IPLoop

    def __init__(self, loops: Sequence[IPLoop], settings: IPSettings | None = None, **fields):
        self.settings: IPSettings = settings_from(IPSettings, settings, fields, "IntelligentP")
        s = self.settings
        super().__init__(loops, s.references, s.check_stability, s.alpha_true)

    def __repr__(self) -> str:
        changed = changed_settings(self.settings)  # the keywords that build it
        return f"IntelligentP({list(self.loops)!r}{', ' + changed if changed else ''})"

    def _reset(self, setup: ControlSetup) -> None:
        self._reset_loops(setup)

    def step(self, obs: Observation) -> np.ndarray | None:
        obs = self.screen(obs)  # an implausible measurement is a dropout
        F = self._mf.update_from(obs)
        self.signals = self._mf.signals()
        if not (obs.control_instant and self._mf.ready):
            return None  # between control instants, or start-up: hold
        if self._plain:  # order-1 loops on set-points (dy*/dt = 0): the law on Python floats
            return self._first_order_moves(obs, F, self._gain_list, 0.0)
        ref, dref = self._targets(obs)
        e = obs.y[self._y_idx] - ref
        if not np.all(np.isfinite(e)):
            return None  # a missing measurement: hold rather than act on NaN
        u = obs.u_applied.copy()
        if self._second_order:  # order-2 loops: the iPD law (order-1 loops keep the iP's)
            feedforward, kd, rate_error = self._second_order_terms(obs, ref, dref)
            u[self._u_idx] = ip_law(np.asarray(F), self._gain, e, self._alpha, feedforward, kd, rate_error)
        else:
            u[self._u_idx] = ip_law(np.asarray(F), self._gain, e, self._alpha, dref)
        for name, value in zip(self._ref_names, ref):
            self.signals[name] = value
        return u

    @classmethod
    def batched(cls, controllers: Sequence["IntelligentP"]) -> "BatchIntelligentP":
        """The runs of ``controllers`` (each reset for its run) as one batch (:func:`ip_law` over rows).

        Parameters
        ----------
        controllers : sequence of IntelligentP
            One per run, with the same loop structure (``alpha`` and gains may differ).
        """
        return BatchIntelligentP(controllers)


class BatchIntelligentP(BatchModelFreeController):
    """:class:`IntelligentP` over the rows of a batch: ``step`` is its ``step`` on every row.

    Parameters
    ----------
    controllers : sequence of IntelligentP
        The per-run controllers, reset.
    """

    def step(self, obs: Observation):
        obs = self.screen(obs)  # an implausible measurement is a dropout
        F = self._mf.update_from(obs)
        self.failures, self._mf.failures = self._mf.failures, {}
        self.signals, self.signal_rows = self._mf.signals(), {}
        if not obs.control_instant:
            return None, None  # between control instants: hold
        moved = self._mf.ready  # start-up: hold
        if not moved.any():
            return None, None
        ref, dref = self._targets(obs)
        e = obs.y[:, self._y_idx] - ref
        moved = moved & np.isfinite(e).all(axis=1)  # a missing measurement: hold rather than act on NaN
        u = obs.u_applied.copy()
        if self._second_order:
            feedforward, kd, rate_error = self._second_order_terms(obs, ref, dref)
            u[:, self._u_idx] = ip_law(F, self._gain, e, self._alpha, feedforward, kd, rate_error)
        else:
            u[:, self._u_idx] = ip_law(F, self._gain, e, self._alpha, dref)
        self._log_references(ref, moved)
        return u, moved
