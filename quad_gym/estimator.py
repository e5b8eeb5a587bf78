"""Onboard state estimation: an error-state EKF fusing the IMU with the late, noisy sensor measurements.

``estimator="ekf"`` (with ``sensors`` and optionally ``latency`` and ``imu``) puts a flight
stack's estimator between the sensors and everything that acts: the controllers' measured
state (``info["measured"]``) and the policies' observation become the estimate; ``info``
adds ``"estimate"`` (the same 12 values) and ``"sensed"`` (what the sensors delivered: the
delayed, noisy measurement the filter fused); the truth stays in the other keys.

Filter (per env, batched, numba). Nominal state ``x = (p, v, q, b_g, b_a)`` (world position
and velocity, attitude quaternion body to world, gyro and accelerometer biases) and a 15-state
error ``dx = (dp, dv, dtheta, db_g, db_a)`` with ``q_true = q (x) Exp(dtheta)`` (body-frame
attitude error; Sola, "Quaternion kinematics for the error-state Kalman filter", 2017, sections
5-7). Propagation over ``h`` with the IMU's period outputs (:mod:`quad_gym.sensors`:
mean rate ``w_m``, mean specific force ``f_m``)::

    w = w_m - b_g,  f = f_m - b_a,  a = R(q) f + g
    p += v h + a h^2 / 2,  v += a h,  q = q (x) Exp(w h)
    P = F P F^T + Q,  F = I + h A:  dp' = dv;  dv' = -R [f]x dtheta - R db_a;
                                    dtheta' = -[w]x dtheta - db_g;  biases: random walks

``Q`` is the IMU's own noise model (the period mean of white noise of density ``s`` has
variance ``s^2 / (2 dt)``, ``s`` the datasheet's one-sided density; the biases' walks), so the filter is consistent with the simulated
IMU. Correction: the sensors' position (3) and attitude (3, as ``Log(q^-1 q_m)``) with
``R = diag(pos_noise^2, att_noise^2)`` of the ``SensorSpec`` (turn-on biases and walks of
the position and attitude channels are not modelled: unobservable from these measurements),
as six scalar updates, then injected into the nominal state. Start: the first measurement
(position, velocity, attitude; biases 0) with ``P0 = diag(pos_noise^2, vel_noise^2,
att_noise^2, gyro_bias^2, accel_bias^2)``.

Delay compensation (the delayed fusion horizon of PX4's EKF2): the filter runs at ``t - D``,
``D`` the episode's measurement delay (``latency``, whole substeps), where the measurement
arriving now was taken; it is propagated over the IMU periods that span ``[t - dt - D,
t - D]`` (two partial periods when ``D`` is not a whole number of control periods; the
covariance in one step over the span, linearised at its start) and corrected there. The output is then predicted from it to ``t`` through the IMU periods kept
in a ring buffer (nominal state only, no covariance): what a controller would get from a
flight stack at ``t``. Before ``D`` has elapsed the horizon stays at 0 (the measurements
are then of the initial state). The output filter (the output predictor of PX4's EKF2, which runs on and is pulled toward the
delayed estimate): each step the previous output is propagated over the newest IMU period and
then moved the fraction ``g = dt / (dt + tau)`` of the way to that prediction from the horizon
(``tau`` = ``estimator_output_tau``, :data:`DEFAULT_OUTPUT_TAU`; 0: the prediction itself).
Recomputed every step, the prediction carries each step's Kalman correction and a new window
of IMU noise, and the controllers turn that jitter into rotor chatter. The body rates output is the latest gyro sample less the
estimated gyro bias, through the model-based rate filter of :mod:`quad_gym.rate_filter`
(Euler's equation driven by the rotor commands the plant receives; ``rate_process_noise``
sets its gain, ``math.inf`` gives the gyro less bias as it is).

Numerical floors (so that a noise-free configuration is well posed): measurement and
initial standard deviations of at least 1e-9 (m, m/s, rad, rad/s, m/s^2), IMU noise
densities in the filter of at least 1e-5 m/s^2/sqrt(Hz) and 1e-6 rad/s/sqrt(Hz), far below
any real IMU's (the BMI088: 1.7e-3 and 2.4e-4), so a real configuration's filter is unchanged.

Determinism: the IMU's noise is hashed from the episode's noise key (:func:`quad_gym.sensors.imu_key`)
and the control step; the filter is deterministic arithmetic per env, so a batch equals its
single envs bit for bit.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .dynamics import euler_to_quat
from .ekf_covariance import _BLOCK, M_P0_AT, _block_fuse, _block_propagate, _linearise, _rot
from .envs.env_threads import EnvThreads
from .envs.kernel import write_measurement
from .envs.layout import (
    INFO_MEASURED_AT, INFO_MEASURED_SIZE, LATENCY_ACT_STEPS, LATENCY_ACT_SUBSTEPS, LATENCY_MEAS_STEPS,
    LATENCY_MEAS_SUBSTEPS, STATE_POS, STATE_QUAT, STATE_QUAT_AT, STATE_RATES_AT, STATE_VEL, STATE_VEL_AT,
)
from .rate_filter import RM_P0, rate_filter_step, rate_model
from .sensors import (IMU_STATE_SIZE, IMUSpec, SensorSpec, imu_gyro, imu_key, imu_reset, imu_sample, imu_sample_rate,
                      log_scale)
from .vehicle import P_G

__all__ = ["ESTIMATORS", "DEFAULT_OUTPUT_TAU", "make_estimator", "make_output_tau", "Estimator", "NOMINAL_SIZE", "ERROR_SIZE", "nees", "covariance", "estimator_reset",
           "estimator_step", "ESTIMATOR_STEPS"]

#: The values of the env's ``estimator`` keyword.
ESTIMATORS = ("none", "ekf")
#: Nominal state: p (0-2), v (3-5), q (6-9), b_g (10-12), b_a (13-15).
NOMINAL_SIZE = 16
#: Error state: dp (0-2), dv (3-5), dtheta (6-8), db_g (9-11), db_a (12-14).
ERROR_SIZE = 15
# IMU output of one period: mean rate (3), mean specific force (3); then the gyro sample (3).
_IMU_OUT = 9
_PERIOD = 6

_FLOOR_STD = 1e-9
_FLOOR_ACCEL_DENSITY = 1e-5
_FLOOR_GYRO_DENSITY = 1e-6

def make_estimator(estimator) -> str:
    """The env's ``estimator=`` argument: None or one of :data:`ESTIMATORS`."""
    if estimator is None:
        return "none"
    if not isinstance(estimator, str) or estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {list(ESTIMATORS)} or None, got {estimator!r}")
    return estimator


