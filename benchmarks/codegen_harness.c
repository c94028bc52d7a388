/* codegen_harness.c: the timing and replay harness of benchmarks/bench_codegen.py.
 *
 * Reads a run from stdin (one line per sample: the L loops' measured outputs, then their
 * set-points, as examples/embedded/main.c reads them) into static arrays, then
 *
 *   harness replay           writes the input vector after each sample, one line each (%.17g);
 *   harness time CALLS REPS  calls NAME_step CALLS times over the run (replayed from the start,
 *                            NAME_reset at each wrap, so every call is a step of the recorded
 *                            closed loop), REPS times, and prints
 *                            "state_bytes ns_per_call_min ns_per_call_median checksum".
 *
 * CPU time (clock()): the machine may be busy, and the process's own time is what a core spends.
 * Build: cc -std=c99 ... -DCTRL_NAME=x -DCTRL_UPPER=X -DCTRL_HEADER='"x.h"' -DMAX_SAMPLES=n
 *        -I<dir> codegen_harness.c x.c -lm
 */
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include CTRL_HEADER

#define PASTE_(a, b) a##b
#define PASTE(a, b) PASTE_(a, b)
#define CTRL(suffix) PASTE(CTRL_NAME, suffix)
#define N_LOOPS PASTE(CTRL_UPPER, _N_LOOPS)
#define N_INPUTS PASTE(CTRL_UPPER, _N_INPUTS)
#define MAX_REPS 64

typedef CTRL(_real) real;

static real data[MAX_SAMPLES][2 * N_LOOPS];
static CTRL(_state) state;

static long read_run(void)
{
    long n = 0;
    int j;
    double v;
    for (;;) {
        for (j = 0; j < 2 * N_LOOPS; ++j) {
            char word[64];
            if (scanf("%63s", word) != 1) {
                if (j == 0) return n;
                fprintf(stderr, "sample %ld: %d numbers of %d\n", n, j, 2 * N_LOOPS);
                exit(1);
            }
            if (n >= MAX_SAMPLES) {
                fprintf(stderr, "more than MAX_SAMPLES = %d samples: rebuild with a larger -DMAX_SAMPLES\n", MAX_SAMPLES);
                exit(1);
            }
            v = strtod(word, NULL);  /* strtod reads "nan" (a dropout) */
            data[n][j] = (real)v;
        }
        ++n;
    }
}

static int by_value(const void *a, const void *b)
{
    const double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv)
{
    real u[N_INPUTS];
    const long n = read_run();
    long i, k;
    int j, r;
    if (n == 0) {
        fprintf(stderr, "no samples on stdin\n");
        return 1;
    }
    if (argc == 2 && argv[1][0] == 'r') {
        CTRL(_init)(&state);
        for (k = 0; k < n; ++k) {
            CTRL(_step)(&state, data[k], data[k] + N_LOOPS, u);
            for (j = 0; j < N_INPUTS; ++j) printf(j ? " %.17g" : "%.17g", (double)u[j]);
            putchar('\n');
        }
        return 0;
    }
    if (argc == 4 && argv[1][0] == 't') {
        const long calls = atol(argv[2]);
        const int reps = atoi(argv[3]) < MAX_REPS ? atoi(argv[3]) : MAX_REPS;
        double ns[MAX_REPS], checksum = 0;
        for (r = 0; r < reps; ++r) {
            clock_t start;
            CTRL(_init)(&state);
            k = 0;
            start = clock();
            for (i = 0; i < calls; ++i) {
                CTRL(_step)(&state, data[k], data[k] + N_LOOPS, u);
                checksum += (double)u[0];  /* used: the calls cannot be dropped */
                if (++k == n) {
                    k = 0;
                    CTRL(_reset)(&state);
                }
            }
            ns[r] = (double)(clock() - start) / CLOCKS_PER_SEC * 1e9 / (double)calls;
        }
        qsort(ns, (size_t)reps, sizeof ns[0], by_value);
        printf("%lu %.3f %.3f %.17g\n", CTRL(_state_size)(), ns[0], ns[reps / 2], checksum);
        return 0;
    }
    fprintf(stderr, "usage: %s replay | time CALLS REPEATS  (the run on stdin)\n", argv[0]);
    return 2;
}
