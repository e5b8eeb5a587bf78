"""The fused control-step kernel shared by the single env and the vector env.

One call advances a whole batch by one control period: action -> rotor command,
wind, physics substeps (:func:`quad_gym.blocks.advance_block`: blocks of 16 envs as
SIMD code, the same equations and bits as ``_advance_one``), reference, observation,
reward and termination. It composes the small per-concept kernels (wind, tasks,
dynamics) so that numba inlines them into one loop; the Python side of ``step()`` is
then a single call.

The observation, reward, info and termination are documented once, in the env's
docstring (:class:`quad_gym.envs.QuadAGDIEnv`); the array layouts are in
:mod:`quad_gym.envs.layout`. The kernels take three named records of arrays
(:class:`Episodes`, :class:`Outputs`, :class:`Settings`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .._jit import inlined
from ..battery import battery_period
from ..blocks import BLOCK, advance_block, advance_block_delayed, advance_block_delayed_plain, advance_block_plain
from ..dynamics import euler_to_quat, quat_to_euler
from ..sensors import sensor_key, sensor_reset, sensor_sample
from ..tasks import reference
from ..params import P_BATTERY_CAPACITY
from ..wind import wind_reset
from ..wind import wind_step as _wind_step_dispatcher
from ._borrow import borrow as _borrow
from .action_map import (ACTION_MODES, MODE_RATES, MODE_RESIDUAL, MODE_RESIDUAL_ACCEL, MODE_ROTORS,  # noqa: F401
                         MODE_WRENCH, action_to_omega, omega_to_rotor_action)
from .layout import (
    CFG_ACTION_ALPHA, CFG_ACTION_MAX_STEP, CFG_ACTION_ORDER, CFG_FILTER_STAGE_INDEX, CFG_AIRBORNE_HEIGHT, CFG_BOX_XY, CFG_BOX_Z, CFG_COS_MAX_TILT, CFG_MAX_POS_ERR, CFG_SIZE,
    INFO_EULER_AT, INFO_MEASURED_AT, INFO_POS_AT, INFO_RATES_AT, INFO_REASON, INFO_REF, INFO_REF_AT, INFO_ROTORS_AT, INFO_SIZE,
    INFO_TILT, INFO_TIME, INFO_VEL_AT, INFO_WIND_AT, OBS_LIMIT, OBS_POS_ERR_AT, OBS_POS_SCALE, OBS_PREV_ACTION_AT,
    OBS_RATE_SCALE, OBS_RATES_AT, OBS_REF_ACC_AT, OBS_REF_SCALE, OBS_REF_VEL_AT, OBS_ROTATION_AT, OBS_SIZE,
    OBS_VEL_ERR_AT, OBS_VEL_SCALE, OBS_YAW_ERR_COS, OBS_YAW_ERR_SIN, REASON_CRASH, REASON_FLIP, REASON_NONE,
    REASON_NON_FINITE, REASON_OUT_OF_BOUNDS, REASONS, REF_ACC_AT, REF_SIZE, REF_VEL_AT, REF_YAW, RESIDUAL_OBS_SIZE,
    LATENCY_ACT_STEPS, LATENCY_ACT_SUBSTEPS, LATENCY_MEAS_STEPS, LATENCY_MEAS_SUBSTEPS, SAMPLE_SIZE,
    STATE_POS_AT, STATE_QUAT_AT, STATE_RATES_AT, STATE_ROTORS_AT, STATE_SIZE, STATE_VEL_AT,
)

__all__ = ["Episodes", "Outputs", "Settings", "EpisodeDraws", "InitialState", "step_kernel", "start_episodes", "observe",
           "action_to_omega", "omega_to_rotor_action", "ACTION_MODES", "MODE_ROTORS", "MODE_WRENCH",
           "MODE_RESIDUAL", "MODE_RESIDUAL_ACCEL", "MODE_RATES", "OBS_SIZE", "RESIDUAL_OBS_SIZE", "OBS_LIMIT", "INFO_SIZE", "CFG_SIZE", "REASONS"]

# The same source as quad_gym.wind.wind_step, as a helper the kernels inline (its row views
# then need no reference counting).
wind_step = inlined(_wind_step_dispatcher.py_func)



class Episodes(NamedTuple):
    """The per-env arrays of the running episodes (leading axis N), owned by ``QuadBatch``."""

    state: np.ndarray  # (N, STATE_SIZE) the true vehicle state
    params: np.ndarray  # (N, NUM_PARAMS) the perturbed plant the physics flies
    nominal: np.ndarray  # (N, NUM_PARAMS) the nominal vehicle the action maps use
    task_params: np.ndarray  # (N, TASK_PARAM_SIZE)
    wind_params: np.ndarray  # (N, WIND_PARAM_SIZE)
    wind_state: np.ndarray  # (N, WIND_STATE_SIZE) turbulence filter state
    noise_keys: np.ndarray  # (N,) uint64: the wind's counter-based noise key per episode
    t: np.ndarray  # (N,) episode time, s
    steps: np.ndarray  # (N,) int64 control steps taken
    airborne: np.ndarray  # (N,) bool: has been above CFG_AIRBORNE_HEIGHT (contact is then a crash)
    prev_action: np.ndarray  # (N, 4) last applied action (clipped, low-passed, rate-limited; QuadBatch.applied_actions)
    filter_stage: np.ndarray  # (N, 4) action_filter_order = 2: the low-pass's first stage (its input is the clipped action)
    base_cmd: np.ndarray  # (N, 4) residual modes: the reference controller's rotor command, rad/s
    #   ("residual": at the state reached, before the action; "residual_accel": this step's, for the shaped reference)
    sensor_bias: np.ndarray  # (N, SENSOR_STATE_SIZE) current sensor biases (quad_gym.sensors)
    latency: np.ndarray  # (N, LATENCY_SIZE) int64 this episode's delays (layout LATENCY_*)
    command_ring: np.ndarray  # (N, ring, 4) rotor commands of the last ring control steps (actuation delay)
    sample_ring: np.ndarray  # (N, ring, SAMPLE_SIZE) sampled states of the last ring steps (measurement delay)
    battery: np.ndarray  # (N, BATTERY_STATE_SIZE) charge, voltage, filtered voltage, filter gain (quad_gym.battery)
    imu_samples: np.ndarray  # (N, K, IMU_SAMPLE_SIZE) the step's states at the IMU's K samples (imu.rate; K = 0 without)


class Outputs(NamedTuple):
    """What a step returns per env (leading axis N)."""

    obs: np.ndarray  # (N, obs size) float32
    reward: np.ndarray  # (N,)
    terminated: np.ndarray  # (N,) bool
    info: np.ndarray  # (N, INFO_SIZE), layout INFO_*


class Settings(NamedTuple):
    """The env's constants."""

    mode: int  # MODE_*
    dt: float  # control period, s
    dt_phys: float  # physics substep, s
    substeps: int
    limits: np.ndarray  # (CFG_SIZE,) termination limits and scales, layout CFG_*
    sensor: np.ndarray  # (SENSOR_PARAM_SIZE,) the sensor model (SensorSpec.to_array)
    sensing: bool  # measurements differ from the true state (sensor noise or latency)
    delayed: bool  # latency on: ring buffers and the substep-resolved physics
    options: bool  # a plant may have optional physics (blocks.needs_optional_physics): the full block physics
    imu_every: int  # substeps per IMU sample (imu.rate, delayed physics; 0: no samples)


