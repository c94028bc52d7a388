"""The C writer of the MFPC with constrained loops: the per-move QP as a dense dual active set.

A constrained loop (``MFPCLoop(constrained=True, rate_limit=..., n_intervals=...)``, update
``"hold"``, receding horizon) moves like the unconstrained MFPC while the closed-form plan,
sampled at the starts of its graded pieces, respects the input bounds and the rate limit
(:class:`~mfpc_casadi.controllers.mfpc.ConstrainedMove`). Otherwise it solves the condensed QP of
:class:`~mfpc_casadi.model_free.constrained.ConstrainedUltraLocalQP` and applies the plan's first input.
This module generates that logic as C99 (:class:`ConstrainedMFPCWriter`, the unconstrained MFPC's writer
:class:`~mfpc_casadi.codegen.model_free.MFPCWriter` with the QP added: the same ``name.c``, no
dynamic memory, only ``<math.h>``).

The QP
------
``min 1/2 x' H x + g' x`` over ``x = (u_0..u_(n-1), s)`` (``n`` held inputs, ``order`` slacks of
the exact l1 soft terminal), with ``H`` fixed by the design, ``g = (G p, rho 1)`` linear in the
data ``p = (e0, v0, a)``, the bounds ``lbx <= x <= ubx`` (``u_0``'s from the rate limit around
``u_prev``, the slacks' cap ``inf`` or ``0`` for the hard re-solve) and the rows
``lba <= A x <= uba`` (the rate rows, the terminal rows ``T_u u + s >= -T_p p`` and
``T_u u - s <= -T_p p``). It is solved by the dual active-set method of Goldfarb and Idnani
(Math. Programming 27, 1983; the arithmetic of Di Gaspero's QuadProg++), dense: from the
unconstrained minimum ``x = -H^-1 g`` the most violated constraint is added, a dual step drops
the constraints whose multipliers would turn negative, until every constraint holds. The
factor ``J = L^-T`` of ``H = L L'`` is computed once here (numpy) and baked in; each solve
updates a copy of it and the triangular ``R`` of the active normals by Givens rotations.
A solve returns failure when the constraints are infeasible (no step possible: the hard
terminal out of reach), when its iterations run out, or when its point misses a constraint by
more than ``1e-8`` relative (rounding guard).

Why not CasADi's generated ``qrqp``: it is the one conic plugin CasADi generates C for, but on
this problem it failed on 26 of 300 random plans of the tanks' order-2 design (iteration limit,
"Failed to calculate search direction"; 52 with tolerances 1e-12) and disagreed with daqp by
2e-3 on others; its generated C also includes ``<stdio.h>`` and ``<stdarg.h>`` (printing) and
is ~130 kB. The strictly convex problem here is small (``n + order`` variables, ``n_intervals =
20`` by default) and dense, which is what Goldfarb-Idnani is made for: ~300 lines of C, exact
to rounding like daqp (both dual active-set methods), no allocation.

The decision logic around the solve is :meth:`~mfpc_casadi.model_free.constrained.ConstrainedUltraLocalQP.solve`
ported operation for operation: the penalties ``(rho, rho_far)`` of
:meth:`~mfpc_casadi.model_free.constrained.ConstrainedUltraLocalQP.penalties`, the closed-form reach margins
(order 1; order 2 without a rate limit) that switch to ``rho_far`` when the terminal is proved
out of reach, the snapping of ``u`` onto the bounds it is within ``1e-9`` of, the terminal
residual test at ``1e-9`` of the problem's error scale, the hard re-solve (slacks capped at 0)
when the soft plan misses a terminal not proved out of reach, and the ``rho_far`` re-solve when
the hard one is infeasible and reach was not known. :class:`~mfpc_casadi.controllers.mfpc.ConstrainedMove`
around it: the unconstrained plan ``u_k = (e0 c_k + v0 d_k - a) / alpha`` at the pieces' starts
tested against the bounds and rate limit; inside, the unconstrained move; a failed plan applies
the unconstrained move clipped to the bounds and the rate limit (as Python) and counts in
``name_state.qp_failures``.

Exactness: daqp (the Python default) and this solver agree to the solvers' tolerances, not bit
for bit (measured by tests/codegen/test_constrained.py: ~1e-10 on plans that meet the terminal;
on the ``rho_far`` plans daqp loses digits, and on an order-2 design with a rate limit it was
seen breaking the rate limit by 0.19, where this solver, qpOASES and osqp agree to ~1e-8). Double precision only (``precision="float"``
is refused: the condensed Hessian's conditioning and ``rho_far ~ (H / h)^2`` leave no digits in
single precision). The QP's scratch arrays are static (one set per loop, in ``name.c``): a
controller's steps must not run concurrently in two threads.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from mfpc_casadi.codegen.model_free import MFPCWriter
from mfpc_casadi.codegen.writer import CodegenError, GeneratedC, fill, indent, literal, register_writer
from mfpc_casadi.controllers.base import ControllerError, ControlSetup
from mfpc_casadi.controllers.mfpc import MFPC, ConstrainedMove
from mfpc_casadi.model_free.constrained import (SNAP_RTOL, TERMINAL_RTOL, ConstrainedUltraLocalQP, condensed_maps,
                                                slack_weight)

#: Relative violation of a constraint above which a solve is reported failed (rounding guard).
FEASIBILITY_RTOL = 1e-8

#: Kinds of closed-form reach margins (``_reach_margins`` in :mod:`mfpc_casadi.model_free.constrained`).
_MARGINS = {"none": 0, "order1": 1, "knapsack": 2, "infinite": 3}


@dataclass(frozen=True, eq=False)
class ConstrainedTables:
    """The constants of one constrained loop's generated move.

    Parameters
    ----------
    loop : int
        The loop's index in the controller (the order of ``y[]``).
    input_index : int
        Its input's index in the model.
    move : ConstrainedMove
        The Python move these tables were computed from (its QP's design and matrices).
    margins : str
        One of ``"none"`` (order 2 with a rate limit: no closed form), ``"order1"``,
        ``"knapsack"`` (order 2 with bounds, no rate limit), ``"infinite"`` (order 2, no bounds).
    jinv : numpy.ndarray
        ``J = L^-T`` of the QP's Hessian ``H = L L'`` (upper triangular).
    """

    loop: int
    input_index: int
    move: ConstrainedMove
    margins: str
    jinv: np.ndarray

    @property
    def qp(self) -> ConstrainedUltraLocalQP:
        """The Python QP of the loop."""
        return self.move.qp

    @property
    def n_variables(self) -> int:
        """``n + order``: inputs and slacks."""
        return self.qp.n_pieces + self.qp.design.order

    @property
    def n_rows(self) -> int:
        """Rows of the constraint matrix (rate rows, then the two sets of terminal rows)."""
        return int(self.qp.constraint_matrix.shape[0])


def constrained_tables(controller, setup: ControlSetup, precision: str) -> tuple:
    """Per constrained loop of ``controller``, its :class:`ConstrainedTables` (``()`` when none).

    Parameters
    ----------
    controller : MFPC
        The controller (checked by :meth:`ConstrainedMFPCWriter.check`).
    setup : ControlSetup
        The run's setup: the input bounds and the control period (the plans' first piece).
    precision : {"double", "float"}
        Only ``"double"`` is generated for constrained loops.

    Returns
    -------
    tuple of ConstrainedTables
        A :class:`~mfpc_casadi.codegen.writer.CodegenError` where a loop cannot be generated.
    """
    loops = [(k, lp) for k, lp in enumerate(controller.loops) if getattr(lp, "constrained", False)]
    if not loops:
        return ()
    if precision != "double":
        raise CodegenError(f"{controller.name}: constrained loops (a QP per move) are generated in double "
                           f"precision only; use precision='double'")
    names = list(setup.model.input_names)
    out = []
    for k, lp in loops:
        j = names.index(lp.input)
        try:
            move = ConstrainedMove(lp, float(setup.input_lower[j]), float(setup.input_upper[j]),
                                   float(setup.control_period))
        except ControllerError as err:
            raise CodegenError(f"{controller.name}: {err}") from err
        qp, d = move.qp, move.qp.design
        if d.uniform:  # ConstrainedMove always gives lengths (graded_pieces); the C follows that arithmetic
            raise CodegenError(f"{controller.name} loop {lp.output}<-{lp.input}: uniform designs are not generated")
        c = d.constraints
        if d.order == 1:
            margins = "order1"
        elif c.rate_limited:
            margins = "none"
        elif not c.bounded:
            margins = "infinite"
        else:
            margins = "knapsack"
        L = np.linalg.cholesky(qp.hessian)
        jinv = np.linalg.inv(L).T  # L^-T, upper triangular
        jinv = np.triu(jinv)
        out.append(ConstrainedTables(loop=k, input_index=j, move=move, margins=margins, jinv=jinv))
    return tuple(out)


# ------------------------------------------------------------------------------------ C text
def _num(v: float) -> str:
    """A double literal, ``INFINITY`` / ``-INFINITY`` for the infinite ones (a bound that is none)."""
    return literal(v, "double", infinite=True)


def _carray(name: str, values, R: str) -> str:
    flat = [float(v) for v in np.asarray(values, dtype=float).reshape(-1)]
    if not flat:
        flat = [0.0]
    rows = [", ".join(_num(v) for v in flat[i:i + 4]) for i in range(0, len(flat), 4)]
    return f"static const {R} {name}[{len(flat)}] = {{\n    " + ",\n    ".join(rows) + "\n};"


def _reach_tables(t: ConstrainedTables, Tu: np.ndarray) -> tuple[dict, tuple]:
    """The closed-form reach margins' arrays (``[0.0]`` where unused) and ``(gain, mass, mass_lower,
    mass_upper)`` of the knapsack margins."""
    d = t.qp.design
    c, h = d.constraints, d.piece_times
    arrays = dict.fromkeys(("CRAMP", "CTU0", "CW", "CBEFORE", "CAFTER", "CROOM"), [0.0])
    scalars = (0.0, 0.0, 0.0, 0.0)
    if t.margins == "order1":
        arrays["CRAMP"] = np.concatenate([[0.0], np.cumsum(h[1:] / h[0]) * (c.rate_limit * h[0])])
        arrays["CTU0"] = Tu[0]
    elif t.margins == "knapsack":
        gain = float(Tu[1, 0])
        w = Tu[1] / gain
        mass = float(np.sum(w))
        width = c.upper - c.lower
        arrays.update(CW=w, CROOM=w * width, CBEFORE=np.concatenate([[0.0], np.cumsum(w)[:-1] * width]),
                      CAFTER=np.concatenate([np.cumsum(w[::-1])[:-1][::-1] * width, [0.0]]), CTU0=Tu[0])
        scalars = (gain, mass, mass * c.lower, mass * c.upper)
    return arrays, scalars


def _loop_constants(t: ConstrainedTables, R: str) -> tuple[list, tuple]:
    """One loop's constant arrays (its QP, maps, plan shape, reach margins); the knapsack scalars."""
    k, qp, d = t.loop, t.qp, t.qp.design
    n, no = qp.n_pieces, d.order
    maps = condensed_maps(d)
    out = [f"/* loop {k}: the constrained move, {n} pieces (h_0 = {d.piece_times[0]!r}), order {no} */",
           _carray(f"CJ{k}", t.jinv, R), _carray(f"CROWS{k}", qp._A, R),
           _carray(f"CG{k}", qp._G, R), _carray(f"CE{k}", maps.E, R),
           _carray(f"CV{k}", maps.V if no == 2 else [0.0], R), _carray(f"CTP{k}", maps.T[:, n:], R),
           _carray(f"CC{k}", t.move.e0_coefficients, R), _carray(f"CD{k}", t.move.v0_coefficients, R),
           _carray(f"CSTEP{k}", t.move.steps, R)]
    arrays, knapsack = _reach_tables(t, maps.T[:, :n])
    out += [_carray(f"{name}{k}", values, R) for name, values in arrays.items()]
    return out, knapsack


