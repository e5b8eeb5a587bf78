/* Times one step of an export on this host (host only, not part of an export): the median over
 * repeats of the mean ns per step over the cost flight. QG_HEADER names the export's header. */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <time.h>

#include QG_HEADER
#include "cost_inputs.h"

#define QG_STEPS 1000
#define QG_REPEATS 9

static double qg_now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

int main(void)
{
    static float m[QG_STEPS][12], r[QG_STEPS][12];
    static QG_ENTRANT_STATE st;
    double ns[QG_REPEATS], tmp;
    float o[4], sink = 0.0f;
    int k, i, j;
    for (k = 0; k < QG_STEPS; k++) {
        QG_COST_INPUTS(k, m[k], r[k]);
    }
    for (i = 0; i < QG_REPEATS; i++) {
        double t0;
        QG_ENTRANT_INIT(&st);
        t0 = qg_now_ns();
        for (k = 0; k < QG_STEPS; k++) {
            QG_ENTRANT_STEP(&st, m[k], r[k], o);
            sink += o[0];
        }
        ns[i] = (qg_now_ns() - t0) / QG_STEPS;
    }
    for (i = 0; i < QG_REPEATS; i++) { /* sort for the median */
        for (j = i + 1; j < QG_REPEATS; j++) {
            if (ns[j] < ns[i]) {
                tmp = ns[i];
                ns[i] = ns[j];
                ns[j] = tmp;
            }
        }
    }
    printf("{\"ns_per_step\": %.1f, \"state_bytes\": %d, \"sink\": %g}\n", ns[QG_REPEATS / 2], (int)sizeof(st), (double)sink);
    return 0;
}
