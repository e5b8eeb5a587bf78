/* ---- position-loop helpers shared by PID and SE(3) (baselines.pid) ---- */

/* Acceleration and tilt limits (baselines.pid.limit_accel); returns 1 when a limit acted. */
static int qg_limit_accel(float *ax, float *ay, float *az, float acc_xy_max, float acc_z_max, float tan_tilt,
                          float g)
{
    int limited = 0;
    float h, hmax, tilt_cap;
    if (*az > acc_z_max) {
        *az = acc_z_max;
        limited = 1;
    } else if (*az < -acc_z_max) {
        *az = -acc_z_max;
        limited = 1;
    }
    h = sqrtf(*ax * *ax + *ay * *ay);
    hmax = acc_xy_max;
    tilt_cap = (*az + g) * tan_tilt;
    if (tilt_cap < hmax) {
        hmax = tilt_cap;
    }
    if (h > hmax) {
        float s = hmax / h;
        *ax *= s;
        *ay *= s;
        limited = 1;
    }
    return limited;
}

/* Position-error integral with anti-windup (baselines.pid.integrate_position_error): frozen
 * while `freeze`, clamped so that |ki * integral| <= imax, zero where ki = 0. */
static void qg_integrate_position_error(float integral[3], float ex, float ey, float ez, float dt, int freeze,
                                        float ki_xy, float ki_z, float imax)
{
    int j;
    if (!freeze) {
        integral[0] += ex * dt;
        integral[1] += ey * dt;
        integral[2] += ez * dt;
    }
    for (j = 0; j < 3; j++) {
        float ki = j == 2 ? ki_z : ki_xy;
        if (ki > 0.0f) {
            integral[j] = qg_clamp(integral[j], -imax / ki, imax / ki);
        } else {
            integral[j] = 0.0f;
        }
    }
}
