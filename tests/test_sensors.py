"""Sensor model: statistics against the specified noise, determinism, what sees what."""

import math

import gymnasium as gym
import numpy as np
import pytest

import quad_gym  # noqa: F401
from quad_gym.baselines.rollout import rollout
from quad_gym.dynamics import quat_to_rotmat
from quad_gym.envs import layout as L
from quad_gym.sensors import SENSOR_PRESETS, SensorSpec, make_sensors

N = 512


def _hover_batch(sensors, steps=100, **kw):
    """N hovering envs (no wind): (true, measured, obs) per step, shapes (steps, N, ...)."""
    venv = gym.make_vec("QuadAGDI-v0", num_envs=N, vectorization_mode="vector_entry_point", task="hover",
                        wind="none", randomize="none", sensors=sensors, **kw)
    obs, info = venv.reset(seed=0)
    a = np.tile(venv.unwrapped.batch.hover_action, (N, 1)).astype(np.float32)
    true, meas, observations = [], [], []
    for _ in range(steps):
        obs, r, te, tr, info = venv.step(a)
        true.append(np.concatenate([info["position"], info["velocity"], info["euler"], info["body_rates"]], 1))
        meas.append(info["measured"].copy())
        observations.append(obs.copy())
    return np.array(true), np.array(meas), np.array(observations)


def test_default_is_the_true_state():
    true, meas, _ = _hover_batch("none", steps=5)
    assert np.array_equal(true, meas)


@pytest.mark.parametrize("group,cols", [("pos", slice(0, 3)), ("vel", slice(3, 6)), ("rate", slice(9, 12))])
def test_white_noise_has_the_specified_std_and_no_bias(group, cols):
    sigma = 0.01
    true, meas, _ = _hover_batch(SensorSpec(**{f"{group}_noise": sigma}), steps=40)
    err = (meas - true)[..., cols]
    assert abs(err.mean()) < 4 * sigma / math.sqrt(err.size)
    assert err.std() == pytest.approx(sigma, rel=0.03)
    # Independent in time and across axes.
    assert abs(np.corrcoef(err[1:, :, 0].ravel(), err[:-1, :, 0].ravel())[0, 1]) < 0.03
    assert abs(np.corrcoef(err[..., 0].ravel(), err[..., 1].ravel())[0, 1]) < 0.03
    others = np.delete(meas - true, np.r_[cols], axis=2)
    assert np.all(np.abs(others) < 1e-9)


def test_bias_random_walk_variance_grows_linearly_in_time():
    walk = 0.02  # m / sqrt(s)
    true, meas, _ = _hover_batch(SensorSpec(pos_bias_walk=walk), steps=101)
    err = (meas - true)[..., L.MEAS_POS]
    # Measurement k (k = 1..) carries k walk steps of 0.01 s: variance walk^2 * 0.01 k.
    for k in (25, 100):
        assert err[k].var() == pytest.approx(walk**2 * 0.01 * k, rel=0.12)


def test_turn_on_bias_is_constant_within_an_episode_and_varies_across_episodes():
    true, meas, _ = _hover_batch(SensorSpec(vel_bias=0.05), steps=20)
    err = (meas - true)[..., L.MEAS_VEL]
    assert np.allclose(err, err[0], atol=1e-12)
    assert err[0].std() == pytest.approx(0.05, rel=0.08)


def test_attitude_noise_is_a_body_rotation_seen_by_obs_and_measured_euler_alike():
    sigma = 0.01
    true, meas, obs = _hover_batch(SensorSpec(att_noise=sigma), steps=20)
    err = meas[..., L.MEAS_EULER] - true[..., L.MEAS_EULER]
    assert err.std() == pytest.approx(sigma, rel=0.05)
    # The observation's rotation matrix is that of the measured Euler angles.
    phi, th, psi = meas[-1, :, 6], meas[-1, :, 7], meas[-1, :, 8]
    q = np.stack([np.cos(phi / 2) * np.cos(th / 2) * np.cos(psi / 2) + np.sin(phi / 2) * np.sin(th / 2) * np.sin(psi / 2),
                  np.sin(phi / 2) * np.cos(th / 2) * np.cos(psi / 2) - np.cos(phi / 2) * np.sin(th / 2) * np.sin(psi / 2),
                  np.cos(phi / 2) * np.sin(th / 2) * np.cos(psi / 2) + np.sin(phi / 2) * np.cos(th / 2) * np.sin(psi / 2),
                  np.cos(phi / 2) * np.cos(th / 2) * np.sin(psi / 2) - np.sin(phi / 2) * np.sin(th / 2) * np.cos(psi / 2)],
                 axis=-1)
    assert np.allclose(obs[-1][:, L.OBS_ROTATION], quat_to_rotmat(q).reshape(N, 9), atol=1e-6)


def test_observation_is_computed_from_the_measurement():
    true, meas, obs = _hover_batch("onboard", steps=5)
    ref_z = 5.0  # hover task reference height (the start position)
    assert np.allclose(obs[-1][:, L.OBS_POS_ERR][:, 2], (meas[-1][:, 2] - ref_z) / L.OBS_POS_SCALE, atol=1e-6)
    assert np.allclose(obs[-1][:, L.OBS_RATES], meas[-1][:, L.MEAS_RATES] / L.OBS_RATE_SCALE, atol=1e-6)
    assert not np.allclose(meas, true)


def test_controllers_see_the_measurement_and_still_fly():
    r_true = rollout("pid", num_envs=2, seed=1, task="hover", wind="none", randomize="none", episode_length=3.0)
    r = rollout("pid", num_envs=2, seed=1, task="hover", wind="none", randomize="none", episode_length=3.0,
                sensors="mocap")
    assert np.array_equal(r_true.sensed, r_true.measured, equal_nan=True)
    assert not np.array_equal(r.sensed, r.measured)  # the controller saw the sensors; metrics use the truth
    assert (r.termination == 0).all()
    e = np.linalg.norm(r.measured[-50:, :, :3] - r.reference[-50:, :, :3], axis=-1)
    assert e.max() < 0.02


def test_presets_are_the_documented_figures():
    gyro = 0.014 * math.sqrt(50.0) * math.pi / 180.0
    for name in ("mocap", "onboard"):
        assert SENSOR_PRESETS[name].rate_noise == pytest.approx(gyro)
    assert SENSOR_PRESETS["mocap"].pos_noise == 0.0005
    assert SENSOR_PRESETS["onboard"].pos_noise == 0.05
    assert not SENSOR_PRESETS["none"].enabled
    assert make_sensors({"preset": "mocap", "pos_noise": 0.002}).pos_noise == 0.002


@pytest.mark.parametrize("sensors,match", [
    ("gps", "sensors: unknown preset"), ({"pos_noise": -0.1}, "pos_noise"), ({"vel_bias": float("inf")}, "vel_bias"),
    ({"att_noise": 0.6}, "att_noise"), ({"wobble": 1.0}, "unknown field"), (3.0, "sensors must be"),
])
def test_bad_sensor_input_is_rejected_at_construction(sensors, match):
    with pytest.raises(ValueError, match=match):
        gym.make("QuadAGDI-v0", sensors=sensors)
