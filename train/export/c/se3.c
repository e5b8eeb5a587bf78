/* ---- geometric SE(3) controller (baselines/se3.py, _se3_kernel), line for line in float32 ---- */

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
    const float wx = m[9], wy = m[10], wz = m[11];
    const int first = !st->initialized;
    float ex, ey, ez, evx, evy, evz, ax, ay, az, fx, fy, fz, fn, thrust, R[9];
    float b1x, b1y, b1z, b2x, b2y, b2z, b3x, b3y, b3z, nb1, ycx, ycy, psi_d, sth;
    float d00, d01, d02, d10, d11, d12, d20, d21, d22;
    float wdx, wdy, wdz, dwx, dwy, dwz;
    float e00, e01, e02, e10, e11, e12, e20, e21, e22, eRx, eRy, eRz;
    float wcx, wcy, wcz, dcx, dcy, dcz, eWx, eWy, eWz, hx, hy, hz, cx, cy, cz, kx, ky, kz, tx, ty, tz;
    int j, sat;

    /* translational errors (paper sign: e = x - x_d) */
    ex = m[0] - r[0];
    ey = m[1] - r[1];
    ez = m[2] - r[2];
    evx = m[3] - r[3];
    evy = m[4] - r[4];
    evz = m[5] - r[5];
    qg_integrate_position_error(st->ipos, ex, ey, ez, QG_DT, st->limited || st->saturated, G_KI_XY, G_KI_Z,
                                G_I_ACC_MAX);
    /* desired acceleration F_d/m - g e3, then the limits */
    ax = -G_KX_XY * ex - G_KV_XY * evx - G_KI_XY * st->ipos[0] + r[6];
    ay = -G_KX_XY * ey - G_KV_XY * evy - G_KI_XY * st->ipos[1] + r[7];
    az = -G_KX_Z * ez - G_KV_Z * evz - G_KI_Z * st->ipos[2] + r[8];
    st->limited = qg_limit_accel(&ax, &ay, &az, G_ACC_XY_MAX, G_ACC_Z_MAX, G_TAN_TILT, QG_G);
    fx = QG_MASS * ax;
    fy = QG_MASS * ay;
    fz = QG_MASS * (az + QG_G);
    fn = sqrtf(fx * fx + fy * fy + fz * fz);

    /* measured R and the collective thrust f = F_d . R e3 */
    qg_euler_to_rotmat(m[6], m[7], m[8], R);
    thrust = fx * R[2] + fy * R[5] + fz * R[8];
    if (thrust < G_THRUST_MIN) {
        thrust = G_THRUST_MIN;
    }

    /* desired attitude R_d = [b1, b2, b3] */
    b3x = fx / fn;
    b3y = fy / fn;
    b3z = fz / fn;
    psi_d = r[9];
    ycx = -sinf(psi_d);
    ycy = cosf(psi_d);
    b1x = ycy * b3z; /* b1 = y_c x b3 (y_c has no z component) */
    b1y = -ycx * b3z;
    b1z = ycx * b3y - ycy * b3x;
    nb1 = sqrtf(b1x * b1x + b1y * b1y + b1z * b1z);
    b1x /= nb1;
    b1y /= nb1;
    b1z /= nb1;
    b2x = b3y * b1z - b3z * b1y; /* b2 = b3 x b1 */
    b2y = b3z * b1x - b3x * b1z;
    b2z = b3x * b1y - b3y * b1x;
    d00 = b1x; d01 = b2x; d02 = b3x;
    d10 = b1y; d11 = b2y; d12 = b3y;
    d20 = b1z; d21 = b2z; d22 = b3z;
    sth = qg_clamp(-d20, -1.0f, 1.0f);
    st->attitude_command[0] = atan2f(d21, d22);
    st->attitude_command[1] = asinf(sth);
    st->attitude_command[2] = atan2f(d10, d00);

    /* W_d, W_d' from a filtered numerical derivative of R_d */
    if (first) {
        for (j = 0; j < 3; j++) {
            st->wd[j] = 0.0f;
            st->dwd[j] = 0.0f;
        }
    } else {
        const float *q = st->prev_rd;
        /* A = Rprev^T R_d; vee(1/2 (A - A^T)) */
        float A01 = q[0] * d01 + q[3] * d11 + q[6] * d21;
        float A02 = q[0] * d02 + q[3] * d12 + q[6] * d22;
        float A10 = q[1] * d00 + q[4] * d10 + q[7] * d20;
        float A12 = q[1] * d02 + q[4] * d12 + q[7] * d22;
        float A20 = q[2] * d00 + q[5] * d10 + q[8] * d20;
        float A21 = q[2] * d01 + q[5] * d11 + q[8] * d21;
        float rwx = 0.5f * (A21 - A12) / QG_DT;
        float rwy = 0.5f * (A02 - A20) / QG_DT;
        float rwz = 0.5f * (A10 - A01) / QG_DT;
        float owx = st->wd[0], owy = st->wd[1], owz = st->wd[2];
        float nwx = owx + G_ALPHA_F * (rwx - owx);
        float nwy = owy + G_ALPHA_F * (rwy - owy);
        float nwz = owz + G_ALPHA_F * (rwz - owz);
        st->wd[0] = nwx;
        st->wd[1] = nwy;
        st->wd[2] = nwz;
        st->dwd[0] += G_ALPHA_F * ((nwx - owx) / QG_DT - st->dwd[0]);
        st->dwd[1] += G_ALPHA_F * ((nwy - owy) / QG_DT - st->dwd[1]);
        st->dwd[2] += G_ALPHA_F * ((nwz - owz) / QG_DT - st->dwd[2]);
    }
    st->prev_rd[0] = d00; st->prev_rd[1] = d01; st->prev_rd[2] = d02;
    st->prev_rd[3] = d10; st->prev_rd[4] = d11; st->prev_rd[5] = d12;
    st->prev_rd[6] = d20; st->prev_rd[7] = d21; st->prev_rd[8] = d22;
    wdx = G_FF * st->wd[0];
    wdy = G_FF * st->wd[1];
    wdz = G_FF * st->wd[2];
    dwx = G_FF * st->dwd[0];
    dwy = G_FF * st->dwd[1];
    dwz = G_FF * st->dwd[2];

    /* attitude errors: E = R_d^T R, e_R = 1/2 vee(E - E^T) */
    e00 = d00 * R[0] + d10 * R[3] + d20 * R[6];
    e01 = d00 * R[1] + d10 * R[4] + d20 * R[7];
    e02 = d00 * R[2] + d10 * R[5] + d20 * R[8];
    e10 = d01 * R[0] + d11 * R[3] + d21 * R[6];
    e12 = d01 * R[2] + d11 * R[5] + d21 * R[8];
    e20 = d02 * R[0] + d12 * R[3] + d22 * R[6];
    e21 = d02 * R[1] + d12 * R[4] + d22 * R[7];
    eRx = 0.5f * (e21 - e12);
    eRy = 0.5f * (e02 - e20);
    eRz = 0.5f * (e10 - e01);
    /* R^T R_d = E^T: W_c = E^T W_d, W_c' = E^T W_d' */
    e11 = d01 * R[1] + d11 * R[4] + d21 * R[7];
    e22 = d02 * R[2] + d12 * R[5] + d22 * R[8];
    wcx = e00 * wdx + e10 * wdy + e20 * wdz;
    wcy = e01 * wdx + e11 * wdy + e21 * wdz;
    wcz = e02 * wdx + e12 * wdy + e22 * wdz;
    dcx = e00 * dwx + e10 * dwy + e20 * dwz;
    dcy = e01 * dwx + e11 * dwy + e21 * dwz;
    dcz = e02 * dwx + e12 * dwy + e22 * dwz;
    eWx = wx - wcx;
    eWy = wy - wcy;
    eWz = wz - wcz;

    /* moment: -J kR e_R - J kW e_W + W x JW - J (W x W_c - W_c') */
    hx = QG_JX * wx;
    hy = QG_JY * wy;
    hz = QG_JZ * wz;
    cx = wy * hz - wz * hy;
    cy = wz * hx - wx * hz;
    cz = wx * hy - wy * hx;
    kx = wy * wcz - wz * wcy;
    ky = wz * wcx - wx * wcz;
    kz = wx * wcy - wy * wcx;
    tx = -QG_JX * G_KR_XY * eRx - QG_JX * G_KW_XY * eWx + cx - QG_JX * (kx - dcx);
    ty = -QG_JY * G_KR_XY * eRy - QG_JY * G_KW_XY * eWy + cy - QG_JY * (ky - dcy);
    tz = -QG_JZ * G_KR_Z * eRz - QG_JZ * G_KW_Z * eWz + cz - QG_JZ * (kz - dcz);

    sat = qg_mix(thrust, tx, ty, tz, omega);
    st->saturated = sat;
    st->initialized = 1;
    return sat;
}
