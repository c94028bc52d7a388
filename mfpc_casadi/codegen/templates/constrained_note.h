
 * Constrained loops ${which}: when the closed-form plan leaves the bounds or
 * the rate limit, a QP (dense Goldfarb-Idnani dual active set, static scratch: not
 * thread-safe) gives the move (mfpc_casadi.codegen.constrained). s->qp_moves counts those
 * moves, s->qp_solves the solves, s->qp_failures the moves whose QP failed (the clipped
 * unconstrained move was applied, as the Python controller does). A solve stops after
 * QP_MAX_ITER iterations (default 20 (m + n) for n variables, m constraints; -D to change).
 * ${name}_constrained_plan(loop, e0, a, u_prev, v0, inputs) solves one plan (the n inputs):
 * 1 solved, 0 failed, -1 non-finite data, -2 not a constrained loop;
 * ${name}_qp_count(s, 0 / 1 / 2) returns qp_moves / qp_solves / qp_failures.
 *
