${freeze}
    if (${when}) {
${error_check}
        if (finite) {
            ${real} up[${NAME}_N_INPUTS];  /* the inputs applied now (the rate limit's u_prev) */
            int cfault = 0;
            for (j = 0; j < ${NAME}_N_INPUTS; ++j) up[j] = s->u[j];
${moves}
${calls}
            if (cfault) {  /* ConstrainedUltraLocalQP.solve raises: hold the input */
                for (j = 0; j < ${NAME}_N_INPUTS; ++j) s->u[j] = up[j];
                fault = 1;
            } else {
                moved = 1;
            }
        }
    }
