"""The paper's MFPC experiments (§4.1, §4.2), their paper-literal variant and iP baselines.

CSTR (time in minutes; measurements every 0.1 min, control updates every 1 min, unmeasured +10 %
inlet-flow step at 10 min). The paper prints ``alpha = -0.05`` (c <- Tc) and ``alpha = -5``
(h <- F), "a new optimal trajectory every minute", and no horizon, weights or estimator window.
Its Lagrangian is ``(y - y_sp)^2 + u^2`` (q = r = 1). Then the level loop's first move is an iP
with ``K = lambda coth(lambda H) >= lambda = 5 /min`` whatever the horizon; held for 1 min,
``K Delta >= 5 > 2``: the loop diverges (``cstr-mfpc-paper-literal``, the stability check says
so before the run). ``cstr-mfpc`` keeps the paper's alphas and the 1-min hold and weights the
level error less (``q_h / r_h = 0.01``) over a 5-min horizon: ``K_h = 0.51 /min``, half the
stable limit ``1.01 /min`` computed with the true ``alpha_h = -1/(pi r^2) = -6.64``.

Two tanks (time in seconds; 0.1 s sampling and control; nabla = 0.2; noise std 0.1). ``h2`` has
relative degree 2 in ``u`` (through ``h1``, a lag of about 5 s), which the first-order
ultra-local model lumps into ``F``: the first-move gain must stay well below the tank lag's
bandwidth. The paper's 2-s horizon forces ``K >= 1/H = 0.5 /s`` and oscillates with
``alpha = 1`` (levels beyond 10); ``two_tanks-mfpc`` uses ``alpha = 5``, ``H = 5 s``,
``q/r = 1e-4`` (``K = 0.20 /s``) and a 3-s estimator window (noise on ``F_est`` ~0.02).
"""

from __future__ import annotations

from mfpc_casadi import plants
from mfpc_casadi.controllers.ip import IntelligentP, IPLoop
from mfpc_casadi.controllers.mfpc import MFPC, MFPCLoop
from mfpc_casadi.reproduce.experiments import Experiment, register

#: cstr-mfpc: the paper's alphas and 1-min hold; level weight and horizon tuned (module docstring).
CSTR_MFPC_LOOPS = (
    MFPCLoop("c", "Tc", alpha=-0.05, horizon=1.0, window=1.0, q=1.0, r=1.0),
    MFPCLoop("h", "F", alpha=-5.0, horizon=5.0, window=1.0, q=0.01, r=1.0),
)

#: cstr-mfpc-paper-literal: the printed alphas, q = r = 1; the horizon (not printed) is 1 min,
#: but every horizon gives K_h >= 5 /min, unstable with the 1-min hold.
CSTR_PAPER_LITERAL_LOOPS = (
    MFPCLoop("c", "Tc", alpha=-0.05, horizon=1.0, window=1.0),
    MFPCLoop("h", "F", alpha=-5.0, horizon=1.0, window=1.0),
)

#: two_tanks-mfpc (module docstring).
TANKS_MFPC_LOOPS = (MFPCLoop("h2", "u", alpha=5.0, horizon=5.0, window=3.0, q=1e-4, r=1.0),)


def build_cstr_mfpc():
    """MFPC, hold u*(0) for 1 min, c <- Tc and h <- F."""
    return plants.cstr(), MFPC(CSTR_MFPC_LOOPS, update="hold", alpha_true=plants.cstr_true_alpha()), plants.cstr_scenario()


def build_cstr_mfpc_paper_literal():
    """MFPC with the paper's printed settings (q = r = 1), hold u*(0) for 1 min: the level diverges."""
    controller = MFPC(CSTR_PAPER_LITERAL_LOOPS, update="hold", alpha_true=plants.cstr_true_alpha())
    return plants.cstr(), controller, plants.cstr_scenario()


def build_cstr_ip():
    """iP baseline with the gains of cstr-mfpc's first moves (K_c = 1.0, K_h = 0.51 /min)."""
    loops = [IPLoop(lp.output, lp.input, lp.alpha, lp.window, gain=lp.gain) for lp in CSTR_MFPC_LOOPS]
    return plants.cstr(), IntelligentP(loops, alpha_true=plants.cstr_true_alpha()), plants.cstr_scenario()


def build_tanks_mfpc():
    """MFPC on the perturbed (nabla = 0.2), noisy tanks."""
    return plants.two_tanks(), MFPC(TANKS_MFPC_LOOPS), plants.two_tanks_scenario(nabla=0.2, noise_std=0.1)


def build_tanks_ip():
    """iP baseline on the perturbed, noisy tanks, with two_tanks-mfpc's first-move gain (0.20 /s)."""
    loops = [IPLoop(lp.output, lp.input, lp.alpha, lp.window, gain=lp.gain) for lp in TANKS_MFPC_LOOPS]
    return plants.two_tanks(), IntelligentP(loops), plants.two_tanks_scenario(nabla=0.2, noise_std=0.1)


register(Experiment(
    name="cstr-mfpc", plant=plants.cstr(), build=build_cstr_mfpc, panels=plants.cstr_panels,
    description="CSTR, +10 % inlet-flow step, MFPC (paper alphas, 1-min hold, level weight q/r = 0.01, H = 1/5 min)",
    title="Chemical reactor: MFPC",
))
register(Experiment(
    name="cstr-mfpc-paper-literal", plant=plants.cstr(), build=build_cstr_mfpc_paper_literal, panels=plants.cstr_panels,
    description="CSTR, MFPC with the paper's printed settings (q = r = 1, 1-min hold): the level loop diverges",
    title="Chemical reactor: MFPC, paper's printed settings", in_comparison=False,
))
register(Experiment(
    name="cstr-ip", plant=plants.cstr(), build=build_cstr_ip, panels=plants.cstr_panels,
    description="CSTR, +10 % inlet-flow step, iP per loop (the gains of cstr-mfpc's first moves)",
    title="Chemical reactor: iP",
))
register(Experiment(
    name="two_tanks-mfpc", plant=plants.two_tanks(), build=build_tanks_mfpc, panels=plants.two_tanks_panels,
    description="two tanks, nabla = 0.2, noise std 0.1, set-points 3-5-2-6, MFPC (alpha 5, H 5 s, K 0.20 /s)",
    title="Two tanks: MFPC",
))
register(Experiment(
    name="two_tanks-ip", plant=plants.two_tanks(), build=build_tanks_ip, panels=plants.two_tanks_panels,
    description="two tanks, nabla = 0.2, noise std 0.1, set-points 3-5-2-6, iP (alpha 5, K 0.20 /s)",
    title="Two tanks: iP",
))
