"""The error-integral observation (train/inference/augment.py): math, training == flying, autoreset, config."""

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from quad_gym.envs import kernel as K  # noqa: E402
from quad_gym.envs.layout import OBS_POS_ERR, OBS_POS_SCALE  # noqa: E402
from quad_gym.envs.vector_env import QuadAGDIVectorEnv  # noqa: E402
from quad_gym.train.config import TrainConfig  # noqa: E402
from quad_gym.train.inference.augment import ErrorIntegral, IntegralActor, augmenter_spec  # noqa: E402
from quad_gym.train.vec_env import ErrorIntegralVecEnv  # noqa: E402
from quad_gym.train.vec_env import QuadSB3VecEnv  # noqa: E402

ENV = dict(task="hover", wind="gusts", randomize="none", initial_noise=0.3)


def test_integral_of_a_constant_error_grows_linearly_then_saturates():
    ig = ErrorIntegral(bound=0.05, dt=0.01)
    ig.reset(2)
    obs = np.zeros((2, K.OBS_SIZE), dtype=np.float32)
    obs[0, OBS_POS_ERR] = [0.05, -0.1, 0.0]  # observation units: e = 2 * obs = (0.1, -0.2, 0) m
    obs[1, 2] = 0.5  # e_z = 1 m
    for k in range(1, 4):
        ig.value = ig.advance(obs)
        np.testing.assert_allclose(ig.value[0], [0.001 * k, -0.002 * k, 0.0], rtol=1e-6)
    assert ig.value[1, 2] == pytest.approx(0.03)
    for _ in range(10):
        ig.value = ig.advance(obs)
    assert ig.value[1, 2] == 0.05  # clipped at the bound (anti-windup)
    aug = ig.augment(obs)
    assert aug.shape == (2, K.OBS_SIZE + 3) and aug.dtype == np.float32
    assert aug[1, -1] == 1.0 and np.array_equal(aug[:, :K.OBS_SIZE], obs)
    with pytest.raises(ValueError, match="bound"):
        ErrorIntegral(0.0, 0.01)


def test_training_wrapper_and_flying_actor_see_the_same_observations():
    n, steps = 3, 60
    wrapped = ErrorIntegralVecEnv(QuadSB3VecEnv.make(n, **ENV), 0.5, 0.01)
    wrapped.seed(7)
    obs_train = [wrapped.reset()]
    actions = np.random.default_rng(0).uniform(0.3, 0.45, size=(steps, n, 4)).astype(np.float32)
    for k in range(steps):
        obs, _, dones, _ = wrapped.step(actions[k])
        assert not dones.any()
        obs_train.append(obs)
    seen = []
    actor = IntegralActor(lambda o: seen.append(o.copy()) or actions[min(len(seen), steps) - 1], 0.5, 0.01)
    env = QuadAGDIVectorEnv(num_envs=n, **ENV)
    o, _ = env.reset(seed=7)
    for _ in range(steps):
        o, *_ = env.step(actor(o))
    actor(o)
    assert len(seen) == steps + 1
    for k in range(steps + 1):
        np.testing.assert_array_equal(seen[k], obs_train[k])  # bit for bit
    assert np.abs(obs_train[-1][:, -3:]).max() > 0  # the integral moved
    actor.reset()
    actor(o)
    assert np.all(seen[-1][:, -3:] == 0)  # a fresh start


def test_autoreset_zeroes_the_integral_and_completes_the_terminal_observation():
    wrapped = ErrorIntegralVecEnv(QuadSB3VecEnv.make(2, **dict(ENV, episode_length=0.2)), 1.0, 0.01)
    wrapped.seed(1)
    obs = wrapped.reset()
    hover = np.full((2, 4), 0.384, dtype=np.float32)
    for _ in range(25):
        prev = wrapped.integral.value.copy()
        obs, _, dones, infos = wrapped.step(hover)
        if dones.any():
            break
    assert dones.all()
    assert np.all(obs[:, -3:] == 0)
    for i in range(2):
        term = infos[i]["terminal_observation"]
        assert term.shape == (K.OBS_SIZE + 3,)
        expect = np.clip(prev[i] + 0.01 * OBS_POS_SCALE * term[OBS_POS_ERR].astype(np.float64), -1, 1)
        np.testing.assert_array_equal(term[-3:], expect.astype(np.float32))


def test_config_field_validated_and_sets_the_observation_size(tmp_path):
    for bad in (-1.0, float("nan"), "1"):
        with pytest.raises(ValueError, match="obs_error_integral"):
            TrainConfig(obs_error_integral=bad)
    assert augmenter_spec(TrainConfig()) is None
    spec = augmenter_spec(TrainConfig(obs_error_integral=0.5))
    assert spec == {"error_integral": 0.5, "dt": 0.01}