class EpisodeDraws(NamedTuple):
    """New episodes as drawn by ``QuadBatch.reset_envs`` (row j: the j-th env reset)."""

    params: np.ndarray  # (K, NUM_PARAMS) the plants
    rotors: np.ndarray  # (K, 4) their hover rotor speeds, the initial rotor state, rad/s
    task_params: np.ndarray  # (K, TASK_PARAM_SIZE)
    wind_params: np.ndarray  # (K, WIND_PARAM_SIZE)
    noise_keys: np.ndarray  # (K,) uint64
    offsets: np.ndarray  # (K, 12) initial-state offsets: position, velocity, Euler angles, rates
    latency: np.ndarray  # (K, LATENCY_SIZE) int64


class InitialState(NamedTuple):
    """How a reset builds the initial states, the same for every env of one reset call."""

    noisy: bool  # add EpisodeDraws.offsets (the env's initial_noise > 0)
    override_on: np.ndarray  # (5,) bool: position, velocity, euler, rates, rotors given
    override_values: np.ndarray  # (16,) their values (options["initial_state"])


# numba types a plain tuple of arrays in C but a NamedTuple through Python (~1.7 us more
# per call), so callers pass ``tuple(record)`` and the kernels rebuild the named record
# (free in compiled code). Passing the NamedTuple itself works too, only slower.


