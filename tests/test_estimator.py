"""The onboard EKF in the loop (estimator="ekf", quad_gym.estimator): exactness without noise,
consistency (NEES), batch == single env, determinism, bad input."""

import math

import gymnasium as gym
import numpy as np
import pytest

from quad_gym.envs import kernel as K
from quad_gym.envs import layout as L
from quad_gym.envs.vector_env import QuadAGDIVectorEnv
from quad_gym.estimator import ERROR_SIZE, nees
from quad_gym.plugins import controller_class
from quad_gym.sensors import SensorSpec

MOCAP_LATE = dict(sensors="mocap", latency={"measurement": 0.016, "actuation": 0.004}, estimator="ekf")


def _fly_agdi(n, steps, seed=0, each=None, **kw):
    """AGDI flying the helix (scenario B conditions) through the estimate; ``each(batch)`` after every step."""
    env = QuadAGDIVectorEnv(num_envs=n, **{"task": "helix", "wind": "paper", "randomize": "paper", **kw})
    b = env.batch
    env.reset(seed=seed)
    ctrl = controller_class("agdi")(vehicle=env.config.vehicle, dt=env.config.dt, num_envs=n)
    act = np.zeros((n, 4))
    for _ in range(steps):
        omega = ctrl.compute(np.ascontiguousarray(b.info[:, L.INFO_MEASURED]), np.ascontiguousarray(b.info[:, L.INFO_REF]))
        K.omega_to_rotor_action(omega, b.nominal, act)
        env.step(act)
        if each is not None:
            each(b)
    return env


@pytest.fixture(scope="module", autouse=True)
def compiled():
    """Compile (or load) the estimator's kernels once, outside the timed tests."""
    _fly_agdi(2, 2, **MOCAP_LATE)
    _fly_agdi(2, 2, sensors=SensorSpec(), estimator="ekf", imu="ideal")
    env = gym.make("QuadAGDI-v0", **MOCAP_LATE)
    env.reset(seed=0)
    env.step(env.action_space.sample())


@pytest.mark.parametrize("output_tau", [0.0, None])
def test_noise_free_estimate_equals_the_truth(output_tau):
    """Zero noise, zero latency: the IMU's period increments of velocity and attitude are
    exact, so attitude and rates are exact to rounding; position is integrated by the
    trapezoid rule (error jerk dt^3 / 12 per period, ~1e-7 m under the paper wind) and then
    replaced by the exact measurement (gain 1 - 1e-5: the measurement floor 1e-9 m against
    the process floor), so it stays within 1e-8 m; each correction assigns part of that
    residual to the velocity with a gain of order 1 / dt, hence 1e-4 m/s. The output filter
    (default ``estimator_output_tau``, gain g = 0.3 per step) carries its own integration
    error on: e = (1 - g) (e + d) settles at (1 - g) d / g, about 2.3 x 1e-7 m (< 1e-6)."""
    worst = np.zeros(12)

    def check(b):
        np.maximum(worst, np.abs(b.info[:, L.INFO_MEASURED] - b.info[:, 0:12]).max(axis=0), out=worst)

    _fly_agdi(2, 300, each=check, sensors=SensorSpec(), estimator="ekf", imu="ideal", estimator_output_tau=output_tau)
    assert worst[0:3].max() < (1e-8 if output_tau == 0.0 else 1e-6)
    assert worst[3:6].max() < 1e-4
    assert worst[6:9].max() < 1e-12
    assert worst[9:12].max() < 1e-12


def _chi2_quantile(p, k):
    """Wilson-Hilferty: the chi-square quantile, relative error < 1e-3 for k >= 100."""
    z = {0.025: -1.959964, 0.975: 1.959964}[p]
    return k * (1.0 - 2.0 / (9.0 * k) + z * math.sqrt(2.0 / (9.0 * k))) ** 3


# An IMU at its own rate compiles its own estimator step (about 20 s): those cases run in the slow tier.
SAMPLED = pytest.param({"preset": "bmi088", "rate": 500}, marks=pytest.mark.slow, id="imu_500hz")


@pytest.mark.parametrize("imu", [None, SAMPLED])
def test_nees_lies_in_its_95_percent_band(imu):
    """Mocap sensors and the BMI088, no latency (the filter's horizon is the present), AGDI
    on the helix for 10 s: the mean NEES over N episodes at each step is chi-square(15 N) / N
    for a consistent filter; it lies in that 95 % band at >= 90 % of the steps (95 %
    expected) and its time average is 15 within 5 %. Sampling at each 500 Hz substep, the
    IMU's period means carry what the filter's model leaves out (the samples' quadrature: point
    rates, not the period's rotation; each sample's force in its own frame, as the Crazyflie's
    EKF averages them): the filter reads a little overconfident, its mean NEES 1-1.25x 15 (17.2)."""
    n = 24
    means = []
    _fly_agdi(n, 1000, seed=11, each=lambda b: means.append(nees(b.estimator.arrays, b.state).mean()),
              sensors="mocap", estimator="ekf", **({} if imu is None else {"imu": imu}))
    means = np.array(means)
    if imu is not None:
        assert ERROR_SIZE < means.mean() < 1.25 * ERROR_SIZE, means.mean()
        return
    lo, hi = _chi2_quantile(0.025, ERROR_SIZE * n) / n, _chi2_quantile(0.975, ERROR_SIZE * n) / n
    inside = np.mean((means >= lo) & (means <= hi))
    assert inside >= 0.9, (inside, means.mean(), lo, hi)
    assert abs(means.mean() / ERROR_SIZE - 1.0) < 0.05, means.mean()


