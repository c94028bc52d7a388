"""How much the loops of a decentralized controller interact: relative gains, the Niederlinski
index, transmission zeros and a pairing, from the plant's linearization at an operating point.

Model-free loops (iP, MFPC, HEOL) are decentralized: each loop ``output <- input`` sees the
other loops' inputs only through its ``F``. Whether that can work is a property of the plant,
read from its linearization ``x' = A x + B u``, ``y = C x`` at the point, restricted to the
paired outputs (rows of ``C``) and inputs (columns of ``B``), in the order of the loops; the
plant's other inputs are held at the point, its other outputs ignored, so the system is square.

Steady-state gain
    ``G = -C A^{-1} B`` (``D = 0``: the outputs are states). A singular ``A`` (an integrating
    mode: a level without self-regulation, a position) has no finite steady-state gain
    (``gain`` is None); the relative gains and the index are then their limits as
    ``omega -> 0``, which exist when the integrators scale whole output rows (the RGA and
    ``NI`` do not change when a row of ``G`` is scaled, e.g. by ``1 / s``): evaluated at
    ``omega_0 = 1e-6`` times the slowest nonzero ``|eig A|`` and at ``10 omega_0``, and refused (an
    :class:`InteractionError`) when the two differ by more than ``1e-4``. ``frequency`` says
    which (0: the steady state).
Relative gain array (Bristol)
    ``RGA = G o (G^{-1})^T`` (element-wise product): ``lambda_ij`` is the gain of ``y_i <- u_j``
    with the other loops open over the same gain with the other outputs held perfectly by their
    loops. Rows and columns sum to 1; a permutation of the inputs permutes the RGA's columns.
    ``lambda_ii`` near 1: the loop barely notices the others; ``lambda_ii <= 0``: closing the
    other loops reverses (or removes) this loop's gain, so a loop with integral action -- the
    model-free loops' estimate of ``F`` is one -- is unstable with all loops closed, or when
    this one alone is opened. At a frequency, :meth:`Interaction.rga_at` uses
    ``G(j omega) = C (j omega I - A)^{-1} B`` (complex).
Niederlinski index
    ``NI = det G / prod_i g_ii``. For a stable plant, ``NI < 0`` means the decentralized loop
    with integral action in every loop is unstable whatever the gains (Niederlinski 1971;
    Grosdidier, Morari and Holt 1985): no detuning fixes it. For two loops
    ``NI = 1 / lambda_11``.
Transmission zeros
    Of the square ``(A, B, C)`` by python-control (``StateSpace.zeros``); a zero in the
    right half-plane limits any controller's bandwidth and, with a negative ``lambda``, is what a
    multivariable controller has to work around.
Pairing suggestion
    Over the permutations of the paired inputs (at most :data:`MAX_PAIRING_LOOPS` loops), the one
    whose relative gains on the diagonal are all positive, with ``NI > 0``, and closest to 1
    (the least ``sum_i |lambda_i - 1|``); None when no permutation qualifies.

For Johansson's quadruple tank (IEEE TCST 2000), with ``g_11 = gamma_1 c_1``,
``g_12 = (1 - gamma_2) c_1``, ``g_21 = (1 - gamma_1) c_2``, ``g_22 = gamma_2 c_2``:
``lambda_11 = gamma_1 gamma_2 / (gamma_1 + gamma_2 - 1)``; in its non-minimum-phase setting
(``gamma = 0.43, 0.34``) ``lambda_11 = -0.64`` and ``NI = -1.57``, with one zero in the right
half-plane; the crossed pairing has ``lambda = 1.64``, ``NI = 0.61`` (tests/design/test_interaction.py).

Examples
--------
>>> import mfpc_casadi as mc
>>> from mfpc_casadi import plants
>>> reactor = plants.cstr()
>>> found = mc.interaction(reactor, plants.cstr_operating_point(), {"c": "Tc", "h": "F"})
>>> bool(abs(found.rga.sum(axis=1) - 1).max() < 1e-12)      # rows of an RGA sum to 1
True
>>> bool(abs(found.niederlinski - 1 / found.rga[0, 0]) < 1e-12)  # two loops: NI = 1 / lambda_11
True
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from mfpc_casadi.core.checks import loop_pairs, point_vectors

#: Largest number of loops whose pairings :func:`interaction` enumerates (``n!`` permutations).
MAX_PAIRING_LOOPS = 7

#: A zero counts as in the right half-plane when its real part exceeds this times ``max(1, |z|)``.
RHP_TOL = 1e-9


class InteractionError(ValueError):
    """The interaction figures cannot be computed (the reason and the fix in the message)."""


class CouplingWarning(UserWarning):
    """Decentralized loops that each work alone but not together, or a pairing with a negative
    relative gain or Niederlinski index (the pairs, the figures and the remedies in the message)."""


@dataclass(frozen=True, eq=False)
class Interaction:
    """The interaction of decentralized loops at an operating point (module docstring).

    Parameters
    ----------
    loops : tuple of (str, str)
        The ``(output, input)`` pairs, in order: row ``i`` of the matrices is ``loops[i][0]``,
        column ``i`` is ``loops[i][1]``.
    gain : numpy.ndarray or None
        The steady-state gain matrix ``G = -C A^{-1} B`` of the paired outputs and inputs; None
        for an integrating plant.
    rga : numpy.ndarray
        The steady-state relative gain array ``G o (G^{-1})^T`` (its limit as ``omega -> 0`` for
        an integrating plant); its diagonal is the loops'.
    niederlinski : float
        ``det G / prod g_ii`` (``inf`` in magnitude when a paired gain is 0).
    zeros : numpy.ndarray
        All transmission zeros of the square linearization (complex, sorted by real part).
    pairing_suggestion : tuple of (str, str) or None
        The pairing with positive relative gains closest to 1 and ``NI > 0``; None when none.
    pairing_reason : str
        Why (its relative gains and index), or why none qualifies.
    frequency : float
        Where ``rga`` and ``niederlinski`` were evaluated: 0 (the steady state), or the small
        ``omega_0`` of their limit for an integrating plant.
    state_matrices : tuple of numpy.ndarray
        ``(A, B, C)`` of the square linearization (for :meth:`rga_at`).
    """

    loops: tuple[tuple[str, str], ...]
    gain: np.ndarray
    rga: np.ndarray
    niederlinski: float
    zeros: np.ndarray
    pairing_suggestion: tuple[tuple[str, str], ...] | None
    pairing_reason: str
    frequency: float
    state_matrices: tuple[np.ndarray, np.ndarray, np.ndarray]

    @property
    def relative_gains(self) -> np.ndarray:
        """The loops' relative gains ``lambda_ii`` (the RGA's diagonal)."""
        return np.diag(self.rga).copy()

    @property
    def rhp_zeros(self) -> np.ndarray:
        """The transmission zeros in the open right half-plane."""
        z = self.zeros
        return z[z.real > RHP_TOL * np.maximum(1.0, np.abs(z))]

    @property
    def problems(self) -> list[str]:
        """What makes this pairing fail with integral action in every loop: each loop with
        ``lambda <= 0`` and a negative Niederlinski index (empty: none)."""
        found = [f"lambda({o}<-{u}) = {lam:.3g} <= 0" for (o, u), lam in zip(self.loops, self.relative_gains)
                 if not lam > 0]
        if len(self.loops) > 1 and not self.niederlinski > 0:
            found.append(f"Niederlinski index {self.niederlinski:.3g} < 0")
        return found

    def rga_at(self, omega: float) -> np.ndarray:
        """The relative gain array of ``G(j omega) = C (j omega I - A)^{-1} B`` (complex).

        Parameters
        ----------
        omega : float
            Angular frequency, >= 0 (rad per time unit); 0 gives :attr:`rga`.

        Examples
        --------
        >>> import mfpc_casadi as mc
        >>> from mfpc_casadi import plants
        >>> found = mc.interaction(plants.cstr(), plants.cstr_operating_point(), {"c": "Tc", "h": "F"})
        >>> bool(abs(found.rga_at(0.0) - found.rga).max() < 1e-9)
        True
        """
        if isinstance(omega, bool) or not (isinstance(omega, (int, float, np.floating)) and math.isfinite(omega)
                                           and omega >= 0):
            raise InteractionError(f"omega must be a finite number >= 0 (rad per time unit), got {omega!r}")
        a, b, c = self.state_matrices
        if omega == 0:
            return self.rga.astype(complex)  # an integrating plant's limit (A - 0 I is singular)
        return _rga(_frequency_gain(a, b, c, float(omega)))

    def table(self) -> str:
        """The loops' relative gains, the index, the zeros and the suggested pairing, one per line."""
        where = ("steady state" if self.gain is not None
                 else f"integrating plant: limits at omega = {self.frequency:.3g}")
        lines = [f"{o}<-{u}: lambda = {lam:.4g}" + (f", steady-state gain {self.gain[i, i]:.4g}"
                                                    if self.gain is not None else "")
                 for i, ((o, u), lam) in enumerate(zip(self.loops, self.relative_gains))]
        lines.append(f"Niederlinski index: {self.niederlinski:.4g} ({where})")
        lines.append("transmission zeros: " + (", ".join(format_complex(z) for z in self.zeros) or "none"))
        rhp = self.rhp_zeros
        lines.append("right half-plane zeros: " + (", ".join(format_complex(z) for z in rhp) if rhp.size else "none"))
        if self.pairing_suggestion is None:
            lines.append(f"suggested pairing: none ({self.pairing_reason})")
        else:
            pairs = ", ".join(f"{o}<-{u}" for o, u in self.pairing_suggestion)
            lines.append(f"suggested pairing: {pairs} ({self.pairing_reason})")
        return "\n".join(lines)


