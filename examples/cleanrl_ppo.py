"""PPO for continuous actions on the native QuadAGDI-v0 vector env, CleanRL style, one file.

Like CleanRL's ``ppo_continuous_action.py`` (same algorithm, hyper-parameters and layout),
but for Gymnasium 1.x: the env is the batched ``QuadAGDIVectorEnv`` (``gym.make_vec(...,
vectorization_mode="vector_entry_point")``, one numba call per step for all envs) in
Gymnasium's default ``NEXT_STEP`` autoreset mode, wrapped by Gymnasium's own vector wrappers
(episode statistics, action clipping, observation and reward normalisation and clipping).

NEXT_STEP in one sentence: the step that ends env ``i`` returns its last observation; the
*next* step resets it (its action is ignored, its reward is 0). So that step is not a
transition of the policy and is masked out of the loss (``valid``), and the observation a
truncated episode ended in is simply the next stored observation, which the value
bootstrap uses (no ``final_obs`` bookkeeping).

    python examples/cleanrl_ppo.py --total-timesteps 2000000
    python examples/cleanrl_ppo.py --help

Needs torch (CI pins 2.13.0); options are the fields of ``Args`` (argparse instead of
CleanRL's tyro, one dependency less); progress goes to stdout.
"""

from __future__ import annotations

import argparse
import dataclasses
import random
import time
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.optim as optim
from torch.distributions.normal import Normal

import quad_gym  # noqa: F401  (registers QuadAGDI-v0)


@dataclass
class Args:
    seed: int = 1
    """seed of the experiment (env i is seeded seed + i)"""
    torch_deterministic: bool = True
    """torch.backends.cudnn.deterministic"""
    cuda: bool = False
    """use CUDA if available"""
    torch_threads: int = 1
    """torch CPU threads (a 64-unit MLP gains nothing from more; they contend with the env)"""

    # Environment
    env_id: str = "QuadAGDI-v0"
    env_kwargs: dict = field(default_factory=lambda: dict(task="random", wind="moderate_turbulence",
                                                          randomize="uniform15", episode_length=5.0))
    """keyword arguments of QuadAGDI-v0"""
    num_envs: int = 256
    """parallel envs (one batched env)"""

    # Algorithm (CleanRL's defaults, but for the number of envs and steps)
    total_timesteps: int = 1_000_000
    learning_rate: float = 3e-4
    anneal_lr: bool = True
    num_steps: int = 64
    """steps per env per rollout"""
    gamma: float = 0.99
    gae_lambda: float = 0.95
    num_minibatches: int = 8
    update_epochs: int = 5
    norm_adv: bool = True
    clip_coef: float = 0.2
    clip_vloss: bool = True
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float | None = None

    # Filled in at runtime
    batch_size: int = 0
    minibatch_size: int = 0
    num_iterations: int = 0


def make_env(args: Args):
    envs = gym.make_vec(args.env_id, num_envs=args.num_envs, vectorization_mode="vector_entry_point",
                        autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP, **args.env_kwargs)
    envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)
    envs = gym.wrappers.vector.ClipAction(envs)
    envs = gym.wrappers.vector.NormalizeObservation(envs)
    envs = gym.wrappers.vector.TransformObservation(envs, lambda obs: np.clip(obs, -10, 10))
    envs = gym.wrappers.vector.NormalizeReward(envs, gamma=args.gamma)
    envs = gym.wrappers.vector.TransformReward(envs, lambda reward: np.clip(reward, -10, 10))
    return envs


def layer_init(layer, std=np.sqrt(2), bias_const=0.0):
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    def __init__(self, obs_size: int, act_size: int):
        super().__init__()
        self.critic = nn.Sequential(
            layer_init(nn.Linear(obs_size, 64)), nn.Tanh(),
            layer_init(nn.Linear(64, 64)), nn.Tanh(),
            layer_init(nn.Linear(64, 1), std=1.0),
        )
        self.actor_mean = nn.Sequential(
            layer_init(nn.Linear(obs_size, 64)), nn.Tanh(),
            layer_init(nn.Linear(64, 64)), nn.Tanh(),
            layer_init(nn.Linear(64, act_size), std=0.01),
        )
        self.actor_logstd = nn.Parameter(torch.zeros(1, act_size))

    def get_value(self, x):
        return self.critic(x)

    def get_action_and_value(self, x, action=None):
        action_mean = self.actor_mean(x)
        action_std = torch.exp(self.actor_logstd.expand_as(action_mean))
        probs = Normal(action_mean, action_std)
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action).sum(1), probs.entropy().sum(1), self.critic(x)


