/* ---- cascaded PID (baselines/pid.py, _pid_kernel), line for line in float32 ---- */

void ${P}_reset(${P}_state *st)
{
    *st = qg_zero_state;
}

void ${P}_init(${P}_state *st)
{
    ${P}_reset(st);
}

int ${P}_step(${P}_state *st, const float measured[12], const float reference[12], float omega[4])
{
    const float *m = measured, *r = reference;
    const float phi = m[6], theta = m[7], psi = m[8];
    const float pr = m[9], qr = m[10], rr = m[11];
    const int first = !st->initialized;
    float ex, ey, ez, ax, ay, az, fx, fy, fz, fn, cps, sps, fxp, fyp, s, phi_d, theta_d, psi_d, thrust;
    float R[9], dphi, dtheta, dpsi, cf, sf, ct, st_, p_d, q_d, r_d, ep, eq, er, alx, aly, alz, tx, ty, tz;
    int j, sat;

    /* position PID -> acceleration command */
    ex = r[0] - m[0];
    ey = r[1] - m[1];
    ez = r[2] - m[2];
    qg_integrate_position_error(st->ipos, ex, ey, ez, QG_DT, st->limited || st->saturated, G_KI_XY, G_KI_Z,
                                G_I_ACC_MAX);
    ax = r[6] + G_KP_XY * ex + G_KD_XY * (r[3] - m[3]) + G_KI_XY * st->ipos[0];
    ay = r[7] + G_KP_XY * ey + G_KD_XY * (r[4] - m[4]) + G_KI_XY * st->ipos[1];
    az = r[8] + G_KP_Z * ez + G_KD_Z * (r[5] - m[5]) + G_KI_Z * st->ipos[2];
    st->limited = qg_limit_accel(&ax, &ay, &az, G_ACC_XY_MAX, G_ACC_Z_MAX, G_TAN_TILT, QG_G);

    /* thrust direction -> desired roll/pitch (exact inversion), thrust */
    fx = ax;
    fy = ay;
    fz = az + QG_G;
    fn = sqrtf(fx * fx + fy * fy + fz * fz);
    fx /= fn;
    fy /= fn;
    fz /= fn;
    cps = cosf(psi);
    sps = sinf(psi);
    fxp = cps * fx + sps * fy;
    fyp = -sps * fx + cps * fy;
    s = qg_clamp(-fyp, -1.0f, 1.0f);
    phi_d = asinf(s);
    theta_d = atan2f(fxp, fz);
    psi_d = r[9];
    st->attitude_command[0] = phi_d;
    st->attitude_command[1] = theta_d;
    st->attitude_command[2] = psi_d;
    qg_euler_to_rotmat(phi, theta, psi, R);
    thrust = QG_MASS * fn * (fx * R[2] + fy * R[5] + fz * R[8]);
    if (thrust < G_THRUST_MIN) {
        thrust = G_THRUST_MIN;
    }

    /* attitude P (+ feed-forward) -> desired body rates */
    if (first) {
        st->prev_att[0] = phi_d;
        st->prev_att[1] = theta_d;
        st->datt[0] = 0.0f;
        st->datt[1] = 0.0f;
    }
    st->datt[0] += G_ALPHA_FF * ((phi_d - st->prev_att[0]) / QG_DT - st->datt[0]);
    st->datt[1] += G_ALPHA_FF * ((theta_d - st->prev_att[1]) / QG_DT - st->datt[1]);
    st->prev_att[0] = phi_d;
    st->prev_att[1] = theta_d;
    dphi = G_K_ATT_XY * (phi_d - phi) + G_ATT_FF * st->datt[0];
    dtheta = G_K_ATT_XY * (theta_d - theta) + G_ATT_FF * st->datt[1];
    dpsi = G_K_ATT_Z * qg_wrap_pi(psi_d - psi) + r[10];
    cf = cosf(phi);
    sf = sinf(phi);
    ct = cosf(theta);
    st_ = sinf(theta);
    p_d = qg_clamp(dphi - st_ * dpsi, -G_RATE_MAX_XY, G_RATE_MAX_XY);
    q_d = qg_clamp(cf * dtheta + sf * ct * dpsi, -G_RATE_MAX_XY, G_RATE_MAX_XY);
    r_d = qg_clamp(-sf * dtheta + cf * ct * dpsi, -G_RATE_MAX_Z, G_RATE_MAX_Z);

    /* body-rate PID (D on the filtered measured angular acceleration) */
    if (first) {
        st->prev_rate[0] = pr;
        st->prev_rate[1] = qr;
        st->prev_rate[2] = rr;
        st->drate[0] = 0.0f;
        st->drate[1] = 0.0f;
        st->drate[2] = 0.0f;
    }
    st->drate[0] += G_ALPHA_D * ((pr - st->prev_rate[0]) / QG_DT - st->drate[0]);
    st->drate[1] += G_ALPHA_D * ((qr - st->prev_rate[1]) / QG_DT - st->drate[1]);
    st->drate[2] += G_ALPHA_D * ((rr - st->prev_rate[2]) / QG_DT - st->drate[2]);
    st->prev_rate[0] = pr;
    st->prev_rate[1] = qr;
    st->prev_rate[2] = rr;
    ep = p_d - pr;
    eq = q_d - qr;
    er = r_d - rr;
    if (!st->saturated) {
        st->irate[0] += ep * QG_DT;
        st->irate[1] += eq * QG_DT;
        st->irate[2] += er * QG_DT;
    }
    for (j = 0; j < 3; j++) {
        float ki = j == 2 ? G_KI_RATE_Z : G_KI_RATE_XY;
        if (ki > 0.0f) {
            st->irate[j] = qg_clamp(st->irate[j], -G_RATE_I_MAX / ki, G_RATE_I_MAX / ki);
        } else {
            st->irate[j] = 0.0f;
        }
    }
    alx = G_KP_RATE_XY * ep + G_KI_RATE_XY * st->irate[0] - G_KD_RATE_XY * st->drate[0];
    aly = G_KP_RATE_XY * eq + G_KI_RATE_XY * st->irate[1] - G_KD_RATE_XY * st->drate[1];
    alz = G_KP_RATE_Z * er + G_KI_RATE_Z * st->irate[2] - G_KD_RATE_Z * st->drate[2];
    /* tau = J alpha + Omega x J Omega (nominal inertia) */
    tx = QG_JX * alx + (QG_JZ - QG_JY) * qr * rr;
    ty = QG_JY * aly + (QG_JX - QG_JZ) * rr * pr;
    tz = QG_JZ * alz + (QG_JY - QG_JX) * pr * qr;

    sat = qg_mix(thrust, tx, ty, tz, omega);
    st->saturated = sat;
    st->initialized = 1;
    return sat;
}