def interaction(plant, operating_point, loops) -> Interaction:
    """The interaction of decentralized loops at an operating point (module docstring).

    Parameters
    ----------
    plant : Plant
        The plant; its linearization at the point is used (:meth:`Plant.linearize`).
    operating_point : mapping or tuple
        The states and inputs at a steady state, as :meth:`Plant.steady_state` returns them, or
        an ``(x, u)`` pair.
    loops : sequence of (str, str) or mapping
        The ``(output, input)`` pairs, or ``{output: input}``; each output and each input once.

    Returns
    -------
    Interaction

    Raises
    ------
    InteractionError
        For unknown or repeated names, a Jacobian that is not finite at the point, a singular
        gain matrix, or an integrating plant whose relative gains have no limit at 0.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> found = mc.interaction(plants.cstr(), plants.cstr_operating_point(), [("c", "Tc"), ("h", "F")])
    >>> found.pairing_suggestion
    (('c', 'Tc'), ('h', 'F'))
    """
    pairs = tuple(loop_pairs(plant, loops, InteractionError))
    x, u = point_vectors(plant, operating_point, InteractionError)
    import control

    a, b, c = _square_linearization(plant, pairs, x, u)
    gain, rga, ni, omega = _low_frequency(plant, pairs, a, b, c)

    zeros = np.asarray(control.StateSpace(a, b, c, np.zeros((len(pairs), len(pairs)))).zeros(), dtype=complex)
    zeros = zeros[np.lexsort((zeros.imag, zeros.real))]
    suggestion, reason = _suggest_pairing(pairs, gain if gain is not None else _frequency_gain(a, b, c, omega), rga)
    return Interaction(pairs, gain, rga, ni, zeros, suggestion, reason, omega, (a, b, c))