#: The output filter's time constant, s (``estimator_output_tau``; 0: off). 7/300 s is the gain
#: 0.3 per 10 ms control step that the output-filter study chose (docs/experiments.md): AGDI's
#: helix chatter through mocap, latency and the EKF 8.6x -> 4.4x noise-free at the same RMSE.
DEFAULT_OUTPUT_TAU = 0.07 / 3


def make_output_tau(value) -> float:
    """The env's ``estimator_output_tau=``: None (:data:`DEFAULT_OUTPUT_TAU`) or a finite number >= 0 s."""
    if value is None:
        return DEFAULT_OUTPUT_TAU
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ValueError(f"estimator_output_tau must be a finite number >= 0 in seconds (0: the output filter off), "
                         f"got {value!r}")
    return float(value)


def filter_model(imu: IMUSpec, sensors: SensorSpec) -> np.ndarray:
    """The filter's noise model (layout ``M_*``) for this IMU and these sensors."""
    f = _FLOOR_STD
    return np.array([
        max(imu.accel_noise_density, _FLOOR_ACCEL_DENSITY), max(imu.gyro_noise_density, _FLOOR_GYRO_DENSITY),
        imu.gyro_bias_walk, imu.accel_bias_walk, max(sensors.pos_noise, f), max(sensors.att_noise, f),
        max(sensors.pos_noise, f), max(sensors.vel_noise, f), max(sensors.att_noise, f), max(imu.gyro_bias, f),
        max(imu.accel_bias, f),
    ])


