"""Generated C for the constrained MFPC loops (issue 13): the per-move QP as a dense dual active set.

A constrained loop (``MFPCLoop(constrained=True, rate_limit=..., n_intervals=...)``, update
``"hold"``, receding horizon) moves like the unconstrained MFPC while the closed-form plan,
sampled at the starts of its graded pieces, respects the input bounds and the rate limit
(:class:`~mfpc_casadi.controllers.mfpc.ConstrainedMove`). Otherwise it solves the condensed QP of
:class:`~mfpc_casadi.model_free.constrained.ConstrainedUltraLocalQP` and applies the plan's first input.
This module generates that logic as C99 for :mod:`mfpc_casadi.codegen.model_free` (the same ``name.c``, no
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
for bit (measured by tests/test_codegen_constrained.py: ~1e-10 on plans that meet the terminal;
on the ``rho_far`` plans daqp loses digits, and on an order-2 design with a rate limit it was
seen breaking the rate limit by 0.19, where this solver, qpOASES and osqp agree to ~1e-8). Double precision only (``precision="float"``
is refused: the condensed Hessian's conditioning and ``rho_far ~ (H / h)^2`` leave no digits in
single precision). The QP's scratch arrays are static (one set per loop, in ``name.c``): a
controller's steps must not run concurrently in two threads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mfpc_casadi.codegen.model_free import CodegenError, GeneratedC, _lit
from mfpc_casadi.controllers.base import ControllerError, ControlSetup
from mfpc_casadi.controllers.mfpc import ConstrainedMove
from mfpc_casadi.model_free.constrained import (SNAP_RTOL, TERMINAL_RTOL, ConstrainedUltraLocalQP, _condensed,
                                                _slack_weight)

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
        return int(self.qp._A.shape[0])


def constrained_tables(controller, setup: ControlSetup, precision: str) -> tuple:
    """Per constrained loop of ``controller``, its :class:`ConstrainedTables` (``()`` when none).

    Parameters
    ----------
    controller : MFPC
        The controller (checked by :func:`~mfpc_casadi.codegen.model_free.check_generatable`).
    setup : ControlSetup
        The run's setup: the input bounds and the control period (the plans' first piece).
    precision : {"double", "float"}
        Only ``"double"`` is generated for constrained loops.

    Returns
    -------
    tuple of ConstrainedTables
        A :class:`~mfpc_casadi.codegen.model_free.CodegenError` where a loop cannot be generated.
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
        L = np.linalg.cholesky(qp._H)
        jinv = np.linalg.inv(L).T  # L^-T, upper triangular
        jinv = np.triu(jinv)
        out.append(ConstrainedTables(loop=k, input_index=j, move=move, margins=margins, jinv=jinv))
    return tuple(out)


# ------------------------------------------------------------------------------------ C text
def _num(v: float) -> str:
    """A double literal, ``INFINITY`` / ``-INFINITY`` for the infinite ones (a bound that is none)."""
    return _lit(v, "double", infinite=True)


def _carray(name: str, values, R: str) -> str:
    flat = [float(v) for v in np.asarray(values, dtype=float).reshape(-1)]
    if not flat:
        flat = [0.0]
    rows = [", ".join(_num(v) for v in flat[i:i + 4]) for i in range(0, len(flat), 4)]
    return f"static const {R} {name}[{len(flat)}] = {{\n    " + ",\n    ".join(rows) + "\n};"


def state_fields(g: GeneratedC) -> str:
    """The counters of the constrained moves in ``name_state`` (empty without constrained loops)."""
    if not g.constrained:
        return ""
    return ("    unsigned long qp_moves;     /* constrained moves that solved the QP (a bound or rate active) */\n"
            "    unsigned long qp_solves;    /* QP solves (1 to 3 per such move) */\n"
            "    unsigned long qp_failures;  /* moves whose QP failed: the clipped unconstrained move applied */\n")


def reset_fields(g: GeneratedC) -> str:
    """Reset of the counters."""
    if not g.constrained:
        return ""
    return "\n    s->qp_moves = 0;\n    s->qp_solves = 0;\n    s->qp_failures = 0;"


