"""Sensor model: what the controllers and policies measure instead of the true state.

Between the plant and everything that acts on it sits one batched, seeded sensor model:
the controllers' measured state (``info["measured"]``) and the policies' observations are
computed from the same corrupted measurement; every other ``info`` entry keeps the true
value. For each of the four channel groups (position, velocity, attitude, body rates; 3
axes each), at every control step ``k``::

    measured_k = true_k + bias_k + sigma n_k            (white noise, std sigma)
    bias_0     = sigma_b0 n                             (turn-on bias, std sigma_b0)
    bias_k+1   = bias_k + sigma_bw sqrt(dt) n_k'        (bias random walk, per sqrt(s))

The attitude error is a small rotation in the body frame: the measured attitude is
``q (x) exp(e / 2)`` with ``e`` the attitude noise + bias (rad) per body axis; the
measured Euler angles and the observation's rotation matrix both come from it. Position
and velocity errors are in the world frame, rate errors in the body frame (a gyro).

Determinism: every number is ``quad_gym.rng`` hashed from ``(key, counter, channel)``, the
key derived from the episode's noise key (no extra draw from the env's generator), the
counter the control step, so a batch gives bit for bit the single envs' measurements.

Presets (``SENSOR_PRESETS``, ``sensors="name"`` in the env):

``none`` (default)
    the true state (the paper's scenario B, unchanged).
``mocap``
    a motion-capture system (Vicon / OptiTrack class) for position and attitude, the
    onboard gyro for rates. Position sigma 0.5 mm: Merriaux et al., "A Study of Vicon
    System Positioning Performance", Sensors 17(7) 1591, 2017 report about 0.15 mm static
    and up to 2 mm dynamic error. Velocity 10 mm/s: differentiating 0.5 mm at 100 Hz
    gives sqrt(2) 0.5 mm / 10 ms = 7 mm/s (derived). Attitude 0.1 deg: 0.5 mm over a
    0.3 m marker baseline is 1.7 mrad (derived). Rates: the gyro below.
``onboard``
    onboard estimation only (an IMU plus a radio positioning system). Position sigma
    0.05 m with a 0.02 m turn-on bias and a 0.005 m/sqrt(s) walk: Bitcraze's Loco
    Positioning System (UWB) quotes +-10 cm accuracy (bitcraze.io, LPS product page).
    Velocity 0.05 m/s, attitude 0.5 deg (1 deg bias): chosen, typical of an onboard EKF
    of this class. Rates: the gyro below.

Gyro (both presets): the Bosch BMI088 of the Crazyflie 2.1 (datasheet BST-BMI088-DS001:
noise density 0.014 deg/s/sqrt(Hz), bias stability 2 deg/h, zero-rate offset +-1 deg/s).
White noise 0.014 sqrt(50 Hz) = 0.1 deg/s over the 50 Hz bandwidth of a 100 Hz loop;
turn-on bias 0.1 deg/s (chosen: the residual after the startup calibration of flight
stacks, 10 % of the uncalibrated offset); bias walk 2 deg/h per sqrt(s) (the bias
stability used as the random-walk density: an upper bound).

``sensors`` also accepts a :class:`SensorSpec`, a dict of its fields (``{"preset":
"mocap", "pos_noise": 0.002}`` starts from a preset) or None.

IMU (:class:`IMUSpec`, ``imu=`` in the env; used by the onboard estimator,
:mod:`quad_gym.estimator`): a gyroscope and an accelerometer, onboard, so not delayed by
the measurement latency. By default (``IMUSpec.rate`` 0) it sees the state at the control-step
boundaries and outputs what a flight stack's coning- and sculling-compensated integration of a
fast IMU gives per period, plus the latest gyro sample for the rate loop; with a rate it samples
at the physics substeps (:func:`imu_sample_rate`). The period's increments of velocity and attitude
depend only on its end states, so they are those of an IMU of any rate integrated without
error (a real one at 1-2 kHz adds a small integration error, not modelled); the noise of
their means does not depend on the rate either (see below). Per-period means are also what the
Crazyflie's own EKF takes: it averages the 1 kHz gyro and accelerometer samples between its 100 Hz
predictions (``axis3fSubSamplerAccumulate``, ``src/modules/src/estimator/estimator_kalman.c`` of
bitcraze/crazyflie-firmware); what sampling at the substeps would add is each sample's own
saturation within a period::

    rate_mean  = Log(q_k^-1 q_k+1) / dt + b_g + sigma_g / sqrt(2 dt) n    (delta angle / dt)
    force_mean = R_k^T ((v_k+1 - v_k) / dt - g) + b_a + sigma_a / sqrt(2 dt) n   (delta velocity / dt)
    gyro       = omega_k+1 + b_g + sigma_g / sqrt(2 dt) n              (instantaneous, Nyquist band)

``force_mean`` is the specific force, body frame at the period's start, world gravity ``g =
(0, 0, -g)``: a vehicle at rest (or in uniform motion) reads ``+g`` along its body z (up),
the datasheet's "+1 g for the Z channel" (BMI088 datasheet section 8.2). ``sigma`` are
noise densities as datasheets give them (rms noise per sqrt(Hz) of bandwidth, one-sided): the
mean over ``dt`` (noise bandwidth ``1 / (2 dt)``) and a sample band-limited to the Nyquist
band ``1 / (2 dt)`` both have std ``sigma / sqrt(2 dt)``; for a filter's continuous-time
model (two-sided intensity ``sigma^2 / 2``) the period mean's variance is ``sigma^2 / (2 dt)``.
The biases start at ``N(0, bias^2)`` per episode and walk by ``bias_walk sqrt(dt) n`` per
period; every output saturates at +-``range`` per axis.

``IMU_PRESETS["bmi088"]``: the Bosch BMI088 of the Crazyflie 2.1 (datasheet BST-BMI088-DS001,
rev. 1.3, table 1 and 2). Gyro: noise density 0.014 deg/s/sqrt(Hz); turn-on bias 0.1 deg/s
(chosen: the residual after the startup calibration, 10 % of the +-1 deg/s zero-rate
offset); bias walk 2 deg/h per sqrt(s) (the 2 deg/h bias stability taken as the walk
density, an upper bound); range +-2000 deg/s (the Crazyflie firmware's
``sensors_bmi088_bmp388.c``, ``BMI088_GYRO_RANGE_2000_DPS``). Accelerometer: noise density
175 ug/sqrt(Hz); turn-on bias 20 mg (the datasheet's typical zero-g offset; flight stacks
do not calibrate it at startup); bias walk 0.1 mg per sqrt(s) (chosen: the datasheet gives
no accelerometer bias stability; its 0.2 mg/K offset drift over a few K per minute of flight
is of this order); range +-24 g (the firmware's ``BMI088_ACCEL_RANGE_24G``).
``IMU_PRESETS["ideal"]``: no noise, no bias, no saturation.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ._jit import inlined
from .presets import replace_fields, resolve_preset

from .rng import splitmix64

__all__ = ["SensorSpec", "SENSOR_PRESETS", "make_sensors", "SENSOR_PARAM_SIZE", "SENSOR_STATE_SIZE",
           "sensor_key", "sensor_reset", "sensor_sample", "IMUSpec", "IMU_PRESETS", "make_imu", "IMU_PARAM_SIZE",
           "IMU_STATE_SIZE", "IMU_SAMPLE_SIZE", "imu_key", "imu_reset", "imu_sample", "imu_sample_rate", "imu_gyro",
           "imu_series"]

_GROUPS = ("pos", "vel", "att", "rate")
_KINDS = ("noise", "bias", "bias_walk")
#: Per-group parameters, in this order: (noise, bias, bias_walk) x (pos, vel, att, rate).
SENSOR_PARAM_SIZE = 12
#: Per-env state: the current biases, 3 axes x 4 groups.
SENSOR_STATE_SIZE = 12
# Salt mixed into the episode's noise key: the sensors' own, independent stream.
_SENSOR_SALT = np.uint64(0x5E25_0125_D1CE_0B5E)

_DEG = math.pi / 180.0


@dataclass(frozen=True)
class SensorSpec:
    """Noise of the four measured channel groups (see the module docstring).

    ``<group>_noise``: white-noise std per sample; ``<group>_bias``: std of the turn-on
    bias drawn per episode; ``<group>_bias_walk``: bias random walk per sqrt(s). Units:
    m (pos), m/s (vel), rad (att), rad/s (rate). All >= 0 and finite, else ``ValueError``.
    """

    pos_noise: float = 0.0
    pos_bias: float = 0.0
    pos_bias_walk: float = 0.0
    vel_noise: float = 0.0
    vel_bias: float = 0.0
    vel_bias_walk: float = 0.0
    att_noise: float = 0.0
    att_bias: float = 0.0
    att_bias_walk: float = 0.0
    rate_noise: float = 0.0
    rate_bias: float = 0.0
    rate_bias_walk: float = 0.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                    or not math.isfinite(v) or v < 0:
                raise ValueError(f"SensorSpec.{f.name} must be a finite number >= 0, got {v!r}")
            object.__setattr__(self, f.name, float(v))
        if self.att_noise + self.att_bias > 0.5:
            raise ValueError(f"SensorSpec.att_noise + att_bias must be <= 0.5 rad (small-angle errors), "
                             f"got {self.att_noise + self.att_bias}")

    @property
    def enabled(self) -> bool:
        return any(getattr(self, f.name) > 0 for f in dataclasses.fields(self))

    def to_array(self) -> np.ndarray:
        """Parameters in kernel order: noise (pos, vel, att, rate), bias (...), walk (...)."""
        return np.array([getattr(self, f"{g}_{k}") for k in ("noise", "bias", "bias_walk") for g in _GROUPS])


_GYRO = dict(rate_noise=0.014 * math.sqrt(50.0) * _DEG, rate_bias=0.1 * _DEG, rate_bias_walk=2.0 / 3600.0 * _DEG)

SENSOR_PRESETS = {
    "none": SensorSpec(),
    "mocap": SensorSpec(pos_noise=0.0005, vel_noise=0.01, att_noise=0.1 * _DEG, **_GYRO),
    "onboard": SensorSpec(pos_noise=0.05, pos_bias=0.02, pos_bias_walk=0.005, vel_noise=0.05,
                          att_noise=0.5 * _DEG, att_bias=1.0 * _DEG, **_GYRO),
}


def make_sensors(sensors=None) -> SensorSpec:
    """Resolve the env's ``sensors=`` argument (see the module docstring)."""
    return resolve_preset("sensors", sensors, SensorSpec, SENSOR_PRESETS, default="none", from_dict=_sensors_from_dict)


