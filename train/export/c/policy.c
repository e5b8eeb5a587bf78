/* ---- a learned policy (train/policies): observation, normalisation, MLP, action map ---- */

void ${P}_reset(${P}_state *st)
{
    int j;
    *st = qg_zero_state;
    for (j = 0; j < 4; j++) {
        st->prev_action[j] = QG_HOVER_ACTION[j]; /* the env's reset (QuadBatch._hover_action) */
        st->filter_stage[j] = QG_HOVER_ACTION[j];
    }
    for (j = 0; j < 3; j++) {
        st->attitude_command[j] = NAN; /* a policy commands no attitude */
    }
#if QG_ACTION_MODE == 3
    qg_ref_reset(&st->ref);
#endif
}

void ${P}_init(${P}_state *st)
{
    ${P}_reset(st);
}

/* The env's observation (quad_gym.envs.kernel.observe) from the state estimate, saturated at
 * +-QG_OBS_LIMIT like a sensor's range (NaN -> 0), then the policy's extra entries. */
static void qg_observe(${P}_state *st, const float *m, const float *r, float obs[QG_OBS_SIZE])
{
    float R[9];
    int j;
    qg_euler_to_rotmat(m[6], m[7], m[8], R);
    for (j = 0; j < 3; j++) {
        obs[j] = (m[j] - r[j]) / QG_OBS_POS_SCALE;
        obs[3 + j] = (m[3 + j] - r[3 + j]) / QG_OBS_VEL_SCALE;
        obs[15 + j] = m[9 + j] / QG_OBS_RATE_SCALE;
        obs[18 + j] = r[3 + j] / QG_OBS_REF_SCALE;
        obs[21 + j] = r[6 + j] / QG_OBS_REF_SCALE;
    }
    for (j = 0; j < 9; j++) {
        obs[6 + j] = R[j];
    }
    obs[24] = sinf(m[8] - r[9]);
    obs[25] = cosf(m[8] - r[9]);
    for (j = 0; j < 4; j++) {
        obs[26 + j] = st->prev_action[j];
    }
#if QG_PREDICT_DELAY
    { /* obs_predict_delay (quad_gym.envs.delay_prediction): position error + D v, R exp(D [w]x) */
        const float D = QG_OBS_DELAY;
        float t[3], K[9], K2[9], E[9], Rp[9], a, s, c;
        int i, k;
        for (j = 0; j < 3; j++) {
            obs[j] += D * m[3 + j] / QG_OBS_POS_SCALE;
            t[j] = D * m[9 + j];
        }
        a = sqrtf(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]);
        s = a < 1e-4f ? 1.0f - a * a / 6.0f : sinf(a) / a;
        c = a < 1e-4f ? 0.5f - a * a / 24.0f : (1.0f - cosf(a)) / (a * a);
        K[0] = 0.0f; K[1] = -t[2]; K[2] = t[1];
        K[3] = t[2]; K[4] = 0.0f; K[5] = -t[0];
        K[6] = -t[1]; K[7] = t[0]; K[8] = 0.0f;
        for (i = 0; i < 3; i++) {
            for (k = 0; k < 3; k++) {
                K2[3 * i + k] = K[3 * i] * K[k] + K[3 * i + 1] * K[3 + k] + K[3 * i + 2] * K[6 + k];
            }
        }
        for (i = 0; i < 9; i++) {
            E[i] = (i % 4 == 0 ? 1.0f : 0.0f) + s * K[i] + c * K2[i];
        }
        for (i = 0; i < 3; i++) {
            for (k = 0; k < 3; k++) {
                Rp[3 * i + k] = R[3 * i] * E[k] + R[3 * i + 1] * E[3 + k] + R[3 * i + 2] * E[6 + k];
            }
        }
        for (j = 0; j < 9; j++) {
            obs[6 + j] = Rp[j];
        }
    }
#endif
    for (j = 0; j < 30; j++) {
        float v = obs[j];
        obs[j] = v > QG_OBS_LIMIT ? QG_OBS_LIMIT : (v < -QG_OBS_LIMIT ? -QG_OBS_LIMIT : (v != v ? 0.0f : v));
    }
    j = 30;
