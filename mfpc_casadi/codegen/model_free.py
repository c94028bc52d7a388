"""The C writers of the iP and the MFPC: per loop an FIR estimator and one line of arithmetic.

:class:`~mfpc_casadi.controllers.ip.IntelligentP` moves at each control instant by
:func:`~mfpc_casadi.controllers.model_free.ip_law`, ``u = -(F + K e) / alpha`` (order 2: ``-(F + K_P e +
K_D dy_est/dt) / alpha``); :class:`~mfpc_casadi.controllers.mfpc.MFPC` freezes ``F`` at the control
instant and moves by the same law with ``K = lambda coth(lambda H)``
(:func:`~mfpc_casadi.model_free.optimal.mfpc_gain`) at the control instants (``"hold"``), at every
sample (``"feedback"``), or plays its closed-form plan (``"play"``: the error shape
:func:`~mfpc_casadi.model_free.optimal.decay_shape`, its branch chosen here once). An MFPC with
constrained loops has its own writer (:mod:`mfpc_casadi.codegen.constrained`), built on
:class:`MFPCWriter`.

Examples
--------
>>> import mfpc_casadi as mc
>>> from mfpc_casadi.codegen.writer import writer_for
>>> writer_for(mc.MFPC([mc.MFPCLoop("h2", "u", alpha=5.0, window=3.0, horizon=10.0)])).kind
'MFPC'
"""

from __future__ import annotations

import math

from mfpc_casadi.codegen.writer import (CodegenError, GeneratedC, GeneratedLoop, Writer, fill, generated_spec,
                                        indent, literal, plausible_outputs, register_writer)
from mfpc_casadi.controllers.base import ControllerError, ControlSetup
from mfpc_casadi.controllers.ip import IntelligentP
from mfpc_casadi.controllers.mfpc import MFPC
from mfpc_casadi.controllers.model_free import LoopEstimators


def _play_shape(alpha: float, horizon: float, q: float, r: float) -> tuple:
    """The branch of :func:`~mfpc_casadi.model_free.optimal.decay_shape` for this loop, chosen once here as
    the Python code chooses it at every plan (its ``lam H`` is fixed)."""
    lam = abs(alpha) * math.sqrt(q / r)
    x = lam * horizon
    if math.isinf(horizon) or x > 1e300:
        return ("exp", lam, horizon, 1.0)
    if x < 1e-100:
        return ("line", lam, horizon, 1.0)
    if x < 1.0:
        return ("sinh", lam, horizon, math.sinh(x))
    return ("exp2", lam, horizon, -math.expm1(-2.0 * x))