def test_trained_policy_with_integral_loads_and_flies(tmp_path):
    from quad_gym.train.evaluate import evaluate_episodes
    from quad_gym.train.inference.policy import load_policy
    from quad_gym.train.train import train

    c = TrainConfig(task="hover", wind="none", randomize="none", initial_noise=0.2, episode_length=0.5,
                    total_timesteps=256, num_envs=4, n_steps=32, batch_size=64, n_epochs=1, eval_freq=128,
                    eval_episodes=2, checkpoint_freq=0, progress_bar=False, tensorboard=False, net_arch=[16, 16],
                    obs_error_integral=0.5, output_dir=str(tmp_path))
    pol = load_policy(train(c))
    assert pol.observation_size == K.OBS_SIZE + 3
    with pytest.raises(ValueError, match="33"):
        pol.act(np.zeros((2, K.OBS_SIZE), dtype=np.float32))  # raw env observations need actor()
    res = evaluate_episodes(pol.actor(), pol.env_kwargs(), [5, 6])
    assert np.isfinite(res["return"]).all()


# -- the fine-error observation (obs_fine_error) ------------------------------------------------

def test_fine_error_is_tanh_of_the_si_errors_appended_after_the_integral():
    from quad_gym.envs.layout import OBS_VEL_ERR, OBS_VEL_SCALE
    from quad_gym.train.inference.augment import FINE_SIZE, ObsAugmenter, fine_error

    obs = np.zeros((2, K.OBS_SIZE), dtype=np.float32)
    obs[0, OBS_POS_ERR] = np.array([0.01, -0.05, 1.0]) / OBS_POS_SCALE  # e_p = 1 cm, -5 cm, 1 m
    obs[1, OBS_VEL_ERR] = np.array([0.02, 0.0, -0.2]) / OBS_VEL_SCALE  # e_v in m/s
    f = fine_error(obs, 0.05)
    assert f.shape == (2, FINE_SIZE) and f.dtype == np.float32
    np.testing.assert_allclose(f[0, :3], np.tanh([0.2, -1.0, 20.0]), rtol=1e-6)
    np.testing.assert_allclose(f[1, 3:], np.tanh([0.4, 0.0, -4.0]), rtol=1e-6)
    assert np.all(f[0, 3:] == 0) and np.all(f[1, :3] == 0)
    aug = ObsAugmenter({"error_integral": 0.5, "dt": 0.01, "fine_error": 0.05})
    aug.reset(2)
    aug.value = aug.advance(obs)
    out = aug.augment(obs)
    assert out.shape == (2, K.OBS_SIZE + 3 + FINE_SIZE) and aug.size == 9
    np.testing.assert_array_equal(out[:, :K.OBS_SIZE], obs)
    np.testing.assert_allclose(out[0, K.OBS_SIZE:K.OBS_SIZE + 3], [0.01 * 0.01 / 0.5, -0.05 * 0.01 / 0.5, 0.01 / 0.5],
                               rtol=1e-5)
    np.testing.assert_array_equal(out[:, -FINE_SIZE:], f)
    only = ObsAugmenter({"error_integral": 0.0, "dt": 0.01, "fine_error": 0.05})
    assert only.size == FINE_SIZE and only.advance(obs) is None
    np.testing.assert_array_equal(only.augment(obs)[:, K.OBS_SIZE:], f)
    with pytest.raises(ValueError, match="obs_error_integral > 0 or obs_fine_error"):
        ObsAugmenter({"error_integral": 0.0, "dt": 0.01})


def test_fine_error_training_wrapper_equals_the_flying_actor():
    n, steps = 2, 30
    wrapped = ErrorIntegralVecEnv(QuadSB3VecEnv.make(n, **ENV), 0.5, 0.01, fine_error=0.05)
    assert wrapped.observation_space.shape == (K.OBS_SIZE + 9,)
    wrapped.seed(3)
    obs_train = [wrapped.reset()]
    actions = np.random.default_rng(1).uniform(0.3, 0.45, size=(steps, n, 4)).astype(np.float32)
    for k in range(steps):
        obs_train.append(wrapped.step(actions[k])[0])
    seen = []
    actor = IntegralActor(lambda o: seen.append(o.copy()) or actions[min(len(seen), steps) - 1], 0.5, 0.01, 0.05)
    env = QuadAGDIVectorEnv(num_envs=n, **ENV)
    o, _ = env.reset(seed=3)
    for _ in range(steps):
        o, *_ = env.step(actor(o))
    actor(o)
    for k in range(steps + 1):
        np.testing.assert_array_equal(seen[k], obs_train[k])
    assert np.abs(obs_train[-1][:, -6:]).max() > 0.1  # the channel sees the initial-noise errors


def test_fine_error_config_validated_and_in_the_spec():
    for bad in (-0.1, float("nan"), "0.05"):
        with pytest.raises(ValueError, match="obs_fine_error"):
            TrainConfig(obs_fine_error=bad)
    assert augmenter_spec(TrainConfig(obs_fine_error=0.05)) == {"error_integral": 0.0, "dt": 0.01, "fine_error": 0.05}
    assert augmenter_spec(TrainConfig(obs_error_integral=0.5, obs_fine_error=0.02))["fine_error"] == 0.02