def train(args: Args) -> dict:
    """Run PPO; returns a summary (steps, env-steps/s, last losses, episode returns)."""
    args.batch_size = int(args.num_envs * args.num_steps)
    args.minibatch_size = int(args.batch_size // args.num_minibatches)
    args.num_iterations = args.total_timesteps // args.batch_size
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    torch.set_num_threads(args.torch_threads)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")

    envs = make_env(args)
    obs_size = envs.single_observation_space.shape[0]
    act_size = envs.single_action_space.shape[0]
    agent = Agent(obs_size, act_size).to(device)
    optimizer = optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)

    # Rollout storage. valid[t] is False for the NEXT_STEP reset steps (not transitions).
    obs = torch.zeros((args.num_steps + 1, args.num_envs, obs_size), device=device)
    actions = torch.zeros((args.num_steps, args.num_envs, act_size), device=device)
    logprobs = torch.zeros((args.num_steps, args.num_envs), device=device)
    rewards = torch.zeros((args.num_steps, args.num_envs), device=device)
    terminations = torch.zeros((args.num_steps, args.num_envs), device=device)
    dones = torch.zeros((args.num_steps, args.num_envs), device=device)
    valid = torch.zeros((args.num_steps, args.num_envs), device=device)
    values = torch.zeros((args.num_steps + 1, args.num_envs), device=device)

    global_step = 0
    env_time = 0.0
    start_time = time.time()
    next_obs, _ = envs.reset(seed=args.seed)
    next_obs = torch.as_tensor(next_obs, dtype=torch.float32, device=device)
    next_reset = torch.zeros(args.num_envs, device=device)  # 1: the next step resets that env
    returns, stats = [], {}

    for iteration in range(1, args.num_iterations + 1):
        if args.anneal_lr:
            frac = 1.0 - (iteration - 1.0) / args.num_iterations
            optimizer.param_groups[0]["lr"] = frac * args.learning_rate

        for step in range(args.num_steps):
            global_step += args.num_envs
            obs[step] = next_obs
            valid[step] = 1.0 - next_reset
            with torch.no_grad():
                action, logprob, _, value = agent.get_action_and_value(next_obs)
                values[step] = value.flatten()
            actions[step] = action
            logprobs[step] = logprob

            t0 = time.perf_counter()
            next_obs, reward, term, trunc, infos = envs.step(action.cpu().numpy())
            env_time += time.perf_counter() - t0
            done = np.logical_or(term, trunc)
            rewards[step] = torch.as_tensor(reward, dtype=torch.float32, device=device)
            terminations[step] = torch.as_tensor(term, dtype=torch.float32, device=device)
            dones[step] = torch.as_tensor(done, dtype=torch.float32, device=device)
            next_reset = dones[step].clone()
            next_obs = torch.as_tensor(next_obs, dtype=torch.float32, device=device)
            if "episode" in infos:
                returns.extend(infos["episode"]["r"][infos["_episode"]].tolist())
        obs[args.num_steps] = next_obs

        # GAE. For a valid step t, obs[t + 1] is the state the action led to (for an episode
        # end, its final observation: NEXT_STEP returns it), so V(obs[t + 1]) bootstraps
        # unless the episode terminated; the advantage does not run across an episode end.
        with torch.no_grad():
            values[args.num_steps] = agent.get_value(obs[args.num_steps]).flatten()
            advantages = torch.zeros_like(rewards)
            lastgaelam = torch.zeros(args.num_envs, device=device)
            for t in reversed(range(args.num_steps)):
                delta = rewards[t] + args.gamma * values[t + 1] * (1.0 - terminations[t]) - values[t]
                lastgaelam = (delta + args.gamma * args.gae_lambda * (1.0 - dones[t]) * lastgaelam) * valid[t]
                advantages[t] = lastgaelam
            td_returns = advantages + values[:-1]

        b_obs = obs[:-1].reshape((-1, obs_size))
        b_logprobs = logprobs.reshape(-1)
        b_actions = actions.reshape((-1, act_size))
        b_advantages = advantages.reshape(-1)
        b_returns = td_returns.reshape(-1)
        b_values = values[:-1].reshape(-1)
        b_valid = valid.reshape(-1)

        b_inds = np.arange(args.batch_size)
        clipfracs = []
        for _epoch in range(args.update_epochs):
            np.random.shuffle(b_inds)
            for start in range(0, args.batch_size, args.minibatch_size):
                mb = b_inds[start:start + args.minibatch_size]
                w = b_valid[mb]
                n_valid = w.sum().clamp(min=1.0)
                _, newlogprob, entropy, newvalue = agent.get_action_and_value(b_obs[mb], b_actions[mb])
                logratio = newlogprob - b_logprobs[mb]
                ratio = logratio.exp()
                with torch.no_grad():
                    approx_kl = (((ratio - 1) - logratio) * w).sum() / n_valid
                    clipfracs.append(((((ratio - 1.0).abs() > args.clip_coef).float() * w).sum() / n_valid).item())

                mb_adv = b_advantages[mb]
                if args.norm_adv:
                    mean = (mb_adv * w).sum() / n_valid
                    std = (((mb_adv - mean) ** 2 * w).sum() / n_valid).sqrt()
                    mb_adv = (mb_adv - mean) / (std + 1e-8)

                pg_loss = (torch.max(-mb_adv * ratio, -mb_adv * torch.clamp(ratio, 1 - args.clip_coef,
                                                                            1 + args.clip_coef)) * w).sum() / n_valid
                newvalue = newvalue.view(-1)
                if args.clip_vloss:
                    v_unclipped = (newvalue - b_returns[mb]) ** 2
                    v_clipped = b_values[mb] + torch.clamp(newvalue - b_values[mb], -args.clip_coef, args.clip_coef)
                    v_loss = 0.5 * (torch.max(v_unclipped, (v_clipped - b_returns[mb]) ** 2) * w).sum() / n_valid
                else:
                    v_loss = 0.5 * (((newvalue - b_returns[mb]) ** 2) * w).sum() / n_valid
                entropy_loss = (entropy * w).sum() / n_valid
                loss = pg_loss - args.ent_coef * entropy_loss + v_loss * args.vf_coef

                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                optimizer.step()
            if args.target_kl is not None and approx_kl > args.target_kl:
                break

        elapsed = time.time() - start_time
        stats = {
            "iteration": iteration, "global_step": global_step, "sps": global_step / elapsed,
            "env_steps_per_env_second": global_step / max(env_time, 1e-9),
            "value_loss": v_loss.item(), "policy_loss": pg_loss.item(), "entropy": entropy_loss.item(),
            "approx_kl": approx_kl.item(), "clipfrac": float(np.mean(clipfracs)),
            "valid_fraction": valid.mean().item(), "episodes": len(returns), "mean_return_last_100": float(np.mean(returns[-100:])) if returns else None,
        }
        ret = stats["mean_return_last_100"]
        print(f"iter {iteration}/{args.num_iterations}  step {global_step:,}  SPS {stats['sps']:,.0f}  "
              f"return {'-' if ret is None else f'{ret:.1f}'}  v_loss {stats['value_loss']:.3f}  "
              f"kl {stats['approx_kl']:.4f}", flush=True)

    envs.close()
    return stats


def parse_args(argv=None) -> Args:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in dataclasses.fields(Args):
        if f.name in ("batch_size", "minibatch_size", "num_iterations", "env_kwargs"):
            continue
        flag = "--" + f.name.replace("_", "-")
        default = f.default
        if isinstance(default, bool):
            ap.add_argument(flag, action=argparse.BooleanOptionalAction, default=default)
        elif f.name == "target_kl":
            ap.add_argument(flag, type=float, default=None, help="early stop at this KL (default: off)")
        else:
            ap.add_argument(flag, type=type(default), default=default, help=f"(default: {default})")
    return Args(**vars(ap.parse_args(argv)))


if __name__ == "__main__":
    train(parse_args())