class EstimatorArrays(NamedTuple):
    """Per-env arrays (leading axis N)."""

    imu_bias: np.ndarray  # (N, 6) the IMU's true biases: gyro, accelerometer
    prev: np.ndarray  # (N, 7) true velocity and quaternion at the last control-step boundary (the IMU's)
    periods: np.ndarray  # (N, ring, 6) the IMU's period outputs, period j in row j % ring
    gyro: np.ndarray  # (N, 3) the latest gyro sample
    nominal: np.ndarray  # (N, NOMINAL_SIZE) the filter's state at its horizon
    cov: np.ndarray  # (N, ERROR_SIZE, ERROR_SIZE) its error covariance
    horizon: np.ndarray  # (N,) int64 the filter's time, physics substeps since the episode start
    sensed: np.ndarray  # (N, 12) the sensors' measurement fused at the last step
    output: np.ndarray  # (N, 13) the estimate at the current time: p, v, q, body rates
    rate: np.ndarray  # (N, 3) the rate filter's estimate (quad_gym.rate_filter), bias removed
    rotors: np.ndarray  # (N, 4) its rotor speeds (the commands through the nominal motor lag)
    rate_var: np.ndarray  # (N, 3) its error variance per axis, (rad/s)^2
    imu_states: np.ndarray  # (N, K, IMU_SAMPLE_SIZE) the batch's imu_samples: an IMU at its own rate (K = 0: none)


class EstimatorSettings(NamedTuple):
    imu: np.ndarray  # (IMU_PARAM_SIZE,) IMUSpec.to_array
    model: np.ndarray  # (ekf_covariance.MODEL_SIZE,) filter_model
    dt: float
    dt_phys: float
    substeps: int
    delayed: bool  # the env has latency (its per-env delays are in the batch's latency array)
    rate_model: np.ndarray  # (RATE_MODEL_SIZE,) the rate filter's nominal vehicle and gain (rate_filter.rate_model)
    lanes: int  # _BLOCK, passed at run time (see _BLOCK)
    output_gain: float  # the output filter's gain per control step, dt / (dt + output_tau); 1: off


class Estimator:
    """The EKF of one ``QuadBatch`` (made by it when ``estimator="ekf"``)."""

    def __init__(self, batch, imu: IMUSpec, sensors: SensorSpec, ring: int, rate_process_noise: float,
                 output_tau: float = 0.0):
        n = batch.n
        self.batch = batch
        self.arrays = EstimatorArrays(
            imu_bias=np.zeros((n, IMU_STATE_SIZE)), prev=np.zeros((n, 7)), periods=np.zeros((n, ring, _PERIOD)),
            gyro=np.zeros((n, 3)), nominal=np.zeros((n, NOMINAL_SIZE)),
            cov=np.zeros((n, ERROR_SIZE, ERROR_SIZE)),
            horizon=np.zeros(n, dtype=np.int64), sensed=np.zeros((n, INFO_MEASURED_SIZE)), output=np.zeros((n, 13)),
            rate=np.zeros((n, 3)), rotors=np.zeros((n, 4)), rate_var=np.zeros((n, 3)), imu_states=batch.imu_samples,
        )
        # An IMU at its own rate gives the rate filter its last sample, K times the period mean's variance.
        per_period = max(batch.imu_samples.shape[1], 1)
        st = batch.settings
        self.settings = EstimatorSettings(imu=imu.to_array(), model=filter_model(imu, sensors), dt=st.dt,
                                          dt_phys=st.dt_phys, substeps=st.substeps, delayed=bool(st.delayed),
                                          rate_model=rate_model(batch.nominal_vehicle.to_array(), st.dt_phys, st.dt,
                                                                     imu.gyro_noise_density * math.sqrt(per_period),
                                                                     rate_process_noise),
                                          lanes=_BLOCK, output_gain=st.dt / (st.dt + output_tau))
        b = batch
        self._args = (tuple(self.arrays), tuple(self.settings), b.state, b.params, b.noise_keys, b.steps, b.latency,
                      b.command_ring, b.info, b.obs)
        #: The key of this estimator's step kernel in ``ESTIMATOR_STEPS`` (an IMU at its own rate or not).
        self.case = batch.imu_samples.shape[1] > 0
        self._step = ESTIMATOR_STEPS[self.case]
        self._threads = None

    def use_threads(self, threads: int) -> None:
        """Run :meth:`update` over env ranges on ``threads`` threads (quad_gym.envs.env_threads)."""
        self._threads = EnvThreads(self.batch.n, threads, self._args, shared=(1,))

    def reset(self, indices: np.ndarray) -> None:
        """Start the filters of envs ``indices`` (after the batch started their episodes)."""
        estimator_reset(np.asarray(indices, dtype=np.int64), *self._args)

    def update(self) -> None:
        """One control step of every env's IMU and filter (after the batch's step kernel)."""
        if self._threads is None or not self._threads.parallel:
            self._step(*self._args)
        else:
            self._threads.run(self._step)

    def add_info(self, info: dict, i: int | None = None, masks=None) -> dict:
        """Add ``"estimate"`` and ``"sensed"`` to an info dict of env ``i`` (None: the whole batch)."""
        rows = slice(None) if i is None else i
        info["estimate"] = info["measured"]
        info["sensed"] = self.arrays.sensed[rows].copy()
        if masks is not None:
            info["_estimate"] = info["_sensed"] = masks
        return info


