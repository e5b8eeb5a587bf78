"""The fused control-step kernel shared by the single env and the vector env.

One call advances a whole batch by one control period: action -> rotor command,
wind, physics substeps (:func:`quad_gym.dynamics._advance_one`, the only copy of the
equations), reference, observation, reward and termination. It composes the small
per-concept kernels (wind, tasks, dynamics) so that numba inlines them into one loop;
the Python side of ``step()`` is then a single call.

Observation layout (float32, ``OBS_SIZE`` = 30; residual mode appends 4):

====== ===================================== ========
index  quantity                              scale
====== ===================================== ========
0-2    position error p - p_ref (world)      / 2 m
3-5    velocity error v - v_ref (world)      / 2 m/s
6-14   rotation matrix R (body to world),    1
       row-major (continuous attitude)
15-17  body rates p, q, r                    / 5 rad/s
18-20  reference velocity                    / 5 m/s
21-23  reference acceleration                / 5 m/s^2
24-25  sin, cos of the yaw error psi-psi_ref 1
26-29  previous action (clipped)             1
30-33  residual mode: the reference          1
       controller's rotor command, mapped
       like a ``rotors`` action
====== ===================================== ========

Every entry saturates at +-OBS_LIMIT = 50 (a sensor range; ``info`` has true values).

Reward per step (all terms documented in the env's docstring)::

    r = exp(-|e_p| / 0.5) + 0.2 exp(-|e_v|) - 0.02 |Omega| - 0.1 mean((a - a_prev)^2)
        - 0.05 mean(a^2) [residual mode only] - 10 [on termination]

Termination reasons (``info["termination"]``): 0 none, 1 crash (ground contact after
having been airborne), 2 flip (tilt past ``max_tilt_deg``), 3 out of bounds (position
error beyond ``max_position_error`` or outside the world box), 4 non-finite state.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..dynamics import _advance_one, quat_to_euler
from ..mixer import mix_one
from ..tasks import reference
from ..vehicle import P_ARM, P_B, P_K, P_OMEGA_MAX, P_OMEGA_MIN
from ..wind import wind_step

OBS_SIZE = 30
RESIDUAL_OBS_SIZE = 34
# Observations saturate at +-OBS_LIMIT scaled units, like a sensor's range (250 rad/s for
# the gyro, 100 m/s for the velocity error); the true values are always in ``info``.
OBS_LIMIT = 50.0

MODE_ROTORS, MODE_WRENCH, MODE_RESIDUAL = 0, 1, 2
ACTION_MODES = ("rotors", "wrench", "residual")

# info vector layout (per env)
I_MEASURED = slice(0, 12)  # pos, vel, euler, rates
I_ROTORS = slice(12, 16)
I_REF = slice(16, 28)
I_WIND = slice(28, 31)
I_TIME = 31
I_REASON = 32
I_TILT = 33
INFO_SIZE = 34

# configuration vector layout
C_COS_MAX_TILT, C_MAX_POS_ERR, C_BOX_XY, C_BOX_Z, C_AIRBORNE_H, C_RESID_SCALE = range(6)
CFG_SIZE = 6

REASONS = ("none", "crash", "flip", "out_of_bounds", "non_finite")


@njit(cache=True)
def action_to_omega(a, mode, base, resid_scale, nominal, out):
    """Map one clipped action to rotor-speed commands (rad/s), nominal limits."""
    lo = nominal[P_OMEGA_MIN]
    hi = nominal[P_OMEGA_MAX]
    if mode == MODE_ROTORS:
        for i in range(4):
            out[i] = lo + 0.5 * (a[i] + 1.0) * (hi - lo)
    elif mode == MODE_WRENCH:
        b, d, k = nominal[P_B], nominal[P_ARM], nominal[P_K]
        thrust = 0.5 * (a[0] + 1.0) * 4.0 * b * hi * hi
        txy = d * b * hi * hi
        tz = 2.0 * k * hi * hi
        mix_one(thrust, a[1] * txy, a[2] * txy, a[3] * tz, nominal, out)
    else:
        half = 0.5 * (hi - lo) * resid_scale
        for i in range(4):
            out[i] = base[i] + half * a[i]


@njit(cache=True)
def observe(state, tp, t, nominal, prev_action, wind, cfg, airborne, obs, info):
    """Fill obs (float32) and info for one env; returns the termination reason code."""
    ref = info[16:28]
    reference(tp, t, ref)
    x = state
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    phi, theta, psi = quat_to_euler(qw, qx, qy, qz)
    for j in range(6):
        info[j] = x[j]
    info[6] = phi
    info[7] = theta
    info[8] = psi
    info[9] = x[10]
    info[10] = x[11]
    info[11] = x[12]
    for j in range(4):
        info[12 + j] = x[13 + j]
    info[28] = wind[0]
    info[29] = wind[1]
    info[30] = wind[2]
    info[31] = t
    ep = 0.0
    for j in range(3):
        e = x[j] - ref[j]
        ep += e * e
        obs[j] = e / 2.0
        obs[3 + j] = (x[3 + j] - ref[3 + j]) / 2.0
        obs[15 + j] = x[10 + j] / 5.0
        obs[18 + j] = ref[3 + j] / 5.0
        obs[21 + j] = ref[6 + j] / 5.0
    ep = math.sqrt(ep)
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qw * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r10 = 2.0 * (qx * qy + qw * qz)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qw * qx)
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    obs[6] = r00
    obs[7] = r01
    obs[8] = r02
    obs[9] = r10
    obs[10] = r11
    obs[11] = r12
    obs[12] = r20
    obs[13] = r21
    obs[14] = r22
    dpsi = psi - ref[9]
    obs[24] = math.sin(dpsi)
    obs[25] = math.cos(dpsi)
    for j in range(4):
        obs[26 + j] = prev_action[j]
    for j in range(OBS_SIZE):
        v = obs[j]
        if v > OBS_LIMIT:
            obs[j] = OBS_LIMIT
        elif v < -OBS_LIMIT:
            obs[j] = -OBS_LIMIT
        elif v != v:  # a non-finite state ends the episode (reason 4); keep obs in the space
            obs[j] = 0.0
    r22c = -1.0 if r22 < -1.0 else (1.0 if r22 > 1.0 else r22)
    info[33] = math.acos(r22c)
    # Termination, most specific reason first.
    finite = True
    for j in range(17):
        if not math.isfinite(x[j]):
            finite = False
    reason = 0
    if not finite:
        reason = 4
    elif airborne and x[2] <= 0.0:
        reason = 1
    elif r22 < cfg[C_COS_MAX_TILT]:
        reason = 2
    elif ep > cfg[C_MAX_POS_ERR] or abs(x[0]) > cfg[C_BOX_XY] or abs(x[1]) > cfg[C_BOX_XY] or x[2] > cfg[C_BOX_Z]:
        reason = 3
    info[32] = reason
    return reason, ep


@njit(cache=True)
def step_kernel(state, params, nominal, actions, mode, base_cmd, wp, ws, keys, tp, t, steps, dt,
                dt_phys, substeps, airborne, prev_action, cfg, obs, reward, terminated, info):
    """Advance every env one control period. Returns -1, or the index of the first env
    whose action is not finite (then nothing at all was changed)."""
    n_env = state.shape[0]
    for n in range(n_env):
        for i in range(4):
            if not math.isfinite(actions[n, i]):
                return n
    work = np.empty((6, 17))
    a = np.empty(4)
    w = np.empty(4)
    wind = np.empty(3)
    for n in range(n_env):
        smooth = 0.0
        effort = 0.0
        for i in range(4):
            v = actions[n, i]
            v = -1.0 if v < -1.0 else (1.0 if v > 1.0 else v)
            a[i] = v
            d = v - prev_action[n, i]
            smooth += d * d
            effort += v * v
        action_to_omega(a, mode, base_cmd[n], cfg[C_RESID_SCALE], nominal[n], w)
        wind_step(wp[n], ws[n], keys[n], steps[n], t[n], dt, state[n, 2], wind)
        _advance_one(state[n], w, wind, params[n], dt_phys, substeps, work)
        t[n] += dt
        steps[n] += 1
        if not airborne[n] and state[n, 2] > cfg[C_AIRBORNE_H]:
            airborne[n] = True
        for i in range(4):
            prev_action[n, i] = a[i]
        reason, ep = observe(state[n], tp[n], t[n], nominal[n], prev_action[n], wind, cfg, airborne[n],
                             obs[n], info[n])
        ev = 0.0
        for j in range(3):
            e = state[n, 3 + j] - info[n, 19 + j]
            ev += e * e
        ev = math.sqrt(ev)
        rate = math.sqrt(state[n, 10] ** 2 + state[n, 11] ** 2 + state[n, 12] ** 2)
        r = math.exp(-ep / 0.5) + 0.2 * math.exp(-ev) - 0.02 * rate - 0.1 * smooth / 4.0
        if mode == MODE_RESIDUAL:
            r -= 0.05 * effort / 4.0
        terminated[n] = reason != 0
        if reason != 0:
            r -= 10.0
        if not math.isfinite(r):
            r = -10.0
        reward[n] = r
    return -1


@njit(cache=True)
def omega_to_rotor_action(omega, nominal, out):
    """Inverse of the ``rotors`` action map (for controllers acting through the env)."""
    for n in range(omega.shape[0]):
        lo = nominal[n, P_OMEGA_MIN]
        hi = nominal[n, P_OMEGA_MAX]
        for i in range(4):
            out[n, i] = 2.0 * (omega[n, i] - lo) / (hi - lo) - 1.0