#if QG_FILTER_ORDER == 2
    {
        int i;
        for (i = 0; i < 4; i++) {
            obs[j + i] = st->filter_stage[i];
        }
        j += 4;
    }
#endif
#if QG_ERROR_INTEGRAL
    /* train/obs_integral.py: I_0 = 0 at the episode start, I_k = clip(I_{k-1} + dt e_k, +-B) */
    {
        int i;
        if (st->started) {
            for (i = 0; i < 3; i++) {
                st->integral[i] = qg_clamp(st->integral[i] + QG_DT * (obs[i] * QG_OBS_POS_SCALE), -QG_INTEGRAL_BOUND,
                                           QG_INTEGRAL_BOUND);
            }
        }
        for (i = 0; i < 3; i++) {
            obs[j + i] = st->integral[i] / QG_INTEGRAL_BOUND;
        }
        j += 3;
    }
#endif
#if QG_FINE_ERROR
    /* train/obs_integral.fine_error: tanh(e_p / s), tanh(e_v / s) */
    {
        int i;
        for (i = 0; i < 3; i++) {
            obs[j + i] = tanhf(obs[i] * QG_OBS_POS_SCALE / QG_FINE_SCALE);
            obs[j + 3 + i] = tanhf(obs[3 + i] * QG_OBS_VEL_SCALE / QG_FINE_SCALE);
        }
        j += 6;
    }
#endif
    st->started = 1;
    (void)j;
}

static float qg_activation(float v, int code)
{
    switch (code) {
    case 1: return tanhf(v);
    case 2: return v > 0.0f ? v : 0.0f;
    case 3: return v > 0.0f ? v : expm1f(v);
    case 4: return v > 0.0f ? v : 0.01f * v;
    case 5: return 1.0f / (1.0f + expf(-v));
    case 6: return v / (1.0f + expf(-v));
    default: return v;
    }
}

/* The frozen normalisation, clipped at +-QG_CLIP_OBS, then the actor MLP (weights of layer l
 * stored (n_out, n_in) row-major, then its biases), then the clip to [-1, 1]. */
static void qg_actor(const float obs[QG_OBS_SIZE], float action[4])
{
    float a[QG_MLP_WIDTH], b[QG_MLP_WIDTH];
    float *x = a, *y = b, *t;
    int l, i, k;
    for (i = 0; i < QG_OBS_SIZE; i++) {
        x[i] = qg_clamp((obs[i] - QG_OBS_MEAN[i]) * QG_OBS_INV_SCALE[i], -QG_CLIP_OBS, QG_CLIP_OBS);
    }
    for (l = 0; l < QG_NUM_LAYERS; l++) {
        const int off = QG_LAYERS[l][0], n_in = QG_LAYERS[l][1], n_out = QG_LAYERS[l][2];
        const float *w = QG_WEIGHTS + off, *bias = QG_WEIGHTS + off + n_in * n_out;
        for (i = 0; i < n_out; i++) {
            float acc = 0.0f;
            for (k = 0; k < n_in; k++) {
                acc += x[k] * w[i * n_in + k];
            }
            y[i] = qg_activation(acc + bias[i], QG_LAYERS[l][3]);
        }
        t = x;
        x = y;
        y = t;
    }
    for (i = 0; i < 4; i++) {
        action[i] = qg_clamp(x[i], -1.0f, 1.0f);
    }
}

