"""CAPS smoothness terms (train.smooth_ppo): PPO's update unchanged without them, the terms as
defined, their effect on the learned mean action, and the TrainConfig plumbing."""

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import gymnasium as gym  # noqa: E402
import torch as th  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

from quad_gym.train.config import TrainConfig  # noqa: E402
from quad_gym.train.smooth_ppo import SmoothPPO, evaluate_with_mean, mean_actions, next_step_index  # noqa: E402

pytestmark = pytest.mark.slow  # trains, runs Ray or spawns Pythons: the slow tier

PPO_KW = dict(n_steps=64, batch_size=32, n_epochs=3, seed=3, device="cpu",
              policy_kwargs=dict(net_arch=dict(pi=[16, 16], vf=[16, 16])))


def _pendulum(n=2):
    return DummyVecEnv([lambda: gym.make("Pendulum-v1", max_episode_steps=50) for _ in range(n)])


def _params(model):
    return {k: v.detach().clone() for k, v in model.policy.state_dict().items()}


def test_next_step_index_follows_episodes_in_the_env_major_flattening():
    # 3 steps x 2 envs; env 1 starts a new episode at step 2
    starts = np.array([[1, 1], [0, 0], [0, 1]], dtype=np.float32)
    # flat index e * 3 + t: env 0 -> 0, 1, 2; env 1 -> 3, 4, 5
    np.testing.assert_array_equal(next_step_index(starts), [1, 2, -1, 4, -1, -1])


@pytest.mark.parametrize("extra", [{}, {"use_sde": True}, {"target_kl": 1e-4}, {"clip_range_vf": 0.1}])
def test_without_the_terms_the_update_is_sb3_ppo_bit_for_bit(extra):
    a = PPO("MlpPolicy", _pendulum(), **PPO_KW, **extra).learn(256)
    b = SmoothPPO("MlpPolicy", _pendulum(), **PPO_KW, **extra).learn(256)
    pa, pb = _params(a), _params(b)
    assert pa.keys() == pb.keys()
    for k in pa:
        assert th.equal(pa[k], pb[k]), k
    assert a._n_updates == b._n_updates


def test_the_terms_are_the_mean_action_distances_of_their_definition():
    model = SmoothPPO("MlpPolicy", _pendulum(), smooth_temporal=2.0, smooth_spatial=0.5, smooth_sigma=0.1,
                      mean_action_penalty=0.25, **PPO_KW)
    model.learn(64)  # fills (and flattens) the rollout buffer: 64 steps x 2 envs
    buf = model.rollout_buffer
    obs_all = buf.to_torch(buf.observations)
    successor = next_step_index(buf.episode_starts)  # tested above; episodes end at step 50 here
    assert (successor == -1).sum() == 4  # each env: its rollout's last step and its episode's last step
    idx = np.arange(0, 128, 3)
    logs = {"temporal": [], "spatial": [], "magnitude": []}
    th.manual_seed(11)
    total = model._smoothness(obs_all[idx], idx, successor, logs)
    with th.no_grad():
        mu = mean_actions(model.policy, obs_all[idx])
        keep = successor[idx] >= 0
        temporal = th.linalg.vector_norm(mu[keep] - mean_actions(model.policy, obs_all[successor[idx][keep]]), dim=-1).mean()
        th.manual_seed(11)
        near = obs_all[idx] + 0.1 * th.randn_like(obs_all[idx])
        spatial = th.linalg.vector_norm(mu - mean_actions(model.policy, near), dim=-1).mean()
        magnitude = mu.abs().mean()  # Pendulum's action is 1-D: the norm is |mu|
    assert logs["temporal"] == [pytest.approx(temporal.item(), rel=1e-6)]
    assert logs["spatial"] == [pytest.approx(spatial.item(), rel=1e-6)]
    assert logs["magnitude"] == [pytest.approx(magnitude.item(), rel=1e-6)]
    assert total.item() == pytest.approx(2.0 * temporal.item() + 0.5 * spatial.item() + 0.25 * magnitude.item(),
                                         rel=1e-6)
    assert total.requires_grad  # it is a loss term, not a logged number


