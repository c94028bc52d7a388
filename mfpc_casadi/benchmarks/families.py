"""The controller families of the suite, built for any benchmark from the same starting facts.

Every family is built for a benchmark by a module-level function ``build_<family>(name, **params)``
(``name``: the benchmark's registry key; a ``functools.partial`` of it pickles to process and dask
workers, which look the benchmark up in their own registry), and its search space is
:func:`~mfpc_casadi.comparison.families.family_around` (the same rule for everyone) around a
starting point computed from the loops' :class:`~mfpc_casadi.benchmarks.scales.LoopScale` (the same
facts for everyone):

=====================  =========================================================================
family                 starting point (per loop ``y <- u``: ``alpha_1``, ``alpha_2``, ``mu``, ``T``)
=====================  =========================================================================
PI                     ``kp = mu / |alpha_1|``, ``ti = T`` (the IMC rule of a first-order model)
iP                     ``alpha = |alpha_1|``, ``K = mu``, window ``T / 5``
MFPC                   order 1: ``alpha = |alpha_1|``, ``q = mu^2 / alpha^2`` (iP's first move), ``H = T``
MFPC order 2           ``alpha = |alpha_2|``, ``q = mu^4 / alpha^2``, ``H = T``
HEOL                   ``gain = mu`` (every homeostat), window ``T / 5``
NMPC (IPOPT, RTI)      ``Q = q / s_y^2`` on the controlled outputs, ``R = 1 / s_u^2``, ``q = 10``,
                       horizon ``2 T / control period`` (5..30), the sensors' noise stds known,
                       lower state bounds 5 % of the way to the operating point
NMPC multi-stage       the same, with the mismatch grid's parameters as its scenario tree
LinearMPC              the same weights, linearized at the operating point
NMPC on a learned      the same, on ARX models learned from an open-loop record
model
=====================  =========================================================================

(``s_y``, ``s_u``: :func:`~mfpc_casadi.benchmarks.scales.output_scale`, ``input_scale``.) Where a
family cannot be applied, :func:`inapplicable` says why (HEOL on a plant that is not flat in the
controlled outputs, decentralized loops that the coupling check refuses, a learned model of an
open-loop unstable plant).

Examples
--------
>>> fam = family("two_tanks", "PI")
>>> sorted(fam.space)
['kp_h2', 'ti_h2']
>>> type(fam.make(**fam.hand)).__name__
'PI'
"""

from __future__ import annotations

import functools
import math
from typing import Callable

import numpy as np

from mfpc_casadi.benchmarks import cases
from mfpc_casadi.benchmarks.case import Benchmark
from mfpc_casadi.benchmarks.learned import learned_model, learning_obstacle
from mfpc_casadi.benchmarks.scales import input_scale, output_scale, scales_of
from mfpc_casadi.comparison.families import Family, family_around
from mfpc_casadi.controllers.base import Controller
from mfpc_casadi.controllers.heol import HEOL
from mfpc_casadi.controllers.ip import IntelligentP, IPLoop
from mfpc_casadi.controllers.linear_mpc import LinearMPC
from mfpc_casadi.controllers.mfpc import MFPC, MFPCLoop
from mfpc_casadi.controllers.nmpc import NMPC
from mfpc_casadi.controllers.pi import PI, PILoop
from mfpc_casadi.design.loop_interaction import interaction
from mfpc_casadi.flatness.flat_system import FlatSystem

#: The families, in the leaderboard's order.
FAMILIES = ("PI", "iP", "MFPC", "MFPC order 2", "HEOL", "NMPC", "NMPC RTI", "NMPC multi-stage", "LinearMPC",
            "NMPC learned")

#: The decentralized families (one loop per pair: the coupling check applies to them).
DECENTRALIZED = ("PI", "iP", "MFPC", "MFPC order 2", "HEOL")

#: The MPC families' starting output weight (on outputs and inputs scaled by their spans).
MPC_Q = 10.0
#: The MPC families' starting disturbance random-walk std, times the inputs' mean scale.
MPC_DISTURBANCE = 1e-3
#: The MPC estimators' process-noise std, times each state's operating magnitude.
MPC_PROCESS_NOISE = 1e-3
#: How far the MPCs' lower state bounds are raised towards the operating point (a fraction of the distance).
MPC_BOUND_MARGIN = 0.05
#: The MPC horizons' range, control periods.
MPC_HORIZON = (5, 30)
#: The estimator window as a fraction of the loop's time scale, and its range in samples.
WINDOW_FRACTION = 0.2
WINDOW_SAMPLES = (5, 100)


def _window_samples(bench: Benchmark) -> int:
    T = min(s.time_scale for s in scales_of(bench.name).values())
    lo, hi = WINDOW_SAMPLES
    return int(min(max(round(WINDOW_FRACTION * T / bench.sample_time), lo), hi))


# ---------------------------------------------------------------------------------- builders