@inlined
def _write_rotation(obs, qw, qx, qy, qz):
    """The rotation matrix of the unit quaternion into the observation (row-major), one
    copy for the true and the sensed observation."""
    o = OBS_ROTATION_AT
    obs[o] = 1.0 - 2.0 * (qy * qy + qz * qz)
    obs[o + 1] = 2.0 * (qx * qy - qw * qz)
    obs[o + 2] = 2.0 * (qx * qz + qw * qy)
    obs[o + 3] = 2.0 * (qx * qy + qw * qz)
    obs[o + 4] = 1.0 - 2.0 * (qx * qx + qz * qz)
    obs[o + 5] = 2.0 * (qy * qz - qw * qx)
    obs[o + 6] = 2.0 * (qx * qz - qw * qy)
    obs[o + 7] = 2.0 * (qy * qz + qw * qx)
    obs[o + 8] = 1.0 - 2.0 * (qx * qx + qy * qy)


@inlined
def observe(state, task_params, t, prev_action, wind, limits, airborne, touched_down, obs, info):
    """Fill obs (float32) and info for one env; returns (termination reason code, |e_p|).

    ``touched_down``: the vehicle touched the ground after take-off in a substep of the step
    just taken (``advance_block``), a crash even if it lifted off again."""
    ref = info[INFO_REF]
    reference(task_params, t, ref)
    x = state
    qw, qx, qy, qz = x[STATE_QUAT_AT], x[STATE_QUAT_AT + 1], x[STATE_QUAT_AT + 2], x[STATE_QUAT_AT + 3]
    phi, theta, psi = quat_to_euler(qw, qx, qy, qz)
    for j in range(3):
        info[INFO_POS_AT + j] = x[STATE_POS_AT + j]
        info[INFO_VEL_AT + j] = x[STATE_VEL_AT + j]
        info[INFO_RATES_AT + j] = x[STATE_RATES_AT + j]
        info[INFO_WIND_AT + j] = wind[j]
    info[INFO_EULER_AT] = phi
    info[INFO_EULER_AT + 1] = theta
    info[INFO_EULER_AT + 2] = psi
    for j in range(12):  # measured = true (sensors "none", no latency); measure() overwrites
        info[INFO_MEASURED_AT + j] = info[INFO_POS_AT + j]
    for j in range(4):
        info[INFO_ROTORS_AT + j] = x[STATE_ROTORS_AT + j]
    info[INFO_TIME] = t
    ep = 0.0
    for j in range(3):
        e = x[STATE_POS_AT + j] - ref[j]
        ep += e * e
        obs[OBS_POS_ERR_AT + j] = e / OBS_POS_SCALE
        obs[OBS_VEL_ERR_AT + j] = (x[STATE_VEL_AT + j] - ref[REF_VEL_AT + j]) / OBS_VEL_SCALE
        obs[OBS_RATES_AT + j] = x[STATE_RATES_AT + j] / OBS_RATE_SCALE
        obs[OBS_REF_VEL_AT + j] = ref[REF_VEL_AT + j] / OBS_REF_SCALE
        obs[OBS_REF_ACC_AT + j] = ref[REF_ACC_AT + j] / OBS_REF_SCALE
    ep = math.sqrt(ep)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    _write_rotation(obs, qw, qx, qy, qz)
    dpsi = psi - ref[REF_YAW]
    obs[OBS_YAW_ERR_SIN] = math.sin(dpsi)
    obs[OBS_YAW_ERR_COS] = math.cos(dpsi)
    for j in range(4):
        obs[OBS_PREV_ACTION_AT + j] = prev_action[j]
    for j in range(OBS_SIZE):
        v = obs[j]
        if v > OBS_LIMIT:
            obs[j] = OBS_LIMIT
        elif v < -OBS_LIMIT:
            obs[j] = -OBS_LIMIT
        elif v != v:  # a non-finite state ends the episode (REASON_NON_FINITE); keep obs in the space
            obs[j] = 0.0
    r22c = -1.0 if r22 < -1.0 else (1.0 if r22 > 1.0 else r22)
    info[INFO_TILT] = math.acos(r22c)
    # Termination, most specific reason first.
    finite = True
    for j in range(STATE_SIZE):
        if not math.isfinite(x[j]):
            finite = False
    reason = REASON_NONE
    z = x[STATE_POS_AT + 2]
    if not finite:
        reason = REASON_NON_FINITE
    elif touched_down or (airborne and z <= 0.0):
        reason = REASON_CRASH
    elif r22 < limits[CFG_COS_MAX_TILT]:
        reason = REASON_FLIP
    elif (ep > limits[CFG_MAX_POS_ERR] or abs(x[STATE_POS_AT]) > limits[CFG_BOX_XY]
          or abs(x[STATE_POS_AT + 1]) > limits[CFG_BOX_XY] or z > limits[CFG_BOX_Z]):
        reason = REASON_OUT_OF_BOUNDS
    info[INFO_REASON] = reason
    return reason, ep


