"""``obs_predict_delay``: the policy observation predicted over the latency (quad_gym.envs.delay_prediction),
against its closed form, raw everywhere else, a no-op where there is nothing to predict."""

import math

import gymnasium as gym
import numpy as np
import pytest

import quad_gym  # noqa: F401
from quad_gym.envs import layout as L
from quad_gym.envs.delay_prediction import delay_seconds, predict_observation
from quad_gym.train.inference.interface import POLICY_ENV_KEYS, policy_env_kwargs

LATENCY = {"measurement": 0.016, "actuation": 0.004}
SENSED = dict(task="helix", wind="paper", randomize="paper", sensors="mocap", latency=LATENCY)


def euler_to_rotation(phi, theta, psi):
    c, s = np.cos, np.sin
    rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
    ry = np.array([[c(theta), 0, s(theta)], [0, 1, 0], [-s(theta), 0, c(theta)]])
    return _rz(psi) @ ry @ rx


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_prediction_closed_form():
    """Position error + D v; the rotation turned by D w about the body axes (here yaw: R Rz(D r))."""
    obs = np.zeros((2, L.OBS_SIZE), np.float32)
    R = euler_to_rotation(0.1, -0.2, 0.3)
    obs[:, L.OBS_ROTATION] = R.reshape(9)
    v_err, v_ref = np.array([0.2, -0.1, 0.05]), np.array([1.0, 2.0, -0.5])
    obs[:, L.OBS_VEL_ERR] = v_err / L.OBS_VEL_SCALE
    obs[:, L.OBS_REF_VEL] = v_ref / L.OBS_REF_SCALE
    obs[:, L.OBS_POS_ERR] = np.array([0.01, -0.02, 0.03]) / L.OBS_POS_SCALE
    obs[:, L.OBS_RATES] = np.array([0.0, 0.0, 2.0]) / L.OBS_RATE_SCALE
    raw = obs.copy()
    delay = np.array([0.02, 0.0])
    predict_observation(obs, delay)
    v = raw[0, L.OBS_VEL_ERR] * L.OBS_VEL_SCALE + raw[0, L.OBS_REF_VEL] * L.OBS_REF_SCALE
    np.testing.assert_allclose(obs[0, L.OBS_POS_ERR] * L.OBS_POS_SCALE,
                               raw[0, L.OBS_POS_ERR] * L.OBS_POS_SCALE + 0.02 * v, atol=1e-7)
    R_raw = raw[0, L.OBS_ROTATION].astype(np.float64).reshape(3, 3)
    np.testing.assert_allclose(obs[0, L.OBS_ROTATION].reshape(3, 3), R_raw @ _rz(0.02 * 2.0), atol=1e-7)
    keep = np.ones(L.OBS_SIZE, bool)
    keep[L.OBS_POS_ERR] = keep[L.OBS_ROTATION] = False
    assert np.array_equal(obs[0, keep], raw[0, keep])  # velocity error, rates, reference, yaw: as measured
    assert np.array_equal(obs[1], raw[1])  # no delay: untouched


def test_prediction_rotation_stays_orthonormal_and_rows():
    rng = np.random.default_rng(0)
    obs = np.zeros((5, L.OBS_SIZE), np.float32)
    for i in range(5):
        obs[i, L.OBS_ROTATION] = euler_to_rotation(*rng.uniform(-1, 1, 3)).reshape(9)
    obs[:, L.OBS_RATES] = rng.uniform(-10, 10, (5, 3))  # up to 50 rad/s
    raw = obs.copy()
    predict_observation(obs, np.full(5, 0.03), rows=[1, 3])
    for i in (1, 3):
        R = obs[i, L.OBS_ROTATION].astype(np.float64).reshape(3, 3)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
    assert np.array_equal(obs[[0, 2, 4]], raw[[0, 2, 4]])
    # a tiny rotation (the series branch) agrees with the closed form
    tiny = raw[:1].copy()
    tiny[0, L.OBS_RATES] = [0.0, 0.0, 1e-9 / L.OBS_RATE_SCALE]
    predict_observation(tiny, np.array([0.02]))
    np.testing.assert_allclose(tiny[0, L.OBS_ROTATION].reshape(3, 3),
                               raw[0, L.OBS_ROTATION].reshape(3, 3) @ _rz(2e-11), atol=1e-7)


def test_delay_seconds_on_the_grid():
    lat = np.zeros((2, L.LATENCY_SIZE), np.int64)
    lat[0] = [0, 2, 1, 3]  # actuation 2 substeps, measurement 1 step + 3 substeps
    assert delay_seconds(lat, 5, 0.002).tolist() == [pytest.approx((2 + 5 + 3) * 0.002), 0.0]


def _fly(env, steps=40, seed=3):
    obs, info = env.reset(seed=seed)
    out = [(obs.copy(), info["measured"].copy())]
    a = np.full(4, 0.384, np.float32)
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(a)
        out.append((obs.copy(), info["measured"].copy()))
        assert not (term or trunc)
    return out