int ${P}_step(${P}_state *st, const float measured[12], const float reference[12], float omega[4])
{
    float obs[QG_OBS_SIZE], a[4];
    int j;
    qg_observe(st, measured, reference, obs);
    qg_actor(obs, a);
    /* the env's action low-pass and rate limit (quad_gym.envs.kernel.step_kernel); the states are
     * committed after the residual guard, which may zero them */
    for (j = 0; j < 4; j++) {
        float v = a[j];
        if (QG_ACTION_ALPHA > 0.0f) {
#if QG_FILTER_ORDER == 2
            v = QG_ACTION_ALPHA * st->filter_stage[j] + (1.0f - QG_ACTION_ALPHA) * v;
            st->filter_stage[j] = v;
#endif
            v = QG_ACTION_ALPHA * st->prev_action[j] + (1.0f - QG_ACTION_ALPHA) * v;
        }
        if (QG_ACTION_MAX_STEP > 0.0f) { /* the rate limit, after the low-pass */
            float d = v - st->prev_action[j];
            if (d > QG_ACTION_MAX_STEP) {
                v = st->prev_action[j] + QG_ACTION_MAX_STEP;
            } else if (d < -QG_ACTION_MAX_STEP) {
                v = st->prev_action[j] - QG_ACTION_MAX_STEP;
            }
        }
        a[j] = v;
    }
#if QG_GUARD /* the residual guard (quad_gym.envs.residual_guard) on the measured state and this residual */
    {
        const float p = measured[9], q = measured[10], r = measured[11];
        int out = cosf(measured[6]) * cosf(measured[7]) < QG_GUARD_COS_TILT || p * p + q * q + r * r > QG_GUARD_RATE2;
        for (j = 0; j < 4; j++) {
            out = out || fabsf(a[j]) > QG_GUARD_MAX_RESIDUAL;
        }
        if (out) {
            st->guard_triggers += st->guard_hold == 0;
            st->guard_hold = (int)QG_GUARD_HOLD_STEPS;
        }
        if (st->guard_hold > 0) { /* the reference controller alone: the residual and its filter states at 0 */
            st->guard_hold--;
            for (j = 0; j < 4; j++) {
                a[j] = 0.0f;
                st->filter_stage[j] = 0.0f;
            }
        }
    }
#endif
    for (j = 0; j < 4; j++) {
        st->prev_action[j] = a[j];
    }
    /* the env's action map (quad_gym.envs.kernel.action_to_omega) */
#if QG_ACTION_MODE == 0 /* rotors */
    for (j = 0; j < 4; j++) {
        omega[j] = QG_OMEGA_MIN + 0.5f * (a[j] + 1.0f) * (QG_OMEGA_MAX - QG_OMEGA_MIN);
    }
    (void)qg_mix; /* no mixer in this mode */
    return 0;
#elif QG_ACTION_MODE == 1 /* wrench */
    return qg_mix(QG_THRUST_RANGE * 0.5f * (a[0] + 1.0f), a[1] * QG_TORQUE_X, a[2] * QG_TORQUE_Y, a[3] * QG_TORQUE_Z,
                  omega);
#elif QG_ACTION_MODE == 3 /* residual_accel: the action shapes the reference controller's reference */
    {
        float shaped[12];
        for (j = 0; j < 12; j++) {
            shaped[j] = reference[j];
        }
        for (j = 0; j < 3; j++) {
            shaped[6 + j] += QG_ACCEL_SCALE * a[j]; /* m/s^2 on the reference acceleration */
        }
        shaped[11] += QG_ACCEL_SCALE * a[3]; /* rad/s^2 on the yaw acceleration */
        return qg_ref_step(&st->ref, measured, shaped, omega);
    }
#else /* rates: the body-rate loop tau = J (K (w_cmd - w)) + w x J w, then the mixer */
    {
        const float p = measured[9], q = measured[10], r = measured[11];
        float tx = QG_JX * QG_RATE_GAIN[0] * (a[1] * QG_RATE_LIMIT[0] - p) + (QG_JZ - QG_JY) * q * r;
        float ty = QG_JY * QG_RATE_GAIN[1] * (a[2] * QG_RATE_LIMIT[1] - q) + (QG_JX - QG_JZ) * r * p;
        float tz = QG_JZ * QG_RATE_GAIN[2] * (a[3] * QG_RATE_LIMIT[2] - r) + (QG_JY - QG_JX) * p * q;
        return qg_mix(QG_THRUST_RANGE * 0.5f * (a[0] + 1.0f), tx, ty, tz, omega);
    }
#endif
}