@inlined
def _clip_obs(obs, j):
    v = obs[j]
    if v > OBS_LIMIT:
        obs[j] = OBS_LIMIT
    elif v < -OBS_LIMIT:
        obs[j] = -OBS_LIMIT
    elif v != v:
        obs[j] = 0.0


@inlined
def measure(sample, sensor, bias, key, counter, dt, obs, info):
    """The sensors' view of the (possibly delayed) rigid-body ``sample`` (SAMPLE_SIZE):
    writes ``info[INFO_MEASURED]`` and the measured entries of ``obs`` (position and
    velocity errors, rotation, rates, yaw error), after :func:`observe` filled the rest."""
    write_measurement(sensor_sample(sensor, bias, key, counter, dt, sample), info, obs)


@inlined
def write_measurement(m, info, obs):
    """A measurement ``m`` (13,: position, velocity, attitude quaternion, body rates) into
    ``info[INFO_MEASURED]`` and the measured entries of ``obs`` (the sensors' and the
    estimator's output alike)."""
    qw, qx, qy, qz = m[6], m[7], m[8], m[9]
    phi, theta, psi = quat_to_euler(qw, qx, qy, qz)
    for j in range(3):
        info[INFO_MEASURED_AT + j] = m[j]
        info[INFO_MEASURED_AT + 3 + j] = m[3 + j]
        info[INFO_MEASURED_AT + 9 + j] = m[10 + j]
        obs[OBS_POS_ERR_AT + j] = (m[j] - info[INFO_REF_AT + j]) / OBS_POS_SCALE
        obs[OBS_VEL_ERR_AT + j] = (m[3 + j] - info[INFO_REF_AT + REF_VEL_AT + j]) / OBS_VEL_SCALE
        obs[OBS_RATES_AT + j] = m[10 + j] / OBS_RATE_SCALE
    info[INFO_MEASURED_AT + 6] = phi
    info[INFO_MEASURED_AT + 7] = theta
    info[INFO_MEASURED_AT + 8] = psi
    _write_rotation(obs, qw, qx, qy, qz)
    dpsi = psi - info[INFO_REF_AT + REF_YAW]
    obs[OBS_YAW_ERR_SIN] = math.sin(dpsi)
    obs[OBS_YAW_ERR_COS] = math.cos(dpsi)
    for j in range(OBS_PREV_ACTION_AT):
        _clip_obs(obs, j)


