    {
        int finite = 1;
        for (j = 0; j < ${NAME}_N_LOOPS; ++j) finite = finite && isfinite(dy[j]);
        if (control_instant) {
            if (ready && finite)  /* ip_law on the homeostat */
                for (j = 0; j < ${NAME}_N_LOOPS; ++j) s->du[j] = -(F[j] + GAIN[j] * dy[j]) / ALPHA[r][j];
            else if (finite)  /* no estimate yet: the nominal input alone */
                for (j = 0; j < ${NAME}_N_LOOPS; ++j) s->du[j] = 0;
            /* else a missing measurement: keep the last correction */
        }
        if (${when}) {  /* "play": u*(t) + du at every sample; "hold": at control instants */
            for (j = 0; j < ${NAME}_N_INPUTS; ++j) s->u[j] = USTAR[r][j];
            for (j = 0; j < ${NAME}_N_LOOPS; ++j) s->u[IN[j]] += s->du[j];
            moved = 1;
        }
    }
    s->k += 1;