class IPWriter(Writer):
    """The C of :class:`~mfpc_casadi.controllers.ip.IntelligentP`: the iP (iPD for order 2) move at each
    control instant."""

    kind = "iP"

    @staticmethod
    def check_set_points(controller) -> None:
        """A :class:`CodegenError` unless the loops track the scenario's set-points (no ``references``)."""
        if controller.references:
            raise CodegenError(f"{controller.name}: loops tracking references {sorted(controller.references)} "
                               f"cannot be generated yet; track the scenario's set-points (no references=)")

    @staticmethod
    def constrained_loops(controller) -> list:
        """The loops of ``controller`` built with ``constrained=True``."""
        return [lp for lp in controller.loops if getattr(lp, "constrained", False)]

    def check(self, controller) -> str:
        self.check_set_points(controller)
        if self.constrained_loops(controller):
            raise CodegenError(f"{controller.name}: constrained iP loops cannot be generated; use an MFPC")
        return "hold"

    def describe(self, controller, setup: ControlSetup, name: str, precision: str, directory,
                 duration) -> GeneratedC:
        """The loops' estimator weights, ``alpha`` and gains (``update="play"``: the plans' shapes)."""
        update = self.check(controller)
        if duration is not None:
            raise CodegenError(f"duration is HEOL's (its tabulated nominal trajectory); {self.kind} needs none")
        mf = LoopEstimators(controller.loops)
        try:
            mf.reset(setup)  # resolves the names and checks the windows against the sample time
        except ControllerError as err:
            raise CodegenError(f"{controller.name}: {err}") from err
        plo, phi = plausible_outputs(setup)
        loops = [self._loop(lp, est, int(i), int(j), update, setup, (float(plo[i]), float(phi[i])))
                 for lp, est, i, j in zip(controller.loops, mf.estimators, mf.output_indices, mf.input_indices)]
        return generated_spec(setup, name, directory, precision, self.kind, update, loops)

    @staticmethod
    def _loop(lp, est, i: int, j: int, update: str, setup: ControlSetup, plausible: tuple) -> GeneratedLoop:
        w = est.weights()
        shape = _play_shape(float(lp.alpha), float(lp.horizon), float(lp.q), float(lp.r)) if update == "play" else ()
        floats = lambda v: tuple(float(x) for x in v)  # noqa: E731
        return GeneratedLoop(
            output=lp.output, input=lp.input, output_index=i, input_index=j, alpha=float(est.alpha),
            gain=float(lp.gain), n_intervals=int(est.n_intervals), steady=lp.startup == "steady",
            y_weights=floats(w.y_weights), u_weights=floats(w.u_weights), plausible=plausible, shape=shape,
            order=int(lp.order), derivative_gain=float(lp.derivative_gain or 0.0) if lp.order == 2 else 0.0,
            ydot_y_weights=() if lp.order == 1 else floats(w.ydot_y_weights),
            ydot_u_weights=() if lp.order == 1 else floats(w.ydot_u_weights))

    # ------------------------------------------------------------------ C text
    def state_fields(self, g: GeneratedC) -> str:
        fields = fill("model_free_state.h", name=g.name, NAME=g.name.upper()) + "\n"
        if g.update == "play":
            fields += fill("play_state.h", name=g.name, NAME=g.name.upper()) + "\n"
        return fields

    def reset_fields(self, g: GeneratedC) -> str:
        N = g.name.upper()
        out = [f"    for (j = 0; j < {N}_N_LOOPS; ++j) s->a[j] = 0;", "    s->has_a = 0;"]
        if g.update == "play":
            out += ["    s->k = 0;", "    s->k_plan = 0;", "    s->has_plan = 0;",
                    f"    for (j = 0; j < {N}_N_LOOPS; ++j) s->plan_sp[j] = s->plan_e0[j] = 0;"]
        return "\n".join(out)

    def estimator_calls(self, g: GeneratedC) -> str:
        """Each loop's estimator fed its measured output and the input applied before it."""
        p = g.precision
        return "\n".join(
            f"    if (update_estimator(&s->est[{k}], s->ybuf{k}, s->ubuf{k}, {lp.n_intervals}, WY{k}, WU{k}, "
            + (f"WDY{k}, WDU{k}, " if lp.order == 2 else "0, 0, ")
            + f"{literal(lp.alpha, p)}, {int(lp.steady)}, ym[{k}], s->u[{lp.input_index}]) != 0) fault = 1;"
            for k, lp in enumerate(g.loops))

    def step_body(self, g: GeneratedC) -> str:
        return fill("ip_step.c", error_check=self._error_check(g), moves=indent(self._moves(g, "F"), 4))

    @staticmethod
    def _error_check(g: GeneratedC) -> str:
        return fill("error_check.c", real=f"{g.name}_real", NAME=g.name.upper())

    @staticmethod
    def _moves(g: GeneratedC, source: str) -> str:
        """``ip_law`` per loop: ``-(F + K e) / alpha``, order 2 ``-(F + K_P e + K_D dy_est/dt) / alpha``
        (set-points: no feedforward); ``F`` read from the C array ``source``."""
        P = g.precision
        return "\n".join(
            f"        s->u[{lp.input_index}] = -({source}[{k}] + {literal(lp.gain, P)} * e[{k}]"
            + (f" + {literal(lp.derivative_gain, P)} * s->est[{k}].last_ydot" if lp.order == 2 else "")
            + f") / {literal(lp.alpha, P)};"
            for k, lp in enumerate(g.loops))