def _sensors_from_dict(fields: dict) -> SensorSpec:
    return replace_fields("sensors", fields, SENSOR_PRESETS["none"], make_sensors)


# -- kernels --------------------------------------------------------------------------------


@inlined
def sensor_key(noise_key):
    """The sensors' key, derived from the episode's noise key."""
    return splitmix64(np.uint64(noise_key) ^ _SENSOR_SALT)


_LANE = 1.0 / 65536.0
_SQRT3 = math.sqrt(3.0)


@inlined
def _lanes_normal(h):
    """An approximately standard normal from the four 16-bit lanes of ``h``: the
    Irwin-Hall sum of four uniforms, centred and scaled to unit variance (support
    +-3.46 sigma). Box-Muller costs four transcendental calls per pair, more than the whole
    physics step's budget for 15-18 numbers; this costs a few integer operations."""
    m = np.uint64(0xFFFF)
    s = (float(h & m) + float((h >> np.uint64(16)) & m) + float((h >> np.uint64(32)) & m)
         + float(h >> np.uint64(48)) + 2.0) * _LANE
    return (s - 2.0) * _SQRT3


@inlined
def _three(key, counter, channel):
    """Three approximately standard normals of one hashed (key, counter, channel)."""
    h = splitmix64(splitmix64(splitmix64(key) ^ np.uint64(counter)) ^ np.uint64(channel))
    h2 = splitmix64(h)
    h3 = splitmix64(h2)
    return _lanes_normal(h), _lanes_normal(h2), _lanes_normal(h3)


