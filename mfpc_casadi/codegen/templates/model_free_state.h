    int has_a;                  /* F frozen at a control instant (MFPC) */
    ${name}_real a[${NAME}_N_LOOPS];        /* F frozen at the last control instant (MFPC) */
