"""The fused control-step kernel shared by the single env and the vector env.

One call advances a whole batch by one control period: action -> rotor command,
wind, physics substeps (:func:`quad_gym.dynamics.advance_block`: blocks of 16 envs as
SIMD code, the same equations and bits as ``_advance_one``), reference, observation,
reward and termination. It composes the small per-concept kernels (wind, tasks,
dynamics) so that numba inlines them into one loop; the Python side of ``step()`` is
then a single call.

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
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.arrayobj import make_array

from ..dynamics import BLOCK, advance_block, quat_to_euler
from ..mixer import mix_one
from ..tasks import reference
from ..vehicle import P_ARM, P_B, P_K, P_OMEGA_MAX, P_OMEGA_MIN, P_ROTOR_X, P_ROTOR_Y
from ..wind import wind_reset
from ..wind import wind_step as _wind_step_dispatcher

# The same source as quad_gym.wind.wind_step, inlined into the kernels by numba (its row
# views then need no reference counting); only ever compiled as part of them, so no cache.
wind_step = njit(cache=False, inline="always")(_wind_step_dispatcher.py_func)


@intrinsic
def _borrow(typingctx, arr):
    """The same array (data, shape, strides) without its meminfo: a borrowed reference.

    Every row view (``state[n]``) of a normal array increments and decrements its
    reference count with an atomic instruction, about 30 of them per env in the step
    kernel, which cost a quarter of its time. Views of a borrowed array skip that. Only
    for arrays that outlive the call (the kernel's arguments, which the caller holds) and
    never for anything the kernel returns or stores.
    """

    def codegen(context, builder, sig, args):
        src = make_array(sig.args[0])(context, builder, value=args[0])
        dst = make_array(sig.return_type)(context, builder)
        dst.meminfo = cgutils.get_null_value(src.meminfo.type)
        dst.parent = src.parent
        dst.nitems = src.nitems
        dst.itemsize = src.itemsize
        dst.data = src.data
        dst.shape = src.shape
        dst.strides = src.strides
        return dst._getvalue()

    return arr(arr), codegen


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


@njit(cache=True, inline="always")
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
        # Torque scale per axis from the rotor geometry: half the summed moment arms
        # (exactly 1 for the plus layout, sqrt 2 for the X layout of the same arm).
        sx = 0.5 * (abs(nominal[P_ROTOR_Y]) + abs(nominal[P_ROTOR_Y + 1]) + abs(nominal[P_ROTOR_Y + 2])
                    + abs(nominal[P_ROTOR_Y + 3]))
        sy = 0.5 * (abs(nominal[P_ROTOR_X]) + abs(nominal[P_ROTOR_X + 1]) + abs(nominal[P_ROTOR_X + 2])
                    + abs(nominal[P_ROTOR_X + 3]))
        mix_one(thrust, a[1] * (txy * sx), a[2] * (txy * sy), a[3] * tz, nominal, out)
    else:
        half = 0.5 * (hi - lo) * resid_scale
        for i in range(4):
            out[i] = base[i] + half * a[i]


@njit(cache=True, inline="always")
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
    # Borrowed: the caller holds the arrays, and their row views then cost no atomics.
    state, params, nominal, actions = _borrow(state), _borrow(params), _borrow(nominal), _borrow(actions)
    base_cmd, wp, ws, keys, tp = _borrow(base_cmd), _borrow(wp), _borrow(ws), _borrow(keys), _borrow(tp)
    t, steps, airborne, prev_action = _borrow(t), _borrow(steps), _borrow(airborne), _borrow(prev_action)
    cfg, obs, reward, terminated, info = _borrow(cfg), _borrow(obs), _borrow(reward), _borrow(terminated), _borrow(info)
    a = np.empty(4)
    w = np.empty(4)
    wind = np.empty(3)
    # Per block of envs: commands and wind, then the physics of the whole block (SIMD),
    # then observation and reward (env by env, same arithmetic as one env alone).
    w_blk = np.empty((BLOCK, 4))
    wind_blk = np.empty((BLOCK, 3))
    smooth_blk = np.empty(BLOCK)
    effort_blk = np.empty(BLOCK)
    for s0 in range(0, n_env, BLOCK):
        nb = min(BLOCK, n_env - s0)
        for i in range(nb):
            n = s0 + i
            smooth = 0.0
            effort = 0.0
            for j in range(4):
                v = actions[n, j]
                v = -1.0 if v < -1.0 else (1.0 if v > 1.0 else v)
                a[j] = v
                d = v - prev_action[n, j]
                smooth += d * d
                effort += v * v
            smooth_blk[i] = smooth
            effort_blk[i] = effort
            action_to_omega(a, mode, base_cmd[n], cfg[C_RESID_SCALE], nominal[n], w)
            wind_step(wp[n], ws[n], keys[n], steps[n], t[n], dt, state[n, 2], wind)
            for j in range(4):
                prev_action[n, j] = a[j]
                w_blk[i, j] = w[j]
            for j in range(3):
                wind_blk[i, j] = wind[j]
        advance_block(state, params, s0, nb, w_blk, wind_blk, dt_phys, substeps)
        for i in range(nb):
            n = s0 + i
            t[n] += dt
            steps[n] += 1
            if not airborne[n] and state[n, 2] > cfg[C_AIRBORNE_H]:
                airborne[n] = True
            for j in range(3):
                wind[j] = wind_blk[i, j]
            reason, ep = observe(state[n], tp[n], t[n], nominal[n], prev_action[n], wind, cfg, airborne[n],
                                 obs[n], info[n])
            ev = 0.0
            for j in range(3):
                e = state[n, 3 + j] - info[n, 19 + j]
                ev += e * e
            ev = math.sqrt(ev)
            rate = math.sqrt(state[n, 10] ** 2 + state[n, 11] ** 2 + state[n, 12] ** 2)
            r = math.exp(-ep / 0.5) + 0.2 * math.exp(-ev) - 0.02 * rate - 0.1 * smooth_blk[i] / 4.0
            if mode == MODE_RESIDUAL:
                r -= 0.05 * effort_blk[i] / 4.0
            terminated[n] = reason != 0
            if reason != 0:
                r -= 10.0
            if not math.isfinite(r):
                r = -10.0
            reward[n] = r
    return -1


@njit(cache=True)
def start_episode(i, x, plant, tp_i, wp_i, key, dt, state, params, tp, wp, ws, keys, t, steps, airborne,
                  prev_action, hover_action, nominal, cfg, obs, info, terminated, reward):
    """Write env ``i``'s new episode into the batch and compute its first observation.

    ``x`` (17,) initial state, ``plant`` (NUM_PARAMS,) parameters, ``tp_i``/``wp_i`` task and wind
    parameters, ``key`` the wind's noise key: what :meth:`QuadBatch.reset_env` has drawn.
    One call instead of a dozen row assignments and three kernel calls from Python.
    """
    for j in range(x.shape[0]):
        state[i, j] = x[j]
    for j in range(plant.shape[0]):
        params[i, j] = plant[j]
    for j in range(tp_i.shape[0]):
        tp[i, j] = tp_i[j]
    for j in range(wp_i.shape[0]):
        wp[i, j] = wp_i[j]
    keys[i] = key
    wind_reset(wp[i], ws[i], keys[i])
    t[i] = 0.0
    steps[i] = 0
    airborne[i] = x[2] > cfg[C_AIRBORNE_H]
    for j in range(4):
        prev_action[i, j] = hover_action[j]
    wind = np.empty(3)
    wind_step(wp[i], ws[i].copy(), keys[i], 0, 0.0, dt, x[2], wind)  # the first step's wind, not kept
    observe(state[i], tp[i], 0.0, nominal[i], prev_action[i], wind, cfg, airborne[i], obs[i], info[i])
    terminated[i] = False
    reward[i] = 0.0


@njit(cache=True)
def omega_to_rotor_action(omega, nominal, out):
    """Inverse of the ``rotors`` action map (for controllers acting through the env)."""
    for n in range(omega.shape[0]):
        lo = nominal[n, P_OMEGA_MIN]
        hi = nominal[n, P_OMEGA_MAX]
        for i in range(4):
            out[n, i] = 2.0 * (omega[n, i] - lo) / (hi - lo) - 1.0