def _square_linearization(plant, pairs, x, u) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, C)`` at the point, ``B`` the paired inputs' columns, ``C`` the paired outputs' rows."""
    from mfpc_casadi.core.plant import PlantError

    try:
        # the steady-state gain is only meaningful at a steady state: drifting points warn
        lin = plant.linearize(x, u)
    except PlantError as err:
        raise InteractionError(f"interaction of plant {plant.name!r}: {err}") from None
    a = np.asarray(lin.A, dtype=float)
    b = np.asarray(lin.B, dtype=float)[:, [plant.input_names.index(i) for _, i in pairs]]
    c = np.eye(a.shape[0])[[plant.state_names.index(o) for o, _ in pairs]]
    return a, b, c


def _low_frequency(plant, pairs, a, b, c):
    """``(gain, rga, NI, omega)``: at steady state, or the limits at ``omega -> 0`` of an
    integrating plant (module docstring)."""
    names = [f"{o}<-{i}" for o, i in pairs]
    s = np.linalg.svd(a, compute_uv=False)
    if not (s.size and s[-1] <= 1e-12 * max(s[0], 1.0)):
        gain = -c @ np.linalg.solve(a, b)
        _check_regular(gain, names, "steady-state gain matrix")
        return gain, _rga(gain).real, _niederlinski(gain), 0.0
    modes = np.abs(np.linalg.eigvals(a))
    moving = modes[modes > 1e-8 * max(modes.max(), 1.0)]
    omega = 1e-6 * (moving.min() if moving.size else 1.0)
    found = []
    for w in (omega, 10 * omega):
        g = _frequency_gain(a, b, c, w)
        _check_regular(g, names, f"gain matrix at omega = {w:.3g}")
        found.append((_rga(g), _niederlinski(g)))
    (rga, ni), (rga10, ni10) = found
    if not (np.allclose(rga, rga10, rtol=1e-4, atol=1e-4) and math.isclose(ni.real, ni10.real, rel_tol=1e-4,
                                                                            abs_tol=1e-4)):
        raise InteractionError(f"plant {plant.name!r} integrates at this point (A is singular) and the relative gains "
                               f"of {names} have no limit at omega -> 0 (an integrator that does not scale one "
                               f"output's row): use Interaction.rga_at(omega) of a stabilized plant, or pair by the "
                               f"loops' bandwidth")
    return None, rga.real, float(ni.real), float(omega)


def _frequency_gain(a, b, c, omega: float) -> np.ndarray:
    return c @ np.linalg.solve(1j * omega * np.eye(a.shape[0]) - a, b)


def _check_regular(gain: np.ndarray, names, what: str) -> None:
    if np.linalg.matrix_rank(gain, tol=1e-12 * max(np.abs(gain).max(), 1e-300)) < len(names):
        raise InteractionError(f"the {what} of {names} is singular ({np.array2string(gain, precision=4)}): these "
                               f"inputs cannot set these outputs independently; control fewer outputs or choose "
                               f"other inputs")


def _rga(g: np.ndarray) -> np.ndarray:
    return g * np.linalg.inv(g).T


def _niederlinski(g: np.ndarray):
    """``det G / prod g_ii`` (complex for a complex ``G``)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        value = np.linalg.det(g) / np.prod(np.diag(g))
    return float(value) if np.isrealobj(g) else complex(value)


