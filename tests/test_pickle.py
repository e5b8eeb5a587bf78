"""Envs, vector envs and every spec pickle and deep-copy; a pickled env continues bit for bit."""

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.utils.env_match import check_environments_match
from gymnasium.vector import AsyncVectorEnv

import quad_gym
from quad_gym.envs.batch import EnvConfig
from quad_gym.envs.vector_env import QuadAGDIVectorEnv
from quad_gym.tasks import make_task

KW = dict(task="random", wind="moderate_turbulence", randomize="uniform30", episode_length=0.3, initial_noise=0.2)
SPECS = [
    quad_gym.RANDOMIZATION_PRESETS["uniform30"],
    quad_gym.make_randomization({"mass": (-0.1, 0.2)}),
    quad_gym.make_wind("moderate_turbulence"),
    make_task("waypoints"),
    quad_gym.X4_FLYER.replace(motor_tau=0.02),
    EnvConfig(**KW),
]


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: type(s).__name__)
def test_every_spec_pickles_and_deep_copies_to_an_equal_value(spec):
    assert pickle.loads(pickle.dumps(spec)) == spec
    assert copy.deepcopy(spec) == spec


def test_gymnasium_pickle_env_check():
    """Gymnasium's own tests/envs/test_envs.py::test_pickle_env, on QuadAGDI-v0."""
    env = gym.make("QuadAGDI-v0", **KW)
    action = env.action_space.sample()
    env_reset = env.reset(seed=123)
    env_step = env.step(action)
    pickled_env = pickle.loads(pickle.dumps(env))
    assert data_equivalence(env_reset, pickled_env.reset(seed=123))
    assert data_equivalence(env_step, pickled_env.step(action))


def test_gymnasium_env_match_between_an_env_and_its_pickled_and_spec_made_twins():
    env = gym.make("QuadAGDI-v0", render_mode="rgb_array", **KW)
    for twin in (pickle.loads(pickle.dumps(env)), gym.make(env.spec)):
        check_environments_match(env, twin, num_steps=40, seed=5)


@pytest.mark.parametrize("action_mode", ["rotors", "residual", "residual_accel"])
def test_a_pickled_env_continues_mid_episode_bit_for_bit(action_mode):
    env = gym.make("QuadAGDI-v0", action_mode=action_mode, **{**KW, "episode_length": 2.0})
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(20):
        env.step(rng.uniform(-0.1, 0.1, 4))
    twin, deep = pickle.loads(pickle.dumps(env)), copy.deepcopy(env)
    for _ in range(60):
        a = rng.uniform(-0.1, 0.1, 4)
        out = env.step(a)
        assert data_equivalence(out, twin.step(a)) and data_equivalence(out, deep.step(a))
        if out[2] or out[3]:  # the next episode's draws come from the pickled generator too
            assert data_equivalence(env.reset(), twin.reset())
            deep.reset()


def test_a_pickled_vector_env_continues_bit_for_bit_across_autoresets():
    env = QuadAGDIVectorEnv(4, autoreset_mode="SameStep", **KW)
    env.reset(seed=9)
    rng = np.random.default_rng(1)
    for _ in range(10):
        env.step(rng.uniform(-1, 1, (4, 4)))
    twin = pickle.loads(pickle.dumps(env))
    assert twin.autoreset_mode == env.autoreset_mode
    resets = 0
    for _ in range(50):
        a = rng.uniform(-1, 1, (4, 4))
        out, out2 = env.step(a), twin.step(a)
        assert data_equivalence(out, out2)
        resets += int((out[2] | out[3]).sum())
    assert resets >= 4


def test_async_vector_env_get_attr_config():
    envs = AsyncVectorEnv([lambda: gym.make("QuadAGDI-v0", **KW) for _ in range(2)])
    try:
        configs = envs.get_attr("config")
        assert configs == (EnvConfig(**KW),) * 2
        envs.reset(seed=0)
        envs.step(np.zeros((2, 4)))
    finally:
        envs.close()


def test_sb3_subproc_vec_env_get_attr_config():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import SubprocVecEnv

    envs = SubprocVecEnv([lambda: gym.make("QuadAGDI-v0", **KW) for _ in range(2)], start_method="fork")
    try:
        assert envs.get_attr("config") == [EnvConfig(**KW)] * 2
        envs.reset()
    finally:
        envs.close()