def header_note(g: GeneratedC) -> str:
    """The header's paragraph on the constrained loops, and the plan function's declaration."""
    if not g.constrained:
        return ""
    which = ", ".join(f"{t.loop} ({t.qp.n_pieces} pieces, bounds [{t.qp.design.constraints.lower!r}, "
                      f"{t.qp.design.constraints.upper!r}], rate limit {t.qp.design.constraints.rate_limit!r})"
                      for t in g.constrained)
    return (f"\n * Constrained loops {which}: when the closed-form plan leaves the bounds or\n"
            f" * the rate limit, a QP (dense Goldfarb-Idnani dual active set, static scratch: not\n"
            f" * thread-safe) gives the move (mfpc_casadi.codegen.constrained). s->qp_moves counts those\n"
            f" * moves, s->qp_solves the solves, s->qp_failures the moves whose QP failed (the clipped\n"
            f" * unconstrained move was applied, as the Python controller does). A solve stops after\n"
            f" * QP_MAX_ITER iterations (default 20 (m + n) for n variables, m constraints; -D to change).\n"
            f" * {g.name}_constrained_plan(loop, e0, a, u_prev, v0, inputs) solves one plan (the n inputs):\n"
            f" * 1 solved, 0 failed, -1 non-finite data, -2 not a constrained loop;\n"
            f" * {g.name}_qp_count(s, 0 / 1 / 2) returns qp_moves / qp_solves / qp_failures.\n *")


def declarations(g: GeneratedC) -> str:
    """The header's declaration of ``name_constrained_plan``."""
    if not g.constrained:
        return ""
    R = f"{g.name}_real"
    return (f"int {g.name}_constrained_plan(int loop, {R} e0, {R} a, {R} u_prev, {R} v0, {R} *inputs);\n"
            f"unsigned long {g.name}_qp_count(const {g.name}_state *s, int which);\n")


