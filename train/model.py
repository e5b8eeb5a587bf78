"""The training env and the SB3 model of a run (steps (2) and (3) of :mod:`train.train`).

:func:`make_env`: the task parts batched behind the SB3 adapter (:mod:`train.vec_env`), VecMonitor,
the optional reward shaping and penalties, VecNormalize. :func:`make_model`: a fresh PPO / SAC /
TD3 model for the config (a residual run starts with a zero output: exactly its reference controller).
"""

from __future__ import annotations

import numpy as np

from quad_gym.envs.vector_env import QuadAGDIVectorEnv

from .config import TrainConfig
from .inference.augment import augmenter_spec

__all__ = ["make_env", "make_model", "hover_init", "zero_init_residual"]


# ---------------------------------------------------------------------------------------
# (2) environment
# ---------------------------------------------------------------------------------------
def make_env(config: TrainConfig):
    """Training env: the task parts batched behind the SB3 adapter, VecMonitor, (optional
    tracking-reward shaping, rotor-chatter penalty, residual-size penalty), VecNormalize."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize  # SB3 (the rl extra) only when training


    from .vec_env import (ChatterPenaltyWrapper, ErrorIntegralVecEnv, QuadSB3VecEnv,  # the SB3 adapter: imports SB3
                          ResidualPenaltyWrapper, TrackingRewardWrapper)

    parts = [QuadAGDIVectorEnv(num_envs=n, autoreset_mode="SameStep", **kw) for n, kw in zip(config.env_split(), config.env_kwargs_list())]
    venv = QuadSB3VecEnv(parts)
    spec = augmenter_spec(config)
    if spec:  # the error-integral / fine-error observations (train.inference.augment), the same when the policy flies
        venv = ErrorIntegralVecEnv(venv, spec["error_integral"], spec["dt"], spec.get("fine_error", 0.0))
    venv = VecMonitor(venv, info_keywords=("termination",))
    if config.tracking_reward > 0:  # optional shaping; VecMonitor above still logs the env's reward
        venv = TrackingRewardWrapper(venv, config.tracking_reward, config.tracking_sigma)
    if config.chatter_penalty > 0:  # optional penalty on rotor-command changes (anti-chatter)
        venv = ChatterPenaltyWrapper(venv, config.chatter_penalty)
    if config.residual_penalty > 0:  # optional cost of the residual's size (quiet where AGDI does well)
        venv = ResidualPenaltyWrapper(venv, config.residual_penalty)
    return VecNormalize(venv, norm_obs=config.norm_obs, norm_reward=config.norm_reward,
                        clip_obs=config.clip_obs, gamma=config.gamma)


# ---------------------------------------------------------------------------------------
# (3) model
# ---------------------------------------------------------------------------------------
def make_model(config: TrainConfig, env, tensorboard_log: str | None = None):
    """A fresh SB3 model for ``config.algo`` (zero-initialised output for residual runs)."""
    import torch as th  # torch (the rl extra) only when training
    from stable_baselines3 import PPO, SAC, TD3  # SB3 (the rl extra) only when training
    from stable_baselines3.common.noise import NormalActionNoise  # SB3 (the rl extra) only when training

    r = config.resolved_values()
    common = dict(learning_rate=r["learning_rate"], gamma=config.gamma, seed=config.seed, device="cpu",
                  verbose=config.verbose, tensorboard_log=tensorboard_log)
    if config.algo == "ppo":
        smooth = {}  # no smoothing: SB3's PPO itself, so runs without it are unchanged
        if config.smooth_temporal > 0 or config.smooth_spatial > 0 or config.mean_action_penalty > 0:
            from .smooth_ppo import SmoothPPO as PPO  # noqa: N814 - PPO plus the CAPS loss terms
            smooth = dict(smooth_temporal=config.smooth_temporal, smooth_spatial=config.smooth_spatial,
                          smooth_sigma=config.smooth_sigma, mean_action_penalty=config.mean_action_penalty,
                          smooth_samples=config.smooth_samples)
        model = PPO("MlpPolicy", env, n_steps=config.n_steps, batch_size=r["batch_size"], n_epochs=config.n_epochs,
                    gae_lambda=config.gae_lambda, clip_range=config.clip_range, ent_coef=config.ent_coef,
                    vf_coef=config.vf_coef, max_grad_norm=config.max_grad_norm, target_kl=config.target_kl,
                    use_sde=config.use_sde, sde_sample_freq=config.sde_sample_freq,
                    policy_kwargs=dict(net_arch=dict(pi=config.net_arch, vf=config.net_arch),
                                       log_std_init=r["log_std_init"], activation_fn=th.nn.Tanh),
                    **smooth, **common)
    else:
        off = dict(buffer_size=config.buffer_size, learning_starts=config.learning_starts,
                   batch_size=r["batch_size"], tau=config.tau, train_freq=(config.train_freq, "step"),
                   gradient_steps=config.gradient_steps, policy_kwargs=dict(net_arch=config.net_arch))
        if config.algo == "sac":
            model = SAC("MlpPolicy", env, **off, **common)
        else:
            noise = NormalActionNoise(np.zeros(4), config.action_noise * np.ones(4)) if config.action_noise > 0 else None
            model = TD3("MlpPolicy", env, action_noise=noise, **off, **common)
    if config.residual:
        zero_init_residual(model, r["log_std_init"])
    elif config.action_bias == "hover" and config.algo == "ppo":
        hover_init(model, env)
    return model


def hover_init(model, env) -> None:
    """PPO from scratch: start the action mean at the env's hover action (weights untouched).

    A prior, not a controller: the initial policy commands the nominal hover thrust
    everywhere (in ``rotors`` mode every rotor at the hover speed, 0.384; in ``wrench``
    mode the hover collective thrust), so early episodes do not all start by falling.
    """
    import torch as th  # torch (the rl extra) only when training

    hover = env.unwrapped.get_attr("batch", indices=[0])[0].hover_action
    with th.no_grad():
        model.policy.action_net.bias.copy_(th.as_tensor(hover, dtype=th.float32))


def zero_init_residual(model, log_std_init: float = -1.5) -> None:
    """Make the policy's deterministic output exactly 0 (residual RL: start as the controller).

    PPO: the action-mean layer is zeroed (the state-independent log-std is set by
    ``log_std_init`` at construction). SAC: the mean layer is zeroed, the log-std layer's
    weights zeroed and its bias set to ``log_std_init``. TD3: the actor's last linear layer
    is zeroed and copied to the target actor. The critics are left as initialised.
    """
    import torch as th  # torch (the rl extra) only when training
    from stable_baselines3 import PPO, SAC, TD3  # SB3 (the rl extra) only when training

    with th.no_grad():
        if isinstance(model, PPO):
            model.policy.action_net.weight.zero_()
            model.policy.action_net.bias.zero_()
        elif isinstance(model, SAC):
            model.actor.mu.weight.zero_()
            model.actor.mu.bias.zero_()
            model.actor.log_std.weight.zero_()
            model.actor.log_std.bias.fill_(log_std_init)
        elif isinstance(model, TD3):
            last = [m for m in model.actor.mu if isinstance(m, th.nn.Linear)][-1]
            last.weight.zero_()
            last.bias.zero_()
            model.actor_target.load_state_dict(model.actor.state_dict())
        else:  # pragma: no cover
            raise TypeError(f"zero_init_residual: unsupported model {type(model).__name__}")


def _algo_class(algo: str):
    from stable_baselines3 import PPO, SAC, TD3  # SB3 (the rl extra) only when training

    return {"ppo": PPO, "sac": SAC, "td3": TD3}[algo]
