        ${real} e[${NAME}_N_LOOPS];
        int finite = 1;
        for (j = 0; j < ${NAME}_N_LOOPS; ++j) {
            e[j] = ym[j] - setpoint[j];
            finite = finite && isfinite(e[j]);
        }
