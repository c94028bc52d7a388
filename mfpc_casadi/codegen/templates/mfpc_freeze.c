    if (ready && control_instant) {  /* F frozen at the control instant */
        for (j = 0; j < ${NAME}_N_LOOPS; ++j) s->a[j] = F[j];
        s->has_a = 1;
    }