@inlined
def sensor_reset(sp, bias, key):
    """Draw the turn-on biases (counter 0, channels 8-11) into ``bias`` (12,)."""
    for g in range(4):
        s = sp[4 + g]
        if s > 0.0:
            a, b, c = _three(key, 0, 8 + g)
            bias[3 * g], bias[3 * g + 1], bias[3 * g + 2] = s * a, s * b, s * c
        else:
            bias[3 * g], bias[3 * g + 1], bias[3 * g + 2] = 0.0, 0.0, 0.0


@inlined
def _group(sp, bias, key, counter, g, sq):
    """Group ``g``'s error (bias + white noise, 3 axes); then its bias takes a random-walk step."""
    ex, ey, ez = bias[3 * g], bias[3 * g + 1], bias[3 * g + 2]
    s = sp[g]
    if s > 0.0:
        a, b, c = _three(key, counter, g)
        ex += s * a
        ey += s * b
        ez += s * c
    s = sp[8 + g] * sq
    if s > 0.0:
        a, b, c = _three(key, counter, 4 + g)
        bias[3 * g] += s * a
        bias[3 * g + 1] += s * b
        bias[3 * g + 2] += s * c
    return ex, ey, ez


@inlined
def sensor_sample(sp, bias, key, counter, dt, x):
    """One measurement at control step ``counter`` (>= 0) of the rigid-body sample ``x``
    (position, velocity, quaternion, rates): returns the corrupted 13 values as a tuple
    and advances the biases ``bias`` (12,) by ``dt``. Allocation-free (it runs per env
    and step inside the step kernel)."""
    sq = math.sqrt(dt)
    px, py, pz = _group(sp, bias, key, counter, 0, sq)
    vx, vy, vz = _group(sp, bias, key, counter, 1, sq)
    ax, ay, az = _group(sp, bias, key, counter, 2, sq)
    rx, ry, rz = _group(sp, bias, key, counter, 3, sq)
    # Attitude: q (x) dq, dq = (1, e/2) normalised: the rotation by 2 atan(|e|/2) = |e|
    # (1 - |e|^2/12 ...) about e, e the body-frame error (cheaper than the exponential map).
    s = 1.0 / math.sqrt(1.0 + 0.25 * (ax * ax + ay * ay + az * az))
    dw, dx, dy, dz = s, 0.5 * ax * s, 0.5 * ay * s, 0.5 * az * s
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    return (x[0] + px, x[1] + py, x[2] + pz, x[3] + vx, x[4] + vy, x[5] + vz,
            qw * dw - qx * dx - qy * dy - qz * dz, qw * dx + qx * dw + qy * dz - qz * dy,
            qw * dy - qx * dz + qy * dw + qz * dx, qw * dz + qx * dy - qy * dx + qz * dw,
            x[10] + rx, x[11] + ry, x[12] + rz)


