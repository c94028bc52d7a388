"""A controller run with its own control period: a whole multiple of the scenario's.

Examples
--------
>>> import mfpc_casadi as mc
>>> from mfpc_casadi import plants
>>> slow = ControlPeriod(mc.PI([mc.PILoop("h2", "u", kp=0.5, ti=20.0)]), control_period=2.0)
>>> res = mc.simulate(plants.two_tanks(), slow, plants.two_tanks_scenario(duration=6.0))
>>> bool((res.u[1:2] == res.u[0:1]).all())
True
"""

from __future__ import annotations

import dataclasses
import math

from mfpc_casadi.controllers.base import Controller, ControllerError


class ControlPeriod(Controller):
    """Run a controller with its own control period, a whole multiple of the scenario's.

    The inner controller is told ``control_period`` at reset and sees ``control_instant`` only
    at its multiples; it still observes every sample (its estimator or Kalman filter runs at
    the sampling). Between its moves it returns ``None`` (the engine holds the input), so a
    run equals the inner controller's run on a scenario with that period, input for input.

    Parameters
    ----------
    controller : Controller
        The controller (e.g. an NMPC).
    control_period : float
        Its period, in the plant's time unit.
    """

    def __init__(self, controller: Controller, control_period: float) -> None:
        if not isinstance(controller, Controller):
            raise ControllerError(f"ControlPeriod wraps a Controller, got {type(controller).__name__}")
        if not (isinstance(control_period, (int, float)) and math.isfinite(control_period) and control_period > 0):
            raise ControllerError(f"control_period must be a positive time, got {control_period!r}")
        self.inner = controller
        self.control_period = float(control_period)
        self.setup = None
        self.name, self.knowledge = controller.name, controller.knowledge
        self._every = 1

    @property
    def signals(self) -> dict:
        """The inner controller's signals (what the engine records)."""
        return self.inner.signals

    @signals.setter
    def signals(self, value) -> None:  # the base class resets it; the inner controller owns it
        pass

    def reset(self, setup) -> None:
        """Reset the inner controller with this control period."""
        every = self.control_period / setup.control_period
        if abs(every - round(every)) > 1e-9 or round(every) < 1:
            raise ControllerError(f"control_period {self.control_period:g} is not a whole multiple of the "
                                  f"scenario's {setup.control_period:g}")
        self.setup = setup
        self._every = int(round(self.control_period / setup.sample_time))
        self.inner.reset(dataclasses.replace(setup, control_period=self.control_period))

    def step(self, obs):
        """The inner controller's step, control instants at this period only."""
        return self.inner.step(dataclasses.replace(obs, control_instant=obs.k % self._every == 0))

    def __repr__(self) -> str:
        return f"ControlPeriod({self.inner!r}, {self.control_period:g})"
