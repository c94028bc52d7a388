    for (j = 0; j < ${NAME}_N_LOOPS; ++j)  /* the set-point must be the tabulated one */
        if (!(setpoint[j] == SETPOINT[r][j] || (isnan(setpoint[j]) && isnan(SETPOINT[r][j])))) fault = 1;
