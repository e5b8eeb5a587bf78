/* The synthetic flight the cost harnesses step an export through (host only): a slow lateral
 * sine around a hover at 5 m with small attitude and rate oscillations. */
#define QG_COST_INPUTS(k, m, r)                                                                  \
    do {                                                                                         \
        double t_ = 0.01 * (k);                                                                  \
        int j_;                                                                                  \
        for (j_ = 0; j_ < 12; j_++) {                                                            \
            (m)[j_] = 0.0f;                                                                      \
            (r)[j_] = 0.0f;                                                                      \
        }                                                                                        \
        (r)[2] = 5.0f;                                                                           \
        (r)[0] = (float)sin(0.5 * t_);                                                           \
        (r)[3] = (float)(0.5 * cos(0.5 * t_));                                                   \
        (r)[6] = (float)(-0.25 * sin(0.5 * t_));                                                 \
        (m)[0] = (float)((double)(r)[0] + 0.05 * sin(3.0 * t_));                                 \
        (m)[2] = (float)(5.0 + 0.03 * cos(2.0 * t_));                                            \
        (m)[6] = (float)(0.02 * sin(5.0 * t_));                                                  \
        (m)[7] = (float)(0.02 * cos(4.0 * t_));                                                  \
        (m)[9] = (float)(0.1 * cos(5.0 * t_));                                                   \
        (m)[10] = (float)(-0.08 * sin(4.0 * t_));                                                \
    } while (0)
