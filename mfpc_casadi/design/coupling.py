"""All the model-free loops of a tuning together on the plant's linearization: the coupled
sampled-data closed loop, its spectral radius and its gain margin, and the coupling warning.

:func:`~mfpc_casadi.design.tuning.tune_model_free` tunes each loop on its own channel, the other
inputs held: a loop does not see that its input moves the other loops' outputs, whose inputs
move its own. Here every loop runs at once, as the controller runs them.

The plant is the linearization at the operating point, ``x' = A x + B u``, restricted to its
part the paired inputs reach and the paired outputs show (orthonormal block-Krylov bases: the
reachable part of ``(A, B)``, then the observable part of that from ``C``), sampled exactly
under the zero-order hold. Loop ``j`` has its own order, ``alpha_j``, estimator window of
``N_j`` intervals and gains; all share ``Ts`` and the control period ``Delta = M Ts``. With
``N = max N_j`` and ``P = ceil(N / M)``, the state at a control instant ``c`` is

``s = [x_{c-N}, w_{1,c-1} .. w_{1,c-P}, ..., w_{L,c-1} .. w_{L,c-P}]``

(the plant's state at the oldest window's first sample, each loop's scaled held inputs
``w_j = alpha_j u_j`` over the last ``P`` periods): the window samples of every loop are exact
linear functions of it (the sampled plant integrated forwards), each loop's law
``w_j = -(F_est + K e + ...)`` is then a row, and one control period maps ``s`` linearly
(:func:`coupled_map`). A true input gain ``c_j alpha_j`` scales column ``j`` of ``B``. For one
loop this is the single-loop map on the plant's linearization (the same spectral radius,
tests/design/test_coupling.py: to 1e-9); a brute-force simulation of the sampled loop follows it.

The coupled **margin** is the largest ``m`` (a bisection to 0.1 %, at most
:data:`~mfpc_casadi.design.tuning.MARGIN_CAP`) for which the loop is stable at the nominal gains and
at every corner ``c in {1/m, m}^L`` of the box of gain errors: ``2^L`` eigenvalue problems per
``m`` (the interior of the box is not checked; 4 for two loops, 64 for six). ``0`` when the
loops together are unstable at the nominal gains.

:class:`~mfpc_casadi.design.loop_interaction.CouplingWarning` is raised (an error with ``strict``) when the
loops are stable one by one but not together at the requested margin, or the pairing has a
relative gain ``lambda <= 0`` or a negative Niederlinski index
(:mod:`mfpc_casadi.design.loop_interaction`): with the integral action of ``F``'s estimate in every loop,
such a pairing fails whatever the gains.

Examples
--------
>>> import warnings
>>> import mfpc_casadi as mc
>>> from mfpc_casadi import plants
>>> with warnings.catch_warnings():
...     warnings.simplefilter("error", mc.design.CouplingWarning)    # the reactor's loops pass
...     tuning = mc.tune_model_free(plants.cstr(), plants.cstr_operating_point(), {"c": "Tc", "h": "F"},
...                                 sample_time=0.1, control_period=1.0, noise_std=0.0)
>>> tuning.coupled_radius < 1.0, tuning.coupled_margin >= tuning.requested_margin
(True, True)
"""

from __future__ import annotations

import itertools
import math
import warnings
from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import expm

from mfpc_casadi.design.loop_interaction import CouplingWarning, InteractionError, format_complex, interaction
from mfpc_casadi.model_free.estimation import estimator_weights


@dataclass(frozen=True)
class CoupledPlant:
    """The paired channels' minimal realization, sampled: ``x+ = ad x + bd u`` over ``Ts``."""

    a: np.ndarray
    b: np.ndarray  # one column per loop
    c: np.ndarray  # one row per loop
    ad: np.ndarray
    bd: np.ndarray


@dataclass(frozen=True)
class CoupledLoop:
    """One loop's law in the coupled map."""

    order: int
    alpha: float
    n: int  # estimator window, in sample intervals
    gain: float
    derivative_gain: float | None


def coupled_plant(a: np.ndarray, b: np.ndarray, c: np.ndarray, ts: float) -> CoupledPlant:
    """The minimal realization of ``(A, B, C)`` (block Krylov) sampled under the zero-order hold."""
    q = _block_krylov(a, b)
    a1, b1, c1 = q.T @ a @ q, q.T @ b, c @ q
    r = _block_krylov(a1.T, c1.T)
    a2, b2, c2 = r.T @ a1 @ r, r.T @ b1, c1 @ r
    return CoupledPlant(a2, b2, c2, *zero_order_hold(a2, b2, ts))


