"""The controller families of the equal-budget tuning: a builder, its search space, its hand tuning.

Each :class:`Family` is what :func:`~mfpc_casadi.tune_controller` needs to tune one controller
family on one plant: ``make(**params)`` builds a fresh controller, ``space`` says where each
parameter may go (``(low, high, "log" | "linear")`` or a list of choices), and ``hand`` are the
parameters of the shipped experiment's hand tuning in the space's terms, so that
``make(**hand)`` is the experiment's controller (a test checks it run for run) and the search
can start from it.

The spaces are chosen the same way for every family: each parameter a practitioner would turn
(PI gains and integral times; iP gains, alphas and estimator windows; MFPC alphas, weights,
horizons and windows; HEOL gains and window; MPC weights, horizon and disturbance-noise level),
by one rule: every continuous parameter from its hand value divided by :data:`~mfpc_casadi.comparison.families.SPAN` (4) to its hand
value times 4, on a log scale (an estimator window, a whole number of samples, the same on the
integers), and every MPC horizon among half, once and twice its hand value. A
family is not handicapped by a wider space with more unstable settings than another's. The signs
the loops need (the CSTR's negative gains and alphas) are fixed in the builders, so the log scale
searches the magnitude. Nothing else differs between the families: the same budget, the same
scenarios, the same seeds (:mod:`mfpc_casadi.reproduce.equal_budget`).

Examples
--------
>>> fam = families("cstr")["PI"]
>>> sorted(fam.space)
['kp_c', 'kp_h', 'ti_c', 'ti_h']
>>> fam.make(**fam.hand).loops[0].kp          # the hand tuning of cstr-pi
-40.0
"""

from __future__ import annotations

import dataclasses

from mfpc_casadi import plants
from mfpc_casadi.comparison.families import Family, family_around
from mfpc_casadi.controllers.base import Controller
from mfpc_casadi.controllers.control_period import ControlPeriod
from mfpc_casadi.controllers.heol import HEOL
from mfpc_casadi.controllers.ip import IntelligentP, IPLoop
from mfpc_casadi.controllers.mfpc import MFPC, MFPCLoop
from mfpc_casadi.controllers.nmpc import NMPC
from mfpc_casadi.controllers.pi import PI, PILoop
from mfpc_casadi.reproduce.experiments import heol as _heol
from mfpc_casadi.reproduce.experiments import lmpc as _lmpc
from mfpc_casadi.reproduce.experiments import mfpc as _mfpc
from mfpc_casadi.reproduce.experiments import nmpc as _nmpc


def _samples(window: float, sample_time: float) -> int:
    """A window as its whole number of samples (how the families search it)."""
    return int(round(window / sample_time))


#: The scenarios' sample times (the estimator windows are searched as whole numbers of samples).
CSTR_SAMPLE_TIME = plants.cstr_scenario().sample_time
TANKS_SAMPLE_TIME = plants.two_tanks_scenario().sample_time


# ------------------------------------------------------------------------------- CSTR builders
# Signs: c <- Tc and h <- F both have negative gains and alphas on the CSTR.

def cstr_pi(kp_c: float, ti_c: float, kp_h: float, ti_h: float) -> PI:
    """Two PI loops, c <- Tc and h <- F (``kp_*`` are magnitudes; both loops' gains are negative)."""
    return PI([PILoop("c", "Tc", kp=-kp_c, ti=ti_c), PILoop("h", "F", kp=-kp_h, ti=ti_h)])


def cstr_ip(gain_c: float, gain_h: float, alpha_c: float, alpha_h: float, window_samples: int) -> IntelligentP:
    """An iP per loop (``alpha_*`` are magnitudes of the negative alphas; the window in 0.1-min samples)."""
    window = window_samples * CSTR_SAMPLE_TIME
    loops = [IPLoop("c", "Tc", -alpha_c, window, gain=gain_c), IPLoop("h", "F", -alpha_h, window, gain=gain_h)]
    return IntelligentP(loops, alpha_true=plants.cstr_true_alpha())