_SOLVER = r"""
/* ---- constrained moves (mfpc_casadi.codegen.constrained) ---- */
#define QP_EPS 2.220446049250313e-16
#ifndef QP_MAX_ITER  /* the most iterations of a solve (-DQP_MAX_ITER=0 makes every solve fail: a test) */
#define QP_MAX_ITER (20 * (m + n))
#endif

/* The QP min 1/2 x'Hx + g'x, lb <= x <= ub, lo <= rows x <= hi, as constraints c_i'x >= b_i:
 * i < nv: x_i >= lb_i; nv <= i < 2 nv: -x_i >= -ub_i; then rows r: rows_r x >= lo_r and
 * -rows_r x >= -hi_r. An infinite bound is no constraint. */
typedef struct {
    int nv, nr;
    const REAL *J0;             /* L^-T of H = L L', row-major nv x nv */
    const REAL *rows;           /* the rows, row-major nr x nv */
    REAL c1c2;                  /* trace(H) trace(J0): the scale of the stopping test */
    REAL *J, *R, *x, *z, *d, *r, *xo, *np, *g, *lb, *ub;      /* nv x nv, nv x nv, then nv each */
    REAL *u, *uo;               /* the active set's multipliers (nv + 2) */
    int *A, *Ao;                /* the active set (nv + 2) */
    REAL *s;                    /* constraint values c_i'x - b_i (2 nv + 2 nr) */
    int *iai, *excl;            /* inactive index (-1: active), not excluded (2 nv + 2 nr) */
    REAL *lo, *hi;              /* the rows' bounds (nr) */
} qp_work;

/* c_i'x - b_i (INFINITY for an infinite bound: never violated); b_i in *b when b is given */
static REAL qp_value(const qp_work *w, int i, const REAL *x, REAL *b, REAL *size)
{
    const int nv = w->nv;
    REAL bi, cx = 0, cabs = 0;
    int j;
    if (i < nv) {
        bi = w->lb[i];
        cx = x[i];
        cabs = fabs(cx);
    } else if (i < 2 * nv) {
        bi = -w->ub[i - nv];
        cx = -x[i - nv];
        cabs = fabs(cx);
    } else {
        const int r = (i - 2 * nv) % w->nr;
        const REAL *row = w->rows + r * nv;
        const int upper = (i - 2 * nv) >= w->nr;
        bi = upper ? -w->hi[r] : w->lo[r];
        for (j = 0; j < nv; ++j) {
            cx += row[j] * x[j];
            cabs += fabs(row[j] * x[j]);
        }
        if (upper) cx = -cx;
    }
    if (b) *b = bi;
    if (size) *size = cabs;
    if (isinf(bi)) return INFINITY;
    return cx - bi;
}

static void qp_normal(const qp_work *w, int i, REAL *out)
{
    const int nv = w->nv;
    int j;
    for (j = 0; j < nv; ++j) out[j] = 0;
    if (i < nv) out[i] = 1;
    else if (i < 2 * nv) out[i - nv] = -1;
    else {
        const int r = (i - 2 * nv) % w->nr;
        const REAL sign = (i - 2 * nv) >= w->nr ? -1 : 1;
        for (j = 0; j < nv; ++j) out[j] = sign * w->rows[r * nv + j];
    }
}

/* every constraint holds at x to FEASIBILITY_RTOL (a guard against a solve lost to rounding) */
static int qp_feasible(const qp_work *w)
{
    const int m = 2 * w->nv + 2 * w->nr;
    int i;
    REAL b, size;
    for (i = 0; i < w->nv; ++i) if (!isfinite(w->x[i])) return 0;
    for (i = 0; i < m; ++i) {
        const REAL v = qp_value(w, i, w->x, &b, &size);
        if (v < -FEASIBILITY_RTOL * (1 + fabs(b) + size)) return 0;
    }
    return 1;
}

/* add the constraint of d = J'n to the active set: Givens rotations zero d[iq+1..] */
static int qp_add(qp_work *w, int *iq, REAL *R_norm)
{
    const int n = w->nv;
    int j, k;
    REAL cc, ss, h, xny, t1, t2;
    for (j = n - 1; j >= *iq + 1; --j) {
        cc = w->d[j - 1];
        ss = w->d[j];
        h = hypot(cc, ss);
        if (h == 0) continue;
        w->d[j] = 0;
        ss = ss / h;
        cc = cc / h;
        if (cc < 0) {
            cc = -cc;
            ss = -ss;
            w->d[j - 1] = -h;
        } else {
            w->d[j - 1] = h;
        }
        xny = ss / (1 + cc);
        for (k = 0; k < n; ++k) {
            t1 = w->J[k * n + j - 1];
            t2 = w->J[k * n + j];
            w->J[k * n + j - 1] = t1 * cc + t2 * ss;
            w->J[k * n + j] = xny * (t1 + w->J[k * n + j - 1]) - t2;
        }
    }
    *iq += 1;
    for (j = 0; j < *iq; ++j) w->R[j * n + *iq - 1] = w->d[j];
    if (fabs(w->d[*iq - 1]) <= QP_EPS * *R_norm) return 0;  /* linearly dependent */
    if (fabs(w->d[*iq - 1]) > *R_norm) *R_norm = fabs(w->d[*iq - 1]);
    return 1;
}

/* drop the active constraint l, restoring R's triangle by Givens rotations */
static void qp_delete(qp_work *w, int *iq, int l)
{
    const int n = w->nv;
    int i, j, k, qq = -1;
    REAL cc, ss, h, xny, t1, t2;
    for (i = 0; i < *iq; ++i) {
        if (w->A[i] == l) {
            qq = i;
            break;
        }
    }
    if (qq < 0) return;
    for (i = qq; i < *iq - 1; ++i) {
        w->A[i] = w->A[i + 1];
        w->u[i] = w->u[i + 1];
        for (j = 0; j < n; ++j) w->R[j * n + i] = w->R[j * n + i + 1];
    }
    w->A[*iq - 1] = w->A[*iq];
    w->u[*iq - 1] = w->u[*iq];
    w->A[*iq] = 0;
    w->u[*iq] = 0;
    for (j = 0; j < *iq; ++j) w->R[j * n + *iq - 1] = 0;
    *iq -= 1;
    if (*iq == 0) return;
    for (j = qq; j < *iq; ++j) {
        cc = w->R[j * n + j];
        ss = w->R[(j + 1) * n + j];
        h = hypot(cc, ss);
        if (h == 0) continue;
        cc = cc / h;
        ss = ss / h;
        w->R[(j + 1) * n + j] = 0;
        if (cc < 0) {
            w->R[j * n + j] = -h;
            cc = -cc;
            ss = -ss;
        } else {
            w->R[j * n + j] = h;
        }
        xny = ss / (1 + cc);
        for (k = j + 1; k < *iq; ++k) {
            t1 = w->R[j * n + k];
            t2 = w->R[(j + 1) * n + k];
            w->R[j * n + k] = t1 * cc + t2 * ss;
            w->R[(j + 1) * n + k] = xny * (t1 + w->R[j * n + k]) - t2;
        }
        for (k = 0; k < n; ++k) {
            t1 = w->J[k * n + j];
            t2 = w->J[k * n + j + 1];
            w->J[k * n + j] = t1 * cc + t2 * ss;
            w->J[k * n + j + 1] = xny * (w->J[k * n + j] + t1) - t2;
        }
    }
}

/* Goldfarb-Idnani: 1 solved (w->x), 0 infeasible, out of iterations or lost to rounding */
static int qp_solve(qp_work *w)
{
    const int n = w->nv, m = 2 * w->nv + 2 * w->nr, max_iter = QP_MAX_ITER;
    int i, j, k, iq = 0, ip = 0, l = 0, iter = 0;
    REAL R_norm = 1, t, t1, t2, ss, psi, zz, zn, tmp;
    for (i = 0; i < n * n; ++i) {
        w->J[i] = w->J0[i];
        w->R[i] = 0;
    }
    for (i = 0; i < n; ++i) {  /* x = -H^-1 g = -J0 J0' g */
        tmp = 0;
        for (j = 0; j <= i; ++j) tmp += w->J0[j * n + i] * w->g[j];
        w->d[i] = tmp;
    }
    for (i = 0; i < n; ++i) {
        tmp = 0;
        for (j = i; j < n; ++j) tmp += w->J0[i * n + j] * w->d[j];
        w->x[i] = -tmp;
    }
    for (i = 0; i < m; ++i) {
        w->iai[i] = i;
        w->excl[i] = 1;
    }
    for (i = 0; i < n + 2; ++i) {
        w->u[i] = 0;
        w->A[i] = 0;
    }
l1:
    if (++iter > max_iter) return 0;
    for (i = 0; i < iq; ++i) w->iai[w->A[i]] = -1;
    psi = 0;
    for (i = 0; i < m; ++i) {
        w->s[i] = qp_value(w, i, w->x, 0, 0);
        if (w->s[i] < 0) psi += w->s[i];
    }
    if (isnan(psi)) return 0;
    if (fabs(psi) <= m * QP_EPS * w->c1c2 * 100) return qp_feasible(w);
    for (i = 0; i < iq; ++i) {
        w->uo[i] = w->u[i];
        w->Ao[i] = w->A[i];
    }
    for (i = 0; i < n; ++i) w->xo[i] = w->x[i];
l2:
    ss = 0;
    ip = -1;
    for (i = 0; i < m; ++i) {
        if (w->s[i] < ss && w->iai[i] != -1 && w->excl[i]) {
            ss = w->s[i];
            ip = i;
        }
    }
    if (ip < 0) return qp_feasible(w);
    qp_normal(w, ip, w->np);
    w->u[iq] = 0;
    w->A[iq] = ip;
l2a:
    if (++iter > max_iter) return 0;
    for (i = 0; i < n; ++i) {  /* d = J'np */
        tmp = 0;
        for (j = 0; j < n; ++j) tmp += w->J[j * n + i] * w->np[j];
        w->d[i] = tmp;
    }
    for (i = 0; i < n; ++i) {  /* the primal step direction z = J2 d2 */
        tmp = 0;
        for (j = iq; j < n; ++j) tmp += w->J[i * n + j] * w->d[j];
        w->z[i] = tmp;
    }
    for (i = iq - 1; i >= 0; --i) {  /* the dual one, r = R^-1 d1 */
        tmp = 0;
        for (j = i + 1; j < iq; ++j) tmp += w->R[i * n + j] * w->r[j];
        w->r[i] = (w->d[i] - tmp) / w->R[i * n + i];
    }
    t1 = INFINITY;  /* the partial step: the first multiplier to reach 0 */
    l = -1;
    for (k = 0; k < iq; ++k) {
        if (w->r[k] > 0 && w->u[k] / w->r[k] < t1) {
            t1 = w->u[k] / w->r[k];
            l = w->A[k];
        }
    }
    zz = 0;
    zn = 0;
    for (i = 0; i < n; ++i) {
        zz += w->z[i] * w->z[i];
        zn += w->z[i] * w->np[i];
    }
    t2 = (zz > QP_EPS) ? -w->s[ip] / zn : INFINITY;  /* the full step */
    t = t1 < t2 ? t1 : t2;
    if (!(t < INFINITY)) return 0;  /* infeasible */
    if (!(t2 < INFINITY)) {  /* a step in the dual space only */
        for (k = 0; k < iq; ++k) w->u[k] -= t * w->r[k];
        w->u[iq] += t;
        w->iai[l] = l;
        qp_delete(w, &iq, l);
        goto l2a;
    }
    for (i = 0; i < n; ++i) w->x[i] += t * w->z[i];
    for (k = 0; k < iq; ++k) w->u[k] -= t * w->r[k];
    w->u[iq] += t;
    if (t == t2) {  /* the full step: ip joins the active set */
        if (!qp_add(w, &iq, &R_norm)) {
            w->excl[ip] = 0;
            qp_delete(w, &iq, ip);
            for (i = 0; i < m; ++i) w->iai[i] = i;
            for (i = 0; i < iq; ++i) {
                w->A[i] = w->Ao[i];
                w->iai[w->A[i]] = -1;
                w->u[i] = w->uo[i];
            }
            for (i = 0; i < n; ++i) w->x[i] = w->xo[i];
            goto l2;
        }
        w->iai[ip] = -1;
        goto l1;
    }
    w->iai[l] = l;  /* the partial step: l leaves the active set */
    qp_delete(w, &iq, l);
    w->s[ip] = qp_value(w, ip, w->x, 0, 0);
    goto l2a;
}

/* One constrained loop's design (ConstrainedUltraLocalQP) and its ConstrainedMove. */
typedef struct {
    int n, order, margins, rate_limited;    /* margins: 0 none, 1 order 1, 2 knapsack, 3 infinite */
    REAL alpha, horizon, lower, upper, step0;
    REAL ramp, al, tp, floor_, h_min;      /* penalties() */
    REAL two_r, two_q_h, two_q_h2, h_o, al_h1, al_ho, al_hmin, h_sq;
    REAL gain, mass, mass_lower, mass_upper;  /* the knapsack margins (order 2) */
    const REAL *c, *dd, *steps;             /* the unconstrained plan's shape, the moves' limits (n) */
    const REAL *G, *E, *V, *Tp;             /* g_u = G p; errors = E (u, p); rates = V (u, p); T_p */
    const REAL *ramps, *tu0, *w, *before, *after, *room;  /* the reach margins */
    qp_work *qp;
    REAL *inputs, *errors, *rates, *saved;  /* scratch: n, n + 1, n + 1, n */
} cdesign;

/* ConstrainedUltraLocalQP.penalties: (rho, rho_far) */
static void penalties(const cdesign *D, REAL e0, REAL a, REAL u_prev, REAL v0, REAL *rho, REAL *far)
{
    const REAL H = D->horizon, al = D->al;
    const REAL e_ref = fabs(e0) + H * fabs(v0);
    REAL reach[4], u_s, e_s, r;
    int i;
    reach[0] = fmin(D->upper, u_prev + D->ramp);
    reach[1] = fmax(D->lower, u_prev - D->ramp);
    reach[2] = D->lower;
    reach[3] = D->upper;
    u_s = fabs(u_prev);
    if (fabs(a) / al > u_s) u_s = fabs(a) / al;
    if (e_ref / D->al_ho > u_s) u_s = e_ref / D->al_ho;
    for (i = 0; i < 4; ++i) if (isfinite(reach[i]) && fabs(reach[i]) > u_s) u_s = fabs(reach[i]);
    e_s = e_ref + (fabs(a) + al * u_s) * D->h_o;
    r = D->tp * (D->two_r * u_s / D->al_h1 + D->two_q_h * e_s);
    if (D->order == 1) {
        *far = r;
    } else {
        REAL u_v = u_s, e_v;
        if ((fabs(v0) + fabs(a) * H) / D->al_hmin > u_v) u_v = (fabs(v0) + fabs(a) * H) / D->al_hmin;
        e_v = e_ref + (fabs(a) + al * u_v) * D->h_sq;
        *far = D->tp * (D->two_r * u_v / D->al_hmin + D->two_q_h2 * e_v / D->h_min);
    }
    *rho = r > 0 ? r : D->floor_;
    if (!(*far > 0)) *far = D->floor_;
}

static REAL dotn(const REAL *a, const REAL *b, int n)
{
    REAL s = 0;
    int i;
    for (i = 0; i < n; ++i) s += a[i] * b[i];
    return s;
}

/* _reach_margins: the smallest margin (>= 0 iff the terminal is within reach), NAN: no closed form */
static REAL reach_margin(const cdesign *D, REAL lo0, REAL hi0, const REAL *target)
{
    const int n = D->n;
    REAL ends[2], m, mm;
    int k, e;
    if (D->margins == 0) return NAN;
    if (D->margins == 3) return INFINITY;
    if (D->margins == 1) {
        ends[0] = ends[1] = 0;
        for (k = 0; k < n; ++k) {
            ends[0] += D->tu0[k] * fmin(D->upper, hi0 + D->ramps[k]);
            ends[1] += D->tu0[k] * fmax(D->lower, lo0 - D->ramps[k]);
        }
        m = target[0] - fmin(ends[0], ends[1]);
        mm = fmax(ends[0], ends[1]) - target[0];
        return m < mm ? m : mm;
    }
    {
        const REAL S = target[1] / D->gain;
        for (e = 0; e < 2; ++e) {  /* the mass first (early), then last */
            const REAL *X = e == 0 ? D->before : D->after, *Y = e == 0 ? D->after : D->before;
            ends[e] = 0;
            for (k = 0; k < n; ++k) {
                REAL u;
                if (isfinite(D->lower)) u = D->lower + fmin(fmax(S - D->mass_lower - X[k], 0.0), D->room[k]) / D->w[k];
                else u = D->upper - fmin(fmax(D->mass_upper - S - Y[k], 0.0), D->room[k]) / D->w[k];
                ends[e] += D->tu0[k] * u;
            }
        }
        m = target[0] - fmin(ends[0], ends[1]);
        mm = fmax(ends[0], ends[1]) - target[0];
        if (mm < m) m = mm;
        mm = fabs(D->gain) * (S - D->mass_lower);
        if (mm < m) m = mm;
        mm = fabs(D->gain) * (D->mass_upper - S);
        if (mm < m) m = mm;
        return m;
    }
}

/* ConstrainedUltraLocalQP._solve_once and _unpack: 1 solved (D->inputs), 0 failed; *missed: the
 * terminal residual is > 0; *reach: the terminal within reach (1), out of it (0), not known (-1) */
static int solve_once(const cdesign *D, const REAL *data, REAL cap, int *missed, int *reach)
{
    const int n = D->n, no = D->order;
    const REAL e0 = data[0], v0 = data[1], a = data[2], u_prev = data[3], H = D->horizon;
    qp_work *w = D->qp;
    REAL target[2], lo0, hi0, margin, scale, rho, e_max, residual, e_tol, tol, tmp;
    const REAL p[3] = {data[0], data[1], data[2]};
    int i, k;
    lo0 = fmin(fmax(D->lower, u_prev - D->step0), D->upper);
    hi0 = fmax(fmin(D->upper, u_prev + D->step0), D->lower);
    for (i = 0; i < no; ++i) target[i] = -(D->Tp[3 * i] * p[0] + D->Tp[3 * i + 1] * p[1] + D->Tp[3 * i + 2] * p[2]);
    margin = reach_margin(D, lo0, hi0, target);
    scale = fabs(e0) + H * fabs(v0) + fabs(a) * D->h_o;
    rho = (!isnan(margin) && margin < -TERMINAL_RTOL * scale) ? data[5] : data[4];
    w->lb[0] = lo0;
    w->ub[0] = hi0;
    for (k = 1; k < n; ++k) {
        w->lb[k] = D->lower;
        w->ub[k] = D->upper;
    }
    for (i = 0; i < no; ++i) {
        w->lb[n + i] = 0;
        w->ub[n + i] = cap;
        w->g[n + i] = rho;
    }
    for (k = 0; k < n; ++k) w->g[k] = D->G[3 * k] * p[0] + D->G[3 * k + 1] * p[1] + D->G[3 * k + 2] * p[2];
    i = 0;
    if (D->rate_limited) {
        for (k = 1; k < n; ++k, ++i) {
            w->lo[i] = -D->steps[k];
            w->hi[i] = D->steps[k];
        }
    }
    for (k = 0; k < no; ++k, ++i) {  /* T_u u + s >= target */
        w->lo[i] = target[k];
        w->hi[i] = INFINITY;
    }
    for (k = 0; k < no; ++k, ++i) {  /* T_u u - s <= target */
        w->lo[i] = -INFINITY;
        w->hi[i] = target[k];
    }
    if (!qp_solve(w)) return 0;
    for (k = 0; k < n; ++k) {  /* _onto_bounds */
        REAL u = fmin(fmax(w->x[k], w->lb[k]), w->ub[k]);
        tol = SNAP_RTOL * fmax(1.0, fabs(u));
        if (u - w->lb[k] <= tol) u = w->lb[k];
        if (w->ub[k] - u <= tol) u = w->ub[k];
        D->inputs[k] = u;
    }
    e_max = 0;
    for (i = 0; i <= n; ++i) {
        const REAL *row = D->E + i * (n + 3);
        tmp = dotn(row, D->inputs, n) + (row[n] * p[0] + row[n + 1] * p[1] + row[n + 2] * p[2]);
        if (!isfinite(tmp)) return 0;
        D->errors[i] = tmp;
        if (fabs(tmp) > e_max) e_max = fabs(tmp);
        if (no == 2) {
            row = D->V + i * (n + 3);
            D->rates[i] = dotn(row, D->inputs, n) + (row[n] * p[0] + row[n + 1] * p[1] + row[n + 2] * p[2]);
            if (!isfinite(D->rates[i])) return 0;
        }
    }
    for (k = 0; k < n; ++k) if (!isfinite(D->inputs[k])) return 0;
    residual = fabs(D->errors[n]) + (no == 2 ? H * fabs(D->rates[n]) : 0.0);
    e_tol = fabs(e0) + H * fabs(v0);
    if (e_max > e_tol) e_tol = e_max;
    if (fabs(a) * D->h_o > e_tol) e_tol = fabs(a) * D->h_o;
    e_tol = TERMINAL_RTOL * e_tol;
    *missed = !(residual <= e_tol);
    *reach = isnan(margin) ? -1 : (margin >= -e_tol);
    return 1;
}

/* ConstrainedUltraLocalQP.solve: 1 solved (D->inputs), 0 failed, -1 non-finite data */
static int plan(const cdesign *D, REAL e0, REAL a, REAL u_prev, REAL v0, unsigned long *solves)
{
    REAL data[6];
    int missed = 0, reach = -1, ok, hard_missed, hard_reach, k;
    if (!(isfinite(e0) && isfinite(v0) && isfinite(a) && isfinite(u_prev))) return -1;
    data[0] = e0;
    data[1] = v0;
    data[2] = a;
    data[3] = u_prev;
    penalties(D, e0, a, u_prev, v0, &data[4], &data[5]);
    ok = solve_once(D, data, INFINITY, &missed, &reach);
    *solves += 1;
    if (ok && missed && reach != 0) {  /* rho below the hard multipliers, or out of reach: the hard QP decides */
        *solves += 1;
        for (k = 0; k < D->n; ++k) D->saved[k] = D->inputs[k];
        if (solve_once(D, data, 0.0, &hard_missed, &hard_reach)) return 1;
        if (reach == -1) {  /* out of reach after all: the smallest residual needs rho_far */
            data[4] = data[5];
            *solves += 1;
            return solve_once(D, data, INFINITY, &missed, &reach);
        }
        for (k = 0; k < D->n; ++k) D->inputs[k] = D->saved[k];  /* the soft plan */
    }
    return ok;
}

/* ConstrainedMove.__call__: the move; *fault where Python raises */
static REAL constrained_move(const cdesign *D, unsigned long *moves, unsigned long *solves, unsigned long *failures,
                             REAL e0, REAL a, REAL u_prev, REAL v0, REAL u_free, int *fault)
{
    const int n = D->n;
    int k, inside = 1, ok;
    REAL prev = u_prev;
    for (k = 0; k < n; ++k) {
        const REAL u = (e0 * D->c[k] + v0 * D->dd[k] - a) / D->alpha;
        if (!(D->lower <= u && u <= D->upper)) inside = 0;
        if (D->rate_limited && !(fabs(u - prev) <= D->steps[k])) inside = 0;
        prev = u;
    }
    if (inside) return u_free;  /* the unconstrained optimum respects the bounds: it is the constrained one */
    *moves += 1;
    ok = plan(D, e0, a, u_prev, v0, solves);
    if (ok < 0) {
        *fault = 1;
        return u_free;
    }
    if (ok == 0 || !isfinite(D->inputs[0])) {  /* the QP failed: the unconstrained move clipped into */
        const REAL lo = fmin(fmax(D->lower, u_prev - D->steps[0]), D->upper);  /* u_0's bounds */
        const REAL hi = fmax(fmin(D->upper, u_prev + D->steps[0]), D->lower);  /* (rate limit too) */
        *failures += 1;
        return fmin(fmax(u_free, lo), hi);
    }
    return D->inputs[0];
}
"""


