"""Multi-stage (scenario-tree) robust NMPC: the OCP of :class:`~mfpc_casadi.NMPC` with ``uncertainty``.

The model's parameters ``theta`` (some of them) are uncertain, each known to be one of a few
values (``uncertainty={"dH": [0.8 dH, dH, 1.2 dH]}``), as in do-mpc's multi-stage MPC (Lucia,
Finkler & Engell 2013). Let ``c_1 .. c_M`` be every combination of the uncertain values
(``M = prod_i |values_i|``). Within the first ``R`` control periods (``robust_horizon``) the
parameters may take another combination at every period: the tree branches into ``M`` children
at stages ``0 .. R-1`` and then stays constant, so it has ``S = M**R`` scenarios (leaves), each a
sequence ``(c_(b_0), .., c_(b_(R-1)))``; scenario ``s`` uses ``theta_s(k) = c_(b_min(k, R-1))`` on
the control period ``k``. The OCP is::

    minimize    sum_s  w_s J(x^s, u^s; x_ref, u_ref)
    subject to  dx^s/dt = f(x^s, u^s + B_d d, theta_s(t)),   x^s(0) = x_hat       (each s)
                bounds on every x^s and u^s
                u^s_k = u^s'_k   when s and s' share the branches b_0 .. b_(k-1)   (k < R)

with ``J`` the nominal NMPC's cost (:class:`~mfpc_casadi.optimal_control.collocation.TrackingOCP`) and ``w_s``
the ``scenario_weights`` normalized to sum 1 (equal by default). The last line is
non-anticipativity: a move may only depend on what is known when it is applied. With ``R = 1``
only the first move is shared; it is the move applied. Each scenario is one copy of the
nominal collocation transcription (:class:`~mfpc_casadi.optimal_control.collocation.DirectCollocation`, its
parameters given per interval); all copies and the coupling constraints form one NLP, solved by
IPOPT with the NMPC's warm start (every copy shifted like the nominal plan) and fallback.

What the tree does not change: the EKF, the disturbance model and the steady-state targets use
the model's nominal parameters; the tree is in the OCP only. Every scenario starts from the
same estimate ``x_hat``, sees the same disturbance estimate ``d`` and tracks the same (nominal)
targets ``(x_s, u_s)``.

Offset-free tracking with a tree. At a closed-loop steady state the nominal EKF makes the
nominal model agree with the plant, so ``x_hat = x_s`` and the offset-free input is ``u_s``.
But ``x_s`` is not a steady state of a scenario ``theta != theta_nom`` under ``u_s``: its plan
drifts away from ``x_s`` and its cost pulls the shared first move off ``u_s``, a compromise
that the disturbance estimate cannot remove (it only shifts the nominal model). So the plain
tree (``scenario_offsets=False``) is not offset-free in general. ``scenario_offsets=True`` is
the remedy: each scenario's model is corrected by the constant that makes the nominal target a
steady state of it, ``f_s(x, u) - [f_s(x_s, u_s) - f_nom(x_s, u_s)]`` (per interval, from that
interval's target and the same disturbance estimate), the way the disturbance model corrects
the nominal one. Then ``u^s = u_s``, ``x^s = x_s`` is a zero-cost solution of every scenario, so
at steady state the shared first move is ``u_s`` and the loop is offset-free; the scenarios
still differ in their dynamics away from the target (gains, transients), which is what the
tree is for. The nominal scenario's correction is zero, so a one-scenario tree is the nominal
NMPC with or without it.

Measured (``benchmarks/bench_multistage.py``: the shipped CSTR NMPC, true dH 1.2 x the model's,
tree over 0.8 / 1 / 1.2 x dH): with the disturbance model, the corrected tree is offset-free
(final ``|e|`` c 3e-6, as the nominal NMPC) with an IAE on c of 0.133 against 0.137; the plain tree
ends 1.5e-3 off in c (IAE 0.148). Without the disturbance model (no offset-free claim, the
setting of do-mpc's state-feedback MPC) it is the other way round: the plain tree's compromise
leans towards the true plant and lowers the c IAE from 0.94 to 0.63 (do-mpc: 0.81 to 0.54),
while the correction, which anchors every scenario at the (wrong) nominal target, removes that
gain (0.95).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from mfpc_casadi.model_free.optimal import OptimalControlError
from mfpc_casadi.optimal_control.collocation import (CollocationNLP, CollocationOCP, DirectCollocation, OCPSolution,
                                                     TrackingOCP, shift_index_maps)


# ---------------------------------------------------------------------------- settings
def check_uncertainty(uncertainty, robust_horizon, scenario_weights, n_horizon: int, error: type[ValueError]):
    """The ``uncertainty``, ``robust_horizon`` and ``scenario_weights`` settings, checked and normalized.

    Parameters
    ----------
    uncertainty : mapping of str to sequence of float, or None
        The values each uncertain parameter may take.
    robust_horizon : int
        Stages at which the tree branches (1 .. ``n_horizon``).
    scenario_weights : sequence of float or None
        One positive weight per scenario, or None (equal weights).
    n_horizon : int
        The MPC's horizon in control periods.
    error : type
        The exception raised on a bad value.

    Returns
    -------
    tuple
        ``(uncertainty as {name: tuple of float} or None, robust_horizon, weights as a tuple or None)``.

    Examples
    --------
    >>> check_uncertainty({"dH": [-4e4, -5e4]}, 1, None, 10, ValueError)
    ({'dH': (-40000.0, -50000.0)}, 1, None)
    """
    R = robust_horizon
    if isinstance(R, bool) or not isinstance(R, (int, np.integer)) or not 1 <= R <= n_horizon:
        raise error(f"robust_horizon must be a whole number of stages in 1..n_horizon ({n_horizon}), got {R!r}")
    if uncertainty is None:
        if scenario_weights is not None:
            raise error("scenario_weights need an uncertainty (the scenarios they weigh); set uncertainty or drop them")
        return None, int(R), None
    if not isinstance(uncertainty, Mapping) or not uncertainty:
        raise error(f"uncertainty must map parameter names to lists of values, e.g. {{'dH': [-4e4, -6e4]}}; "
                    f"got {uncertainty!r}")
    clean = {}
    for name, values in uncertainty.items():
        try:
            vals = tuple(float(v) for v in np.atleast_1d(np.asarray(values, dtype=float)))
        except (TypeError, ValueError):
            raise error(f"uncertainty[{name!r}] must be a list of numbers, got {values!r}") from None
        if not vals or not all(math.isfinite(v) for v in vals):
            raise error(f"uncertainty[{name!r}] must hold at least one finite value, got {values!r}")
        clean[str(name)] = vals
    n_scenarios = math.prod(len(v) for v in clean.values()) ** int(R)
    if scenario_weights is None:
        return clean, int(R), None
    w = np.asarray(scenario_weights, dtype=float).ravel()
    if w.size != n_scenarios or not np.all(np.isfinite(w)) or not np.all(w > 0):
        raise error(f"scenario_weights must be {n_scenarios} positive numbers (one per scenario: "
                    f"{' x '.join(str(len(v)) for v in clean.values())} values to the power robust_horizon {R}), "
                    f"got {list(scenario_weights)!r}")
    return clean, int(R), tuple(float(v) for v in w)


# ---------------------------------------------------------------------------- the tree
@dataclass(frozen=True)
class ScenarioTree:
    """The scenarios of a multi-stage OCP: branches fully expanded up to the robust horizon.

    Attributes
    ----------
    names : tuple of str
        The uncertain parameters.
    combinations : numpy.ndarray
        ``(M, len(names))``: every combination of their values (a branch of each branching stage).
    robust_horizon : int
        ``R``: the stages that branch.
    branches : numpy.ndarray
        ``(S, R)``: scenario ``s`` takes combination ``branches[s, k]`` at stage ``k < R``, then
        keeps ``branches[s, R - 1]``.
    weights : numpy.ndarray
        ``(S,)``, summing to 1.

    Examples
    --------
    >>> tree = scenario_tree({"a": (1.0, 2.0)}, robust_horizon=2)
    >>> tree.n_scenarios, tree.shared_groups(1)
    (4, [[0, 1], [2, 3]])
    >>> tree.values(3, stage=5).tolist()          # scenario 3: a = 2 at stage 0, then 2 for ever
    [2.0]
    """

    names: tuple[str, ...]
    combinations: np.ndarray
    robust_horizon: int
    branches: np.ndarray
    weights: np.ndarray

    @property
    def n_scenarios(self) -> int:
        """``S = M ** R``."""
        return int(self.branches.shape[0])

    def values(self, scenario: int, stage: int) -> np.ndarray:
        """The uncertain parameters' values of ``scenario`` at control period ``stage``.

        Parameters
        ----------
        scenario : int
            Scenario index.
        stage : int
            Control period (0 = the first).
        """
        return self.combinations[self.branches[scenario, min(stage, self.robust_horizon - 1)]]

    def shared_groups(self, stage: int) -> list[list[int]]:
        """The scenarios that must apply the same move at ``stage``: those with the same branches before it.

        Parameters
        ----------
        stage : int
            Control period; from ``R`` on every scenario is alone.
        """
        if stage >= self.robust_horizon:
            return [[s] for s in range(self.n_scenarios)]
        groups: dict[tuple, list[int]] = {}
        for s in range(self.n_scenarios):
            groups.setdefault(tuple(self.branches[s, :stage]), []).append(s)
        return list(groups.values())


def scenario_tree(uncertainty: Mapping[str, Sequence[float]], robust_horizon: int = 1,
                  weights: Sequence[float] | None = None) -> ScenarioTree:
    """The :class:`ScenarioTree` of checked settings (see :func:`check_uncertainty`).

    Parameters
    ----------
    uncertainty : mapping of str to sequence of float
        The values of each uncertain parameter.
    robust_horizon : int
        Branching stages. Default: 1.
    weights : sequence of float, optional
        One per scenario (normalized to sum 1); default equal.
    """
    names = tuple(uncertainty)
    combos = np.array(list(itertools.product(*(uncertainty[n] for n in names))), dtype=float)
    branches = np.array(list(itertools.product(range(len(combos)), repeat=int(robust_horizon))), dtype=int)
    w = np.ones(len(branches)) if weights is None else np.asarray(weights, dtype=float)
    return ScenarioTree(names=names, combinations=combos.reshape(len(combos), len(names)),
                        robust_horizon=int(robust_horizon), branches=branches.reshape(len(branches), -1),
                        weights=w / w.sum())


# ---------------------------------------------------------------------------- the OCP
@dataclass
class MultiStageSolution(OCPSolution):
    """One solve of a :class:`MultiStageOCP`: :class:`~mfpc_casadi.optimal_control.collocation.OCPSolution` of its
    representative scenario (the one nearest the nominal parameters; its first move is every
    scenario's), with every scenario's plan.

    Attributes
    ----------
    success, status, iterations, cost, solve_time, warm, t_mesh, x_nodes, x_final, u_values, w, lam_g, lam_x, ocp
        As in :class:`~mfpc_casadi.optimal_control.collocation.OCPSolution`: the whole NLP's status, cost,
        primal and dual vectors; the states and inputs of the representative scenario.
    scenario_u_values : numpy.ndarray
        ``(S, n_moves, nu)``: the inputs of each scenario.
    scenario_x_nodes : numpy.ndarray
        ``(S, n_intervals, degree + 1, nx)``: the state nodes of each scenario.
    scenario_x_final : numpy.ndarray
        ``(S, nx)``: each scenario's state at the horizon.
    """

    scenario_u_values: np.ndarray | None = dataclasses.field(default=None, repr=False)
    scenario_x_nodes: np.ndarray | None = dataclasses.field(default=None, repr=False)
    scenario_x_final: np.ndarray | None = dataclasses.field(default=None, repr=False)


class MultiStageOCP(CollocationOCP):
    """The scenario-tree OCP (module docstring): one collocation transcription per scenario, one NLP.

    It is solved like a :class:`~mfpc_casadi.optimal_control.collocation.CollocationOCP` (same :meth:`~mfpc_casadi.optimal_control.collocation.CollocationOCP.solve`
    arguments: ``p`` holds the *nominal* parameters, the tree replaces the uncertain ones), so
    the NMPC uses either the same way. The solution is the representative scenario's (the
    scenario nearest the nominal values), with every scenario's plan attached
    (:class:`MultiStageSolution`).

    Parameters
    ----------
    dynamics : casadi.Function
        ``f(x, u, p) -> dx/dt`` of the nominal OCP.
    tree : ScenarioTree
        The scenarios.
    uncertain_index : sequence of int
        Where each of ``tree.names`` is in ``p``.
    nominal : sequence of float
        Their nominal values (to pick the representative scenario).
    horizon : float
        ``H``.
    n_intervals : int
        Mesh intervals.
    degree, scheme, intervals_per_input
        The collocation (:class:`~mfpc_casadi.optimal_control.collocation.DirectCollocation`); the inputs are
        held per ``intervals_per_input`` intervals, one stage of the tree.
    state_bounds, input_bounds, Q, R, rate_weight, terminal_weight
        As in :class:`~mfpc_casadi.optimal_control.collocation.TrackingOCP`, for every scenario.
    scenario_offsets : bool
        Correct each scenario's model so that the nominal target is its steady state (module
        docstring). Default: False.
    solver_options : mapping, optional
        ``nlpsol`` options (IPOPT: the tree is one NLP).

    Examples
    --------
    >>> x, u, p = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("p")
    >>> f = ca.Function("f", [x, u, p], [-p * x + u])
    >>> ocp = MultiStageOCP(f, scenario_tree({"p": (0.5, 2.0)}), [0], [1.0], horizon=2.0, n_intervals=4, Q=1.0, R=0.1)
    >>> sol = ocp.solve(x0=[1.0], p=[1.0])
    >>> sol.success, sol.scenario_u_values.shape
    (True, (2, 4, 1))
    >>> bool(np.allclose(*sol.scenario_u_values[:, 0]))      # the first move is shared
    True
    """

    def __init__(self, dynamics: ca.Function, tree: ScenarioTree, uncertain_index: Sequence[int],
                 nominal: Sequence[float], horizon: float, n_intervals: int, degree: int = 3, scheme: str = "radau",
                 intervals_per_input: int = 1, state_bounds=None, input_bounds=None, Q=None, R=None,
                 rate_weight=None, terminal_weight=None, scenario_offsets: bool = False,
                 solver_options: Mapping | None = None):
        self.tree, self.scenario_offsets = tree, bool(scenario_offsets)
        self.uncertain_index = tuple(int(i) for i in uncertain_index)
        nominal = np.asarray(nominal, dtype=float).reshape(-1)
        n_p, nx = dynamics.size1_in(2), dynamics.size1_in(0)
        if not (len(self.uncertain_index) == nominal.size == len(tree.names)):
            raise OptimalControlError(
                f"the tree has {len(tree.names)} uncertain parameters {list(tree.names)}: give as many indices into p "
                f"(got {list(self.uncertain_index)}) and nominal values (got {nominal.tolist()})")
        if not all(0 <= i < n_p for i in self.uncertain_index):
            raise OptimalControlError(f"uncertain_index {list(self.uncertain_index)} out of range 0..{n_p - 1} "
                                      f"(the dynamics' p has {n_p} entries)")
        spread = [np.abs(tree.values(s, k) - nominal) / np.maximum(np.abs(nominal), 1e-300)
                  for s in range(tree.n_scenarios) for k in range(tree.robust_horizon)]
        self.representative = int(np.argmin(np.reshape(np.sum(spread, axis=1), (tree.n_scenarios, -1)).sum(axis=1)))
        # the scenario model: f(x, u, p) - c, with c (per interval) the correction of scenario_offsets
        xs, us, pc = ca.SX.sym("x", nx), ca.SX.sym("u", dynamics.size1_in(1)), ca.SX.sym("pc", n_p + nx)
        self._nominal_dynamics = dynamics
        shifted = ca.Function("scenario_model", [xs, us, pc], [dynamics(xs, us, pc[:n_p]) - pc[n_p:]])
        problem = TrackingOCP(shifted, horizon, Q=Q, R=R, rate_weight=rate_weight, terminal_weight=terminal_weight,
                             state_bounds=state_bounds, input_bounds=input_bounds)
        method = DirectCollocation(n_intervals, degree, scheme, "piecewise_constant", intervals_per_input,
                                   interval_parameters=True)
        self._build(problem, method, solver_options)
        self.n_p = n_p  # solve() takes the nominal parameters, not the per-interval ones

    @property
    def n_scenarios(self) -> int:
        """Scenarios of the tree."""
        return self.tree.n_scenarios

    def _scenario_parameters(self, s: int, p, xref, uref, N: int, ipi: int):
        """``(n_p + nx, N)``: scenario ``s``'s parameters and model correction on each interval."""
        f, n_p = self._nominal_dynamics, self._nominal_dynamics.size1_in(2)
        cols = []
        for k in range(N):
            entries = [p[i] for i in range(n_p)]
            for j, i in enumerate(self.uncertain_index):
                entries[i] = float(self.tree.values(s, k // ipi)[j])
            pk = ca.vertcat(*entries)
            xr, ur = xref[:, k], uref[:, k]
            c = f(xr, ur, pk) - f(xr, ur, p) if self.scenario_offsets else ca.SX.zeros(xr.numel())
            cols.append(ca.vertcat(pk, c))
        return ca.horzcat(*cols)

    def _transcribe(self, problem: TrackingOCP, method: DirectCollocation) -> CollocationNLP:
        one = self.scenario_nlp = method.transcribe(problem)
        N, ipi, nx, nu = method.n_intervals, method.intervals_per_input, problem.nx, problem.nu
        n_p = problem.n_p - nx
        shared = {"x0": ca.SX.sym("x0", nx), "p": ca.SX.sym("p", n_p), "xref": ca.SX.sym("xref", nx, N),
                  "uref": ca.SX.sym("uref", nu, N), "xT": ca.SX.sym("xrefT", nx), "uprev": ca.SX.sym("uprev", nu)}
        scenario = ca.Function("scenario", [one.nlp["x"], one.nlp["p"]], [one.nlp["f"], one.nlp["g"]])
        W, J, g = [], 0, []
        for s in range(self.n_scenarios):
            P = self._scenario_parameters(s, shared["p"], shared["xref"], shared["uref"], N, ipi)
            W.append(ca.SX.sym(f"w{s}", one.n_w))
            fs, gs = scenario(W[-1], ca.vertcat(shared["x0"], ca.vec(P), ca.vec(shared["xref"]),
                                                 ca.vec(shared["uref"]), shared["xT"], shared["uprev"]))
            J, g = J + float(self.tree.weights[s]) * fs, g + [gs]
        for m in range(min(self.tree.robust_horizon, one.n_moves)):  # non-anticipativity
            for group in self.tree.shared_groups(m):
                g += [W[s][list(one.idx_u[m])] - W[group[0]][list(one.idx_u[m])] for s in group[1:]]
        sizes = [nx, n_p, nx * N, nu * N, nx, nu]
        offsets = np.cumsum([0] + sizes)
        keys = ("x0", "p", "xref", "uref", "xT", "uprev")
        rw, rg = self.representative * one.n_w, self.representative * one.n_g
        S = self.n_scenarios
        return CollocationNLP(
            nlp={"x": ca.vertcat(*W), "p": ca.vertcat(*(ca.vec(shared[k]) for k in keys)), "f": J, "g": ca.vertcat(*g)},
            lbw=np.tile(one.lbw, S), ubw=np.tile(one.ubw, S), idx_x=one.idx_x + rw, idx_xN=one.idx_xN + rw,
            idx_u=one.idx_u + rw, idx_g=one.idx_g + rg,
            p_slices=dict(zip(keys, (slice(a, b) for a, b in zip(offsets[:-1], offsets[1:])))),
            n_params=int(offsets[-1]), n_w=S * one.n_w, n_g=int(sum(gi.numel() for gi in g)), n_moves=one.n_moves,
            mesh=one.mesh)

    def _every_copy(self, idx: np.ndarray) -> np.ndarray:
        """``idx`` (into one scenario's variables) for every scenario: shape ``(S, *idx.shape)``."""
        one = self.scenario_nlp
        return idx[None] + one.n_w * np.arange(self.n_scenarios).reshape((-1,) + (1,) * idx.ndim)

    def _guess_indices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        one = self.scenario_nlp  # a flat guess sets every scenario's copy
        return self._every_copy(one.idx_x), self._every_copy(one.idx_xN), self._every_copy(one.idx_u)

    def shift_maps(self, shift: int) -> tuple[np.ndarray, np.ndarray]:
        """Every scenario's copy shifted like the nominal plan; the coupling constraints' multipliers kept.

        Parameters
        ----------
        shift : int
            Mesh intervals to move.
        """
        s = int(shift)
        if s not in self._shift_cache:
            one, S = self.scenario_nlp, self.n_scenarios
            w1, g1 = shift_index_maps(one, self.method, s)
            self._shift_cache[s] = (np.concatenate([w1 + k * one.n_w for k in range(S)]),
                                    np.concatenate([g1 + k * one.n_g for k in range(S)]
                                                   + [np.arange(S * one.n_g, self.nlp.n_g)]))
        return self._shift_cache[s]

    def _initial_nodes(self) -> np.ndarray:
        """``(S, nx)``: every scenario's initial state node (each is pinned to the estimate)."""
        return self._every_copy(self.scenario_nlp.idx_x[0, 0])

    def _solution(self, out, stats, elapsed: float, warm: bool) -> MultiStageSolution:
        base = super()._solution(out, stats, elapsed, warm)
        one = self.scenario_nlp
        W = base.w.reshape(self.n_scenarios, one.n_w)
        return MultiStageSolution(
            **{f.name: getattr(base, f.name) for f in dataclasses.fields(OCPSolution)},
            scenario_u_values=W[:, one.idx_u], scenario_x_nodes=W[:, one.idx_x], scenario_x_final=W[:, one.idx_xN])

    def __repr__(self) -> str:
        return (f"MultiStageOCP({self.n_scenarios} scenarios over {list(self.tree.names)}, robust_horizon "
                f"{self.tree.robust_horizon}, nx={self.nx}, nu={self.nu}, n_intervals={self.n_intervals})")
