"""TorchRL clients (tested with torchrl 0.15.0, tensordict 0.15.7 on torch 2.13.0), on the
registered env with ``info_format="numeric"`` (no wrapper of ours)."""

import multiprocessing

import gymnasium as gym
import numpy as np
import pytest

import quad_gym  # noqa: F401

_start_method = multiprocessing.get_start_method(allow_none=True)
torchrl_envs = pytest.importorskip("torchrl.envs")
torch = pytest.importorskip("torch")
from torchrl.collectors import Collector  # noqa: E402

pytestmark = pytest.mark.slow  # trains, runs Ray or spawns Pythons: the slow tier

# Importing torchrl sets the 'spawn' start method process-wide (at collection, for every
# test): spawned AsyncVectorEnv workers elsewhere in the suite then miss QuadAGDI-v0.
multiprocessing.set_start_method(_start_method, force=True)

HOVER = 0.384  # the rotors action that hovers the nominal X-4 Flyer


def _native(n, mode="SameStep", **kw):
    return gym.make_vec("QuadAGDI-v0", num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode=mode,
                        info_format="numeric", **kw)


def _scripted(actions):
    """A TorchRL policy playing ``actions[t]`` (shape (T, N, 4)) at its t-th call."""
    t = iter(range(len(actions)))
    return lambda td: td.set("action", torch.as_tensor(actions[next(t)]))


def _actions(steps, n, seed=0):
    return (HOVER + np.random.default_rng(seed).normal(0.0, 0.05, (steps, n, 4))).astype(np.float32)


def _info_keys(td):
    return set(td["next"].keys()) - {"observation", "reward", "done", "terminated", "truncated"}


def test_gym_env_with_num_envs_flies_the_native_vector_envs_episodes():
    """``GymEnv`` builds Gymnasium's AsyncVectorEnv over N single envs; with the same seeds it
    flies what the native vector env flies, and carries the same numeric info keys."""
    n, steps = 2, 20
    env = torchrl_envs.GymEnv("QuadAGDI-v0", num_envs=n, info_format="numeric")
    actions = _actions(steps, n)
    env.set_seed(5)  # reset(seed=5); rollout() then resets once more, each env from its generator
    td = env.rollout(steps, _scripted(actions))
    env.close()
    assert td.batch_size == (n, steps)
    native = _native(n, "NextStep")
    native.reset(seed=5)
    obs, infos = native.reset()
    assert np.array_equal(td["observation"][:, 0].numpy(), obs)
    rewards, next_obs = [], []
    for a in actions:
        o, r, *_ = native.step(a)
        rewards.append(r)
        next_obs.append(o)
    assert np.isfinite(td["next", "observation"].numpy()).all()
    assert np.array_equal(td["next", "observation"].numpy(), np.stack(next_obs, axis=1))
    np.testing.assert_allclose(td["next", "reward"][..., 0].numpy(), np.stack(rewards, axis=1).astype(np.float32))
    assert _info_keys(td) == {k for k in infos if not k.startswith("_")}
    assert td["next", "params_true"].shape == (n, steps, len(quad_gym.vehicle.PARAM_NAMES))


def test_a_collector_loop_over_gym_env_with_num_envs():
    """The ``quad_gym:`` form of the id imports the package in every worker, so it also runs
    where workers are spawned without the caller's imports (notebooks, ``python -c``)."""
    n, frames = 2, 32
    env = torchrl_envs.GymEnv("quad_gym:QuadAGDI-v0", num_envs=n, info_format="numeric", task="hover")
    collector = Collector(env, None, frames_per_batch=frames, total_frames=3 * frames)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 3
    for batch in batches:
        assert batch.batch_size == (n, frames // n)
        assert np.isfinite(batch["next", "reward"].numpy()).all()
        assert np.isfinite(batch["next", "observation"].numpy()).all()
        assert {"position", "params_true", "termination_code"} <= set(batch["next"].keys())


def test_torchrl_gym_wrapper_rolls_out_the_native_vector_env():
    env = torchrl_envs.GymWrapper(_native(4))
    td = env.rollout(50, break_when_any_done=False)
    assert td.batch_size == (4, 50)
    assert np.isfinite(td["next", "reward"].numpy()).all()
    # the info schema rides along: position is the first block of the true state
    assert td["next", "position"].shape == (4, 50, 3)


def test_torchrl_resets_the_native_vector_env_in_disabled_mode_like_single_envs():
    """TorchRL's preferred mode: it resets ended envs itself (``reset_mask``), so across episode
    ends every env flies the single env's episodes bit for bit (infos read on request)."""
    n, steps, kw = 2, 9, dict(task="hover", episode_length=0.03)
    env = torchrl_envs.GymWrapper(_native(n, "Disabled", **kw)).auto_register_info_dict()
    actions = _actions(steps, n, seed=1)
    env.set_seed(7)
    td = env.rollout(steps, _scripted(actions), break_when_any_done=False)
    assert int(td["next", "done"].sum()) == 3 * n  # three 3-step episodes per env
    for i in range(n):
        single = gym.make("QuadAGDI-v0", info_format="numeric", **kw)
        single.reset(seed=7 + i)
        obs, _ = single.reset()
        for t in range(steps):
            assert np.array_equal(td["observation"][i, t].numpy(), obs)
            obs, reward, terminated, truncated, info = single.step(actions[t, i])
            assert np.array_equal(td["next", "observation"][i, t].numpy(), obs)
            assert np.float32(reward) == td["next", "reward"][i, t, 0].item()
            assert bool(td["next", "done"][i, t, 0]) == (terminated or truncated)
            assert np.array_equal(td["next", "params_true"][i, t].numpy(), info["params_true"])
            if terminated or truncated:
                obs, _ = single.reset()