def _make_step_kernel(delayed, sensing, options):
    """The step kernel of one case (:data:`STEP_KERNELS`): with (``delayed``) or without
    latency, with or without sensor noise (``sensing``), for plants with or without optional
    physics (``options``). Each is a compile-time constant here, so numba prunes the branches of
    the other cases and compiles only what this one runs (the default env: no measurement model,
    the plain block physics); the arithmetic of the branches kept is unchanged."""

    @njit(cache=True, nogil=True)
    def step_kernel(episodes, outputs, settings, actions):
        """Advance every env one control period (records: :class:`Episodes`, :class:`Outputs`,
        :class:`Settings`). Returns -1, or the index of the first env whose action is not
        finite (then nothing at all was changed)."""
        ep_ = Episodes(*episodes)
        out = Outputs(*outputs)
        st = Settings(*settings)
        n_env = ep_.state.shape[0]
        for n in range(n_env):
            for i in range(4):
                if not math.isfinite(actions[n, i]):
                    return n
        mode, dt, dt_phys, substeps = st.mode, st.dt, st.dt_phys, st.substeps
        # Borrowed: the caller holds the arrays, and their row views then cost no atomics.
        state, params, nominal, actions = _borrow(ep_.state), _borrow(ep_.params), _borrow(ep_.nominal), _borrow(actions)
        task_params, wind_params = _borrow(ep_.task_params), _borrow(ep_.wind_params)
        wind_state, noise_keys, base_cmd = _borrow(ep_.wind_state), _borrow(ep_.noise_keys), _borrow(ep_.base_cmd)
        t, steps, airborne, prev_action = _borrow(ep_.t), _borrow(ep_.steps), _borrow(ep_.airborne), _borrow(ep_.prev_action)
        limits = _borrow(st.limits)
        sensor, sensor_bias, latency = _borrow(st.sensor), _borrow(ep_.sensor_bias), _borrow(ep_.latency)
        command_ring, sample_ring, battery = _borrow(ep_.command_ring), _borrow(ep_.sample_ring), _borrow(ep_.battery)
        imu_samples = _borrow(ep_.imu_samples)
        ring = command_ring.shape[1]
        obs, reward, terminated, info = _borrow(out.obs), _borrow(out.reward), _borrow(out.terminated), _borrow(out.info)
        a = np.empty(4)
        w = np.empty(4)
        wind = np.empty(3)
        body_rates = np.zeros(3)
        # Per block of envs: commands and wind, then the physics of the whole block (SIMD),
        # then observation and reward (env by env, same arithmetic as one env alone).
        w_blk = np.empty((BLOCK, 4))
        wind_blk = np.empty((BLOCK, 3))
        smooth_blk = np.empty(BLOCK)
        effort_blk = np.empty(BLOCK)
        w_prev_blk = np.empty((BLOCK, 4))
        switch_blk = np.zeros(BLOCK, dtype=np.int64)
        sample_at_blk = np.zeros(BLOCK, dtype=np.int64)
        sample_blk = np.empty((BLOCK, SAMPLE_SIZE))
        crash_blk = np.empty(BLOCK, dtype=np.bool_)
        alpha = limits[CFG_ACTION_ALPHA]
        max_step = limits[CFG_ACTION_MAX_STEP]
        second = limits[CFG_ACTION_ORDER] > 1.5
        stage_at = int(limits[CFG_FILTER_STAGE_INDEX])
        filter_stage = _borrow(ep_.filter_stage)
        for s0 in range(0, n_env, BLOCK):
            nb = min(BLOCK, n_env - s0)
            for i in range(nb):
                n = s0 + i
                smooth = 0.0
                effort = 0.0
                for j in range(4):
                    v = actions[n, j]
                    v = -1.0 if v < -1.0 else (1.0 if v > 1.0 else v)
                    if alpha > 0.0:  # the action low-pass (QuadBatch.applied_actions, the same arithmetic)
                        if second:
                            v = alpha * filter_stage[n, j] + (1.0 - alpha) * v
                            filter_stage[n, j] = v
                        v = alpha * prev_action[n, j] + (1.0 - alpha) * v
                    d = v - prev_action[n, j]
                    if max_step > 0.0:  # the rate limit, after the low-pass (QuadBatch.applied_actions)
                        if d > max_step:
                            v = prev_action[n, j] + max_step
                        elif d < -max_step:
                            v = prev_action[n, j] - max_step
                        d = v - prev_action[n, j]
                    a[j] = v
                    smooth += d * d
                    effort += v * v
                smooth_blk[i] = smooth
                effort_blk[i] = effort
                if mode == MODE_RATES:  # the measured rates: this step's observation, before it is overwritten
                    for j in range(3):
                        body_rates[j] = obs[n, OBS_RATES_AT + j] * OBS_RATE_SCALE
                action_to_omega(a, mode, base_cmd[n], limits, nominal[n], body_rates, w)
                wind_step(wind_params[n], wind_state[n], noise_keys[n], steps[n], t[n], dt, state[n, STATE_POS_AT + 2], wind)
                for j in range(4):
                    prev_action[n, j] = a[j]
                    w_blk[i, j] = w[j]
                for j in range(3):
                    wind_blk[i, j] = wind[j]
                # The command issued, into the ring (one slot without latency): the actuation
                # delay reads it, and so does the estimator's rate filter (quad_gym.rate_filter).
                k = steps[n]
                for j in range(4):
                    command_ring[n, k % ring, j] = w[j]
                if delayed:
                    # Actuation delay q steps + r substeps: the command issued q steps ago
                    # takes over from the one before it after r substeps of this step.
                    qa = latency[n, LATENCY_ACT_STEPS]
                    for j in range(4):
                        w_blk[i, j] = command_ring[n, (k - qa) % ring, j]
                        w_prev_blk[i, j] = command_ring[n, (k - qa - 1) % ring, j]
                    switch_blk[i] = latency[n, LATENCY_ACT_SUBSTEPS]
                    sample_at_blk[i] = substeps - latency[n, LATENCY_MEAS_SUBSTEPS]
                if options and params[n, P_BATTERY_CAPACITY] > 0.0:  # what the battery lets the motors deliver
                    battery_period(params[n], state[n], battery[n], dt, w_blk[i], w_prev_blk[i], delayed, info[n])
            up = limits[CFG_AIRBORNE_HEIGHT]
            if delayed and options:
                advance_block_delayed(state, params, s0, nb, w_prev_blk, w_blk, switch_blk, sample_at_blk, sample_blk,
                                      wind_blk, dt_phys, substeps, airborne, up, crash_blk, imu_samples, st.imu_every)
            elif delayed:
                advance_block_delayed_plain(state, params, s0, nb, w_prev_blk, w_blk, switch_blk, sample_at_blk, sample_blk,
                                            wind_blk, dt_phys, substeps, airborne, up, crash_blk, imu_samples,
                                            st.imu_every)
            elif options:
                advance_block(state, params, s0, nb, w_blk, wind_blk, dt_phys, substeps, airborne, up, crash_blk)
            else:
                advance_block_plain(state, params, s0, nb, w_blk, wind_blk, dt_phys, substeps, airborne, up, crash_blk)
            for i in range(nb):
                n = s0 + i
                t[n] += dt
                steps[n] += 1
                for j in range(3):
                    wind[j] = wind_blk[i, j]
                reason, ep = observe(state[n], task_params[n], t[n], prev_action[n], wind, limits, airborne[n],
                                     crash_blk[i], obs[n], info[n])
                if delayed:
                    # Measurement delay q steps + r substeps: this step's sample (taken r
                    # substeps before its end) goes into the ring; the one of q steps ago is measured.
                    k = steps[n] - 1
                    for j in range(SAMPLE_SIZE):
                        sample_ring[n, k % ring, j] = sample_blk[i, j]
                    measure(sample_ring[n, (k - latency[n, LATENCY_MEAS_STEPS]) % ring], sensor, sensor_bias[n],
                            sensor_key(noise_keys[n]), steps[n], dt, obs[n], info[n])
                elif sensing:
                    measure(state[n], sensor, sensor_bias[n], sensor_key(noise_keys[n]), steps[n], dt,
                            obs[n], info[n])
                if second:
                    for j in range(4):
                        obs[n, stage_at + j] = filter_stage[n, j]
                ev = 0.0
                for j in range(3):
                    e = state[n, STATE_VEL_AT + j] - info[n, INFO_REF_AT + REF_VEL_AT + j]
                    ev += e * e
                ev = math.sqrt(ev)
                rx, ry, rz = state[n, STATE_RATES_AT], state[n, STATE_RATES_AT + 1], state[n, STATE_RATES_AT + 2]
                rate = math.sqrt(rx ** 2 + ry ** 2 + rz ** 2)
                r = math.exp(-ep / 0.5) + 0.2 * math.exp(-ev) - 0.02 * rate - 0.1 * smooth_blk[i] / 4.0
                if mode == MODE_RESIDUAL or mode == MODE_RESIDUAL_ACCEL:  # a residual costs a little
                    r -= 0.05 * effort_blk[i] / 4.0
                terminated[n] = reason != REASON_NONE
                if reason != REASON_NONE:
                    r -= 10.0
                if not math.isfinite(r):
                    r = -10.0
                reward[n] = r
        return -1

    return step_kernel