def _loop_design(t: ConstrainedTables, R: str, knapsack: tuple) -> list:
    """One loop's QP scratch, its ``qp_work`` and its ``cdesign`` (the design's scalars)."""
    k, qp, d = t.loop, t.qp, t.qp.design
    c, n, no, nv, nr = d.constraints, qp.n_pieces, d.order, t.n_variables, t.n_rows
    H, al, h_min = d.horizon, abs(d.alpha), float(d.piece_times.min())
    m = 2 * nv + 2 * nr
    out = [f"static {R} QJ{k}[{nv * nv}], QR{k}[{nv * nv}], QV{k}[{9 * nv}], QU{k}[{2 * (nv + 2)}], "
           f"QS{k}[{m}], QL{k}[{2 * nr}], PL{k}[{4 * n + 2}];",
           f"static int QI{k}[{2 * (nv + 2) + 2 * m}];"]
    c1c2 = float(np.trace(qp.hessian) * np.trace(t.jinv))
    out.append(f"static qp_work QW{k} = {{{nv}, {nr}, CJ{k}, CROWS{k}, {_num(c1c2)}, QJ{k}, QR{k}, "
               + ", ".join(f"QV{k} + {i * nv}" for i in range(9))
               + f", QU{k}, QU{k} + {nv + 2}, QI{k}, QI{k} + {nv + 2}, QS{k}, QI{k} + {2 * (nv + 2)}, "
               f"QI{k} + {2 * (nv + 2) + m}, QL{k}, QL{k} + {nr}}};")
    uniform_ramp = n * c.rate_limit * d.piece_time if d.uniform else c.rate_limit * H
    scalars = [no, _MARGINS[t.margins], int(c.rate_limited)]
    reals = [d.alpha, H, c.lower, c.upper, float(t.move.steps[0]),
             uniform_ramp, al, d.terminal_penalty, d.terminal_penalty * slack_weight(d), h_min,
             2.0 * d.r, 2.0 * d.q * H, 2.0 * d.q * H**2, H**no, al * H ** (no - 1), al * H**no, al * h_min, H**2,
             *knapsack]
    ptrs = [f"CC{k}", f"CD{k}", f"CSTEP{k}", f"CG{k}", f"CE{k}", f"CV{k}", f"CTP{k}", f"CRAMP{k}", f"CTU0{k}",
            f"CW{k}", f"CBEFORE{k}", f"CAFTER{k}", f"CROOM{k}", f"&QW{k}", f"PL{k}", f"PL{k} + {n}",
            f"PL{k} + {2 * n + 1}", f"PL{k} + {3 * n + 2}"]
    out.append(f"static const cdesign CD_{k} = {{{n}, " + ", ".join(str(v) for v in scalars) + ",\n    "
               + ", ".join(_num(v) for v in reals) + ",\n    " + ", ".join(ptrs) + "};")
    return out


