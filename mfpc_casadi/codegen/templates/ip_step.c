    if (control_instant && ready) {
${error_check}
        if (finite) {  /* a missing measurement: hold rather than act on NaN */
${moves}
            moved = 1;
        }
    }
