"""The paper's HEOL experiments (§4.1, §4.2): flat feedforward plus an iP on each homeostat.

CSTR (time in minutes): flat outputs ``(c, h)`` paired with ``(Tc, F)``; relative degrees 2 and
1; the homeostat coefficients ``alpha_c = -2 E U k0 exp(-E/RT) c / (R Cp r rho T^2)`` and
``alpha_h = -1/(pi r^2)`` are derived from the symbolic plant and evaluated along the (constant)
reference; ``K = 1 /min`` as in the paper; control updates every 1 min. The estimator window
(not printed) is 1 min, as in ``cstr-mfpc``, so the two differ only in the control law.

Two tanks (time in seconds): flat output ``h2``, ``alpha = 1/s2`` (the paper's partial
elimination; the relative-degree value would be ``k1/(2 s1 s2 sqrt(h1))``), ``K = 0.1 /s``, the
set-point schedule of ``two_tanks-mfpc`` smoothed by Bézier transitions of 50 s (``s = 2``, quintic,
as ``h2`` has relative degree 2 in ``u``). The estimator window (not printed) is 10 s: with noise
std 0.1 the error's random wander under ``K = 0.1`` scales like ``1/T``; 10 s keeps the
end-of-step error below 0.05 on every seed (0.011 on average, 0.028 worst over 8 seeds) while
the noise-free tracking error stays below 0.002.
"""

from __future__ import annotations

from mfpc_casadi import plants
from mfpc_casadi.controllers.heol import HEOL
from mfpc_casadi.core import signals
from mfpc_casadi.reproduce.experiments import Experiment, register

#: cstr-heol settings.
CSTR_HEOL_GAIN = 1.0
CSTR_HEOL_WINDOW = 1.0

#: two_tanks-heol settings.
TANKS_HEOL_GAIN = 0.1
TANKS_HEOL_WINDOW = 10.0
TANKS_HEOL_TRANSITION = 50.0


def build_cstr_heol():
    """HEOL, K = 1 /min, alpha along the reference, control every 1 min."""
    controller = HEOL(plants.cstr_flat_system(), gain=CSTR_HEOL_GAIN, window=CSTR_HEOL_WINDOW)
    return plants.cstr(), controller, plants.cstr_scenario()


def build_tanks_heol():
    """HEOL on the perturbed (nabla = 0.2), noisy tanks; Bézier transitions between set-points."""
    controller = HEOL(plants.two_tanks_flat_system(), gain=TANKS_HEOL_GAIN, window=TANKS_HEOL_WINDOW,
                      transition=TANKS_HEOL_TRANSITION, smoothness=2)
    return plants.two_tanks(), controller, plants.two_tanks_scenario(nabla=0.2, noise_std=0.1)


def cstr_heol_panels(result):
    """The paper's "Chemical reactor: HEOL": Tc, F with u*; c, h with y*; T."""
    return plants.cstr_panels(result, nominal={u: signals.nominal(u) for u in ("Tc", "F")},
                       references={y: signals.reference(y) for y in ("c", "h")})


def tanks_heol_panels(result):
    """The paper's "Two tanks: HEOL": u* and u; y* and y; h1 and h2."""
    return plants.two_tanks_panels(result, nominal_input=signals.nominal("u"), reference_output=signals.reference("h2"))


register(Experiment(
    name="cstr-heol", plant=plants.cstr(), build=build_cstr_heol, panels=cstr_heol_panels,
    description="CSTR, +10 % inlet-flow step, HEOL (flat maps and alphas derived, K = 1 /min)",
    title="Chemical reactor: HEOL",
))
register(Experiment(
    name="two_tanks-heol", plant=plants.two_tanks(), build=build_tanks_heol, panels=tanks_heol_panels,
    description="two tanks, nabla = 0.2, noise std 0.1, set-points 3-5-2-6, HEOL (alpha 1/s2, K 0.1 /s, 50-s Bezier)",
    title="Two tanks: HEOL",
))
