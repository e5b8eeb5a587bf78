"""The IMU (quad_gym.sensors.IMUSpec, imu_series): closed forms, noise statistics, saturation, bad input."""

import math

import numpy as np
import pytest

from quad_gym.sensors import IMU_PRESETS, IMUSpec, imu_key, imu_reset, imu_sample_rate, imu_series, make_imu

DT = 0.01
G = 9.81
BMI088 = IMU_PRESETS["bmi088"]


def _series(spec, vel, quat, rates, key=7):
    n = vel.shape[0] - 1
    out, biases = np.empty((n, 9)), np.empty((n, 6))
    imu_series(spec.to_array(), np.uint64(key), DT, G, vel, quat, rates, out, biases)
    return out, biases


def _still(n, quat=(1.0, 0.0, 0.0, 0.0)):
    return np.zeros((n, 3)), np.tile(np.asarray(quat, dtype=float), (n, 1)), np.zeros((n, 3))


@pytest.fixture(scope="module", autouse=True)
def compiled():
    """Compile (or load) imu_series once, outside the timed tests."""
    _series(BMI088, *_still(3))


def test_at_rest_reads_plus_g_along_body_z():
    out, _ = _series(IMUSpec(), *_still(5))
    np.testing.assert_allclose(out[:, 3:6], np.tile([0.0, 0.0, G], (4, 1)), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(out[:, 0:3], 0.0)
    # Rolled by 30 deg: gravity's reaction in the body frame is g (0, sin 30, cos 30).
    a = math.radians(30.0)
    out, _ = _series(IMUSpec(), *_still(5, (math.cos(a / 2), math.sin(a / 2), 0.0, 0.0)))
    np.testing.assert_allclose(out[:, 3:6], np.tile([0.0, G * math.sin(a), G * math.cos(a)], (4, 1)), atol=1e-12)


def test_uniform_acceleration_reads_its_specific_force():
    acc = np.array([1.0, -2.0, 3.0])
    t = np.arange(6)[:, None] * DT
    _, q, w = _still(6)
    out, _ = _series(IMUSpec(), acc * t, q, w)
    np.testing.assert_allclose(out[:, 3:6], np.tile(acc + [0.0, 0.0, G], (5, 1)), atol=1e-9)


def test_constant_rotation_integrates_to_the_known_angle():
    """A body turning at w about a fixed axis: every period's mean rate is w, and their
    sum times dt is the angle w T (also past pi: the periods are small)."""
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    rate = 2.5  # rad/s
    n = 201
    ang = rate * DT * np.arange(n)
    quat = np.column_stack([np.cos(ang / 2), np.sin(ang / 2)[:, None] * axis])
    rates = np.tile(rate * axis, (n, 1))
    out, _ = _series(IMUSpec(), np.zeros((n, 3)), quat, rates)
    np.testing.assert_allclose(out[:, 0:3], rates[1:], atol=1e-9)
    np.testing.assert_allclose(out[:, 0:3].sum(axis=0) * DT, rate * 2.0 * axis, atol=1e-9)  # 5 rad in 2 s
    np.testing.assert_allclose(out[:, 6:9], rates[1:], atol=1e-15)  # the gyro sample


def test_noise_std_matches_the_density():
    """A datasheet's (one-sided) density s: the mean over dt and the sample band-limited to
    the Nyquist band 1 / (2 dt) both have std s / sqrt(2 dt)."""
    spec = IMUSpec(gyro_noise_density=BMI088.gyro_noise_density, accel_noise_density=BMI088.accel_noise_density)
    out, _ = _series(spec, *_still(20001))
    std = out.std(axis=0)
    sg, sa = spec.gyro_noise_density / math.sqrt(2 * DT), spec.accel_noise_density / math.sqrt(2 * DT)
    np.testing.assert_allclose(std[0:3], sg, rtol=0.03)  # 20000 samples: std's relative error ~0.5 %
    np.testing.assert_allclose(std[3:6], sa, rtol=0.03)
    np.testing.assert_allclose(std[6:9], sg, rtol=0.03)
    np.testing.assert_allclose(out[:, 3:6].mean(axis=0), [0.0, 0.0, G], atol=5 * sa / math.sqrt(20000))
    corr = np.corrcoef(out[:-1, 0], out[1:, 0])[0, 1]
    assert abs(corr) < 0.05  # white


def test_bias_walk_and_turn_on_bias_statistics():
    spec = IMUSpec(gyro_bias=0.01, gyro_bias_walk=0.002, accel_bias=0.2, accel_bias_walk=0.003)
    _, biases = _series(spec, *_still(10001))
    steps = np.diff(biases, axis=0)
    np.testing.assert_allclose(steps[:, 0:3].std(axis=0), 0.002 * math.sqrt(DT), rtol=0.05)
    np.testing.assert_allclose(steps[:, 3:6].std(axis=0), 0.003 * math.sqrt(DT), rtol=0.05)
    starts = np.array([_series(spec, *_still(2), key=k)[1][0] for k in range(400)])
    np.testing.assert_allclose(starts[:, 0:3].std(), 0.01, rtol=0.12)  # 1200 draws: ~2 % std error
    np.testing.assert_allclose(starts[:, 3:6].std(), 0.2, rtol=0.12)
    out, biases = _series(spec, *_still(3))
    np.testing.assert_allclose(out[:, 3:6], biases[:, 3:6] + [0.0, 0.0, G], atol=1e-12)  # the bias is read


def test_saturation_at_the_range():
    spec = IMUSpec(gyro_range=1.0, accel_range=5.0)
    n = 4
    ang = 3.0 * DT * np.arange(n)  # 3 rad/s about x
    quat = np.column_stack([np.cos(ang / 2), np.sin(ang / 2), np.zeros(n), np.zeros(n)])
    out, _ = _series(spec, np.zeros((n, 3)), quat, np.tile([3.0, 0.0, 0.0], (n, 1)))
    np.testing.assert_allclose(out[:, 0], 1.0)
    np.testing.assert_allclose(out[:, 6], 1.0)
    np.testing.assert_allclose(out[:, 5], 5.0)  # g = 9.81 > 5 m/s^2 on body z


def test_seeded_and_independent_per_key():
    a, _ = _series(BMI088, *_still(50), key=3)
    b, _ = _series(BMI088, *_still(50), key=3)
    c, _ = _series(BMI088, *_still(50), key=4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_bmi088_preset_cites_the_datasheet_numbers():
    deg = math.pi / 180.0
    assert BMI088.gyro_noise_density == pytest.approx(0.014 * deg)
    assert BMI088.accel_noise_density == pytest.approx(175e-6 * 9.80665)
    assert BMI088.accel_range == pytest.approx(24 * 9.80665)
    assert BMI088.gyro_range == pytest.approx(2000 * deg)
    assert BMI088.accel_bias == pytest.approx(20e-3 * 9.80665)


@pytest.mark.parametrize("bad", [{"accel_noise_density": -1e-3}, {"gyro_noise_density": float("nan")},
                                 {"gyro_range": 0.0}, {"accel_bias": float("inf")}, {"gyro_bias_walk": True},
                                 {"rate": -500.0}, {"rate": float("inf")}])
def test_bad_spec_is_a_named_error(bad):
    name = next(iter(bad))
    with pytest.raises(ValueError, match=f"IMUSpec.{name} must be"):
        IMUSpec(**bad)


def test_make_imu_forms():
    assert make_imu(None) is BMI088
    assert make_imu("ideal") == IMUSpec()
    assert make_imu({"preset": "bmi088", "gyro_bias": 0.0}).accel_bias == BMI088.accel_bias
    with pytest.raises(ValueError, match="imu: unknown preset"):
        make_imu("mpu6050")
    with pytest.raises(ValueError, match="unknown field"):
        make_imu({"gyro_noise": 1.0})


# -- an IMU at its own rate (IMUSpec.rate): imu_sample_rate over the substep states ---------------


def _rate_series(spec, vel, quat, rates, count, key=7):
    """``imu_sample_rate`` along states at every ``DT / count`` (rows 0, 1, ...): period k's
    outputs from rows ``(k - 1) count + 1 .. k count``, as the kernel records them."""
    ip, bias, k = spec.to_array(), np.empty(6), np.uint64(imu_key(np.uint64(key)))
    imu_reset(ip, bias, k)
    rows = np.column_stack([vel, quat, rates])
    periods = (len(vel) - 1) // count
    out = np.empty((periods, 9))
    for p in range(periods):
        at = p * count
        imu_sample_rate(ip, bias, k, p + 1, DT, G, vel[at], quat[at], rows[at + 1:at + count + 1], count, out[p])
    return out


def test_sampled_at_its_own_rate_at_rest_reads_plus_g_and_a_known_rotation_its_angle():
    out = _rate_series(IMUSpec(), *_still(21), count=5)
    np.testing.assert_allclose(out[:, 3:6], np.tile([0.0, 0.0, G], (4, 1)), atol=1e-12)
    axis, rate, n = np.array([1.0, 2.0, -2.0]) / 3.0, 2.5, 1001
    ang = rate * (DT / 5) * np.arange(n)
    quat = np.column_stack([np.cos(ang / 2), np.sin(ang / 2)[:, None] * axis])
    out = _rate_series(IMUSpec(), np.zeros((n, 3)), quat, np.tile(rate * axis, (n, 1)), count=5)
    np.testing.assert_allclose(out[:, 0:3].sum(axis=0) * DT, rate * 2.0 * axis, atol=1e-9)  # 5 rad in 2 s
    np.testing.assert_allclose(out[:, 6:9], np.tile(rate * axis, (200, 1)), atol=1e-15)
    # Spinning in place: each sample reads gravity's reaction in the body frame at its interval's start.
    from quad_gym.dynamics import quat_to_rotmat

    up = np.einsum("nji,j->ni", quat_to_rotmat(quat[:-1]), [0.0, 0.0, G])  # R^T (0, 0, g) per interval
    np.testing.assert_allclose(out[:, 3:6], up.reshape(200, 5, 3).mean(axis=1), atol=1e-12)


def test_sampled_noise_is_each_samples_band_and_the_means_the_periods():
    """Density s at K samples per period: a sample has std s sqrt(K / (2 dt)) (its own band), the
    period's mean of K of them s / sqrt(2 dt), as the per-period IMU's."""
    spec = IMUSpec(gyro_noise_density=BMI088.gyro_noise_density, accel_noise_density=BMI088.accel_noise_density)
    count = 5
    out = _rate_series(spec, *_still(count * 8000 + 1), count=count)
    std = out.std(axis=0)
    sg, sa = spec.gyro_noise_density / math.sqrt(2 * DT), spec.accel_noise_density / math.sqrt(2 * DT)
    np.testing.assert_allclose(std[0:3], sg, rtol=0.05)
    np.testing.assert_allclose(std[3:6], sa, rtol=0.05)
    np.testing.assert_allclose(std[6:9], sg * math.sqrt(count), rtol=0.05)
    assert abs(np.corrcoef(out[:-1, 0], out[1:, 0])[0, 1]) < 0.05


def test_each_sample_saturates_on_its_own():
    """Rates flicking 0, 2, 0, 2, 0 rad/s within a period on a 1.5 rad/s gyro: the samples read
    0, 1.5, ...: mean 0.6; the period's true mean rate (0.8) is inside the range, so an IMU that
    saturates only its period means would read 0.8."""
    spec = IMUSpec(gyro_range=1.5)
    ip, bias, key = spec.to_array(), np.zeros(6), np.uint64(imu_key(np.uint64(1)))
    rows = np.zeros((5, 10))
    rows[:, 3] = 1.0  # level
    rows[[1, 3], 7] = 2.0
    out = np.empty(9)
    imu_sample_rate(ip, bias, key, 1, DT, G, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), rows, 5, out)
    assert out[0] == pytest.approx(0.6)
    assert out[6] == 0.0  # the last sample
