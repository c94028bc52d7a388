"""Nonlinear MPC by direct collocation (CasADi + IPOPT), offset-free with a disturbance model.

At every control instant the controller
1. has an estimate of the state and of integrating disturbances from an extended Kalman filter
   on the augmented model, run at every measurement sample;
2. computes steady-state targets ``(x_s, u_s)`` for the previewed set-points and the current
   disturbance estimate (a Newton rootfinder on ``f(x_s, u_s + d) = 0``, controlled outputs at
   their set-points);
3. solves the collocation OCP (:class:`~mfpc_casadi.collocation.CollocationOCP`, built once at
   reset) as a parametric NLP, warm-started with the previous solution shifted by one control
   period, primal *and* dual, with IPOPT's ``warm_start_init_point``;
4. applies the first input. When IPOPT fails (any status other than solved / solved to an
   acceptable level) it applies the **previous successful plan, shifted** to the current time
   (or holds the applied input when there is none), and says so in ``signals`` and
   ``solver_log``; it never applies the input of a failed solve.

Offset-free tracking (Pannocchia & Rawlings 2003): constant disturbances added to some inputs
(``f(x, u + d_u)``) and to some measured outputs (``y = x_y + d_y``), ``n_d = n_y`` in total,
estimated with the states. At a closed-loop steady state the innovation vanishes, so the
measured outputs equal the model's and hence the set-points. Without the disturbance model a
plant-model mismatch (the CSTR's unmeasured inlet-flow step) leaves an offset.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from .. import signals
from ..collocation import IPOPT_STATUS_CODES, CollocationOCP, OCPSolution
from ..optimal import OptimalControlError
from .base import ControlSetup, Controller, ControllerError, Observation
from .mpc_common import TargetMonitor, target_violation, weight_matrix


class NMPCError(ControllerError):
    """An NMPC setting does not fit the plant, the scenario or itself."""


@dataclass(frozen=True)
class NMPCSettings:
    """Settings of :class:`NMPC` (time in the plant's unit; weights on deviations squared)."""

    #: Prediction horizon in control periods (an integer >= 1).
    horizon: int = 20
    #: Weight of the output tracking errors: scalar, one per measured output, or a matrix
    #: ``(n_outputs, n_outputs)``; outputs without a set-point are not weighted.
    Q: float | Sequence[float] | np.ndarray = 1.0
    #: Weight of the input's deviation from its steady-state target: scalar, per input or matrix.
    R: float | Sequence[float] | np.ndarray = 0.0
    #: Optional weight of input moves ``u_j - u_{j-1}`` (per control period), same shapes as R.
    input_rate_weight: float | Sequence[float] | np.ndarray | None = None
    #: Optional terminal weight on ``x(H) - x_s`` (scalar, per state or matrix).
    terminal_weight: float | Sequence[float] | np.ndarray | None = None
    #: Use the scenario's future set-points over the horizon (False: the current one throughout,
    #: like the model-free controllers, which see only the present set-point).
    preview: bool = True
    #: Collocation scheme, ``"radau"`` or ``"legendre"``.
    scheme: str = "radau"
    #: Collocation points per mesh interval.
    degree: int = 3
    #: Mesh intervals per control period (the input is held over a control period).
    intervals_per_period: int = 1
    #: Estimate integrating disturbances and aim at disturbance-aware targets (no offset).
    offset_free: bool = True
    #: Inputs with an additive disturbance ``f(x, u + d)``; None: chosen automatically.
    input_disturbances: Sequence[str] | None = None
    #: Measured outputs with an additive disturbance ``y = x + d``; None: chosen automatically.
    output_disturbances: Sequence[str] | None = None
    #: EKF process-noise standard deviation of each state per sample (scalar or per state).
    process_noise_std: float | Sequence[float] = 1e-3
    #: EKF random-walk standard deviation of each disturbance per sample (scalar or per disturbance).
    disturbance_noise_std: float | Sequence[float] = 1e-3
    #: EKF measurement-noise standard deviation (scalar or per output).
    measurement_noise_std: float | Sequence[float] = 1e-2
    #: EKF initial standard deviation of the state and of the disturbances.
    initial_std: float = 1e-2
    #: Tighter input bounds than the plant's, ``{name: (lower, upper)}``.
    input_bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    #: Tighter state bounds than the plant's, ``{name: (lower, upper)}``.
    state_bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    #: Warm-start each solve from the previous one: True (shifted primal and dual values, IPOPT's
    #: ``warm_start_init_point``), ``"primal"`` (shifted primal values only, as a plain initial
    #: guess; for comparison) or False (a flat guess at the current estimate).
    warm_start: bool | str = True
    #: Extra ``nlpsol`` options, e.g. ``{"ipopt.max_iter": 50}``.
    solver_options: Mapping = field(default_factory=dict)

    def __post_init__(self):
        if not (isinstance(self.horizon, (int, np.integer)) and self.horizon >= 1):
            raise NMPCError(
                f"horizon must be a whole number of control periods >= 1, got {self.horizon!r} "
                "(a horizon shorter than one control period cannot hold a single input)")
        if not (isinstance(self.intervals_per_period, (int, np.integer)) and self.intervals_per_period >= 1):
            raise NMPCError(f"intervals_per_period must be an integer >= 1, got {self.intervals_per_period!r}")
        if self.scheme not in ("radau", "legendre"):
            raise NMPCError(f"unknown collocation scheme {self.scheme!r}; use 'radau' or 'legendre'")
        if not (isinstance(self.degree, (int, np.integer)) and 1 <= self.degree <= 9):
            raise NMPCError(f"collocation degree must be an integer in 1..9, got {self.degree!r}")
        if self.warm_start not in (True, False, "primal"):
            raise NMPCError(f"warm_start must be True, False or 'primal', got {self.warm_start!r}")
        if not self.initial_std > 0:
            raise NMPCError(f"initial_std must be positive, got {self.initial_std}")


def _std_vector(name: str, value, n: int) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (n,)) if np.ndim(value) == 0 else np.asarray(value, dtype=float)
    if arr.shape != (n,):
        raise NMPCError(f"{name} needs {n} values, got {np.shape(value)}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise NMPCError(f"{name} must be finite and >= 0, got {arr.tolist()}")
    return arr.astype(float)


def _weight(name: str, value, n: int, allow_none: bool = False) -> np.ndarray | None:
    return weight_matrix(name, value, n, allow_none=allow_none, error=NMPCError)


def detectable_at_zero(A: np.ndarray, Bd: np.ndarray, C: np.ndarray, Cd: np.ndarray) -> bool:
    """Whether integrating disturbances are detectable: ``rank [[A, Bd], [C, Cd]] = nx + nd``.

    The Hautus test at ``s = 0`` of the augmented continuous-time model (Pannocchia & Rawlings
    2003, Lemma 1); ``A`` itself is assumed detectable.
    """
    M = np.block([[A, Bd], [C, Cd]])
    return np.linalg.matrix_rank(M, tol=1e-9 * max(1.0, np.abs(M).max())) == M.shape[1]


def choose_disturbances(A: np.ndarray, B: np.ndarray, out_idx: Sequence[int]) -> tuple[list[int], list[int]]:
    """Input disturbances on the first ``min(nu, ny)`` inputs, then output disturbances
    (in output order) kept only while the augmented model stays detectable, until ``nd = ny``."""
    nx, nu = B.shape
    ny = len(out_idx)
    C = np.zeros((ny, nx))
    C[np.arange(ny), list(out_idx)] = 1.0
    inputs, outputs = [], []
    for j in range(min(nu, ny)):
        trial = inputs + [j]
        if detectable_at_zero(A, B[:, trial], C, np.zeros((ny, len(trial)))):
            inputs = trial
    for i in range(ny):
        if len(inputs) + len(outputs) == ny:
            break
        trial = outputs + [i]
        Bd = np.hstack([B[:, inputs], np.zeros((nx, len(trial)))])
        Cd = np.hstack([np.zeros((ny, len(inputs))), np.eye(ny)[:, trial]])
        if detectable_at_zero(A, Bd, C, Cd):
            outputs = trial
    return inputs, outputs


class NMPC(Controller):
    """Nonlinear MPC on the full model, by direct collocation and IPOPT.

    Parameters
    ----------
    settings : NMPCSettings, optional
    **overrides
        Fields of :class:`NMPCSettings` (``NMPC(horizon=20, Q=[1, 0, 1])``).

    The model is ``setup.model`` (the nominal plant handed over at reset); its input bounds and
    state bounds are constraints of the OCP. After a run, ``solver_log`` lists every solve
    (time, status, iterations, success, whether the fallback was applied) and ``signals`` hold
    ``solver_status`` (IPOPT's numeric code, 0 = solved), ``solver_iterations``,
    ``solver_success``, ``fallback`` and ``target_success`` at control instants (NaN between),
    plus the estimates ``<state>_hat`` and ``d_<input>``/``d_<output>``, ``estimator_ok`` and the
    targets ``<input>_target``.

    Fallback on a failed solve (IPOPT status other than solved / acceptable, or an exception):
    the move planned for now by the last successful solve; once that plan is used up (after
    ``horizon`` failures in a row), the input applied last is held.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi import plants
    >>> nmpc = mc.NMPC(horizon=10, Q=[1e4, 0, 1e4], R=[1e-2, 1e2])
    >>> res = mc.simulate(plants.cstr(), nmpc, plants.cstr_scenario(duration=3.0))
    """

    name = "NMPC"
    knowledge = "full model"

    def __init__(self, settings: NMPCSettings | None = None, **overrides):
        super().__init__()
        base = settings if settings is not None else NMPCSettings()
        try:
            self.settings = dataclasses.replace(base, **overrides) if overrides else base
        except TypeError as err:
            raise NMPCError(f"unknown NMPC setting: {err}") from None
        self.ocp: CollocationOCP | None = None
        self.solver_log: list[dict] = []
        self._last_good: OCPSolution | None = None

    # ---------------------------------------------------------------- reset
    def _reset(self, setup: ControlSetup) -> None:
        s = self.settings
        model = setup.model
        nx, nu, ny = len(model.state_names), len(model.input_names), len(model.output_names)
        self._nx, self._nu, self._ny = nx, nu, ny
        out_idx = np.array(model.output_indices)
        self._out_idx = out_idx
        m = int(s.intervals_per_period)
        period = setup.control_period
        self._m = m
        self._period = period
        N = int(s.horizon) * m
        self._N = N

        # ---- bounds (the plant's, tightened by the settings)
        x_lo, x_hi = model.bounds_array("state")
        u_lo, u_hi = np.array(setup.input_lower, dtype=float), np.array(setup.input_upper, dtype=float)
        for kind, extra, names, lo, hi in (("input", s.input_bounds, model.input_names, u_lo, u_hi),
                                           ("state", s.state_bounds, model.state_names, x_lo, x_hi)):
            for var, (a, b) in dict(extra).items():
                if var not in names:
                    raise NMPCError(f"bound given for unknown {kind} {var!r}; {kind}s: {list(names)}")
                i = names.index(var)
                lo[i], hi[i] = max(lo[i], float(a)), min(hi[i], float(b))
            bad = [names[i] for i in range(len(names)) if lo[i] > hi[i]]
            if bad:
                raise NMPCError(f"infeasible {kind} bounds for {bad}: lower {lo[[names.index(b) for b in bad]].tolist()} "
                                f"> upper {hi[[names.index(b) for b in bad]].tolist()}")
        self._u_lo, self._u_hi = u_lo, u_hi
        self._x_lo, self._x_hi = x_lo, x_hi

        # ---- which outputs are controlled: those with a set-point in the first horizon
        preview = np.atleast_2d(setup.setpoint_preview(np.linspace(0.0, N * period / m, N + 1)))
        controlled = np.all(np.isfinite(preview), axis=0)
        if not controlled.any():
            raise NMPCError("no measured output has a set-point; NMPC has nothing to track")
        self._controlled = np.nonzero(controlled)[0]
        n_ctrl = self._controlled.size
        if n_ctrl != nu:
            raise NMPCError(
                f"the steady-state target needs as many controlled outputs as inputs: {n_ctrl} outputs "
                f"{[model.output_names[i] for i in self._controlled]} with set-points for {nu} inputs "
                f"{list(model.input_names)}")

        # ---- weights
        Qy = _weight("Q", s.Q, ny)
        Qy = Qy * np.outer(controlled, controlled)  # outputs without a set-point are not weighted
        C = np.zeros((ny, nx))
        C[np.arange(ny), out_idx] = 1.0
        Qx = C.T @ Qy @ C
        R = _weight("R", s.R, nu)
        S = _weight("input_rate_weight", s.input_rate_weight, nu, allow_none=True)
        P = _weight("terminal_weight", s.terminal_weight, nx, allow_none=True)

        # ---- disturbance model
        x0 = np.asarray(setup.x0, dtype=float)
        u0 = np.asarray(setup.u0, dtype=float)
        p_nom = model.param_vector()
        self._p = p_nom
        A, B = model.jacobians(x0, u0)
        if s.offset_free:
            if s.input_disturbances is None and s.output_disturbances is None:
                din, dout = choose_disturbances(A, B, out_idx)
            else:
                din = [model.input_names.index(self._known(n, model.input_names, "input"))
                       for n in (s.input_disturbances or ())]
                dout = [model.output_names.index(self._known(n, model.output_names, "output"))
                        for n in (s.output_disturbances or ())]
        else:
            din, dout = [], []
        nd = len(din) + len(dout)
        Bd_u = np.zeros((nu, nd))  # disturbance -> input channel
        Bd_u[din, np.arange(len(din))] = 1.0
        Cd = np.zeros((ny, nd))
        Cd[dout, len(din) + np.arange(len(dout))] = 1.0
        if s.offset_free:
            if nd != ny:
                raise NMPCError(f"offset-free tracking needs n_d = n_y = {ny} disturbances, got {nd} "
                                f"(inputs {[model.input_names[j] for j in din]}, outputs {[model.output_names[i] for i in dout]})")
            if not detectable_at_zero(A, B @ Bd_u, C, Cd):
                raise NMPCError(
                    "the disturbance model is not detectable (rank [[A, Bd], [C, Cd]] < nx + nd) with input "
                    f"disturbances {[model.input_names[j] for j in din]} and output disturbances "
                    f"{[model.output_names[i] for i in dout]}; e.g. an output disturbance on an integrating state is not")
        self._nd, self._Bd_u, self._Cd = nd, Bd_u, Cd
        self.disturbance_names = [f"d_{model.input_names[j]}" for j in din] + [f"d_{model.output_names[i]}" for i in dout]

        # ---- the OCP: parameters (model parameters, input disturbances)
        xs, us = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
        pp = ca.SX.sym("p", p_nom.size + nd)
        p_model, dd = pp[:p_nom.size], pp[p_nom.size:]
        xdot = model.ode_function(xs, us + ca.DM(Bd_u) @ dd, p_model)
        f = ca.Function("nmpc_model", [xs, us, pp], [xdot])
        try:
            self.ocp = CollocationOCP(
                f, horizon=N * period / m, intervals=N, degree=s.degree, scheme=s.scheme,
                input_mode="piecewise_constant", intervals_per_input=m,
                state_bounds=(x_lo, x_hi), input_bounds=(u_lo, u_hi), Q=Qx, R=R, S=S, P=P,
                solver_options=s.solver_options)
        except OptimalControlError as err:
            raise NMPCError(str(err)) from None

        # ---- steady-state target: f(x_s, u_s + Bd d) = 0, y_ctrl(x_s) + Cd d = sp
        z = ca.SX.sym("z", nx + nu)
        tp = ca.SX.sym("tp", p_nom.size + nd + n_ctrl)
        res = ca.vertcat(
            model.ode_function(z[:nx], z[nx:] + ca.DM(Bd_u) @ tp[p_nom.size:p_nom.size + nd], tp[:p_nom.size]),
            ca.DM(C[self._controlled]) @ z[:nx] + ca.DM(Cd[self._controlled]) @ tp[p_nom.size:p_nom.size + nd]
            - tp[p_nom.size + nd:])
        self._target_residual = ca.Function("target_res", [z, tp], [res])
        self._target_solver = ca.rootfinder("nmpc_target", "newton", self._target_residual,
                                            {"error_on_fail": False, "abstol": 1e-12, "max_iter": 50})

        # ---- EKF on the augmented model over one measurement sample
        step = model.stepper(setup.sample_time)
        za = ca.SX.sym("za", nx + nd)
        ua = ca.SX.sym("ua", nu)
        xn = step(za[:nx], ua + ca.DM(Bd_u) @ za[nx:], ca.DM(p_nom))
        zn = ca.vertcat(xn, za[nx:])
        self._ekf_predict = ca.Function("ekf_predict", [za, ua], [zn, ca.jacobian(zn, za)])
        self._H = np.hstack([C, Cd])
        qw = _std_vector("process_noise_std", s.process_noise_std, nx)
        qd = _std_vector("disturbance_noise_std", s.disturbance_noise_std, nd) if nd else np.zeros(0)
        self._Qk = np.diag(np.concatenate([qw, qd]) ** 2)
        rv = _std_vector("measurement_noise_std", s.measurement_noise_std, ny)
        if np.any(rv == 0):
            raise NMPCError("measurement_noise_std must be > 0 for the Kalman filter")
        self._Rk = np.diag(rv**2)
        self._z = np.concatenate([x0, np.zeros(nd)])
        self._Pk = np.eye(nx + nd) * s.initial_std**2

        self._targets_guess = np.concatenate([x0, u0])
        self._last_good: OCPSolution | None = None
        self._periods_since_good = 0
        self.solver_log = []
        self._target_monitor = TargetMonitor(self.name)

    @property
    def plan(self) -> OCPSolution | None:
        """The last successful OCP solution (what the fallback shifts), or None."""
        return self._last_good

    @staticmethod
    def _known(name: str, names: Sequence[str], kind: str) -> str:
        if name not in names:
            raise NMPCError(f"disturbance on unknown {kind} {name!r}; {kind}s: {list(names)}")
        return name

    # ---------------------------------------------------------------- estimation
    def _ekf(self, obs: Observation) -> None:
        saved = (self._z.copy(), self._Pk.copy())
        try:
            self._ekf_update(obs)
        except np.linalg.LinAlgError:
            self._z = np.full_like(self._z, np.nan)
        if not (np.all(np.isfinite(self._z)) and np.all(np.isfinite(self._Pk))):
            # e.g. an infinite Jacobian (a sqrt outflow at an empty tank): keep the last estimate
            self._z, self._Pk = saved
            self.signals["estimator_ok"] = 0.0
        else:
            self.signals["estimator_ok"] = 1.0

    def _ekf_update(self, obs: Observation) -> None:
        if obs.k > 0:
            zn, F = self._ekf_predict(self._z, obs.u_applied)
            self._z = np.asarray(zn, dtype=float).ravel()
            F = np.asarray(F, dtype=float)
            self._Pk = F @ self._Pk @ F.T + self._Qk
        ok = np.isfinite(obs.y)
        if ok.any():
            H, Rk = self._H[ok], self._Rk[np.ix_(ok, ok)]
            innov = obs.y[ok] - H @ self._z
            Sm = H @ self._Pk @ H.T + Rk
            K = np.linalg.solve(Sm, H @ self._Pk).T
            self._z = self._z + K @ innov
            I_KH = np.eye(self._z.size) - K @ H
            self._Pk = I_KH @ self._Pk @ I_KH.T + K @ Rk @ K.T  # Joseph form: stays symmetric PSD

    def _target(self, sp_ctrl: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, bool, str]:
        """The steady-state target for ``sp_ctrl``; whether it is feasible, and why not.

        When the steady-state equations have no solution the last target is kept; a solution
        outside the bounds is used (the OCP's constraints keep the plan feasible, so the plant
        goes as near as it can) but is not a success either.
        """
        tp = np.concatenate([self._p, d, sp_ctrl])
        zs = np.asarray(self._target_solver(self._targets_guess, tp), dtype=float).ravel()
        resid = np.asarray(self._target_residual(zs, tp), dtype=float).ravel()
        if not (np.all(np.isfinite(zs)) and np.max(np.abs(resid)) < 1e-8):
            return self._targets_guess, False, (f"the steady-state equations have no solution for set-point(s) "
                                                f"{sp_ctrl.tolist()}; the last target is kept")
        self._targets_guess = zs
        model = self.setup.model
        why = target_violation(zs[:self._nx], zs[self._nx:], (self._x_lo, self._x_hi), (self._u_lo, self._u_hi),
                               [*model.state_names, *model.input_names])
        return zs, not why, (f"the target for set-point(s) {sp_ctrl.tolist()} has {why}, outside the bounds" if why else "")

    # ---------------------------------------------------------------- step
    def step(self, obs: Observation) -> np.ndarray | None:
        obs = self.screen(obs)  # an implausible measurement is a dropout for the EKF
        self._ekf(obs)
        model = self.setup.model
        nx, nd = self._nx, self._nd
        xhat, dhat = self._z[:nx], self._z[nx:]
        sig = self.signals
        for i, name in enumerate(model.state_names):
            sig[f"{name}_hat"] = float(xhat[i])
        for i, name in enumerate(self.disturbance_names):
            sig[name] = float(dhat[i])
        for name, count in zip(model.output_names, self.dropouts):
            sig[signals.missing(name)] = float(count)
        if not obs.control_instant:
            for key in (signals.SOLVER_STATUS, signals.SOLVER_ITERATIONS, *signals.SOLVER_HEALTH):
                sig[key] = math.nan
            return None

        # ---- previewed set-points per mesh interval (at its midpoint) and at the horizon's end
        N, h = self._N, self._period / self._m
        times = obs.t + np.concatenate([(np.arange(N) + 0.5) * h, [N * h]])
        if self.settings.preview:
            sp = np.array(np.atleast_2d(self.setup.setpoint_preview(times))[:, self._controlled], dtype=float)
        else:
            sp = np.tile(np.asarray(obs.setpoint, dtype=float)[self._controlled], (times.size, 1))
        for k in range(1, sp.shape[0]):
            # a set-point missing later in the preview: keep the previous one
            sp[k] = np.where(np.isfinite(sp[k]), sp[k], sp[k - 1])
        if not np.all(np.isfinite(sp[0])):
            raise NMPCError(f"no set-point for a controlled output at t = {obs.t:g}")
        targets = {}
        target_ok, why = True, ""
        for row in np.unique(sp, axis=0):
            zs, ok, reason = self._target(row, dhat)
            target_ok, why = target_ok and ok, why or reason
            targets[tuple(row)] = zs
        self._target_monitor.record(target_ok, obs.t, why, stacklevel=5)
        Z = np.array([targets[tuple(r)] for r in sp])
        x_ref, u_ref = Z[:N, :nx], Z[:N, nx:]
        x_ref_T = Z[N, :nx]
        p_ocp = np.concatenate([self._p, dhat])  # output disturbances have zero columns in the model
        warm = None
        shift = 0
        if self.settings.warm_start and self._last_good is not None:
            shift = self._m * (self._periods_since_good + 1)
            warm = self._last_good if shift < N else None
        try:
            if warm is None or self.settings.warm_start == "primal":
                guess = (self.ocp.initial_guess(xhat, obs.u_applied) if warm is None
                         else self.ocp.shifted_guess(warm, shift, xhat))
                sol = self.ocp.solve(xhat, p_ocp, x_ref, u_ref, x_ref_T, u_prev=obs.u_applied, guess=guess)
            else:
                sol = self.ocp.solve(xhat, p_ocp, x_ref, u_ref, x_ref_T, u_prev=obs.u_applied,
                                     warm_start=warm, shift=shift)
            status, code, iterations, success, warm_used, solve_time = (
                sol.status, sol.status_code, sol.iterations, sol.success, sol.warm, sol.solve_time)
        except (RuntimeError, OptimalControlError) as err:
            # CasADi raised (e.g. a NaN in a function evaluation): a failed solve like any other
            sol = None
            status, code, iterations, success, warm_used, solve_time = (
                f"exception: {err}".splitlines()[0][:200], IPOPT_STATUS_CODES["NonIpopt_Exception_Thrown"],
                -1, False, warm is not None, math.nan)
        fallback = not success
        if success:
            u = np.clip(sol.u_values[0], self._u_lo, self._u_hi)
            self._last_good, self._periods_since_good = sol, 0
        else:
            self._periods_since_good += 1
            if self._last_good is not None and self._periods_since_good < self.settings.horizon:
                # the previous successful plan, shifted to now
                u = np.clip(self._last_good.u_values[self._periods_since_good], self._u_lo, self._u_hi)
            else:
                u = np.clip(obs.u_applied, self._u_lo, self._u_hi)
                self._last_good = None
        sig.update({signals.SOLVER_STATUS: float(code), signals.SOLVER_ITERATIONS: float(iterations),
                    signals.SOLVER_SUCCESS: float(success), signals.FALLBACK: float(fallback),
                    signals.TARGET_SUCCESS: float(target_ok)})
        for j, name in enumerate(model.input_names):
            sig[f"{name}_target"] = float(u_ref[0, j])
        self.solver_log.append({"t": obs.t, "status": status, "iterations": iterations, "success": success,
                                "fallback": fallback, "warm": warm_used, "solve_time": solve_time})
        return u

    def __repr__(self) -> str:
        s = self.settings
        return (f"NMPC(horizon={s.horizon}, {s.scheme} degree {s.degree}, offset_free={s.offset_free})")