def cstr_mfpc(alpha_c: float, alpha_h: float, q_c: float, q_h: float, horizon_c: float, horizon_h: float,
              window_samples: int) -> MFPC:
    """MFPC per loop, hold for the control period (``r = 1``; ``q_*`` are the ratios q/r; the window in
    0.1-min samples)."""
    window = window_samples * CSTR_SAMPLE_TIME
    loops = (MFPCLoop("c", "Tc", alpha=-alpha_c, horizon=horizon_c, window=window, q=q_c, r=1.0),
             MFPCLoop("h", "F", alpha=-alpha_h, horizon=horizon_h, window=window, q=q_h, r=1.0))
    return MFPC(loops, update="hold", alpha_true=plants.cstr_true_alpha())


def cstr_heol(gain: float, window_samples: int) -> HEOL:
    """HEOL with one gain and one estimator window (in 0.1-min samples) for both homeostats."""
    return HEOL(plants.cstr_flat_system(), gain=gain, window=window_samples * CSTR_SAMPLE_TIME)


def cstr_lmpc(q_c: float, q_h: float, n_horizon: int, disturbance_noise_std: float):
    """The offset-free LinearMPC of ``cstr-lmpc``, its c and h weights scaled by ``q_c``, ``q_h``."""
    base = _lmpc.cstr_lmpc()
    Q = base.settings.Q * [q_c, 1.0, q_h]
    return _lmpc.cstr_lmpc(n_horizon=int(n_horizon), Q=Q, disturbance_noise_std=disturbance_noise_std)


def cstr_nmpc(q_c: float, q_h: float, n_horizon: int, disturbance_noise_std: float, **fields) -> NMPC:
    """The offset-free NMPC of ``cstr-nmpc``: the c and h weights, the horizon and the disturbances'
    random-walk std (the one on T ten times the others', as shipped); ``fields`` go to the settings
    (e.g. ``method``)."""
    s = _nmpc.CSTR_NMPC
    settings = dataclasses.replace(
        s, Q=[q_c, 0.0, q_h], n_horizon=int(n_horizon),
        disturbance_noise_std=[disturbance_noise_std, disturbance_noise_std, 10 * disturbance_noise_std],
        solver_options={**s.solver_options, "show_eval_warnings": False}, **fields)
    return NMPC(settings)


def _cstr_families() -> dict[str, Family]:
    mf = {lp.output: lp for lp in _mfpc.CSTR_MFPC_LOOPS}
    nmpc = _nmpc.CSTR_NMPC
    return {name: family_around(name, make, hand, horizons) for name, make, hand, horizons in (
        ("MFPC", cstr_mfpc, {"alpha_c": -mf["c"].alpha, "alpha_h": -mf["h"].alpha, "q_c": mf["c"].q, "q_h": mf["h"].q,
                             "horizon_c": mf["c"].horizon, "horizon_h": mf["h"].horizon,
                             "window_samples": _samples(mf["c"].window, CSTR_SAMPLE_TIME)}, ()),
        ("iP", cstr_ip, {"gain_c": mf["c"].gain, "gain_h": mf["h"].gain, "alpha_c": -mf["c"].alpha,
                         "alpha_h": -mf["h"].alpha, "window_samples": _samples(mf["c"].window, CSTR_SAMPLE_TIME)},
         ()),
        ("HEOL", cstr_heol, {"gain": _heol.CSTR_HEOL_GAIN,
                             "window_samples": _samples(_heol.CSTR_HEOL_WINDOW, CSTR_SAMPLE_TIME)}, ()),
        ("NMPC", cstr_nmpc, {"q_c": nmpc.Q[0], "q_h": nmpc.Q[2], "n_horizon": nmpc.n_horizon,
                             "disturbance_noise_std": nmpc.disturbance_noise_std[0]}, ("n_horizon",)),
        ("LinearMPC", cstr_lmpc, {"q_c": 1.0, "q_h": 1.0, "n_horizon": 10, "disturbance_noise_std": 1.0}, ("n_horizon",)),
        ("PI", cstr_pi, {"kp_c": 40.0, "ti_c": 1.0, "kp_h": 0.08, "ti_h": 3.0}, ()),
    )}


# ---------------------------------------------------------------------------- two-tank builders

def tanks_pi(kp: float, ti: float) -> PI:
    """One PI loop h2 <- u."""
    return PI([PILoop("h2", "u", kp=kp, ti=ti)])