#: The step kernel per case ``(delayed, sensing, options)`` (:func:`kernel_case`; latency
#: implies sensing): each compiles (or loads from the cache) on first use, so an env builds
#: only the physics and measurement model it flies.
STEP_KERNELS = {(d, s, o): _make_step_kernel(d, s, o) for d in (False, True) for s in (False, True) for o in (False, True)
                if s or not d}
_CASE_AT = tuple(Settings._fields.index(f) for f in ("delayed", "sensing", "options"))


def kernel_case(settings) -> tuple:
    """``(delayed, sensing, options)`` of a :class:`Settings` (or its tuple): the key of
    :data:`STEP_KERNELS`."""
    return tuple(bool(settings[i]) for i in _CASE_AT)


def step_kernel(episodes, outputs, settings, actions):
    """Advance every env one control period with its case's kernel (:data:`STEP_KERNELS`; a
    caller that steps often picks its kernel once)."""
    return STEP_KERNELS[kernel_case(settings)](episodes, outputs, settings, actions)


@inlined
def _initial_state(draws, j, start, ref, x):
    """Env ``j`` of ``draws``'s initial state into ``x`` (STATE_SIZE): on the reference at
    t = 0 (position, velocity, yaw; the helix starts at 3.7 m/s), plus the drawn offsets,
    then the caller's overrides (:class:`InitialState`)."""
    off = draws.offsets[j]
    noisy = start.noisy
    for k in range(3):
        x[STATE_POS_AT + k] = ref[k] + off[k] if noisy else ref[k]
        x[STATE_VEL_AT + k] = ref[REF_VEL_AT + k] + off[3 + k] if noisy else ref[REF_VEL_AT + k]
        x[STATE_RATES_AT + k] = off[9 + k] if noisy else 0.0
    if noisy and x[STATE_POS_AT + 2] < 0.5:
        x[STATE_POS_AT + 2] = 0.5
    phi, theta, psi = (0.0 + off[6], 0.0 + off[7], ref[REF_YAW] + off[8]) if noisy else (0.0, 0.0, ref[REF_YAW])
    on, v = start.override_on, start.override_values
    if on[0]:
        for k in range(3):
            x[STATE_POS_AT + k] = v[k]
    if on[1]:
        for k in range(3):
            x[STATE_VEL_AT + k] = v[3 + k]
    if on[2]:
        phi, theta, psi = v[6], v[7], v[8]
    if on[3]:
        for k in range(3):
            x[STATE_RATES_AT + k] = v[9 + k]
    qw, qx, qy, qz = euler_to_quat(phi, theta, psi)
    x[STATE_QUAT_AT], x[STATE_QUAT_AT + 1], x[STATE_QUAT_AT + 2], x[STATE_QUAT_AT + 3] = qw, qx, qy, qz
    for k in range(4):
        x[STATE_ROTORS_AT + k] = v[12 + k] if on[4] else draws.rotors[j, k]