def _suggest_pairing(pairs, gain: np.ndarray, rga: np.ndarray):
    """The permutation of inputs with every diagonal relative gain > 0, ``NI > 0`` and the least
    ``sum |lambda - 1|``."""
    n = len(pairs)
    if n > MAX_PAIRING_LOOPS:
        return None, f"not searched: {n} loops (more than {MAX_PAIRING_LOOPS}, {math.factorial(n)} pairings)"
    best = None
    for perm in itertools.permutations(range(n)):
        lam = rga[np.arange(n), perm]
        ni = complex(_niederlinski(gain[:, perm])).real
        if np.all(lam > 0) and (n == 1 or ni > 0):
            score = float(np.abs(lam - 1).sum())
            if best is None or score < best[0] - 1e-12:
                best = (score, perm, lam, ni)
    if best is None:
        return None, "no pairing has every relative gain > 0 and a positive Niederlinski index"
    _, perm, lam, ni = best
    suggestion = tuple((pairs[i][0], pairs[j][1]) for i, j in enumerate(perm))
    same = " (the given one)" if suggestion == tuple(pairs) else ""
    return suggestion, (f"relative gains {', '.join(f'{v:.3g}' for v in lam)}, Niederlinski index {ni:.3g}: "
                        f"the positive ones closest to 1{same}")