def test_env_predicts_the_measurement_and_keeps_info_raw():
    raw = _fly(gym.make("QuadAGDI-v0", **SENSED))
    pred = _fly(gym.make("QuadAGDI-v0", obs_predict_delay=True, **SENSED))
    keep = np.ones(L.OBS_SIZE, bool)
    keep[L.OBS_POS_ERR] = keep[L.OBS_ROTATION] = False
    moved = 0.0
    for (o_raw, m_raw), (o, m) in zip(raw, pred):
        assert np.array_equal(m, m_raw)  # info["measured"] (what controllers read) is the raw measurement
        assert np.array_equal(o[keep], o_raw[keep])
        expect = o_raw[None].copy()
        predict_observation(expect, np.array([0.02]))
        assert np.array_equal(o, expect[0])
        v = m_raw[L.MEAS_VEL]
        np.testing.assert_allclose((o[L.OBS_POS_ERR] - o_raw[L.OBS_POS_ERR]) * L.OBS_POS_SCALE, 0.02 * v, atol=2e-6)
        moved = max(moved, float(np.abs(o - o_raw).max()))
    assert moved > 1e-3  # the helix moves at metres per second: the prediction shows


@pytest.mark.parametrize("kwargs", [dict(task="helix"), dict(SENSED, latency=0.0), dict(SENSED, estimator="ekf")])
def test_no_latency_is_a_no_op(kwargs):
    a = _fly(gym.make("QuadAGDI-v0", **kwargs), steps=15)
    b = _fly(gym.make("QuadAGDI-v0", obs_predict_delay=True, **kwargs), steps=15)
    assert all(np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1]) for x, y in zip(a, b))


def test_vector_env_equals_single_envs_under_drawn_latency():
    kw = dict(SENSED, latency={"measurement": (0.004, 0.03), "actuation": (0.0, 0.008)}, obs_predict_delay=True)
    venv = gym.make_vec("QuadAGDI-v0", num_envs=3, vectorization_mode="vector_entry_point", **kw)
    obs_v, _ = venv.reset(seed=11)
    assert len(set(venv.unwrapped._batch.obs_delay.tolist())) > 1  # the envs drew different delays
    a = np.full((3, 4), 0.384, np.float32)
    rows = [obs_v.copy()]
    for _ in range(20):
        obs_v, *_ = venv.step(a)
        rows.append(obs_v.copy())
    for i in range(3):
        env = gym.make("QuadAGDI-v0", **kw)
        o, _ = env.reset(seed=11 + i)
        assert np.array_equal(o, rows[0][i])
        for k in range(20):
            o, *_ = env.step(a[i])
            assert np.array_equal(o, rows[k + 1][i])


def test_residual_reference_controller_flies_raw():
    """residual_accel: AGDI underneath sees the raw measurement, so a zero residual flies exactly AGDI's episode."""
    kw = dict(SENSED, action_mode="residual_accel", action_time_constant=0.2)
    a = gym.make("QuadAGDI-v0", **kw)
    b = gym.make("QuadAGDI-v0", obs_predict_delay=True, **kw)
    a.reset(seed=5), b.reset(seed=5)
    zero = np.zeros(4, np.float32)
    for _ in range(30):
        _, ra, *_, ia = a.step(zero)
        _, rb, *_, ib = b.step(zero)
        assert ra == rb and np.array_equal(ia["position"], ib["position"])


def test_policy_interface_carries_it():
    assert "obs_predict_delay" in POLICY_ENV_KEYS
    assert policy_env_kwargs({"obs_predict_delay": True}, SENSED)["obs_predict_delay"] is True


@pytest.mark.parametrize("bad", ["yes", 1, None, 0.0])
def test_bad_value_is_a_named_error(bad):
    with pytest.raises(ValueError, match="obs_predict_delay must be True or False"):
        gym.make("QuadAGDI-v0", obs_predict_delay=bad)


@pytest.mark.parametrize("entrant,delay,match", [
    ("pid", 0.02, "is a controller"),
    ("ppo_hover_fast", 0.02, "does not predict its observation"),
    ("ppo_hover_fast", -0.01, r"--obs-delay must be a number of seconds in \[0, 1\]"),
    ("ppo_hover_fast", "0.02", r"--obs-delay must be a number of seconds in \[0, 1\]"),
])
def test_export_obs_delay_bad_input_is_named_before_writing(tmp_path, entrant, delay, match):
    from quad_gym.train.export import export
    from quad_gym.train.export.errors import NotExportableError

    with pytest.raises(NotExportableError, match=match):
        export(entrant, "c", tmp_path / "out", obs_delay=delay)
    assert not (tmp_path / "out").exists()


def test_gymnasium_checker_and_spec_round_trip():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("QuadAGDI-v0", obs_predict_delay=True, **SENSED)
    check_env(env.unwrapped, skip_render_check=True)
    again = gym.make(env.spec)
    assert again.spec.kwargs["obs_predict_delay"] is True
    assert np.array_equal(again.reset(seed=2)[0], env.reset(seed=2)[0])