def _loop_c(t: ConstrainedTables, R: str) -> str:
    """The constants, scratch and design struct of one constrained loop."""
    k, qp, d = t.loop, t.qp, t.qp.design
    c, n, no, nv, nr = d.constraints, qp.n_pieces, d.order, t.n_variables, t.n_rows
    maps = _condensed(d)
    h = d.piece_times
    H, al = d.horizon, abs(d.alpha)
    out = [f"/* loop {k}: the constrained move, {n} pieces (h_0 = {h[0]!r}), order {no} */",
           _carray(f"CJ{k}", t.jinv, R), _carray(f"CROWS{k}", qp._A, R),
           _carray(f"CG{k}", qp._G, R), _carray(f"CE{k}", maps.E, R),
           _carray(f"CV{k}", maps.V if no == 2 else [0.0], R), _carray(f"CTP{k}", maps.T[:, n:], R),
           _carray(f"CC{k}", t.move._c, R), _carray(f"CD{k}", t.move._d, R),
           _carray(f"CSTEP{k}", t.move._steps, R)]
    gain = mass = mass_lower = mass_upper = 0.0
    ramps = tu0 = w = before = after = room = [0.0]
    Tu = maps.T[:, :n]
    if t.margins == "order1":
        ramps = np.concatenate([[0.0], np.cumsum(h[1:] / h[0]) * (c.rate_limit * h[0])])
        tu0 = Tu[0]
    elif t.margins == "knapsack":
        gain = float(Tu[1, 0])
        w = Tu[1] / gain
        mass = float(np.sum(w))
        width = c.upper - c.lower
        room = w * width
        before = np.concatenate([[0.0], np.cumsum(w)[:-1] * width])
        after = np.concatenate([np.cumsum(w[::-1])[:-1][::-1] * width, [0.0]])
        tu0 = Tu[0]
        mass_lower, mass_upper = mass * c.lower, mass * c.upper
    for name, values in (("CRAMP", ramps), ("CTU0", tu0), ("CW", w), ("CBEFORE", before), ("CAFTER", after),
                         ("CROOM", room)):
        out.append(_carray(f"{name}{k}", values, R))
    m = 2 * nv + 2 * nr
    out.append(f"static {R} QJ{k}[{nv * nv}], QR{k}[{nv * nv}], QV{k}[{9 * nv}], QU{k}[{2 * (nv + 2)}], "
               f"QS{k}[{m}], QL{k}[{2 * nr}], PL{k}[{4 * n + 2}];")
    out.append(f"static int QI{k}[{2 * (nv + 2) + 2 * m}];")
    c1c2 = float(np.trace(qp._H) * np.trace(t.jinv))
    out.append(f"static qp_work QW{k} = {{{nv}, {nr}, CJ{k}, CROWS{k}, {_num(c1c2)}, QJ{k}, QR{k}, "
               + ", ".join(f"QV{k} + {i * nv}" for i in range(9))
               + f", QU{k}, QU{k} + {nv + 2}, QI{k}, QI{k} + {nv + 2}, QS{k}, QI{k} + {2 * (nv + 2)}, "
               f"QI{k} + {2 * (nv + 2) + m}, QL{k}, QL{k} + {nr}}};")
    uniform_ramp = n * c.rate_limit * d.piece_time if d.uniform else c.rate_limit * H
    floor = d.terminal_penalty * _slack_weight(d)
    h_min = float(h.min())
    scalars = [no, _MARGINS[t.margins], int(c.rate_limited)]
    reals = [d.alpha, H, c.lower, c.upper, float(t.move._steps[0]),
             uniform_ramp, al, d.terminal_penalty, floor, h_min,
             2.0 * d.r, 2.0 * d.q * H, 2.0 * d.q * H**2, H**no, al * H ** (no - 1), al * H**no, al * h_min, H**2,
             gain, mass, mass_lower, mass_upper]
    ptrs = [f"CC{k}", f"CD{k}", f"CSTEP{k}", f"CG{k}", f"CE{k}", f"CV{k}", f"CTP{k}", f"CRAMP{k}", f"CTU0{k}",
            f"CW{k}", f"CBEFORE{k}", f"CAFTER{k}", f"CROOM{k}", f"&QW{k}", f"PL{k}", f"PL{k} + {n}",
            f"PL{k} + {2 * n + 1}", f"PL{k} + {3 * n + 2}"]
    out.append(f"static const cdesign CD_{k} = {{{n}, " + ", ".join(str(v) for v in scalars) + ",\n    "
               + ", ".join(_num(v) for v in reals) + ",\n    " + ", ".join(ptrs) + "};")
    return "\n".join(out)


