"""Every array layout of the simulator, declared once.

Kernels index with the integer constants (numba folds module globals into the compiled
code as literals, so a named index costs nothing); Python code slices with the derived
``slice`` objects. A field of several entries has its first index ``<NAME>_AT`` and its
slice ``<NAME>``; a one-entry field is a plain index. Nothing outside this module writes
a column number of these arrays. The meaning of each field (units, scales, frames) is
documented once, in the env's docstring (:class:`quad_gym.envs.QuadAGDIEnv`).

Arrays: the vehicle **state** (17, float64), the 12-vector **reference** of the tasks,
the **observation** (float32), the per-env **info** vector the envs' info dicts are
views of, the per-env **wind** parameters and turbulence state, the **task** parameter
vector's header (each task module declares its own body, see :mod:`quad_gym.tasks`),
and the env's **config** vector of termination limits. The vehicle parameter columns
are ``quad_gym.vehicle.P_*``.
"""

from __future__ import annotations


def _span(start: int, size: int) -> slice:
    return slice(start, start + size)


# -- vehicle state (quad_gym.dynamics) ---------------------------------------------------
STATE_POS_AT = 0  # position, world, m
STATE_VEL_AT = 3  # velocity, world, m/s
STATE_QUAT_AT = 6  # attitude quaternion (w, x, y, z), body to world
STATE_RATES_AT = 10  # body rates p, q, r, rad/s
STATE_ROTORS_AT = 13  # rotor speeds, rad/s
STATE_SIZE = 17
STATE_POS = _span(STATE_POS_AT, 3)
STATE_VEL = _span(STATE_VEL_AT, 3)
STATE_QUAT = _span(STATE_QUAT_AT, 4)
STATE_RATES = _span(STATE_RATES_AT, 3)
STATE_ROTORS = _span(STATE_ROTORS_AT, 4)

# -- reference (quad_gym.tasks.reference) ------------------------------------------------
REF_POS_AT = 0  # m
REF_VEL_AT = 3  # m/s
REF_ACC_AT = 6  # m/s^2
REF_YAW = 9  # rad, wrapped to (-pi, pi]
REF_YAW_RATE = 10  # rad/s
REF_YAW_ACC = 11  # rad/s^2
REF_SIZE = 12
REF_POS = _span(REF_POS_AT, 3)
REF_VEL = _span(REF_VEL_AT, 3)
REF_ACC = _span(REF_ACC_AT, 3)

# -- measured: the 12-vector a controller takes (baselines.base.Controller.compute) -------------
MEAS_POS_AT = 0  # position, world, m
MEAS_VEL_AT = 3  # velocity, world, m/s
MEAS_EULER_AT = 6  # roll, pitch, yaw (ZYX), rad
MEAS_RATES_AT = 9  # body rates p, q, r, rad/s
MEAS_SIZE = 12
MEAS_POS = _span(MEAS_POS_AT, 3)
MEAS_VEL = _span(MEAS_VEL_AT, 3)
MEAS_EULER = _span(MEAS_EULER_AT, 3)
MEAS_RATES = _span(MEAS_RATES_AT, 3)
# Parts of a 3-vector: the horizontal (x, y) of a world-frame vector; roll and pitch of an euler triple.
HORIZONTAL = slice(0, 2)
EULER_ROLL_PITCH = slice(0, 2)

# -- residual_accel action (N, 4): acceleration residual (m/s^2 per unit), yaw-acceleration residual --
ACCEL_ACT_ACC = _span(0, 3)
ACCEL_ACT_YAW_ACC = 3

# -- observation (float32) --------------------------------------------------------------
OBS_POS_ERR_AT = 0  # (p - p_ref) / OBS_POS_SCALE
OBS_VEL_ERR_AT = 3  # (v - v_ref) / OBS_VEL_SCALE
OBS_ROTATION_AT = 6  # rotation matrix body to world, row-major
OBS_RATES_AT = 15  # body rates / OBS_RATE_SCALE
OBS_REF_VEL_AT = 18  # reference velocity / OBS_REF_SCALE
OBS_REF_ACC_AT = 21  # reference acceleration / OBS_REF_SCALE
OBS_YAW_ERR_SIN = 24
OBS_YAW_ERR_COS = 25
OBS_PREV_ACTION_AT = 26  # previous (clipped) action
OBS_SIZE = 30
OBS_REFERENCE_COMMAND_AT = 30  # residual mode: the reference controller's command as a rotors action
RESIDUAL_OBS_SIZE = 34
OBS_POS_ERR = _span(OBS_POS_ERR_AT, 3)
OBS_VEL_ERR = _span(OBS_VEL_ERR_AT, 3)
OBS_ROTATION = _span(OBS_ROTATION_AT, 9)
OBS_RATES = _span(OBS_RATES_AT, 3)
OBS_REF_VEL = _span(OBS_REF_VEL_AT, 3)
OBS_REF_ACC = _span(OBS_REF_ACC_AT, 3)
OBS_YAW_ERR = slice(OBS_YAW_ERR_SIN, OBS_YAW_ERR_COS + 1)
OBS_PREV_ACTION = _span(OBS_PREV_ACTION_AT, 4)
OBS_REFERENCE_COMMAND = _span(OBS_REFERENCE_COMMAND_AT, 4)
# Scales (physical unit per observation unit).
OBS_POS_SCALE = 2.0  # m
OBS_VEL_SCALE = 2.0  # m/s
OBS_RATE_SCALE = 5.0  # rad/s
OBS_REF_SCALE = 5.0  # m/s and m/s^2
# Every entry saturates at +-OBS_LIMIT scaled units, like a sensor's range (250 rad/s for
# the gyro, 100 m/s for the velocity error); the true values are always in ``info``.
OBS_LIMIT = 50.0

