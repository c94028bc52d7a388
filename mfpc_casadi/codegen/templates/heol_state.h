    unsigned long k;            /* samples since reset */
    int row;                    /* the row of the nominal table in force */
    int has_prev;               /* u*, alpha of the previous sample known */
    ${name}_real du[${NAME}_N_LOOPS];       /* the homeostat corrections (held between control instants) */
    ${name}_real ustar_prev[${NAME}_N_LOOPS];  /* u* of each loop's input at the previous sample */
    ${name}_real alpha_prev[${NAME}_N_LOOPS];  /* alpha at the previous sample */
