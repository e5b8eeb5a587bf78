/* ---- shared pieces: the simulator's helpers in float32 (quad_gym.baselines.pid, quad_gym.mixer) ---- */

#define QG_PI 3.14159265358979323846f
#define QG_TWO_PI 6.28318530717958647692f

static float qg_clamp(float v, float lo, float hi)
{
    return v > hi ? hi : (v < lo ? lo : v);
}

/* Room for s' <= s with lo <= base + s' offset <= hi (quad_gym.mixer._room). */
static float qg_room(float base, float offset, float lo, float hi, float s)
{
    float r;
    if (offset > 0.0f) {
        r = (hi - base) / offset;
    } else if (offset < 0.0f) {
        r = (lo - base) / offset;
    } else {
        return s;
    }
    return r < s ? r : s;
}

/* The prioritised inverse mixer (quad_gym.mixer.mix_one) for the exported vehicle:
 * thrust first, roll and pitch scaled together, yaw last. Returns 1 when a stage cut. */
static int qg_mix(float thrust, float tx, float ty, float tz, float out[4])
{
    const float lo = QG_OMEGA_MIN_SQ, hi = QG_OMEGA_MAX_SQ;
    int saturated = 0, i;
    float base = thrust * QG_INV_4B;
    float c[4], o[4], w[4], dx, dy, s, dz, dz_max, dz_min;
    if (base < QG_BASE_LO) {
        base = QG_BASE_LO;
        saturated = 1;
    } else if (base > QG_BASE_HI) {
        base = QG_BASE_HI;
        saturated = 1;
    }
    dx = tx * QG_INV_2DB;
    dy = ty * QG_INV_2DB;
    s = 1.0f;
    for (i = 0; i < 4; i++) {
        c[i] = base * QG_ALLOC_T[i];
        o[i] = dx * QG_ALLOC_X[i] + dy * QG_ALLOC_Y[i];
        s = qg_room(c[i], o[i], lo, hi, s);
    }
    if (s < 1.0f) {
        s = s > 0.0f ? s : 0.0f;
        dx *= s;
        dy *= s;
        saturated = 1;
        for (i = 0; i < 4; i++) {
            o[i] = dx * QG_ALLOC_X[i] + dy * QG_ALLOC_Y[i];
        }
    }
    dz = tz * QG_INV_4K;
    dz_max = HUGE_VALF;
    dz_min = -HUGE_VALF;
    for (i = 0; i < 4; i++) {
        float z = QG_ALLOC_Z[i];
        w[i] = c[i] + o[i];
        if (z > 0.0f) {
            dz_max = fminf(dz_max, (hi - w[i]) / z);
            dz_min = fmaxf(dz_min, (lo - w[i]) / z);
        } else if (z < 0.0f) {
            dz_max = fminf(dz_max, (lo - w[i]) / z);
            dz_min = fmaxf(dz_min, (hi - w[i]) / z);
        }
    }
    if (dz > dz_max) {
        dz = dz_max;
        saturated = 1;
    } else if (dz < dz_min) {
        dz = dz_min;
        saturated = 1;
    }
    for (i = 0; i < 4; i++) {
        out[i] = sqrtf(fmaxf(w[i] + dz * QG_ALLOC_Z[i], 0.0f));
    }
    return saturated;
}

/* Z-Y-X Euler angles (phi, theta, psi) of a unit quaternion q = (w, x, y, z), body to world:
 * the simulator's quat_to_euler (quad_gym.dynamics), for a state estimate given as a quaternion. */
void ${P}_euler_from_quat(const float q[4], float euler[3])
{
    const float qw = q[0], qx = q[1], qy = q[2], qz = q[3];
    euler[0] = atan2f(2.0f * (qw * qx + qy * qz), 1.0f - 2.0f * (qx * qx + qy * qy));
    euler[1] = asinf(qg_clamp(2.0f * (qw * qy - qz * qx), -1.0f, 1.0f));
    euler[2] = atan2f(2.0f * (qw * qz + qx * qy), 1.0f - 2.0f * (qy * qy + qz * qz));
}