class MFPCWriter(IPWriter):
    """The C of an unconstrained :class:`~mfpc_casadi.controllers.mfpc.MFPC`: ``F`` frozen at the control
    instant, then the move (``"hold"``, ``"feedback"``) or the played plan (``"play"``)."""

    kind = "MFPC"

    def check(self, controller) -> str:
        self.check_set_points(controller)
        if controller.horizon_mode != "receding":
            raise CodegenError(f"MFPC: horizon_mode {controller.horizon_mode!r} cannot be generated (its gains "
                               f"change with time); use horizon_mode='receding'")
        return controller.update

    def functions(self, g: GeneratedC) -> str:
        """``update="play"``: the plans' error shape ``s(t)`` per loop
        (:func:`~mfpc_casadi.model_free.optimal.decay_shape`)."""
        if g.update != "play":
            return ""
        return "\n".join(self._shape(g, k, lp.shape) for k, lp in enumerate(g.loops)) + "\n"

    @staticmethod
    def _shape(g: GeneratedC, k: int, shape: tuple) -> str:
        p = g.precision
        exp, sinh = {"double": ("exp", "sinh"), "float": ("expf", "sinhf")}[p]
        kind, lam, H, denom = shape
        L, D, Hc = literal(lam, p), literal(denom, p), (literal(H, p) if math.isfinite(H) else "")
        expr = {"exp": lambda: f"{exp}(-{L} * t)",
                "line": lambda: f"({Hc} - t) / {Hc}",
                "sinh": lambda: f"{sinh}({L} * ({Hc} - t)) / {D}",
                "exp2": lambda: f"({exp}(-{L} * t) - {exp}(-{L} * ({literal(2 * H, p)} - t))) / {D}"}[kind]()
        horizon = "t" if math.isinf(H) else f"(t < {Hc} ? t : {Hc})"
        return fill("shape.c", k=k, kind=kind, real=f"{g.name}_real", horizon=horizon, expr=expr)

    def step_body(self, g: GeneratedC) -> str:
        freeze = fill("mfpc_freeze.c", NAME=g.name.upper())
        if g.update == "play":
            return fill("mfpc_play.c", freeze=freeze, NAME=g.name.upper(), real=f"{g.name}_real",
                        tau=self._plan_time(g), plays=self._plays(g))
        return self._move(g, freeze, "ready && s->has_a" + (" && control_instant" if g.update == "hold" else ""))

    def _move(self, g: GeneratedC, freeze: str, when: str) -> str:
        """The move of ``"hold"`` / ``"feedback"`` after ``F`` is frozen."""
        return fill("mfpc_move.c", freeze=freeze, when=when, error_check=self._error_check(g),
                    moves=indent(self._moves(g, "s->a"), 4))

    @staticmethod
    def _plan_time(g: GeneratedC) -> str:
        """The time since the plan, ``obs.t - t_plan`` with ``t = k Ts`` as the Python engine's times."""
        R = f"{g.name}_real"
        if g.precision == "double":
            # (a 32-bit counter wraps after 2^32 samples: then the difference, which unsigned
            # arithmetic keeps right; a signed counter would overflow, undefined behaviour in C)
            return f"(s->k >= s->k_plan ? (({R})s->k * TS) - (({R})s->k_plan * TS) : ({R})(s->k - s->k_plan) * TS)"
        # in float k Ts loses the sample's digits after a few thousand samples: count samples instead
        return f"({R})(s->k - s->k_plan) * TS"

    @staticmethod
    def _plays(g: GeneratedC) -> str:
        """Per loop, the plan's sample average: ``u = ((y_p(tau + Ts) - y_p(tau)) / Ts - a) / alpha``."""
        return "\n".join(
            f"            yp0 = s->plan_sp[{k}] + s->plan_e0[{k}] * shape{k}(tau);\n"
            f"            yp1 = s->plan_sp[{k}] + s->plan_e0[{k}] * shape{k}(tau + TS);\n"
            f"            s->u[{lp.input_index}] = ((yp1 - yp0) / TS - s->a[{k}]) / {literal(lp.alpha, g.precision)};"
            for k, lp in enumerate(g.loops))


register_writer(IntelligentP, IPWriter())
register_writer(MFPC, MFPCWriter())
