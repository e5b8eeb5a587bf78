/* Host-side test harness (not part of an export): batch entry points over double arrays, so
 * that ctypes can fly an exported entrant in the batched simulator. QG_HEADER names its header. */
#include QG_HEADER

int qg_harness_state_size(void)
{
    return (int)sizeof(QG_ENTRANT_STATE);
}

void qg_harness_reset(void *states, int n, const unsigned char *mask)
{
    QG_ENTRANT_STATE *s = (QG_ENTRANT_STATE *)states;
    int i;
    for (i = 0; i < n; i++) {
        if (mask[i]) {
            QG_ENTRANT_RESET(&s[i]);
        }
    }
}

void qg_harness_init(void *states, int n)
{
    QG_ENTRANT_STATE *s = (QG_ENTRANT_STATE *)states;
    int i;
    for (i = 0; i < n; i++) {
        QG_ENTRANT_INIT(&s[i]);
    }
}

void qg_harness_step(void *states, int n, const double *measured, const double *reference, double *omega,
                     unsigned char *saturated, double *attitude_command)
{
    QG_ENTRANT_STATE *s = (QG_ENTRANT_STATE *)states;
    float m[12], r[12], o[4];
    int i, j;
    for (i = 0; i < n; i++) {
        for (j = 0; j < 12; j++) {
            m[j] = (float)measured[12 * i + j];
            r[j] = (float)reference[12 * i + j];
        }
        saturated[i] = (unsigned char)QG_ENTRANT_STEP(&s[i], m, r, o);
        for (j = 0; j < 4; j++) {
            omega[4 * i + j] = (double)o[j];
        }
        for (j = 0; j < 3; j++) {
            attitude_command[3 * i + j] = (double)s[i].attitude_command[j];
        }
    }
}