def covariance(arrays: EstimatorArrays) -> np.ndarray:
    """Every env's error covariance, (N, ERROR_SIZE, ERROR_SIZE)."""
    return arrays.cov


def nees(arrays: EstimatorArrays, state: np.ndarray) -> np.ndarray:
    """Normalized estimation error squared of every env's filter against the true ``state``
    (N, STATE_SIZE) and the true IMU biases, at the filter's horizon (the current time
    without measurement delay): ``dx^T P^-1 dx``, chi-square with 15 degrees of freedom
    for a consistent filter."""
    from .dynamics import quat_to_rotmat

    x = arrays.nominal
    n = x.shape[0]
    dx = np.empty((n, ERROR_SIZE))
    dx[:, 0:3] = state[:, STATE_POS] - x[:, 0:3]  # x and dx: the filter's own layouts (NOMINAL_SIZE, ERROR_SIZE)
    dx[:, 3:6] = state[:, STATE_VEL] - x[:, 3:6]
    r_est = quat_to_rotmat(x[:, 6:10])
    r_true = quat_to_rotmat(state[:, STATE_QUAT])
    dr = np.einsum("nji,njk->nik", r_est, r_true)  # R_est^T R_true = Exp(dtheta)
    angle = np.arccos(np.clip((np.trace(dr, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
    axis = np.stack([dr[:, 2, 1] - dr[:, 1, 2], dr[:, 0, 2] - dr[:, 2, 0], dr[:, 1, 0] - dr[:, 0, 1]], axis=1)
    s = np.sin(angle)
    dx[:, 6:9] = axis * np.where(s > 1e-12, angle / (2.0 * np.where(s > 1e-12, s, 1.0)), 0.5)[:, None]
    dx[:, 9:15] = arrays.imu_bias - x[:, 10:16]
    return np.einsum("ni,ni->n", dx, np.linalg.solve(covariance(arrays), dx[:, :, None])[:, :, 0])


# -- kernels --------------------------------------------------------------------------------



# The filter's helpers (here and in quad_gym.ekf_covariance), and the IMU and rate-filter helpers it
# calls, stay on numba's IR inlining (not quad_gym._jit.inlined), which lowers them with this step's
# fast-math flags. As @inlined helpers compiled without those flags they gave the estimate other
# last bits; compiled with them (inlined(fastmath=...)) every bit held (400 steps of two EKF
# scenarios) and the step compiled in 11-13 s instead of 15-19 s, but the filter ran 5-30 % slower
# (1.64-2.07 against 1.44-1.65 us per env and step, alternating runs): the filter stays one piece.
@njit(cache=True, inline="always")
def _rotate_by(q, ax, ay, az):
    """``q (x) Exp((ax, ay, az))`` in place, normalised. Below 0.05 rad by the series of
    cos(th / 2) and sin(th / 2) / th to th^4 (truncation < th^6 / 46080 = 4e-13): the per-step
    rotations are that small, and two transcendental calls per rotation cost more than the rest."""
    th2 = ax * ax + ay * ay + az * az
    if th2 < 0.0025:
        c = 1.0 + th2 * (-0.125 + th2 / 384.0)
        s = 0.5 + th2 * (-1.0 / 48.0 + th2 / 3840.0)
    else:
        th = math.sqrt(th2)
        c, s = math.cos(0.5 * th), math.sin(0.5 * th) / th
    dw, dx, dy, dz = c, s * ax, s * ay, s * az
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    w = qw * dw - qx * dx - qy * dy - qz * dz
    x = qw * dx + qx * dw + qy * dz - qz * dy
    y = qw * dy - qx * dz + qy * dw + qz * dx
    z = qw * dz + qx * dy - qy * dx + qz * dw
    m = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    q[0], q[1], q[2], q[3] = w * m, x * m, y * m, z * m


@njit(cache=True, inline="always")
def _propagate_nominal(x, u, h, g, r):
    """The nominal state ``x`` over ``h`` s with the IMU period output ``u`` (``r`` scratch 3x3)."""
    q = x[6:10]
    _rot(q, r)
    fx, fy, fz = u[3] - x[13], u[4] - x[14], u[5] - x[15]
    for i in range(3):
        a = r[i, 0] * fx + r[i, 1] * fy + r[i, 2] * fz - (g if i == 2 else 0.0)
        x[i] += x[3 + i] * h + 0.5 * a * h * h
        x[3 + i] += a * h
    _rotate_by(q, (u[0] - x[10]) * h, (u[1] - x[11]) * h, (u[2] - x[12]) * h)


@njit(cache=True, inline="always")
def _log_between(pw, px, py, pz, qw, qx, qy, qz):
    """``Log(p^-1 q)`` of unit quaternions p, q as ``(scale, ex, ey, ez)``: the rotation vector
    is ``scale * (ex, ey, ez)`` (the shorter way round)."""
    aw, ax, ay, az = pw, -px, -py, -pz
    ew = aw * qw - ax * qx - ay * qy - az * qz
    ex = aw * qx + ax * qw + ay * qz - az * qy
    ey = aw * qy - ax * qz + ay * qw + az * qx
    ez = aw * qz + ax * qy - ay * qx + az * qw
    if ew < 0.0:
        ew, ex, ey, ez = -ew, -ex, -ey, -ez
    return log_scale(math.sqrt(ex * ex + ey * ey + ez * ez), ew), ex, ey, ez


@njit(cache=True, inline="always")
def _output_filter(out, xo, xs, period, h, g, gain, r):
    """The output filter (module docstring): the previous output ``out`` (its p, v, q; the
    biases of the prediction ``xo``) propagated over the newest IMU period, then moved the
    fraction ``gain`` toward ``xo`` (``q = qs (x) Exp(gain Log(qs^-1 qo))``); ``xs`` scratch."""
    for j in range(10):
        xs[j] = out[j]
    for j in range(10, 16):
        xs[j] = xo[j]
    _propagate_nominal(xs, period, h, g, r)
    for j in range(6):
        out[j] = xs[j] + gain * (xo[j] - xs[j])
    sc, ex, ey, ez = _log_between(xs[6], xs[7], xs[8], xs[9], xo[6], xo[7], xo[8], xo[9])
    sc *= gain
    _rotate_by(xs[6:10], sc * ex, sc * ey, sc * ez)
    for j in range(6, 10):
        out[j] = xs[j]


@njit(cache=True, inline="always")
def _innovations(x, meas, b, yb):
    """Env ``b``'s measured position error and attitude error ``Log(q^-1 q_m)`` (body frame)
    against the nominal state ``x``, into ``yb[:, b]`` (6,)."""
    for i in range(3):
        yb[i, b] = meas[i] - x[i]
    qw, qx, qy, qz = euler_to_quat(meas[6], meas[7], meas[8])
    sc, ex, ey, ez = _log_between(x[6], x[7], x[8], x[9], qw, qx, qy, qz)
    yb[3, b], yb[4, b], yb[5, b] = sc * ex, sc * ey, sc * ez


@njit(cache=True, inline="always")
def _advance(x, periods, h0, h1, substeps, dt_phys, g, r):
    """Propagate the nominal state ``x`` from substep ``h0`` to ``h1`` of the episode through
    the IMU periods that span it (period j covers substeps ``[(j - 1) S, j S]``)."""
    ring = periods.shape[0]
    j = h0 // substeps + 1
    while (j - 1) * substeps < h1:
        lo = max((j - 1) * substeps, h0)
        hi = min(j * substeps, h1)
        if hi > lo:
            _propagate_nominal(x, periods[j % ring], (hi - lo) * dt_phys, g, r)
        j += 1


@njit(cache=True, inline="always")
def _write_output(out, rate, info, obs):
    """The estimate at the current time ``out`` (13,: p, v, q, rates; the rates those of the
    rate filter, ``rate``) into the measured info entries and the observation, as
    :func:`quad_gym.envs.kernel.measure` writes a measurement."""
    for j in range(3):
        out[10 + j] = rate[j]
    write_measurement(out, info, obs)


@njit(cache=True, inline="always")
def _filter_rate(rm, rate, var, rotors, gyro, x, ring, latency, delayed, substeps, dt_phys, k, z):
    """The rate filter of one env (``rate``, ``var``, ``rotors``) over the step ``k`` just taken: the
    rotor commands the plant flew (``ring`` its command ring, ``latency`` its delays),
    corrected with ``gyro`` less the bias estimate of ``x`` (``z`` scratch 3)."""
    qa = latency[LATENCY_ACT_STEPS] if delayed else 0
    switch = latency[LATENCY_ACT_SUBSTEPS] if delayed else 0
    n = ring.shape[0]
    for j in range(3):
        z[j] = gyro[j] - x[10 + j]
    rate_filter_step(rm, rate, var, rotors, ring[(k - qa - 1) % n], ring[(k - qa) % n], switch, substeps, dt_phys,
                     z)


@njit(cache=True)
def estimator_reset(indices, arrays, settings, state, params, noise_keys, steps, latency, command_ring, info, obs):
    """Start the IMU and the filter of envs ``indices`` from their first measurement."""
    a = EstimatorArrays(*arrays)
    st = EstimatorSettings(*settings)
    model = st.model
    u = np.empty(_IMU_OUT)
    for i in indices:
        key = imu_key(noise_keys[i])
        imu_reset(st.imu, a.imu_bias[i], key)
        for j in range(3):
            a.prev[i, j] = state[i, STATE_VEL_AT + j]
        for j in range(4):
            a.prev[i, 3 + j] = state[i, STATE_QUAT_AT + j]
        a.horizon[i] = 0
        meas = info[i, INFO_MEASURED_AT:INFO_MEASURED_AT + INFO_MEASURED_SIZE]
        x = a.nominal[i]
        for j in range(12):
            a.sensed[i, j] = meas[j]
        for j in range(6):
            x[j] = meas[j]
        x[6], x[7], x[8], x[9] = euler_to_quat(meas[6], meas[7], meas[8])
        for j in range(10, 16):
            x[j] = 0.0
        p = a.cov[i]
        for r in range(15):
            for c in range(15):
                p[r, c] = 0.0
        for j in range(15):
            s = model[M_P0_AT + j // 3]
            p[j, j] = s * s
        samples = a.imu_states.shape[1]
        h = st.dt / samples if samples > 0 else st.dt  # the gyro's band: its sample's at its own rate
        imu_gyro(st.imu, a.imu_bias[i], key, 0, h, state[i, STATE_RATES_AT:STATE_RATES_AT + 3], u)
        for j in range(3):
            a.gyro[i, j] = u[6 + j]
            a.rate[i, j] = u[6 + j]  # the rate filter starts from the first gyro sample (the bias estimate is 0)
        for j in range(4):  # and from the initial rotor speeds (every slot of the command ring at a start)
            a.rotors[i, j] = command_ring[i, 0, j]
        for j in range(3):
            a.rate_var[i, j] = st.rate_model[RM_P0]
        out = a.output[i]
        for j in range(10):
            out[j] = x[j]
        _write_output(out, a.rate[i], info[i], obs[i])


# Reassociation lets LLVM vectorise the covariance loops; no-NaN / no-inf assumptions stay off
# (a diverged env's NaNs must stay NaNs). Deterministic per machine, like the rest.
def _make_estimator_step(sampled):
    """:func:`estimator_step` for an IMU at its own rate (``sampled``: ``IMUSpec.rate`` > 0, its
    samples in ``imu_states``) or with per-period outputs; a compile-time constant, so that an env
    compiles only the IMU it has (the sampling one costs the step about 6 s more to compile)."""

    @njit(cache=True, nogil=True, fastmath={"nsz", "arcp", "contract", "reassoc"})
    def estimator_step(arrays, settings, state, params, noise_keys, steps, latency, command_ring, info, obs):
        """After a control step of the batch: every env's IMU output, then its filter propagated
        to its horizon and corrected with the measurement the sensors delivered, then the
        estimate predicted to the current time and written where the measurement was, its body
        rates from the rate filter (:mod:`quad_gym.rate_filter`).

        The covariance is propagated once over the span to the new horizon (at most one control
        period), linearised at its start with the first period's IMU output: with latency the
        span straddles two periods, whose outputs differ by one period's change of rate and force.
        Per block of ``_BLOCK`` envs: the scalar work env by env (IMU, nominal state, innovations),
        the covariance work across the block, then the correction and the output env by env."""
        a = EstimatorArrays(*arrays)
        st = EstimatorSettings(*settings)
        model, substeps, dt, dt_phys = st.model, st.substeps, st.dt, st.dt_phys
        ring = a.periods.shape[1]
        u = np.empty(_IMU_OUT)
        r = np.empty((3, 3))
        xo = np.empty(NOMINAL_SIZE)
        xs = np.empty(NOMINAL_SIZE)
        z = np.empty(3)
        lanes = st.lanes
        size = a.cov.shape[1]  # ERROR_SIZE, as a run-time value (see _BLOCK)
        pb = np.zeros((15, 15, lanes))
        mb = np.zeros((15, 15, lanes))
        rb = np.zeros((3, 3, lanes))
        avb = np.zeros((3, 3, lanes))
        wb = np.zeros((3, lanes))
        hb = np.zeros(lanes)
        yb = np.zeros((6, lanes))
        dxb = np.zeros((15, lanes))
        rowb = np.zeros((15, lanes))
        kb = np.zeros(lanes)
        sb = np.zeros(lanes)
        ib = np.zeros(lanes)
        n_env = state.shape[0]
        samples = a.imu_states.shape[1]
        for s0 in range(0, n_env, lanes):
            nb = min(lanes, n_env - s0)
            for b in range(nb):
                n = s0 + b
                k = steps[n]
                g = params[n, P_G]
                prev = a.prev[n]
                if sampled:
                    imu_sample_rate(st.imu, a.imu_bias[n], imu_key(noise_keys[n]), k, dt, g, prev[0:3], prev[3:7],
                                    a.imu_states[n], samples, u)
                else:
                    imu_sample(st.imu, a.imu_bias[n], imu_key(noise_keys[n]), k, dt, g, prev[0:3], prev[3:7],
                               state[n, STATE_VEL_AT:STATE_VEL_AT + 3], state[n, STATE_QUAT_AT:STATE_QUAT_AT + 4],
                               state[n, STATE_RATES_AT:STATE_RATES_AT + 3], u)
                for j in range(_PERIOD):
                    a.periods[n, k % ring, j] = u[j]
                for j in range(3):
                    a.gyro[n, j] = u[6 + j]
                    prev[j] = state[n, STATE_VEL_AT + j]
                for j in range(4):
                    prev[3 + j] = state[n, STATE_QUAT_AT + j]
                delay = latency[n, LATENCY_MEAS_STEPS] * substeps + latency[n, LATENCY_MEAS_SUBSTEPS] if st.delayed else 0
                h0 = a.horizon[n]
                h1 = max(k * substeps - delay, 0)
                x = a.nominal[n]
                if h1 > h0:
                    _linearise(x, a.periods[n, (h0 // substeps + 1) % ring], r, b, rb, avb, wb)
                    hb[b] = (h1 - h0) * dt_phys
                    _advance(x, a.periods[n], h0, h1, substeps, dt_phys, g, r)
                else:
                    hb[b] = 0.0
                a.horizon[n] = h1
                meas = info[n, INFO_MEASURED_AT:INFO_MEASURED_AT + INFO_MEASURED_SIZE]
                for j in range(12):
                    a.sensed[n, j] = meas[j]
                _innovations(x, meas, b, yb)
                p = a.cov[n]
                for i in range(15):
                    for j in range(15):
                        pb[i, j, b] = p[i, j]
            for b in range(nb, lanes):  # padding: a well-posed filter that nothing reads
                hb[b] = 0.0
                for i in range(15):
                    for j in range(15):
                        pb[i, j, b] = 1.0 if i == j else 0.0
            _block_propagate(pb, mb, hb, avb, rb, wb, model, dt, size)
            _block_fuse(pb, dxb, yb, model, rowb, kb, sb, ib, size)
            for b in range(nb):
                n = s0 + b
                p = a.cov[n]
                for i in range(15):
                    for j in range(15):
                        p[i, j] = pb[i, j, b]
                x = a.nominal[n]
                for i in range(6):
                    x[i] += dxb[i, b]
                    x[10 + i] += dxb[9 + i, b]
                _rotate_by(x[6:10], dxb[6, b], dxb[7, b], dxb[8, b])
                for j in range(NOMINAL_SIZE):  # the output predictor works on a copy (its biases included)
                    xo[j] = x[j]
                now = steps[n] * substeps
                _advance(xo, a.periods[n], a.horizon[n], now, substeps, dt_phys, params[n, P_G], r)
                _filter_rate(st.rate_model, a.rate[n], a.rate_var[n], a.rotors[n], a.gyro[n], xo, command_ring[n], latency[n],
                             st.delayed, substeps, dt_phys, steps[n] - 1, z)
                out = a.output[n]
                gain = st.output_gain
                if gain < 1.0 and steps[n] > 1:
                    _output_filter(out, xo, xs, a.periods[n, steps[n] % ring], substeps * dt_phys, params[n, P_G], gain, r)
                else:
                    for j in range(10):
                        out[j] = xo[j]
                _write_output(out, a.rate[n], info[n], obs[n])

    return estimator_step


#: The estimator step per case (``sampled``, :func:`_make_estimator_step`): each compiles on first use.
ESTIMATOR_STEPS = {False: _make_estimator_step(False), True: _make_estimator_step(True)}
_IMU_STATES_AT = EstimatorArrays._fields.index("imu_states")


def estimator_step(arrays, settings, state, params, noise_keys, steps, latency, command_ring, info, obs):
    """One step of every env's estimator, by the kernel of its IMU's case (:data:`ESTIMATOR_STEPS`; a
    caller that steps often picks it once, as :class:`Estimator` does)."""
    kernel = ESTIMATOR_STEPS[arrays[_IMU_STATES_AT].shape[1] > 0]
    return kernel(arrays, settings, state, params, noise_keys, steps, latency, command_ring, info, obs)