# -- IMU --------------------------------------------------------------------------------

#: IMU parameters in kernel order (IMUSpec.to_array).
IMU_PARAM_SIZE = 9
#: Per-env IMU state: gyro bias (3), accelerometer bias (3).
IMU_STATE_SIZE = 6
_IMU_SALT = np.uint64(0x1A0_0B41_7E55_C0DE)
_G0 = 9.80665  # standard gravity, m/s^2 per g (datasheet units)


@dataclass(frozen=True)
class IMUSpec:
    """Gyroscope and accelerometer of the IMU (see the module docstring). Noise densities in
    rad/s/sqrt(Hz) and m/s^2/sqrt(Hz), turn-on bias std in rad/s and m/s^2, bias walk per
    sqrt(s), ranges (saturation per axis) in rad/s and m/s^2. Each >= 0 and finite (a range
    > 0, ``math.inf`` for none), else ``ValueError``. ``rate`` (Hz): 0 gives each control period's
    means from its end states (exact, as an IMU of any rate integrated without error); a rate
    samples at the physics substeps, every ``physics_rate / rate``-th (a multiple of the control
    rate that divides the physics rate, checked by the env): :func:`imu_sample_rate`."""

    gyro_noise_density: float = 0.0
    gyro_bias: float = 0.0
    gyro_bias_walk: float = 0.0
    gyro_range: float = math.inf
    accel_noise_density: float = 0.0
    accel_bias: float = 0.0
    accel_bias_walk: float = 0.0
    accel_range: float = math.inf
    rate: float = 0.0  # Hz, samples per second (0: per-period outputs from the period's end states)

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            is_range = f.name.endswith("_range")
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or math.isnan(v) \
                    or v < 0 or (is_range and v == 0) or (not is_range and math.isinf(v)):
                rule = "a number > 0 (math.inf: no saturation)" if is_range else "a finite number >= 0"
                raise ValueError(f"IMUSpec.{f.name} must be {rule}, got {v!r}")
            object.__setattr__(self, f.name, float(v))

    def to_array(self) -> np.ndarray:
        return np.array([getattr(self, f.name) for f in dataclasses.fields(self)])