def format_complex(z) -> str:
    """A zero or pole as text, 4 significant digits: ``0.01276``, ``-0.05+0.2j``."""
    z = complex(z)
    return f"{z.real:.4g}" if z.imag == 0 else f"{z.real:.4g}{z.imag:+.4g}j"


def study_interaction(plant, controllers, scenarios) -> tuple[str, str | None]:
    """The interaction summary of a study's decentralized controllers of several loops with
    integral action (model-free: iP, MFPC; PI), and the :class:`CouplingWarning` text when a
    pairing has ``lambda <= 0`` or ``NI < 0`` (else None).

    The point is the first scenario's initial state and input that is a steady state of
    ``plant`` (the relative gains are steady-state figures); the summary says when there is
    none.

    Parameters
    ----------
    plant : Plant
        The controllers' model.
    controllers : mapping of str to Controller
        Name -> one controller its factory built (:func:`~mfpc_casadi.comparison.runner.compare` builds one
        per name before any run; a factory is not called again here).
    scenarios : mapping of str to Scenario
        The study's scenarios.

    Returns
    -------
    (str, str or None)
        The summary (empty when no such controller has several loops), the warning.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> text, warning = study_interaction(plants.two_tanks(), {"PI": mc.PI([mc.PILoop("h2", "u", 0.5, 20.0)])},
    ...                                   {"run": plants.two_tanks_scenario(duration=10.0)})
    >>> text, warning          # one loop: nothing to say
    ('', None)
    """
    from mfpc_casadi.controllers.model_free import ModelFreeController
    from mfpc_casadi.controllers.pi import PI
    from mfpc_casadi.core.plant import DRIFT_TOL

    groups: dict[tuple, list[str]] = {}
    for name, built in controllers.items():
        if isinstance(built, (ModelFreeController, PI)) and len(built.loops) > 1:
            groups.setdefault(tuple((lp.output, lp.input) for lp in built.loops), []).append(name)
    if not groups:
        return "", None
    point = None
    for label, sc in scenarios.items():
        x, u = plant.state_vector(sc.x0), plant.input_vector(sc.u0)
        if np.all(np.abs(plant.rhs(x, u)) <= DRIFT_TOL * np.maximum(1.0, np.abs(x))):
            point = label, (x, u)
            break
    lines, warned = [], []
    for pairs, names in groups.items():
        head = f"interaction of the loops {', '.join(f'{o}<-{i}' for o, i in pairs)} ({', '.join(names)})"
        if point is None:
            lines.append(f"{head}: not computed, no scenario starts at a steady state of plant {plant.name!r}")
            continue
        try:
            found = interaction(plant, point[1], pairs)
        except InteractionError as err:
            lines.append(f"{head}: not computed, {err}")
            continue
        lines += [f"{head} at the initial point of scenario {point[0]!r}:", found.table()]
        if found.problems:
            better = ("" if found.pairing_suggestion is None else
                      "; pair " + ", ".join(f"{o}<-{i}" for o, i in found.pairing_suggestion) + " instead")
            warned.append(f"{', '.join(names)} pair{'s' if len(names) == 1 else ''} "
                          f"{', '.join(f'{o}<-{i}' for o, i in pairs)} with {'; '.join(found.problems)}: with integral "
                          f"action in every loop (a PI's integral, a model-free loop's estimate of F) this "
                          f"pairing fails whatever the gains"
                          f"{better}, or use a model-based multivariable controller (NMPC, LinearMPC)")
    message = f"compare on {plant.name}: " + " | ".join(warned) if warned else None
    return "\n".join(lines), message