def tanks_ip(gain: float, alpha: float, window_samples: int) -> IntelligentP:
    """One iP loop h2 <- u (the window in 0.1-s samples)."""
    return IntelligentP([IPLoop("h2", "u", alpha, window_samples * TANKS_SAMPLE_TIME, gain=gain)])


def tanks_mfpc(alpha: float, q: float, horizon: float, window_samples: int) -> MFPC:
    """MFPC on h2 <- u (``r = 1``; ``q`` is the ratio q/r; the window in 0.1-s samples)."""
    window = window_samples * TANKS_SAMPLE_TIME
    return MFPC((MFPCLoop("h2", "u", alpha=alpha, horizon=horizon, window=window, q=q, r=1.0),))


def tanks_heol(gain: float, window_samples: int) -> HEOL:
    """HEOL with ``two_tanks-heol``'s Bézier transitions (the window in 0.1-s samples)."""
    return HEOL(plants.two_tanks_flat_system(), gain=gain, window=window_samples * TANKS_SAMPLE_TIME,
                transition=_heol.TANKS_HEOL_TRANSITION, smoothness=2)


def tanks_lmpc(q: float, n_horizon: int, disturbance_noise_std: float):
    """The LinearMPC of ``two_tanks-lmpc`` (R = 1) with weight ``q`` on h2."""
    base = _lmpc.tanks_lmpc(n_horizon=int(n_horizon))
    return type(base)(base.operating_point, dataclasses.replace(
        base.settings, Q=q, disturbance_noise_std=disturbance_noise_std))


def tanks_nmpc(q: float, n_horizon: int, disturbance_noise_std: float, **fields) -> Controller:
    """The NMPC of ``two_tanks-nmpc`` (R = 1, 1-s control period inside the 0.1-s scenario);
    ``fields`` go to the settings (e.g. ``method``)."""

    s = _nmpc.TANKS_NMPC
    settings = dataclasses.replace(s, Q=q, n_horizon=int(n_horizon), disturbance_noise_std=disturbance_noise_std,
                                   solver_options={**s.solver_options, "show_eval_warnings": False}, **fields)
    return ControlPeriod(NMPC(settings), _nmpc.TANKS_CONTROL_PERIOD)


def _tanks_families() -> dict[str, Family]:
    mf = _mfpc.TANKS_MFPC_LOOPS[0]
    nmpc, lmpc = _nmpc.TANKS_NMPC, _lmpc.tanks_lmpc().settings
    return {name: family_around(name, make, hand, horizons) for name, make, hand, horizons in (
        ("MFPC", tanks_mfpc, {"alpha": mf.alpha, "q": mf.q, "horizon": mf.horizon,
                              "window_samples": _samples(mf.window, TANKS_SAMPLE_TIME)}, ()),
        ("iP", tanks_ip, {"gain": mf.gain, "alpha": mf.alpha, "window_samples": _samples(mf.window, TANKS_SAMPLE_TIME)},
         ()),
        ("HEOL", tanks_heol, {"gain": _heol.TANKS_HEOL_GAIN,
                              "window_samples": _samples(_heol.TANKS_HEOL_WINDOW, TANKS_SAMPLE_TIME)}, ()),
        ("NMPC", tanks_nmpc, {"q": 1.0, "n_horizon": nmpc.n_horizon,
                              "disturbance_noise_std": nmpc.disturbance_noise_std}, ("n_horizon",)),
        ("LinearMPC", tanks_lmpc, {"q": 1.0, "n_horizon": lmpc.n_horizon,
                                   "disturbance_noise_std": lmpc.disturbance_noise_std}, ("n_horizon",)),
        ("PI", tanks_pi, {"kp": 0.3, "ti": 15.0}, ()),
    )}


_FAMILIES = {"cstr": _cstr_families, "two_tanks": _tanks_families}


def families(plant: str) -> dict[str, Family]:
    """The tunable controller families of the plant ``plant`` (``"cstr"`` or ``"two_tanks"``).

    Raises
    ------
    KeyError
        For another plant, naming the ones there are.
    """
    if plant not in _FAMILIES:
        raise KeyError(f"no controller families for the plant {plant!r}; there are {sorted(_FAMILIES)}")
    return _FAMILIES[plant]()