def _loop_c(t: ConstrainedTables, R: str) -> str:
    """The constants, scratch and design struct of one constrained loop."""
    constants, knapsack = _loop_constants(t, R)
    return "\n".join(constants + _loop_design(t, R, knapsack))


def has_constrained_loops(controller) -> bool:
    """Whether an MFPC has a constrained loop (then :class:`ConstrainedMFPCWriter` writes it).

    Parameters
    ----------
    controller : MFPC
        The controller.
    """
    return bool(MFPCWriter.constrained_loops(controller))


class ConstrainedMFPCWriter(MFPCWriter):
    """The C of an MFPC with constrained loops (update ``"hold"``, double precision): the unconstrained
    MFPC's, the QP solver and each constrained loop's move added."""

    def check(self, controller) -> str:
        self.check_set_points(controller)
        if controller.update != "hold":  # MFPC refuses them too; a mutated controller
            raise CodegenError(f"{controller.name}: constrained loops are generated with update 'hold', not "
                               f"{controller.update!r}")
        return super().check(controller)

    def describe(self, controller, setup: ControlSetup, name: str, precision: str, directory,
                 duration) -> GeneratedC:
        """The MFPC's constants and the constrained loops' QP tables."""
        spec = super().describe(controller, setup, name, precision, directory, duration)
        return dataclasses.replace(spec, constrained=constrained_tables(controller, setup, precision))

    # ------------------------------------------------------------------ C text
    def state_fields(self, g: GeneratedC) -> str:
        return super().state_fields(g) + fill("constrained_state.h") + "\n"

    def reset_fields(self, g: GeneratedC) -> str:
        return super().reset_fields(g) + "\n    s->qp_moves = 0;\n    s->qp_solves = 0;\n    s->qp_failures = 0;"

    def header_note(self, g: GeneratedC) -> str:
        """The header's paragraph on the constrained loops."""
        which = ", ".join(f"{t.loop} ({t.qp.n_pieces} pieces, bounds [{t.qp.design.constraints.lower!r}, "
                          f"{t.qp.design.constraints.upper!r}], rate limit {t.qp.design.constraints.rate_limit!r})"
                          for t in g.constrained)
        return super().header_note(g) + fill("constrained_note.h", which=which, name=g.name)

    def declarations(self, g: GeneratedC) -> str:
        """``name_constrained_plan`` and ``name_qp_count``."""
        R = f"{g.name}_real"
        return (f"int {g.name}_constrained_plan(int loop, {R} e0, {R} a, {R} u_prev, {R} v0, {R} *inputs);\n"
                f"unsigned long {g.name}_qp_count(const {g.name}_state *s, int which);\n")

    def functions(self, g: GeneratedC) -> str:
        """The QP solver, the decision logic, per loop its constants, and ``name_constrained_plan``."""
        R = f"{g.name}_real"
        loops = "\n\n".join(_loop_c(t, R) for t in g.constrained)
        cases = "\n".join(f"    case {t.loop}: D = &CD_{t.loop}; break;" for t in g.constrained)
        return super().functions(g) + fill(
            "constrained.c", real=R, name=g.name, terminal_rtol=_num(TERMINAL_RTOL), snap_rtol=_num(SNAP_RTOL),
            feasibility_rtol=_num(FEASIBILITY_RTOL), loops=loops, cases=cases) + "\n"

    def _move(self, g: GeneratedC, freeze: str, when: str) -> str:
        """The hold move with the constrained loops' moves replacing their unconstrained ones."""
        calls = []
        for t in g.constrained:
            k, j = t.loop, t.input_index
            v0 = f"s->est[{k}].last_ydot" if t.qp.design.order == 2 else "0.0"
            calls.append(f"            s->u[{j}] = constrained_move(&CD_{k}, &s->qp_moves, &s->qp_solves, "
                         f"&s->qp_failures, e[{k}], s->a[{k}], up[{j}], {v0}, s->u[{j}], &cfault);")
        return fill("constrained_move.c", freeze=freeze, when=when, error_check=self._error_check(g),
                    real=f"{g.name}_real", NAME=g.name.upper(), moves=indent(self._moves(g, "s->a"), 4),
                    calls="\n".join(calls))


register_writer(MFPC, ConstrainedMFPCWriter(), applies=has_constrained_loops)