# -- info vector (per env; the info dicts are views of it) -------------------------------
INFO_POS_AT = 0
INFO_VEL_AT = 3
INFO_EULER_AT = 6  # phi, theta, psi
INFO_RATES_AT = 9
INFO_ROTORS_AT = 12
INFO_REF_AT = 16  # the reference, REF_* layout
INFO_WIND_AT = 28
INFO_TIME = 31
INFO_REASON = 32  # termination reason code (index into REASONS)
INFO_TILT = 33
#: The 12-vector a controller takes (pos, vel, euler, rates) as the sensors measured it
#: (quad_gym.sensors, quad_gym.latency); equal to the true values with sensors="none" and
#: no latency.
INFO_MEASURED_AT = 34
INFO_MEASURED_SIZE = 12
#: ``residual_guard`` (residual modes; 0 without it): 1 while the guard held the residual at zero
#: at the step just taken, and the episode's count of guard triggers so far.
INFO_GUARD_ACTIVE = 46
INFO_GUARD_TRIGGERS = 47
#: A vehicle with a battery (quad_gym.battery; 0 without): its charge (0-1) at the end of the step
#: just taken, and its terminal voltage (V) during it.
INFO_BATTERY_CHARGE = 48
INFO_BATTERY_VOLTAGE = 49
INFO_SIZE = 50
INFO_POS = _span(INFO_POS_AT, 3)
INFO_VEL = _span(INFO_VEL_AT, 3)
INFO_EULER = _span(INFO_EULER_AT, 3)
INFO_RATES = _span(INFO_RATES_AT, 3)
INFO_MEASURED = _span(INFO_MEASURED_AT, INFO_MEASURED_SIZE)
INFO_ROTORS = _span(INFO_ROTORS_AT, 4)
INFO_REF = _span(INFO_REF_AT, REF_SIZE)
INFO_WIND = _span(INFO_WIND_AT, 3)

#: Termination reasons, by code (``INFO_REASON``; ``info["termination"]`` gives the name).
REASONS = ("none", "crash", "flip", "out_of_bounds", "non_finite")
REASON_NONE, REASON_CRASH, REASON_FLIP, REASON_OUT_OF_BOUNDS, REASON_NON_FINITE = range(len(REASONS))

# -- wind parameters (quad_gym.wind.WindSpec.sample_params) ------------------------------
WIND_MEAN_AT = 0  # mean wind, world, m/s (x, y, z)
WIND_GUST_AT = 3  # gust amplitude vector (direction * amplitude), m/s
WIND_GUST_OMEGA = 6  # 2 pi / gust_period, rad/s
WIND_GUST_PHASE = 7  # rad
WIND_TURB_COS = 8  # heading of the turbulence u axis (the mean-wind heading)
WIND_TURB_SIN = 9
WIND_W20 = 10  # m/s, 0 = no turbulence
WIND_CONV_SPEED = 11  # frozen-field convection speed V, m/s
WIND_PARAM_SIZE = 12
WIND_MEAN = _span(WIND_MEAN_AT, 3)
WIND_GUST = _span(WIND_GUST_AT, 3)
#: Turbulence filter state: u, then the (x1, x2) cascades of v and of w, each normalised.
WIND_STATE_U = 0
WIND_STATE_V_AT = 1
WIND_STATE_W_AT = 3
WIND_STATE_SIZE = 5

# -- latency per env (quad_gym.latency.LatencySpec.sample) ------------------------------
LATENCY_ACT_STEPS = 0  # actuation delay: whole control steps
LATENCY_ACT_SUBSTEPS = 1  # and remaining physics substeps
LATENCY_MEAS_STEPS = 2  # measurement delay: whole control steps
LATENCY_MEAS_SUBSTEPS = 3  # and remaining physics substeps
LATENCY_SIZE = 4
#: The sampled (delayed) state of the measurement ring: position, velocity, quaternion, rates.
SAMPLE_SIZE = 13

# -- task parameters (quad_gym.tasks) ----------------------------------------------------
TASK_TYPE = 0  # the task's type id (its index in quad_gym.tasks.TASK_NAMES)
TASK_BODY_AT = 1  # each task's own fields start here (declared in its module)
TASK_PARAM_SIZE = 64

# -- env config vector (EnvConfig.config_vector) ----------------------------------------
CFG_COS_MAX_TILT = 0
CFG_MAX_POS_ERR = 1
CFG_BOX_XY = 2
CFG_BOX_Z = 3
CFG_AIRBORNE_HEIGHT = 4  # m: above it an episode counts as airborne (contact then = crash)
CFG_RESIDUAL_SCALE = 5
CFG_ACTION_ALPHA = 6  # the action low-pass's weight on the previous applied action (0 = off)
CFG_ACTION_ORDER = 7  # 1 or 2: one low-pass stage, or two in cascade (the first stage's state is observed)
CFG_FILTER_STAGE_INDEX = 8  # where the observation holds that first stage (action_filter_order = 2)
CFG_RATE_GAIN_AT = 9  # 9-11: "rates" mode's rate-loop gains (roll, pitch, yaw), 1/s
CFG_RATE_LIMIT_AT = 12  # 12-14: "rates" mode's body-rate command at +-1, rad/s
CFG_ACTION_MAX_STEP = 15  # action_rate_limit * dt: the most the applied action moves per step (0 = off)
CFG_SIZE = 16
CFG_RATE_GAIN = _span(CFG_RATE_GAIN_AT, 3)
CFG_RATE_LIMIT = _span(CFG_RATE_LIMIT_AT, 3)
#: ``action_filter_order = 2``: the filter's first stage, appended to the observation.
FILTER_STAGE_OBS_SIZE = 4