def test_delay_compensation_recovers_the_noise_free_tracking():
    """With 16 ms of measurement delay the raw measurement lags the truth by about speed x
    delay (3.7 m/s x 16 ms = 6 cm on the helix); the estimate, predicted to the present, is
    within a few mm."""
    lag, err = [], []

    def check(b):
        truth = b.info[:, L.INFO_POS]
        lag.append(np.abs(b.estimator.arrays.sensed[:, 0:3] - truth).max())
        err.append(np.abs(b.info[:, L.INFO_MEASURED][:, 0:3] - truth).max())

    _fly_agdi(2, 200, **MOCAP_LATE, each=check)
    assert np.mean(lag[50:]) > 0.04
    assert np.mean(err[50:]) < 0.004


def test_output_filter_quiets_the_estimate_at_the_same_accuracy():
    """Mocap + 16/4 ms latency + the BMI088, AGDI on the helix, the same episodes with the
    output filter (the default) and without it (``estimator_output_tau=0``): the estimate's
    step-to-step change departs from the truth's by at most 0.65x as much in position and
    attitude and 0.75x in velocity (measured 0.40-0.43x, 0.50-0.56x, 0.57-0.64x), the body
    rates (the rate filter's) unchanged within 5 %, and the mean error per axis within 20 %
    (measured 1.0-1.12x: the output follows the delayed estimate within a few steps)."""
    def run(tau):
        jitter, err, prev = [], [], []

        def check(b):
            est, truth = b.info[:, L.INFO_MEASURED].copy(), b.info[:, 0:12].copy()
            if prev:
                jitter.append(np.abs((est - prev[0]) - (truth - prev[1])).mean(axis=0))
            prev[:] = [est, truth]
            err.append(np.abs(est - truth).mean(axis=0))

        _fly_agdi(2, 300, **MOCAP_LATE, estimator_output_tau=tau, each=check)
        return np.mean(jitter[50:], axis=0), np.mean(err[50:], axis=0)

    (j0, e0), (j1, e1) = run(0.0), run(None)
    ratio = j1 / j0
    assert ratio[0:3].max() < 0.65 and ratio[6:9].max() < 0.65, ratio
    assert ratio[3:6].max() < 0.75, ratio
    assert np.all(np.abs(ratio[9:12] - 1.0) < 0.05), ratio
    assert np.all(e1 < 1.2 * e0), e1 / e0


@pytest.mark.parametrize("imu", [None, SAMPLED])
def test_batch_equals_single_env_bit_for_bit(imu):
    kw = dict(MOCAP_LATE, wind="moderate_turbulence", **({} if imu is None else {"imu": imu}))
    venv = QuadAGDIVectorEnv(num_envs=3, **kw)
    obs_v, info_v = venv.reset(seed=40)
    singles = [gym.make("QuadAGDI-v0", **kw) for _ in range(3)]
    firsts = [e.reset(seed=40 + i) for i, e in enumerate(singles)]
    for i, (o, inf) in enumerate(firsts):
        np.testing.assert_array_equal(obs_v[i], o)
        np.testing.assert_array_equal(info_v["sensed"][i], inf["sensed"])
    rng = np.random.default_rng(0)
    hover = venv.batch.hover_action.astype(np.float32)
    for _ in range(30):
        a = (hover + 0.05 * rng.standard_normal((3, 4))).astype(np.float32)
        obs_v, _, _, _, info_v = venv.step(a)
        for i, e in enumerate(singles):
            o, _, _, _, inf = e.step(a[i])
            np.testing.assert_array_equal(obs_v[i], o)
            np.testing.assert_array_equal(info_v["estimate"][i], inf["estimate"])
            np.testing.assert_array_equal(info_v["sensed"][i], inf["sensed"])
    np.testing.assert_array_equal(info_v["estimate"], info_v["measured"])


def test_seeded_deterministic_and_seed_dependent():
    def run(seed):
        env = gym.make("QuadAGDI-v0", **MOCAP_LATE)
        env.reset(seed=seed)
        a = env.unwrapped.batch.hover_action.astype(np.float32)
        for _ in range(20):
            obs, *_, info = env.step(a)
        return obs, info["estimate"]

    a, b, c = run(5), run(5), run(6)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[1], c[1])


