"""The stable-baselines3 adapter over the batched env (train/vec_env.py)."""

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.vec_env import VecMonitor, VecNormalize  # noqa: E402

from quad_gym.envs.vector_env import QuadAGDIVectorEnv  # noqa: E402
from quad_gym.train.vec_env import QuadSB3VecEnv  # noqa: E402

KW = dict(task="hover", wind="none", randomize="uniform15", initial_noise=0.3)


def _pair(n=4, **kw):
    args = {**KW, **kw}
    return QuadSB3VecEnv.make(n, **args), QuadAGDIVectorEnv(num_envs=n, autoreset_mode="SameStep", **args)


def test_spaces_and_reset_returns_obs_only():
    env, raw = _pair()
    assert env.num_envs == 4
    assert env.observation_space == raw.single_observation_space
    assert env.action_space == raw.single_action_space
    env.seed(11)
    obs = env.reset()
    ref, _ = raw.reset(seed=11)
    assert isinstance(obs, np.ndarray) and obs.shape == (4, 30) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs, ref)
    assert env.reset_infos == [{}, {}, {}, {}]


def test_seed_convention_env_i_gets_seed_plus_i_and_is_consumed():
    env, _ = _pair(3)
    assert env.seed(5) == [5, 6, 7]
    obs = env.reset()
    for i in range(3):
        single = QuadAGDIVectorEnv(num_envs=1, autoreset_mode="SameStep", **KW)
        o, _ = single.reset(seed=5 + i)
        np.testing.assert_array_equal(obs[i], o[0])
    # The seed is used once: the next reset continues each env's generator.
    obs2 = env.reset()
    assert not np.array_equal(obs, obs2)


def test_truncation_terminal_observation_and_same_step_reset():
    env, raw = _pair(4, episode_length=0.05)  # 5 steps
    env.seed(3)
    env.reset()
    raw.reset(seed=3)
    rng = np.random.default_rng(0)
    seen = 0
    for _ in range(12):
        a = rng.uniform(-0.1, 0.1, (4, 4)).astype(np.float32) + 0.38
        env.step_async(a)
        obs, rew, dones, infos = env.step_wait()
        r_obs, r_rew, r_te, r_tr, r_info = raw.step(a)
        np.testing.assert_array_equal(obs, r_obs)  # after a done: the next episode's first obs
        np.testing.assert_allclose(rew, r_rew.astype(np.float32))
        assert rew.dtype == np.float32 and dones.dtype == np.bool_
        np.testing.assert_array_equal(dones, r_te | r_tr)
        assert len(infos) == 4 and len({id(d) for d in infos}) == 4  # distinct dicts
        for i in range(4):
            if dones[i]:
                seen += 1
                np.testing.assert_array_equal(infos[i]["terminal_observation"], r_info["final_obs"][i])
                assert infos[i]["TimeLimit.truncated"] is True
                assert infos[i]["termination"] == "none"
                assert not np.array_equal(infos[i]["terminal_observation"], obs[i])
            else:
                assert infos[i] == {}
    assert seen == 8  # every env ended twice (steps 5 and 10)


def test_termination_is_not_a_time_limit():
    env = QuadSB3VecEnv.make(2, task="hover", wind="none", randomize="none")
    env.reset()
    low = -np.ones((2, 4), dtype=np.float32)  # rotors at minimum: falls and crashes
    for _ in range(400):
        obs, rew, dones, infos = env.step(low)
        if dones.any():
            break
    assert dones.all()
    for i in range(2):
        assert infos[i]["TimeLimit.truncated"] is False
        assert infos[i]["termination"] == "crash"
        assert "terminal_observation" in infos[i]
    assert np.all(rew < -5)  # the termination penalty


def test_step_before_reset_and_bad_shape_raise():
    env = QuadSB3VecEnv.make(2, **KW)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((2, 4), dtype=np.float32))
    env.reset()
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((3, 4), dtype=np.float32))


