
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
    const ${real} *J0;             /* L^-T of H = L L', row-major nv x nv */
    const ${real} *rows;           /* the rows, row-major nr x nv */
    ${real} c1c2;                  /* trace(H) trace(J0): the scale of the stopping test */
    ${real} *J, *R, *x, *z, *d, *r, *xo, *np, *g, *lb, *ub;      /* nv x nv, nv x nv, then nv each */
    ${real} *u, *uo;               /* the active set's multipliers (nv + 2) */
    int *A, *Ao;                /* the active set (nv + 2) */
    ${real} *s;                    /* constraint values c_i'x - b_i (2 nv + 2 nr) */
    int *iai, *excl;            /* inactive index (-1: active), not excluded (2 nv + 2 nr) */
    ${real} *lo, *hi;              /* the rows' bounds (nr) */
} qp_work;

/* c_i'x - b_i (INFINITY for an infinite bound: never violated); b_i in *b when b is given */
static ${real} qp_value(const qp_work *w, int i, const ${real} *x, ${real} *b, ${real} *size)
{
    const int nv = w->nv;
    ${real} bi, cx = 0, cabs = 0;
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
        const ${real} *row = w->rows + r * nv;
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

static void qp_normal(const qp_work *w, int i, ${real} *out)
{
    const int nv = w->nv;
    int j;
    for (j = 0; j < nv; ++j) out[j] = 0;
    if (i < nv) out[i] = 1;
    else if (i < 2 * nv) out[i - nv] = -1;
    else {
        const int r = (i - 2 * nv) % w->nr;
        const ${real} sign = (i - 2 * nv) >= w->nr ? -1 : 1;
        for (j = 0; j < nv; ++j) out[j] = sign * w->rows[r * nv + j];
    }
}

/* every constraint holds at x to ${feasibility_rtol} (a guard against a solve lost to rounding) */
static int qp_feasible(const qp_work *w)
{
    const int m = 2 * w->nv + 2 * w->nr;
    int i;
    ${real} b, size;
    for (i = 0; i < w->nv; ++i) if (!isfinite(w->x[i])) return 0;
    for (i = 0; i < m; ++i) {
        const ${real} v = qp_value(w, i, w->x, &b, &size);
        if (v < -${feasibility_rtol} * (1 + fabs(b) + size)) return 0;
    }
    return 1;
}

/* add the constraint of d = J'n to the active set: Givens rotations zero d[iq+1..] */
static int qp_add(qp_work *w, int *iq, ${real} *R_norm)
{
    const int n = w->nv;
    int j, k;
    ${real} cc, ss, h, xny, t1, t2;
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
    ${real} cc, ss, h, xny, t1, t2;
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
    ${real} R_norm = 1, t, t1, t2, ss, psi, zz, zn, tmp;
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
    ${real} alpha, horizon, lower, upper, step0;
    ${real} ramp, al, tp, floor_, h_min;      /* penalties() */
    ${real} two_r, two_q_h, two_q_h2, h_o, al_h1, al_ho, al_hmin, h_sq;
    ${real} gain, mass, mass_lower, mass_upper;  /* the knapsack margins (order 2) */
    const ${real} *c, *dd, *steps;             /* the unconstrained plan's shape, the moves' limits (n) */
    const ${real} *G, *E, *V, *Tp;             /* g_u = G p; errors = E (u, p); rates = V (u, p); T_p */
    const ${real} *ramps, *tu0, *w, *before, *after, *room;  /* the reach margins */
    qp_work *qp;
    ${real} *inputs, *errors, *rates, *saved;  /* scratch: n, n + 1, n + 1, n */
} cdesign;

/* ConstrainedUltraLocalQP.penalties: (rho, rho_far) */
static void penalties(const cdesign *D, ${real} e0, ${real} a, ${real} u_prev, ${real} v0, ${real} *rho, ${real} *far)
{
    const ${real} H = D->horizon, al = D->al;
    const ${real} e_ref = fabs(e0) + H * fabs(v0);
    ${real} reach[4], u_s, e_s, r;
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
        ${real} u_v = u_s, e_v;
        if ((fabs(v0) + fabs(a) * H) / D->al_hmin > u_v) u_v = (fabs(v0) + fabs(a) * H) / D->al_hmin;
        e_v = e_ref + (fabs(a) + al * u_v) * D->h_sq;
        *far = D->tp * (D->two_r * u_v / D->al_hmin + D->two_q_h2 * e_v / D->h_min);
    }
    *rho = r > 0 ? r : D->floor_;
    if (!(*far > 0)) *far = D->floor_;
}