def test_the_observation_carries_the_estimate():
    env = gym.make("QuadAGDI-v0", **MOCAP_LATE)
    obs, info = env.reset(seed=3)
    for _ in range(5):
        obs, *_, info = env.step(env.unwrapped.batch.hover_action.astype(np.float32))
    est, ref = info["estimate"], info["reference"]
    np.testing.assert_allclose(obs[L.OBS_POS_ERR], (est[0:3] - ref["position"]) / L.OBS_POS_SCALE, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(obs[L.OBS_RATES], est[9:12] / L.OBS_RATE_SCALE, rtol=1e-6, atol=1e-7)
    assert not np.array_equal(info["sensed"], info["estimate"])
    assert set(info) >= {"estimate", "sensed", "position", "measured"}


def test_off_by_default():
    env = gym.make("QuadAGDI-v0", sensors="mocap")
    assert env.unwrapped.batch.estimator is None
    _, info = env.reset(seed=0)
    assert "estimate" not in info and "sensed" not in info


@pytest.mark.parametrize("kwargs, message", [
    ({"estimator": "ekf"}, "estimator='ekf' needs sensors"),
    ({"estimator": "ekf", "sensors": "none"}, "estimator='ekf' needs sensors"),
    ({"estimator": "kalman", "sensors": "mocap"}, "estimator must be one of"),
    ({"imu": "bmi088"}, "imu sets the IMU of estimator='ekf'"),
    ({"estimator": "ekf", "sensors": "mocap", "imu": {"accel_noise_density": -1.0}}, "IMUSpec.accel_noise_density"),
    ({"estimator": "ekf", "sensors": "mocap", "estimator_output_tau": -0.01}, "estimator_output_tau must be a finite"),
    ({"estimator": "ekf", "sensors": "mocap", "estimator_output_tau": float("inf")}, "estimator_output_tau must be"),
    ({"estimator": "ekf", "sensors": "mocap", "estimator_output_tau": "slow"}, "estimator_output_tau must be"),
    ({"sensors": "mocap", "estimator_output_tau": 0.05}, "estimator_output_tau sets the output filter"),
    ({"estimator": "ekf", "sensors": "mocap", "imu": {"rate": 300}}, "imu rate \\(300 Hz\\) must be a multiple"),
    ({"estimator": "ekf", "sensors": "mocap", "imu": {"rate": 50}}, "imu rate \\(50 Hz\\) must be a multiple"),
])
def test_bad_input_is_a_one_line_error_at_construction(kwargs, message):
    with pytest.raises(ValueError, match=message) as e:
        gym.make("QuadAGDI-v0", **kwargs)
    assert "\n" not in str(e.value)


def test_controller_rollouts_fly_on_the_estimate():
    """The rollout's fused batch (quad_gym.baselines.scenario_batch) runs the filter too: the
    controller's input (``sensed``) is the estimate a vector env gives, bit for bit."""
    from quad_gym.baselines.rollout import rollout

    kw = dict(task="helix", wind="paper", randomize="paper", **MOCAP_LATE)
    r = rollout("agdi", num_envs=2, seed=21, episode_length=0.3, **kw)
    seen = []
    env = _fly_agdi(2, 30, seed=21, each=lambda b: seen.append(b.info[:, L.INFO_MEASURED].copy()), **kw)
    np.testing.assert_array_equal(r.sensed[1:31], np.array(seen))
    raw = env.batch.estimator.arrays.sensed
    assert not np.array_equal(r.sensed[30], raw)  # the estimate, not the raw measurement


@pytest.mark.slow
def test_an_imu_at_its_own_rate_samples_the_substeps_and_flies_like_the_per_period_one():
    """``imu={"rate": 500}``: the kernel records each substep's state (velocity, quaternion, rates) for
    the IMU's samples, and the last one is the step's end state; a noise-free IMU's period mean of
    the sampled rates is then within the substeps' quadrature of the exact one, so the noise-free
    estimate tracks the truth as the per-period IMU's does (to 1e-3 rad, 1e-3 m), with or without
    latency; AGDI on the helix through mocap, latency and the BMI088 flies within 3 % of its RMSE
    with the per-period IMU."""
    for latency in (None, MOCAP_LATE["latency"]):
        env = QuadAGDIVectorEnv(num_envs=2, task="helix", sensors=SensorSpec(), estimator="ekf",
                                imu={"preset": "ideal", "rate": 500}, latency=latency)
        env.reset(seed=3)
        b = env.batch
        assert b.imu_samples.shape == (2, 5, 10) and b.settings.delayed
        hover = np.repeat(b.hover_action[None], 2, axis=0)
        worst = np.zeros(12)
        for _ in range(150):
            env.step(hover)
            np.testing.assert_array_equal(b.imu_samples[:, -1], b.state[:, 3:13])
            np.maximum(worst, np.abs(b.info[:, L.INFO_MEASURED] - b.info[:, 0:12]).max(axis=0), out=worst)
        assert worst[0:3].max() < 1e-3 and worst[6:9].max() < 1e-3, worst

    def rmse(**kw):
        err = []
        _fly_agdi(4, 1000, seed=5, each=lambda b: err.append(np.linalg.norm(b.info[:, L.INFO_POS] - b.info[:, L.INFO_REF][:, 0:3], axis=1)),
                  **MOCAP_LATE, **kw)
        return float(np.sqrt(np.mean(np.square(err[500:]))))
    assert rmse(imu={"preset": "bmi088", "rate": 500}) == pytest.approx(rmse(), rel=0.03)