IMU_PRESETS = {
    "ideal": IMUSpec(),
    "bmi088": IMUSpec(gyro_noise_density=0.014 * _DEG, gyro_bias=0.1 * _DEG, gyro_bias_walk=2.0 / 3600.0 * _DEG,
                      gyro_range=2000.0 * _DEG, accel_noise_density=175e-6 * _G0, accel_bias=20e-3 * _G0,
                      accel_bias_walk=0.1e-3 * _G0, accel_range=24.0 * _G0),
}


def make_imu(imu=None) -> IMUSpec:
    """Resolve the env's ``imu=`` argument: None (``"bmi088"``), a preset name, a dict of
    :class:`IMUSpec` fields (``"preset"`` to start from one) or an ``IMUSpec``."""
    return resolve_preset("imu", imu, IMUSpec, IMU_PRESETS, default="bmi088", from_dict=_imu_from_dict)


def _imu_from_dict(fields: dict) -> IMUSpec:
    return replace_fields("imu", fields, IMU_PRESETS["ideal"], make_imu)


# The IMU helpers stay on numba's IR inlining (see quad_gym.estimator, their caller).
@njit(cache=True, inline="always")
def imu_key(noise_key):
    """The IMU's key, derived from the episode's noise key (independent of the sensors')."""
    return splitmix64(np.uint64(noise_key) ^ _IMU_SALT)


@njit(cache=True, inline="always")
def imu_reset(ip, bias, key):
    """Draw the turn-on biases (gyro, accelerometer) into ``bias`` (6,) (counter 0, channels 5, 6)."""
    for g in range(2):
        s = ip[1 + 4 * g]
        a, b, c = _three(key, 0, 5 + g)
        bias[3 * g], bias[3 * g + 1], bias[3 * g + 2] = s * a, s * b, s * c


@njit(cache=True, inline="always")
def _saturate(v, lim):
    return lim if v > lim else (-lim if v < -lim else v)


@njit(cache=True, inline="always")
def log_scale(sn, cw):
    """``2 atan2(sn, cw) / sn``, the factor that turns the vector part of a unit quaternion
    (``cw >= 0``, ``sn`` the vector part's norm) into its rotation vector. Below 0.05 rad of
    half-angle by the series of atan(x) / x to x^8 (truncation < x^10 / 11 = 1e-14 relative),
    which costs a few multiplications instead of a transcendental call per step."""
    if sn < 0.05 * cw:
        x = sn / cw
        x2 = x * x
        return 2.0 / cw * (1.0 + x2 * (-1.0 / 3.0 + x2 * (0.2 + x2 * (-1.0 / 7.0 + x2 / 9.0))))
    return 2.0 * math.atan2(sn, cw) / sn


@njit(cache=True, inline="always")
def _three_at(base, channel):
    """``_three(key, counter, channel)`` from ``base = _counter_hash(key, counter)``: the
    same numbers, the first two hashes shared by the channels of one step."""
    h = splitmix64(base ^ np.uint64(channel))
    h2 = splitmix64(h)
    h3 = splitmix64(h2)
    return _lanes_normal(h), _lanes_normal(h2), _lanes_normal(h3)


@njit(cache=True, inline="always")
def _counter_hash(key, counter):
    return splitmix64(splitmix64(key) ^ np.uint64(counter))


@njit(cache=True, inline="always")
def _gyro_at(ip, bias, base, dt, w, out):
    s = ip[0] / math.sqrt(2.0 * dt)
    n1, n2, n3 = _three_at(base, 2)
    out[6] = _saturate(w[0] + bias[0] + s * n1, ip[3])
    out[7] = _saturate(w[1] + bias[1] + s * n2, ip[3])
    out[8] = _saturate(w[2] + bias[2] + s * n3, ip[3])


