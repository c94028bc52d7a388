${freeze}
    if (ready && s->has_a) {
        if (control_instant) {
            int finite = 1;
            for (j = 0; j < ${NAME}_N_LOOPS; ++j) finite = finite && isfinite(ym[j]);
            s->has_plan = 0;  /* a missing measurement drops the plan */
            if (finite) {
                for (j = 0; j < ${NAME}_N_LOOPS; ++j) {
                    s->plan_sp[j] = setpoint[j];
                    s->plan_e0[j] = ym[j] - setpoint[j];
                    if (!isfinite(s->plan_e0[j])) fault = 1;  /* mfpc_closed_form raises on a NaN set-point */
                }
                s->has_plan = !fault;
                s->k_plan = s->k;
            }
        }
        if (s->has_plan) {
            ${real} yp0, yp1;
            const ${real} tau = ${tau};
${plays}
            moved = 1;
        }
    }
    s->k += 1;
