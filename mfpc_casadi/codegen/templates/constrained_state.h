    unsigned long qp_moves;     /* constrained moves that solved the QP (a bound or rate active) */
    unsigned long qp_solves;    /* QP solves (1 to 3 per such move) */
    unsigned long qp_failures;  /* moves whose QP failed: the clipped unconstrained move applied */