def functions(g: GeneratedC) -> str:
    """The C of the constrained moves: the QP solver, the decision logic, per loop its constants,
    and ``name_constrained_plan`` (empty without constrained loops)."""
    if not g.constrained:
        return ""
    n, R = g.name, f"{g.name}_real"
    text = (_SOLVER.replace("REAL", R).replace("TERMINAL_RTOL", _num(TERMINAL_RTOL))
            .replace("SNAP_RTOL", _num(SNAP_RTOL)).replace("FEASIBILITY_RTOL", _num(FEASIBILITY_RTOL)))
    loops = "\n\n".join(_loop_c(t, R) for t in g.constrained)
    cases = "\n".join(f"    case {t.loop}: D = &CD_{t.loop}; break;" for t in g.constrained)
    return f"""{text}
{loops}

int {n}_constrained_plan(int loop, {R} e0, {R} a, {R} u_prev, {R} v0, {R} *inputs)
{{
    const cdesign *D = 0;
    unsigned long solves = 0;
    int k, ok;
    switch (loop) {{
{cases}
    default: return -2;
    }}
    ok = plan(D, e0, a, u_prev, v0, &solves);
    for (k = 0; k < D->n; ++k) inputs[k] = ok == 1 ? D->inputs[k] : ({R})NAN;
    return ok;
}}

unsigned long {n}_qp_count(const {n}_state *s, int which)
{{
    return which == 0 ? s->qp_moves : which == 1 ? s->qp_solves : s->qp_failures;
}}
"""


