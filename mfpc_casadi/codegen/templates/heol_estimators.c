    while (s->row + 1 < NROWS && s->k >= ROW_START[s->row + 1]) s->row += 1;
    r = s->row;
${check}
    for (j = 0; j < ${NAME}_N_LOOPS; ++j) dy[j] = ym[j] - YSTAR[r][j];
    if (!s->has_prev) {  /* k = 0: the input held before the run, relative to u*(0) */
        for (j = 0; j < ${NAME}_N_LOOPS; ++j) {
            s->ustar_prev[j] = USTAR[r][IN[j]];
            s->alpha_prev[j] = ALPHA[r][j];
        }
        s->has_prev = 1;
    }
${calls}
    for (j = 0; j < ${NAME}_N_LOOPS; ++j) {
        s->ustar_prev[j] = USTAR[r][IN[j]];
        s->alpha_prev[j] = ALPHA[r][j];
    }