def test_the_sampled_terms_are_the_same_distances_on_the_minibatch_head():
    # smooth_samples = k: the terms of their definition on the minibatch's first k samples, mu the loss's own
    # mean action; the successors' and the perturbed means from one forward pass change no value
    model = SmoothPPO("MlpPolicy", _pendulum(), smooth_temporal=2.0, smooth_spatial=0.5, smooth_sigma=0.1,
                      mean_action_penalty=0.25, smooth_samples=10, **PPO_KW)
    model.learn(64)
    buf = model.rollout_buffer
    obs_all = buf.to_torch(buf.observations)
    successor = next_step_index(buf.episode_starts)
    idx = np.concatenate([[63, 127], np.arange(0, 128, 3)])  # the head holds two samples without a successor
    obs, actions = obs_all[idx], buf.to_torch(buf.actions[idx])
    values, log_prob, entropy, mu = evaluate_with_mean(model.policy, obs, actions)
    ref = model.policy.evaluate_actions(obs, actions)
    for got, want in zip((values, log_prob, entropy), ref):
        assert th.equal(got, want)  # the same forward pass as SB3's
    assert th.equal(mu, mean_actions(model.policy, obs))
    logs = {"temporal": [], "spatial": [], "magnitude": []}
    th.manual_seed(5)
    total = model._smoothness_sampled(obs, mu, idx, successor, logs)
    logs_full = {"temporal": [], "spatial": [], "magnitude": []}
    th.manual_seed(5)
    full = model._smoothness(obs[:10], idx[:10], successor, logs_full)  # the original form on the head
    for k in logs:
        assert logs[k] == [pytest.approx(logs_full[k][0], rel=1e-6)], k
    assert total.item() == pytest.approx(full.item(), rel=1e-6)
    assert (successor[idx[:10]] == -1).sum() == 2  # the temporal term skipped them, as the original does


def test_the_sampled_form_with_every_sample_takes_the_original_step():
    # smooth_samples = batch_size: the same loss, one shared forward; the update equal up to float rounding
    kw = dict(smooth_temporal=2.0, smooth_spatial=0.5, mean_action_penalty=0.25, **PPO_KW)
    th.manual_seed(0)
    a = SmoothPPO("MlpPolicy", _pendulum(), **kw).learn(128)
    b = SmoothPPO("MlpPolicy", _pendulum(), smooth_samples=PPO_KW["batch_size"], **kw).learn(128)
    pa, pb = _params(a), _params(b)
    assert any(not th.equal(pa[k], pb[k]) for k in pa)  # not the same computation: rounding differs ...
    for k in pa:
        th.testing.assert_close(pa[k], pb[k], rtol=1e-4, atol=1e-5)  # ... by rounding only


def _rollout_distances(model, steps=400):
    """Mean |mu(s_t) - mu(s_t+1)| and |mu(s) - mu(s + 0.1 N)| along a deterministic rollout."""
    env = gym.make("Pendulum-v1", max_episode_steps=steps)
    obs, _ = env.reset(seed=0)
    seq = [obs]
    for _ in range(steps - 1):
        obs, *_ = env.step(model.predict(obs, deterministic=True)[0])
        seq.append(obs)
    s = th.as_tensor(np.array(seq), dtype=th.float32)
    with th.no_grad():
        mu = mean_actions(model.policy, s)
        g = th.Generator().manual_seed(0)
        near = mean_actions(model.policy, s + 0.1 * th.randn(s.shape, generator=g))
    return (th.linalg.vector_norm(mu[1:] - mu[:-1], dim=-1).mean().item(),
            th.linalg.vector_norm(mu - near, dim=-1).mean().item())


def test_each_term_makes_the_learned_mean_action_smoother_than_ppo_from_the_same_seed():
    kw = dict(PPO_KW, n_epochs=5, learning_rate=3e-3)
    plain = _rollout_distances(PPO("MlpPolicy", _pendulum(4), **kw).learn(2048))
    temporal = _rollout_distances(SmoothPPO("MlpPolicy", _pendulum(4), smooth_temporal=3.0, **kw).learn(2048))
    spatial = _rollout_distances(SmoothPPO("MlpPolicy", _pendulum(4), smooth_spatial=3.0, smooth_sigma=0.1,
                                           **kw).learn(2048))
    assert temporal[0] < 0.5 * plain[0], (plain, temporal)
    assert spatial[1] < 0.5 * plain[1], (plain, spatial)