def build_pi(name: str, **params: float) -> PI:
    """PI loops (``kp_<y>`` magnitudes, ``ti_<y>``)."""
    bench = cases.get(name)
    sc = scales_of(name)
    return PI([PILoop(y, u, kp=sc[y].sign * params[f"kp_{y}"], ti=params[f"ti_{y}"]) for y, u in bench.loops])


def build_ip(name: str, window_samples: int, **params: float) -> IntelligentP:
    """Order-1 iP loops (``alpha_<y>`` magnitudes, ``rate_<y>`` gains, one window in samples)."""
    bench = cases.get(name)
    sc = scales_of(name)
    window = window_samples * bench.sample_time
    return IntelligentP([IPLoop(y, u, sc[y].sign * params[f"alpha_{y}"], window, gain=params[f"rate_{y}"])
                         for y, u in bench.loops])


def _build_mfpc(name: str, order: int, window_samples: int, params: dict) -> MFPC:
    bench = cases.get(name)
    sc = scales_of(name)
    window = window_samples * bench.sample_time
    loops = []
    for y, u in bench.loops:
        alpha, rate = params[f"alpha_{y}"], params[f"rate_{y}"]
        q = rate**2 / alpha**2 if order == 1 else rate**4 / alpha**2
        loops.append(MFPCLoop(y, u, alpha=sc[y].sign * alpha, window=window, order=order,
                              horizon=params[f"horizon_{y}"], q=q, r=1.0))
    return MFPC(loops)


def build_mfpc(name: str, window_samples: int, **params: float) -> MFPC:
    """Order-1 MFPC loops (``alpha_<y>``, ``rate_<y>`` with ``q = rate^2 / alpha^2``, ``horizon_<y>``)."""
    return _build_mfpc(name, 1, window_samples, params)


def build_mfpc2(name: str, window_samples: int, **params: float) -> MFPC:
    """Order-2 MFPC loops (``alpha_<y>``, ``rate_<y>`` with ``q = rate^4 / alpha^2``, ``horizon_<y>``)."""
    return _build_mfpc(name, 2, window_samples, params)


@functools.lru_cache(maxsize=None)
def flat_system(name: str) -> FlatSystem:
    """The benchmark's flat system (its Newton solves started at the operating point)."""
    bench = cases.get(name)
    return FlatSystem(bench.plant(), list(bench.flat_outputs), guess=dict(bench.operating_point))


def build_heol(name: str, gain: float, window_samples: int) -> HEOL:
    """HEOL with one gain and one window (samples) for every homeostat."""
    bench = cases.get(name)
    return HEOL(flat_system(name), gain=gain, window=window_samples * bench.sample_time)


def _mpc_fields(bench: Benchmark, q: float, disturbance_noise_std: float) -> dict:
    plant = bench.plant()
    Q = [q / output_scale(bench, y) ** 2 if y in bench.outputs else 0.0 for y in plant.output_names]
    R = [1.0 / input_scale(bench, u) ** 2 for u in plant.input_names]
    sensor = [bench.noise_std.get(y, 1e-3 * output_scale(bench, y)) for y in plant.output_names]
    process = [MPC_PROCESS_NOISE * max(abs(bench.operating_point[x]), 1e-6) for x in plant.state_names]
    return dict(Q=Q, R=R, controlled_outputs=list(bench.outputs), preview=False, state_bounds=_raised_bounds(bench),
                measurement_noise_std=[max(s, 1e-9) for s in sensor], process_noise_std=process,
                disturbance_noise_std=disturbance_noise_std)


def _raised_bounds(bench: Benchmark) -> dict:
    """Each finite lower state bound raised by :data:`MPC_BOUND_MARGIN` of its distance to the
    operating point: a level at 0 under a square root has an infinite derivative, and an NLP whose
    iterates touch it stops with "Invalid_Number_Detected" (half the solves on the quadruple tank)."""
    plant, op = bench.plant(), bench.operating_point
    lows, highs = plant.bounds_array("state")
    return {x: (lo + MPC_BOUND_MARGIN * (op[x] - lo), hi) for x, lo, hi in zip(plant.state_names, lows, highs)
            if math.isfinite(lo) and op[x] > lo}


def build_nmpc(name: str, q: float, n_horizon: int, disturbance_noise_std: float, **fields) -> NMPC:
    """NMPC on the nominal model (``fields``: more settings, e.g. ``method="rti"``)."""
    bench = cases.get(name)
    settings = _mpc_fields(bench, q, disturbance_noise_std)
    return NMPC(n_horizon=int(n_horizon), solver_options={"show_eval_warnings": False}
                if fields.get("method", "ipopt") == "ipopt" else {}, **settings, **fields)


def build_rti(name: str, q: float, n_horizon: int, disturbance_noise_std: float) -> NMPC:
    """NMPC by real-time iteration (one SQP iteration per control instant)."""
    return build_nmpc(name, q, n_horizon, disturbance_noise_std, method="rti")