def wrap_moves(g: GeneratedC, moves: str) -> str:
    """The hold move's block with the constrained loops' moves replacing their unconstrained ones."""
    N = g.name.upper()
    R = f"{g.name}_real"
    calls = []
    for t in g.constrained:
        k, j = t.loop, t.input_index
        v0 = f"s->est[{k}].last_ydot" if t.qp.design.order == 2 else "0.0"
        calls.append(f"            s->u[{j}] = constrained_move(&CD_{k}, &s->qp_moves, &s->qp_solves, &s->qp_failures, "
                     f"e[{k}], s->a[{k}], up[{j}], {v0}, s->u[{j}], &cfault);")
    return (f"        if (finite) {{\n"
            f"            {R} up[{N}_N_INPUTS];  /* the inputs applied now (the rate limit's u_prev) */\n"
            f"            int cfault = 0;\n"
            f"            for (j = 0; j < {N}_N_INPUTS; ++j) up[j] = s->u[j];\n"
            f"    {moves.replace(chr(10), chr(10) + '    ')}\n"
            + "\n".join(calls) + "\n"
            f"            if (cfault) {{  /* ConstrainedUltraLocalQP.solve raises: hold the input */\n"
            f"                for (j = 0; j < {N}_N_INPUTS; ++j) s->u[j] = up[j];\n"
            f"                fault = 1;\n"
            f"            }} else {{\n"
            f"                moved = 1;\n"
            f"            }}\n        }}\n    }}")
