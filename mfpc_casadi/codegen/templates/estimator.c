/* a . b over n terms, in four partial sums: one chain of n dependent additions is what limits a
 * long window (the order-2 tanks': 60 samples); four independent ones overlap (52 -> 33 ns per
 * tanks update). numpy sums in its own order too, so agreement changes by rounding only. */
static ${real} dot(const ${real} *a, const ${real} *b, int n)
{
    ${real} s0 = 0, s1 = 0, s2 = 0, s3 = 0;
    int i = 0;
    for (; i + 4 <= n; i += 4) {
        s0 += a[i] * b[i];
        s1 += a[i + 1] * b[i + 1];
        s2 += a[i + 2] * b[i + 2];
        s3 += a[i + 3] * b[i + 3];
    }
    for (; i < n; ++i) s0 += a[i] * b[i];
    return (s0 + s1) + (s2 + s3);
}

/* The FIR estimate F = wy . y + alpha wu . u over the window, oldest sample first: the ring is
 * read from the oldest entry (p + 1) to its end, then from its start to the newest (p). */
static ${real} fir(${real} alpha, const ${real} *yb, int py, const ${real} *ub, int pu, int n, const ${real} *wy, const ${real} *wu)
{
    const ${real} sy = dot(yb + py + 1, wy, n - py) + dot(yb, wy + (n - py), py + 1);
    const ${real} su = dot(ub + pu + 1, wu, n - 1 - pu) + dot(ub, wu + (n - 1 - pu), pu + 1);
    return sy + alpha * su;
}

/* Order 2: a . b and a . c in one pass (the F and dy/dt weights read the same window), four
 * partial sums each: eight independent chains for the longest windows. */
static void dot2(const ${real} *a, const ${real} *b, const ${real} *c, int n, ${real} *ab, ${real} *ac)
{
    ${real} s0 = 0, s1 = 0, s2 = 0, s3 = 0, t0 = 0, t1 = 0, t2 = 0, t3 = 0;
    int i = 0;
    for (; i + 4 <= n; i += 4) {
        s0 += a[i] * b[i];
        t0 += a[i] * c[i];
        s1 += a[i + 1] * b[i + 1];
        t1 += a[i + 1] * c[i + 1];
        s2 += a[i + 2] * b[i + 2];
        t2 += a[i + 2] * c[i + 2];
        s3 += a[i + 3] * b[i + 3];
        t3 += a[i + 3] * c[i + 3];
    }
    for (; i < n; ++i) {
        s0 += a[i] * b[i];
        t0 += a[i] * c[i];
    }
    *ab = (s0 + s1) + (s2 + s3);
    *ac = (t0 + t1) + (t2 + t3);
}

/* Order 2: fir's F (weights wy, wu) and dy/dt (weights wdy, wdu) in one pass over the window. */
static void fir2(${real} alpha, const ${real} *yb, int py, const ${real} *ub, int pu, int n, const ${real} *wy, const ${real} *wu,
                 const ${real} *wdy, const ${real} *wdu, ${real} *F, ${real} *ydot)
{
    ${real} fy0, fy1, fu0, fu1, dy0, dy1, du0, du1;
    dot2(yb + py + 1, wy, wdy, n - py, &fy0, &dy0);
    dot2(yb, wy + (n - py), wdy + (n - py), py + 1, &fy1, &dy1);
    dot2(ub + pu + 1, wu, wdu, n - 1 - pu, &fu0, &du0);
    dot2(ub, wu + (n - 1 - pu), wdu + (n - 1 - pu), pu + 1, &fu1, &du1);
    *F = (fy0 + fy1) + alpha * (fu0 + fu1);
    *ydot = (dy0 + dy1) + alpha * (du0 + du1);
}

static void push(int *p, int length, ${real} *buf, ${real} v)
{
    *p = (*p + 1 == length) ? 0 : *p + 1;
    buf[*p] = v;
}

/* AlgebraicEstimator._refresh: F (and, order 2 -- wdy given --, dy/dt) from the full window. */
static int refresh(${name}_estimator *e, const ${real} *yb, const ${real} *ub, int n, const ${real} *wy, const ${real} *wu,
                   const ${real} *wdy, const ${real} *wdu, ${real} alpha)
{
    e->has_last = 1;
    if (wdy) {
        fir2(alpha, yb, e->py, ub, e->pu, n, wy, wu, wdy, wdu, &e->last, &e->last_ydot);
        return !(isfinite(e->last) && isfinite(e->last_ydot));
    }
    e->last = fir(alpha, yb, e->py, ub, e->pu, n, wy, wu);
    return !isfinite(e->last);
}

/* AlgebraicEstimator.update: the sample y (NaN: missing) and the input applied before it.
 * Returns nonzero when the estimate is not finite (the Python estimator raises there). */
static int update_estimator(${name}_estimator *e, ${real} *yb, ${real} *ub, int n, const ${real} *wy, const ${real} *wu,
                            const ${real} *wdy, const ${real} *wdu, ${real} alpha, int steady, ${real} y, ${real} u_prev)
{
    int j;
    if (e->first) {
        e->first = 0;
        if (steady && isfinite(y)) {  /* "steady": as if at rest before the run */
            for (j = 0; j <= n; ++j) yb[j] = y;
            for (j = 0; j < n; ++j) ub[j] = u_prev;
            e->py = n;
            e->pu = n - 1;
            e->ny = n + 1;
            e->y_last = y;
            return refresh(e, yb, ub, n, wy, wu, wdy, wdu, alpha);
        }
    }
    if (e->ny) push(&e->pu, n, ub, u_prev);
    if (!isfinite(y)) {
        e->missing += 1;
        if (!e->ny) return 0;
        /* the ultra-local model's prediction (the previous sample before any estimate) */
        if (!e->has_last) y = e->y_last;
        else if (!wdy) y = e->y_last + TS * (e->last + alpha * u_prev);
        else {  /* order 2: the model's parabola, and dy/dt moved on along it */
            y = e->y_last + TS * e->last_ydot + TS2_HALF * (e->last + alpha * u_prev);
            e->last_ydot = e->last_ydot + TS * (e->last + alpha * u_prev);
        }
        if (!isfinite(y)) return 1;
        push(&e->py, n + 1, yb, y);
        e->y_last = y;
        if (e->ny < n + 1) e->ny += 1;
        return 0;
    }
    push(&e->py, n + 1, yb, y);
    e->y_last = y;
    if (e->ny < n + 1) e->ny += 1;
    if (e->ny <= n) return 0;
    return refresh(e, yb, ub, n, wy, wu, wdy, wdu, alpha);
}