def build_multistage(name: str, q: float, n_horizon: int, disturbance_noise_std: float) -> NMPC:
    """Multi-stage NMPC whose scenario tree spans the mismatch grid's parameters."""
    return build_nmpc(name, q, n_horizon, disturbance_noise_std, uncertainty=cases.get(name).uncertain_parameters())


def build_lmpc(name: str, q: float, n_horizon: int, disturbance_noise_std: float) -> LinearMPC:
    """LinearMPC linearized at the operating point."""
    bench = cases.get(name)
    return LinearMPC(dict(bench.operating_point), n_horizon=int(n_horizon),
                     **_mpc_fields(bench, q, disturbance_noise_std))


def build_learned(name: str, q: float, n_horizon: int, disturbance_noise_std: float) -> NMPC:
    """NMPC on the ARX models learned from the benchmark's open-loop record."""
    bench = cases.get(name)
    model = learned_model(name).plant
    fields = _mpc_fields(bench, q, disturbance_noise_std)
    fields["Q"] = [q / output_scale(bench, y) ** 2 for y in model.output_names]
    fields["measurement_noise_std"] = [max(bench.noise_std.get(y, 1e-3 * output_scale(bench, y)), 1e-9)
                                       for y in model.output_names]
    fields["process_noise_std"] = MPC_PROCESS_NOISE * float(np.mean([output_scale(bench, y) for y in bench.outputs]))
    fields["state_bounds"] = {}  # the learned model has states of its own
    return NMPC(n_horizon=int(n_horizon), model=model, solver_options={"show_eval_warnings": False}, **fields)


# ---------------------------------------------------------------------------------- families

def _decentralized_hand(bench: Benchmark, family_name: str) -> dict:
    sc = scales_of(bench.name)
    if family_name == "PI":
        return {**{f"kp_{y}": s.rate / abs(s.alpha1) for y, s in sc.items()},
                **{f"ti_{y}": s.time_scale for y, s in sc.items()}}
    hand: dict = {"window_samples": _window_samples(bench)}
    if family_name == "HEOL":
        return {"gain": float(np.mean([s.rate for s in sc.values()])), **hand}
    alpha = "alpha2" if family_name == "MFPC order 2" else "alpha1"
    for y, s in sc.items():
        hand[f"alpha_{y}"] = abs(getattr(s, alpha))
        hand[f"rate_{y}"] = s.rate
        if family_name != "iP":
            hand[f"horizon_{y}"] = s.time_scale
    return hand


def _mpc_hand(bench: Benchmark) -> dict:
    T = max(s.time_scale for s in scales_of(bench.name).values())
    lo, hi = MPC_HORIZON
    horizon = int(min(max(round(2 * T / bench.control_period), lo), hi))
    scale = float(np.mean([input_scale(bench, u) for u in bench.plant().input_names]))
    return {"q": MPC_Q, "n_horizon": horizon, "disturbance_noise_std": MPC_DISTURBANCE * scale}


_BUILDERS: dict[str, Callable[..., Controller]] = {
    "PI": build_pi, "iP": build_ip, "MFPC": build_mfpc, "MFPC order 2": build_mfpc2, "HEOL": build_heol,
    "NMPC": build_nmpc, "NMPC RTI": build_rti, "NMPC multi-stage": build_multistage, "LinearMPC": build_lmpc,
    "NMPC learned": build_learned,
}


def family(name: str, family_name: str) -> Family:
    """The family ``family_name`` on the benchmark ``name``: its builder, space and starting point.

    Raises
    ------
    KeyError
        For an unknown family (naming :data:`FAMILIES`).
    """
    if family_name not in _BUILDERS:
        raise KeyError(f"unknown family {family_name!r}; the suite's families are {', '.join(FAMILIES)}")
    bench = cases.get(name)
    if family_name in DECENTRALIZED:
        hand, horizons = _decentralized_hand(bench, family_name), ()
    else:
        hand, horizons = _mpc_hand(bench), ("n_horizon",)
    return family_around(family_name, functools.partial(_BUILDERS[family_name], name), hand, horizons)


def inapplicable(name: str, family_name: str) -> str | None:
    """Why the family cannot be applied to the benchmark, or None when it can."""
    bench = cases.get(name)
    if family_name == "HEOL" and bench.flat_outputs is None:
        return f"not flat in the controlled outputs: {bench.not_flat}"
    if family_name in DECENTRALIZED and len(bench.loops) > 1:
        problems = interaction(bench.plant(), bench.operating_point, list(bench.loops)).problems
        if problems:
            pairs = ", ".join(f"{y}<-{u}" for y, u in bench.loops)
            return f"the coupling check refuses the loops {pairs}: {'; '.join(problems)}"
    if family_name == "NMPC multi-stage" and not bench.mismatch:
        return "no uncertain parameter: the benchmark has no mismatch grid"
    if family_name == "NMPC learned":
        return learning_obstacle(name)
    return None