@njit(cache=True, inline="always")
def _walk_biases(ip, bias, base, dt):
    """The gyro's and the accelerometer's biases ``bias`` (6,) walk one period of ``dt`` (channels 3, 4 of ``base``)."""
    sq = math.sqrt(dt)
    for grp in range(2):
        s = ip[2 + 4 * grp] * sq
        if s > 0.0:
            a, b, c = _three_at(base, 3 + grp)
            bias[3 * grp] += s * a
            bias[3 * grp + 1] += s * b
            bias[3 * grp + 2] += s * c


@njit(cache=True, inline="always")
def imu_gyro(ip, bias, key, counter, dt, w, out):
    """The gyro sample of body rates ``w`` into ``out[6:9]`` (noise over the Nyquist band of
    the control rate, channel 2); ``imu_sample`` takes one, a reset calls it alone (counter 0)."""
    _gyro_at(ip, bias, _counter_hash(key, counter), dt, w, out)


@njit(cache=True, inline="always")
def imu_sample(ip, bias, key, counter, dt, g, v0, q0, v1, q1, w1, out):
    """One IMU output at control step ``counter`` (>= 1) over the period from the state
    (``v0``, ``q0``) to (``v1``, ``q1``, body rates ``w1``): ``out`` (9,) = mean rate (3),
    mean specific force (3), latest gyro sample (3) (module docstring); then the biases
    ``bias`` (6,) walk one period. ``g`` > 0 the plant's gravity, m/s^2."""
    # Log(q0^-1 q1): the rotation vector of the period, body frame at its start.
    w0, x0, y0, z0 = q0[0], -q0[1], -q0[2], -q0[3]
    dw = w0 * q1[0] - x0 * q1[1] - y0 * q1[2] - z0 * q1[3]
    dx = w0 * q1[1] + x0 * q1[0] + y0 * q1[3] - z0 * q1[2]
    dy = w0 * q1[2] - x0 * q1[3] + y0 * q1[0] + z0 * q1[1]
    dz = w0 * q1[3] + x0 * q1[2] - y0 * q1[1] + z0 * q1[0]
    if dw < 0.0:  # the short way round
        dw, dx, dy, dz = -dw, -dx, -dy, -dz
    sn = math.sqrt(dx * dx + dy * dy + dz * dz)
    scale = log_scale(sn, dw)
    scale /= dt
    # Specific force: R0^T ((v1 - v0) / dt - g_vec), g_vec = (0, 0, -g).
    ax, ay, az = (v1[0] - v0[0]) / dt, (v1[1] - v0[1]) / dt, (v1[2] - v0[2]) / dt + g
    qw, qx, qy, qz = q0[0], q0[1], q0[2], q0[3]
    fx = (1.0 - 2.0 * (qy * qy + qz * qz)) * ax + 2.0 * (qx * qy + qw * qz) * ay + 2.0 * (qx * qz - qw * qy) * az
    fy = 2.0 * (qx * qy - qw * qz) * ax + (1.0 - 2.0 * (qx * qx + qz * qz)) * ay + 2.0 * (qy * qz + qw * qx) * az
    fz = 2.0 * (qx * qz + qw * qy) * ax + 2.0 * (qy * qz - qw * qx) * ay + (1.0 - 2.0 * (qx * qx + qy * qy)) * az
    sg = ip[0] / math.sqrt(2.0 * dt)
    sa = ip[4] / math.sqrt(2.0 * dt)
    base = _counter_hash(key, counter)
    n1, n2, n3 = _three_at(base, 0)
    out[0] = _saturate(scale * dx + bias[0] + sg * n1, ip[3])
    out[1] = _saturate(scale * dy + bias[1] + sg * n2, ip[3])
    out[2] = _saturate(scale * dz + bias[2] + sg * n3, ip[3])
    n1, n2, n3 = _three_at(base, 1)
    out[3] = _saturate(fx + bias[3] + sa * n1, ip[7])
    out[4] = _saturate(fy + bias[4] + sa * n2, ip[7])
    out[5] = _saturate(fz + bias[5] + sa * n3, ip[7])
    _gyro_at(ip, bias, base, dt, w1, out)
    _walk_biases(ip, bias, base, dt)