def test_the_magnitude_term_drives_the_mean_action_toward_zero():
    # Pendulum pays for torque, so the advantage keeps some: the term must still cut the mean |mu| along the
    # learned policy's own rollout by more than half against PPO from the same seed.
    kw = dict(PPO_KW, n_epochs=5, learning_rate=3e-3)

    def mean_abs_action(model, steps=400):
        env = gym.make("Pendulum-v1", max_episode_steps=steps)
        obs, _ = env.reset(seed=0)
        total = 0.0
        for _ in range(steps):
            a = model.predict(obs, deterministic=True)[0]
            total += float(np.abs(a).sum())
            obs, *_ = env.step(a)
        return total / steps

    plain = mean_abs_action(PPO("MlpPolicy", _pendulum(4), **kw).learn(2048))
    shrunk = mean_abs_action(SmoothPPO("MlpPolicy", _pendulum(4), mean_action_penalty=3.0, **kw).learn(2048))
    assert shrunk < 0.5 * plain, (plain, shrunk)


def test_config_validates_the_terms():
    for name in ("smooth_temporal", "smooth_spatial", "mean_action_penalty"):
        with pytest.raises(ValueError, match=name):
            TrainConfig(**{name: -0.1})
        with pytest.raises(ValueError, match=name):  # a PPO loss term
            TrainConfig(algo="sac", **{name: 0.1})
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="smooth_sigma"):
            TrainConfig(smooth_sigma=bad)
    for bad, why in ((0, ">= 1"), (2.5, ">= 1"), (True, ">= 1"), (4097, "batch_size = 4096")):
        with pytest.raises(ValueError, match=f"smooth_samples.*{why}"):
            TrainConfig(smooth_temporal=1.0, smooth_samples=bad, num_envs=256, batch_size=4096)
    with pytest.raises(ValueError, match="smooth_samples: needs a smoothness term"):
        TrainConfig(smooth_samples=512)
    assert TrainConfig(smooth_spatial=1.0, smooth_samples=512).smooth_samples == 512
    c = TrainConfig()
    assert (c.smooth_temporal, c.smooth_spatial, c.mean_action_penalty, c.smooth_samples) == (0.0, 0.0, 0.0, None)


def test_a_smoothed_run_trains_saves_as_ppo_and_resumes(tmp_path):
    from quad_gym.train.inference.policy import load_policy
    from quad_gym.train.cli import main
    from quad_gym.train.train import make_env, make_model, train

    cfg = TrainConfig(task="hover", episode_length=0.5, total_timesteps=256, num_envs=4, n_steps=32, batch_size=64,
                      n_epochs=1, eval_freq=128, eval_episodes=2, checkpoint_freq=128, progress_bar=False,
                      tensorboard=False, net_arch=[16, 16], output_dir=str(tmp_path),
                      smooth_temporal=1.0, smooth_spatial=0.5)
    env = make_env(cfg)
    assert type(make_model(cfg, env)) is SmoothPPO
    assert type(make_model(cfg.replace(smooth_temporal=0.0, smooth_spatial=0.0), env)) is PPO
    alone = make_model(cfg.replace(smooth_temporal=0.0, smooth_spatial=0.0, mean_action_penalty=0.5), env)
    assert type(alone) is SmoothPPO and alone.mean_action_penalty == 0.5
    env.close()
    run = train(cfg)
    assert json.loads((run / "policy.json").read_text())["algo"] == "ppo"
    policy = load_policy(run)
    assert policy.predict(np.zeros(policy.observation_size, np.float32))[0].shape == (4,)
    assert main(["--resume", str(run), "--timesteps", "512", "--no-progress"]) == 0
    assert json.loads((run / "run_info.json").read_text())["num_timesteps"] >= 512
