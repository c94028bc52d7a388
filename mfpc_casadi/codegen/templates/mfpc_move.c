${freeze}
    if (${when}) {
${error_check}
        if (finite) {
${moves}
            moved = 1;
        }
    }