#: One IMU sample's state (``QuadBatch.imu_samples``): velocity (3), quaternion (4), body rates (3).
IMU_SAMPLE_SIZE = 10


@njit(cache=True, inline="always")
def imu_sample_rate(ip, bias, key, counter, dt, g, v0, q0, samples, count, out):
    """:func:`imu_sample` of an IMU sampling at its own rate (``IMUSpec.rate``): ``count`` samples
    over the period, taken of the states ``samples`` (count, IMU_SAMPLE_SIZE) at its end and at
    every ``dt / count`` before it (from the period's start state ``v0``, ``q0``). Sample ``s``:
    the gyro reads the body rates then, the accelerometer the specific force over the sample
    interval (body frame at its start), each with its own white noise over the sample band
    (``sigma / sqrt(2 h)``, ``h = dt / count``) and saturated on its own; ``out`` gets the means
    of the period's samples (the Crazyflie's EKF averages its 1 kHz samples so) and its last
    gyro sample; then the biases walk one period, as :func:`imu_sample`."""
    h = dt / count
    sg = ip[0] / math.sqrt(2.0 * h)
    sa = ip[4] / math.sqrt(2.0 * h)
    base = _counter_hash(key, counter)
    pvx, pvy, pvz = v0[0], v0[1], v0[2]
    qw, qx, qy, qz = q0[0], q0[1], q0[2], q0[3]
    mx = my = mz = fx = fy = fz = 0.0
    for s in range(count):
        row = samples[s]
        n1, n2, n3 = _three_at(base, 16 + 2 * s)
        out[6] = _saturate(row[7] + bias[0] + sg * n1, ip[3])
        out[7] = _saturate(row[8] + bias[1] + sg * n2, ip[3])
        out[8] = _saturate(row[9] + bias[2] + sg * n3, ip[3])
        mx, my, mz = mx + out[6], my + out[7], mz + out[8]
        ax, ay, az = (row[0] - pvx) / h, (row[1] - pvy) / h, (row[2] - pvz) / h + g
        bx = (1.0 - 2.0 * (qy * qy + qz * qz)) * ax + 2.0 * (qx * qy + qw * qz) * ay + 2.0 * (qx * qz - qw * qy) * az
        by = 2.0 * (qx * qy - qw * qz) * ax + (1.0 - 2.0 * (qx * qx + qz * qz)) * ay + 2.0 * (qy * qz + qw * qx) * az
        bz = 2.0 * (qx * qz + qw * qy) * ax + 2.0 * (qy * qz - qw * qx) * ay + (1.0 - 2.0 * (qx * qx + qy * qy)) * az
        n1, n2, n3 = _three_at(base, 17 + 2 * s)
        fx += _saturate(bx + bias[3] + sa * n1, ip[7])
        fy += _saturate(by + bias[4] + sa * n2, ip[7])
        fz += _saturate(bz + bias[5] + sa * n3, ip[7])
        pvx, pvy, pvz = row[0], row[1], row[2]
        qw, qx, qy, qz = row[3], row[4], row[5], row[6]
    out[0], out[1], out[2] = mx / count, my / count, mz / count
    out[3], out[4], out[5] = fx / count, fy / count, fz / count
    _walk_biases(ip, bias, base, dt)


@njit(cache=True)
def imu_series(ip, noise_key, dt, g, vel, quat, rates, out, biases):
    """The IMU along a sampled trajectory (for tests and analysis): ``vel`` (T, 3), ``quat``
    (T, 4), ``rates`` (T, 3) at the control-step boundaries give ``out[k - 1]`` (T - 1, 9),
    :func:`imu_sample` at step k, and ``biases[k - 1]`` (T - 1, 6), the biases it read;
    ``ip`` is ``IMUSpec.to_array()``, the biases start from ``noise_key`` like an episode's."""
    bias = np.empty(IMU_STATE_SIZE)
    key = imu_key(noise_key)
    imu_reset(ip, bias, key)
    for k in range(1, vel.shape[0]):
        for j in range(IMU_STATE_SIZE):
            biases[k - 1, j] = bias[j]
        imu_sample(ip, bias, key, k, dt, g, vel[k - 1], quat[k - 1], vel[k], quat[k], rates[k], out[k - 1])
