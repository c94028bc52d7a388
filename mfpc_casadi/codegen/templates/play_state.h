    unsigned long k;            /* samples since reset (play: time since the plan; wraps) */
    unsigned long k_plan;       /* sample of the last plan */
    int has_plan;
    ${name}_real plan_sp[${NAME}_N_LOOPS];   /* the plans' set-points */
    ${name}_real plan_e0[${NAME}_N_LOOPS];   /* the plans' initial errors */