def zero_order_hold(a: np.ndarray, b: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """``(e^{A Ts}, int_0^Ts e^{A s} ds B)``: ``x' = A x + B u`` sampled exactly under the
    zero-order hold (one matrix exponential of the augmented matrix).

    Examples
    --------
    >>> ad, bd = zero_order_hold(np.array([[-2.0]]), np.array([[4.0]]), 0.5)
    >>> bool(np.isclose(ad[0, 0], np.exp(-1.0))), bool(np.isclose(bd[0, 0], 2.0 * (1 - np.exp(-1.0))))
    (True, True)
    """
    nx, nu = a.shape[0], b.shape[1]
    block = np.zeros((nx + nu, nx + nu))
    block[:nx, :nx], block[:nx, nx:] = a * ts, b * ts
    e = expm(block)
    return e[:nx, :nx], e[:nx, nx:]


def _block_krylov(a: np.ndarray, vectors: np.ndarray, rtol: float = 1e-9) -> np.ndarray:
    """An orthonormal basis (columns) of ``span{V, a V, a^2 V, ...}``."""
    scale = max(np.linalg.norm(a), 1.0)
    basis: list[np.ndarray] = []
    queue = [v / max(np.linalg.norm(v), 1e-300) for v in np.asarray(vectors, dtype=float).T]
    while queue and len(basis) < a.shape[0]:
        w = queue.pop(0)
        for _ in range(2):  # Gram-Schmidt twice: orthogonal to rounding
            for q in basis:
                w = w - (q @ w) * q
        size = np.linalg.norm(w)
        if size <= rtol * scale:
            continue
        basis.append(w / size)
        queue.append(a @ basis[-1])
    return np.array(basis).T.reshape(a.shape[0], len(basis))


def coupled_map(plant: CoupledPlant, loops, ratios, m: int, ts: float) -> np.ndarray:
    """One control period of all the loops together on the sampled plant (module docstring).

    Parameters
    ----------
    plant : CoupledPlant
        The paired channels, sampled over ``ts``.
    loops : sequence of CoupledLoop
        One per column of ``plant.b`` (and row of ``plant.c``).
    ratios : sequence of float
        ``alpha_true / alpha`` per loop (its input column scaled).
    m : int
        Samples per control period.
    ts : float
        The sample time.

    Returns
    -------
    numpy.ndarray, shape (nx + L P, nx + L P)
    """
    nx, count = plant.a.shape[0], len(loops)
    n = max(lp.n for lp in loops)
    p = -(-n // m)
    dim = nx + count * p
    bd = plant.bd * (np.asarray(ratios, dtype=float) / np.array([lp.alpha for lp in loops]))
    back = (np.arange(n, 0, -1) - 1) // m  # the period (back) whose input is held over interval k
    held = [np.eye(dim)[nx + j * p + back] for j in range(count)]  # rows of w_j over intervals k
    states = [np.eye(nx, dim)]
    for k in range(n):
        states.append(plant.ad @ states[-1] + sum(np.outer(bd[:, j], held[j][k]) for j in range(count)))
    laws = [_law_row(lp, np.array([plant.c[j] @ xk for xk in states[n - lp.n:]]), held[j][n - lp.n:], ts)
            for j, lp in enumerate(loops)]
    start = states[m] if m <= n else states[n]
    for _ in range(max(m - n, 0)):  # windows shorter than the period: the new inputs act too
        start = plant.ad @ start + sum(np.outer(bd[:, j], laws[j]) for j in range(count))
    phi = np.zeros((dim, dim))
    phi[:nx] = start
    for j in range(count):
        first = nx + j * p
        phi[first] = laws[j]
        phi[first + 1:first + p] = np.eye(dim)[first:first + p - 1]  # older held inputs shift by a period
    return phi


def _law_row(loop: CoupledLoop, rows_y: np.ndarray, rows_u: np.ndarray, ts: float) -> np.ndarray:
    """``w = -(F_est + K e (+ K_D de/dt))`` as a row on the coupled state."""
    w = estimator_weights(loop.n, ts, order=loop.order)
    law = -(w.y_weights @ rows_y + w.u_weights @ rows_u + loop.gain * rows_y[-1])
    if loop.order == 2:
        law -= loop.derivative_gain * (w.ydot_y_weights @ rows_y + w.ydot_u_weights @ rows_u)
    return law


def coupled_radius(plant: CoupledPlant, loops, ratios, m: int, ts: float) -> float:
    """The spectral radius per control period of :func:`coupled_map`."""
    return float(np.max(np.abs(np.linalg.eigvals(coupled_map(plant, loops, ratios, m, ts)))))


def corner_radius(plant: CoupledPlant, loops, margin: float, m: int, ts: float) -> float:
    """The largest radius over the corners ``{1/margin, margin}^L`` (stops at the first unstable one)."""
    worst = 0.0
    for corner in itertools.product((margin, 1.0 / margin), repeat=len(loops)):
        worst = max(worst, coupled_radius(plant, loops, corner, m, ts))
        if worst >= 1.0:
            break
    return worst


def coupled_margin(plant: CoupledPlant, loops, m: int, ts: float, cap: float, rtol: float = 1e-3) -> float:
    """The largest ``margin`` in ``[1, cap]`` with the loops stable at every corner (module
    docstring); 0 when unstable at the nominal gains."""
    if coupled_radius(plant, loops, [1.0] * len(loops), m, ts) >= 1.0:
        return 0.0

    def stable(margin: float) -> bool:
        return corner_radius(plant, loops, margin, m, ts) < 1.0

    lo, hi = 1.0, 2.0
    while stable(hi):  # bracket the first unstable margin
        if hi >= cap:
            return cap
        lo, hi = hi, min(2.0 * hi, cap)
    while hi / lo > 1.0 + rtol:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def coupling_message(tuning) -> str | None:
    """The :class:`~mfpc_casadi.design.loop_interaction.CouplingWarning` text for a tuning of several loops,
    None when the loops pass together and the pairing is sound."""
    found = tuning.interaction
    problems = list(found.problems) if found is not None else []
    names = ", ".join(f"{lp.output}<-{lp.input}" for lp in tuning.loops)
    apart = tuning.coupled_worst_radius is not None and tuning.coupled_worst_radius >= 1.0
    if not problems and not apart:
        return None
    parts = []
    if apart:
        margins = ", ".join(f"{lp.plant_margin:.3g}" for lp in tuning.loops)
        where = ("at the nominal gains" if tuning.coupled_radius >= 1.0 else
                 f"at the corners of the requested margin {tuning.requested_margin:g}")
        parts.append(f"stable one by one on the plant's linearization (margins {margins}) but not together: "
                     f"spectral radius {tuning.coupled_worst_radius:.4g} per control period {where} "
                     f"(coupled margin {tuning.coupled_margin:.3g})")
    if found is not None:
        lams = ", ".join(f"lambda({o}<-{u}) = {v:.3g}" for (o, u), v in zip(found.loops, found.relative_gains))
        parts.append(f"relative gains {lams}, Niederlinski index {found.niederlinski:.3g}"
                     + (f": {'; '.join(problems)} -- with the integral action of F's estimate in every loop this "
                        f"pairing fails whatever the gains" if problems else ""))
        if found.rhp_zeros.size:
            zeros = ", ".join(format_complex(z) for z in found.rhp_zeros)
            parts.append(f"right half-plane transmission zero(s) {zeros}")
    remedies = []
    if found is not None and found.pairing_suggestion is not None and found.pairing_suggestion != found.loops:
        remedies.append("pair " + ", ".join(f"{o}<-{u}" for o, u in found.pairing_suggestion)
                        + f" ({found.pairing_reason})")
    if apart and not problems:
        remedies.append("detune (a larger margin or a longer control period slows every loop)")
    remedies.append("use a model-based multivariable controller (NMPC, LinearMPC)")
    return f"model-free loops {names}: " + "; ".join(parts) + ". Remedy: " + "; or ".join(remedies)


def analyse_coupling(tuning, plant, x, u, strict: bool, error_type, margin_cap: float):
    """The tuning with its coupled fields and interaction (several loops), after the warning or
    (``strict``) the error; the coupled margin is searched up to ``margin_cap``."""
    pairs = [(lp.output, lp.input) for lp in tuning.loops]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # tune_model_free has its own word on the operating point
            found = interaction(plant, (x, u), pairs)
    except InteractionError:
        found = None  # e.g. a singular gain matrix; the coupled map still says whether the loops hold
    fields = {"interaction": found}
    if all(lp.plant_margin is not None for lp in tuning.loops):
        a, b = plant.jacobians(x, u)
        c = np.eye(len(plant.state_names))[[plant.state_names.index(o) for o, _ in pairs]]
        ts, m = tuning.sample_time, round(tuning.control_period / tuning.sample_time)
        sampled = coupled_plant(a, b[:, [plant.input_names.index(i) for _, i in pairs]], c, ts)
        loops = [CoupledLoop(lp.order, lp.alpha, round(lp.window / ts), lp.gain, lp.derivative_gain)
                 for lp in tuning.loops]
        rho = coupled_radius(sampled, loops, [1.0] * len(loops), m, ts)
        worst = max(rho, corner_radius(sampled, loops, tuning.requested_margin, m, ts)) if rho < 1.0 else rho
        fields.update(coupled_radius=rho, coupled_worst_radius=worst,
                      coupled_margin=coupled_margin(sampled, loops, m, ts, margin_cap))
    tuning = replace(tuning, **fields)
    message = coupling_message(tuning)
    if message is not None:
        if strict:
            raise error_type(message + " (strict=True)")
        warnings.warn(message, CouplingWarning, stacklevel=3)
    return tuning