def test_attr_and_method_access():
    env = QuadSB3VecEnv.make(3, **KW)
    assert env.get_attr("render_mode") == [None, None, None]
    cfgs = env.get_attr("config", indices=[0, 2])
    assert cfgs[0] is cfgs[1] and cfgs[0].task.name == "hover"
    assert env.env_is_wrapped(VecMonitor) == [False, False, False]
    env.set_attr("foo", 1)
    assert env.get_attr("foo") == [1, 1, 1]
    with pytest.raises(ValueError, match="whole batched envs"):
        env.set_attr("foo", 2, indices=[1])
    with pytest.raises(ValueError, match="whole batched envs"):
        env.env_method("close", indices=0)
    with pytest.raises(IndexError):
        env.get_attr("config", indices=[5])
    with pytest.raises(NotImplementedError):
        env.get_images()


def test_mixed_parts_concatenate_with_global_seeds():
    parts = [QuadAGDIVectorEnv(num_envs=2, autoreset_mode="SameStep", **KW), QuadAGDIVectorEnv(num_envs=3, autoreset_mode="SameStep", task="random", wind="none")]
    env = QuadSB3VecEnv(parts)
    assert env.num_envs == 5
    env.seed(100)
    obs = env.reset()
    o, _ = QuadAGDIVectorEnv(num_envs=3, autoreset_mode="SameStep", task="random", wind="none").reset(seed=102)
    np.testing.assert_array_equal(obs[2:], o)
    assert [c.task.name for c in env.get_attr("config")] == ["hover"] * 2 + ["random"] * 3
    obs, rew, dones, infos = env.step(np.full((5, 4), 0.38, dtype=np.float32))
    assert obs.shape == (5, 30) and rew.shape == (5,) and len(infos) == 5
    with pytest.raises(ValueError, match="observation and action spaces"):
        QuadSB3VecEnv([QuadAGDIVectorEnv(num_envs=1, autoreset_mode="SameStep", **KW),
                       QuadAGDIVectorEnv(num_envs=1, autoreset_mode="SameStep", action_mode="residual", reference_controller="quad_gym.baselines.pid:PID", **KW)])


def test_vecnormalize_and_vecmonitor_wrap_and_run():
    env = VecNormalize(VecMonitor(QuadSB3VecEnv.make(8, **KW, episode_length=0.3), info_keywords=("termination",)))
    env.seed(0)
    obs = env.reset()
    assert obs.shape == (8, 30)
    episodes = []
    rng = np.random.default_rng(1)
    for _ in range(70):
        obs, rew, dones, infos = env.step(rng.uniform(-1, 1, (8, 4)).astype(np.float32))
        assert np.all(np.isfinite(obs)) and np.all(np.abs(obs) <= env.clip_obs)
        for i in np.flatnonzero(dones):
            ep = infos[i]["episode"]
            episodes.append(ep)
            assert ep["l"] <= 30 and np.isfinite(ep["r"]) and isinstance(ep["termination"], str)
            assert np.all(np.abs(infos[i]["terminal_observation"]) <= env.clip_obs)  # normalised too
    assert len(episodes) >= 16
    assert env.obs_rms.count > 500


@pytest.mark.slow
def test_ppo_smoke_learns_and_logs_finite_returns():
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    env = VecNormalize(VecMonitor(QuadSB3VecEnv.make(16, **KW, episode_length=1.0)))
    model = PPO("MlpPolicy", env, n_steps=128, batch_size=512, n_epochs=2, seed=0, device="cpu",
                policy_kwargs=dict(net_arch=[32, 32]))
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(4096)
    assert model.num_timesteps >= 4096
    assert len(model.ep_info_buffer) > 0
    returns = [ep["r"] for ep in model.ep_info_buffer]
    lengths = [ep["l"] for ep in model.ep_info_buffer]
    assert all(np.isfinite(float(r)) and isinstance(float(r), float) for r in returns)
    assert all(1 <= int(n) <= 100 for n in lengths)
    changed = any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters()))
    assert changed  # gradient steps happened


def test_set_options_applies_initial_state_at_next_reset():
    env = QuadSB3VecEnv.make(3, **KW)
    env.set_options({"initial_state": {"position": np.array([1.0, 2.0, 3.0])}})
    env.reset()
    pos = env.last_infos["position"]
    np.testing.assert_allclose(pos, np.tile([1.0, 2.0, 3.0], (3, 1)))
    assert env._options == [{}, {}, {}]  # consumed
    env.set_options([{"initial_state": {"position": [1, 1, 1]}}, {}, {}])
    with pytest.raises(ValueError, match="different options per env"):
        env.reset()