@inlined
def _copy(dst, src):
    """``dst[:] = src`` for two 1-d rows, element by element: a slice assignment compiles
    numba's shape-mismatch message (string formatting, a sizeable share of this kernel's
    compile time); the copy is the same."""
    if src.shape[0] != dst.shape[0]:
        raise ValueError("start_episodes: a row of the episode draws does not match the batch's layout")
    for k in range(dst.shape[0]):
        dst[k] = src[k]


def _make_start_episodes(sensing):
    """:func:`start_episodes` for envs with or without a measurement model (``sensing``)."""

    @njit(cache=True)
    def start_episodes(indices, draws, start, episodes, outputs, settings, hover_action):
        """Start the new episodes of envs ``indices`` (drawn by :meth:`QuadBatch.reset_envs`:
        ``draws`` an :class:`EpisodeDraws` whose row ``j`` belongs to env ``indices[j]``,
        ``start`` an :class:`InitialState`): write them into the batch and compute their first
        observations. One call for all of them instead of a dozen row assignments each."""
        d = EpisodeDraws(*draws)
        st0 = InitialState(*start)
        ep_ = Episodes(*episodes)
        out = Outputs(*outputs)
        st = Settings(*settings)
        ref = np.empty(REF_SIZE)
        wind = np.empty(3)
        ws = np.empty(ep_.wind_state.shape[1])
        for j in range(indices.shape[0]):
            i = indices[j]
            reference(d.task_params[j], 0.0, ref)
            x = ep_.state[i]
            _initial_state(d, j, st0, ref, x)
            _copy(ep_.params[i], d.params[j])
            _copy(ep_.task_params[i], d.task_params[j])
            _copy(ep_.wind_params[i], d.wind_params[j])
            ep_.noise_keys[i] = d.noise_keys[j]
            wind_reset(ep_.wind_params[i], ep_.wind_state[i], ep_.noise_keys[i])
            ep_.t[i] = 0.0
            ep_.steps[i] = 0
            ep_.airborne[i] = x[STATE_POS_AT + 2] > st.limits[CFG_AIRBORNE_HEIGHT]
            _copy(ep_.prev_action[i], hover_action)
            _copy(ep_.filter_stage[i], hover_action)
            _copy(ep_.latency[i], d.latency[j])
            # Before the episode the motors held their initial speeds and the vehicle its state.
            for s in range(ep_.command_ring.shape[1]):
                _copy(ep_.command_ring[i, s], x[STATE_ROTORS_AT:STATE_ROTORS_AT + 4])
                _copy(ep_.sample_ring[i, s], x[0:SAMPLE_SIZE])
            key = sensor_key(d.noise_keys[j])
            sensor_reset(st.sensor, ep_.sensor_bias[i], key)
            # The first step's wind (not kept: the step recomputes it from the same state).
            # Step 0 and "not touched down" go in as typed values, not literals: a literal argument
            # would compile a second copy of each helper beside the step kernel's.
            _copy(ws, ep_.wind_state[i])
            wind_step(ep_.wind_params[i], ws, ep_.noise_keys[i], ep_.steps[i], 0.0, st.dt, x[STATE_POS_AT + 2], wind)
            observe(x, ep_.task_params[i], 0.0, ep_.prev_action[i], wind, st.limits, ep_.airborne[i],
                    np.bool_(False), out.obs[i], out.info[i])
            if sensing:
                measure(x, st.sensor, ep_.sensor_bias[i], key, ep_.steps[i], st.dt, out.obs[i], out.info[i])
            if st.limits[CFG_ACTION_ORDER] > 1.5:
                at = int(st.limits[CFG_FILTER_STAGE_INDEX])
                for k in range(4):
                    out.obs[i, at + k] = hover_action[k]
            out.terminated[i] = False
            out.reward[i] = 0.0

    return start_episodes


START_EPISODES = {False: _make_start_episodes(False), True: _make_start_episodes(True)}
_SENSING_AT = Settings._fields.index("sensing")


def start_episodes(indices, draws, start, episodes, outputs, settings, hover_action):
    """Start the new episodes of envs ``indices`` with the kernel of the env's case
    (:data:`START_EPISODES`, keyed by ``settings.sensing``)."""
    return START_EPISODES[bool(settings[_SENSING_AT])](indices, draws, start, episodes, outputs, settings, hover_action)