static ${real} dotn(const ${real} *a, const ${real} *b, int n)
{
    ${real} s = 0;
    int i;
    for (i = 0; i < n; ++i) s += a[i] * b[i];
    return s;
}

/* _reach_margins: the smallest margin (>= 0 iff the terminal is within reach), NAN: no closed form */
static ${real} reach_margin(const cdesign *D, ${real} lo0, ${real} hi0, const ${real} *target)
{
    const int n = D->n;
    ${real} ends[2], m, mm;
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
        const ${real} S = target[1] / D->gain;
        for (e = 0; e < 2; ++e) {  /* the mass first (early), then last */
            const ${real} *X = e == 0 ? D->before : D->after, *Y = e == 0 ? D->after : D->before;
            ends[e] = 0;
            for (k = 0; k < n; ++k) {
                ${real} u;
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
static int solve_once(const cdesign *D, const ${real} *data, ${real} cap, int *missed, int *reach)
{
    const int n = D->n, no = D->order;
    const ${real} e0 = data[0], v0 = data[1], a = data[2], u_prev = data[3], H = D->horizon;
    qp_work *w = D->qp;
    ${real} target[2], lo0, hi0, margin, scale, rho, e_max, residual, e_tol, tol, tmp;
    const ${real} p[3] = {data[0], data[1], data[2]};
    int i, k;
    lo0 = fmin(fmax(D->lower, u_prev - D->step0), D->upper);
    hi0 = fmax(fmin(D->upper, u_prev + D->step0), D->lower);
    for (i = 0; i < no; ++i) target[i] = -(D->Tp[3 * i] * p[0] + D->Tp[3 * i + 1] * p[1] + D->Tp[3 * i + 2] * p[2]);
    margin = reach_margin(D, lo0, hi0, target);
    scale = fabs(e0) + H * fabs(v0) + fabs(a) * D->h_o;
    rho = (!isnan(margin) && margin < -${terminal_rtol} * scale) ? data[5] : data[4];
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
        ${real} u = fmin(fmax(w->x[k], w->lb[k]), w->ub[k]);
        tol = ${snap_rtol} * fmax(1.0, fabs(u));
        if (u - w->lb[k] <= tol) u = w->lb[k];
        if (w->ub[k] - u <= tol) u = w->ub[k];
        D->inputs[k] = u;
    }
    e_max = 0;
    for (i = 0; i <= n; ++i) {
        const ${real} *row = D->E + i * (n + 3);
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
    e_tol = ${terminal_rtol} * e_tol;
    *missed = !(residual <= e_tol);
    *reach = isnan(margin) ? -1 : (margin >= -e_tol);
    return 1;
}

/* ConstrainedUltraLocalQP.solve: 1 solved (D->inputs), 0 failed, -1 non-finite data */
static int plan(const cdesign *D, ${real} e0, ${real} a, ${real} u_prev, ${real} v0, unsigned long *solves)
{
    ${real} data[6];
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
static ${real} constrained_move(const cdesign *D, unsigned long *moves, unsigned long *solves, unsigned long *failures,
                             ${real} e0, ${real} a, ${real} u_prev, ${real} v0, ${real} u_free, int *fault)
{
    const int n = D->n;
    int k, inside = 1, ok;
    ${real} prev = u_prev;
    for (k = 0; k < n; ++k) {
        const ${real} u = (e0 * D->c[k] + v0 * D->dd[k] - a) / D->alpha;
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
        const ${real} lo = fmin(fmax(D->lower, u_prev - D->steps[0]), D->upper);  /* u_0's bounds */
        const ${real} hi = fmax(fmin(D->upper, u_prev + D->steps[0]), D->lower);  /* (rate limit too) */
        *failures += 1;
        return fmin(fmax(u_free, lo), hi);
    }
    return D->inputs[0];
}

${loops}

int ${name}_constrained_plan(int loop, ${real} e0, ${real} a, ${real} u_prev, ${real} v0, ${real} *inputs)
{
    const cdesign *D = 0;
    unsigned long solves = 0;
    int k, ok;
    switch (loop) {
${cases}
    default: return -2;
    }
    ok = plan(D, e0, a, u_prev, v0, &solves);
    for (k = 0; k < D->n; ++k) inputs[k] = ok == 1 ? D->inputs[k] : (${real})NAN;
    return ok;
}

unsigned long ${name}_qp_count(const ${name}_state *s, int which)
{
    return which == 0 ? s->qp_moves : which == 1 ? s->qp_solves : s->qp_failures;
}
