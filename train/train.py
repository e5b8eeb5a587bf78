"""Train a policy on ``QuadAGDI-v0`` with stable-baselines3 (PPO, SAC or TD3), top to bottom.

    python -m train.train --algo ppo --task random+hover --initial-noise 0.5 --timesteps 5e6
    python -m train.train --residual --task helix --wind moderate_turbulence --randomize uniform15
    python -m train.train --resume runs/ppo_random_s0          # continue from the last checkpoint
    python -m train.train --config train/policies/ppo_tracking/config.json   # repeat a run
    python -m train.train --config CFG --init-policy train/policies/ppo_tracker --seeds 5   # warm start

(``quad-gym train ...`` is the same entry point, :func:`main`.) One run writes, in
``<output_dir>/<run_name>/``:

* ``config.json`` (the :class:`~train.config.TrainConfig`; repeat the run with ``--config``),
  ``run_info.json`` (library versions, status, timings); a resumed run keeps each earlier stage's
  two as they were, one line per stage, in ``stages.jsonl`` (a resume may change the config);
* ``.quad_gym_run``: the marker that makes the folder a run (``--overwrite`` deletes only such folders);
* ``policy.safetensors`` + ``policy.json`` + ``obs_norm.json``: the final policy (weights,
  architecture, observation statistics; :mod:`train.policy`, no pickle), also written when
  training is interrupted by Ctrl-C / SIGTERM or crashes (``try/finally``);
* ``best_policy.*``, ``best_obs_norm.json``: the best validation evaluation;
* ``checkpoints/last_policy.*``, ``last_obs_norm.json`` (with the reward statistics),
  ``last_state.safetensors`` (optimizers, counters) and, for SAC/TD3,
  ``last_replay_buffer.safetensors``: the state ``--resume`` continues from (no pickle:
  :mod:`train.safe_state`; legacy ``last.zip`` checkpoints need ``--trust-pickle``);
* ``evaluations.csv`` and ``curve.png`` (validation learning curve), ``tb/`` (TensorBoard);
* with ``keep_evaluated_policies``: ``evaluated/step_<steps>_policy.*``, the policy of every
  validation evaluation (:mod:`train.scenario_select` chooses among them afterwards).

Steps: (1) seeds and threads; (2) the batched env through the SB3 adapter, VecMonitor and
VecNormalize; (3) the model (residual: zero-initialised output, so it starts as AGDI; or a
warm start, ``init_policy``: :mod:`train.warm_start`); (4) a callback that evaluates on
held-out validation seeds and checkpoints; (5) learn, saving whatever happens; (6) the
learning curve. Seeds: see :mod:`train.config`.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from .config import ALGORITHMS, VALIDATION_SEED_BASE, TrainConfig, load_config

__all__ = ["train", "main", "make_env", "make_model", "zero_init_residual"]


# ---------------------------------------------------------------------------------------
# (2) environment
# ---------------------------------------------------------------------------------------
def make_env(config: TrainConfig):
    """Training env: the task parts batched behind the SB3 adapter, VecMonitor, (optional
    tracking-reward shaping, rotor-chatter penalty, residual-size penalty), VecNormalize."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from quad_gym.envs.vector_env import QuadAGDIVectorEnv

    from .obs_integral import ErrorIntegralVecEnv, augmenter_spec
    from .vec_env import ChatterPenaltyWrapper, QuadSB3VecEnv, ResidualPenaltyWrapper, TrackingRewardWrapper

    parts = [QuadAGDIVectorEnv(num_envs=n, autoreset_mode="SameStep", **kw) for n, kw in zip(config.env_split(), config.env_kwargs_list())]
    venv = QuadSB3VecEnv(parts)
    spec = augmenter_spec(config)
    if spec:  # the error-integral / fine-error observations (train.obs_integral), the same when the policy flies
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
    import torch as th
    from stable_baselines3 import PPO, SAC, TD3
    from stable_baselines3.common.noise import NormalActionNoise

    r = config.resolved_values()
    common = dict(learning_rate=r["learning_rate"], gamma=config.gamma, seed=config.seed, device="cpu",
                  verbose=config.verbose, tensorboard_log=tensorboard_log)
    if config.algo == "ppo":
        smooth = {}  # no smoothing: SB3's PPO itself, so runs without it are unchanged
        if config.smooth_temporal > 0 or config.smooth_spatial > 0 or config.mean_action_penalty > 0:
            from .smooth_ppo import SmoothPPO as PPO  # noqa: N814 - PPO plus the CAPS loss terms
            smooth = dict(smooth_temporal=config.smooth_temporal, smooth_spatial=config.smooth_spatial,
                          smooth_sigma=config.smooth_sigma, mean_action_penalty=config.mean_action_penalty)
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
    import torch as th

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
    import torch as th
    from stable_baselines3 import PPO, SAC, TD3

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
    from stable_baselines3 import PPO, SAC, TD3

    return {"ppo": PPO, "sac": SAC, "td3": TD3}[algo]


# ---------------------------------------------------------------------------------------
# saving
# ---------------------------------------------------------------------------------------
def _atomic(save_fn, path: Path) -> None:
    """Write through a temporary file and rename, so an interrupt never leaves half a file."""
    tmp = path.with_name(path.name + ".tmp" + path.suffix)
    save_fn(str(tmp))
    os.replace(tmp, path)


def save_policy(model, env, folder: Path, prefix: str = "") -> None:
    """``<prefix>policy.safetensors``, ``<prefix>policy.json`` and ``<prefix>obs_norm.json`` in
    ``folder`` (:func:`train.policy.save_policy_files`: weights and JSON, no pickle)."""
    from .policy import save_policy_files

    save_policy_files(model, env, folder, prefix=prefix)


CHECKPOINT_POLICY = "last_policy.safetensors"
CHECKPOINT_STATE = "last_state.safetensors"
CHECKPOINT_BUFFER = "last_replay_buffer.safetensors"
LEGACY_CHECKPOINT = "last.zip"
_BUFFER_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def training_state(model) -> dict:
    """What continues a run besides the policy weights: optimizer states, SAC's entropy
    coefficient, the counters (everything SB3 would pickle that matters for learning)."""
    from stable_baselines3.common.save_util import recursive_getattr

    from .policy import algo_name

    names, tensors = model._get_torch_save_params()
    return {"algo": algo_name(model), "num_timesteps": int(model.num_timesteps),
            "n_updates": int(getattr(model, "_n_updates", 0)), "episode_num": int(getattr(model, "_episode_num", 0)),
            "state_dicts": {n: recursive_getattr(model, n).state_dict() for n in names if n != "policy"},
            "tensors": {n: recursive_getattr(model, n) for n in tensors}}


def save_checkpoint(model, env, run_dir: Path) -> None:
    from .policy import save_policy_files
    from .safe_state import save_state

    ck = run_dir / "checkpoints"
    ck.mkdir(parents=True, exist_ok=True)
    save_policy_files(model, env, ck, prefix="last_", full_norm=True)
    save_state(ck / CHECKPOINT_STATE, training_state(model))
    rb = getattr(model, "replay_buffer", None)
    if rb is not None:
        arrays = {k: getattr(rb, k) for k in _BUFFER_ARRAYS if getattr(rb, k, None) is not None}
        save_state(ck / CHECKPOINT_BUFFER, {"pos": int(rb.pos), "full": bool(rb.full), "arrays": arrays})
    (ck / "last.json").write_text(json.dumps({"num_timesteps": int(model.num_timesteps), "time": time.time()}) + "\n")


def restore_checkpoint(model, env, ck: Path) -> None:
    """Load ``checkpoints/last_*`` (written by :func:`save_checkpoint`) into a fresh ``model``
    and its ``VecNormalize`` ``env``: weights, observation/reward statistics, optimizer states,
    counters, replay buffer. Reads safetensors and JSON only."""
    import torch as th
    from safetensors.numpy import load_file
    from stable_baselines3.common.save_util import recursive_getattr

    from .policy import NORM_FILE, algo_name, restore_obs_norm
    from .safe_state import load_state

    weights = load_file(str(ck / CHECKPOINT_POLICY))
    model.policy.load_state_dict({k: th.from_numpy(np.array(v)) for k, v in weights.items()}, strict=True)
    restore_obs_norm(env, json.loads((ck / f"last_{NORM_FILE}").read_text()))
    st = load_state(ck / CHECKPOINT_STATE, as_torch=True)
    if st["algo"] != algo_name(model):
        raise ValueError(f"--resume: checkpoint {ck} is of algorithm {st['algo']!r}, the config says "
                         f"{algo_name(model)!r}")
    for name, sd in st["state_dicts"].items():
        recursive_getattr(model, name).load_state_dict(sd)
    with th.no_grad():
        for name, t in st["tensors"].items():
            recursive_getattr(model, name).copy_(t)
    model.num_timesteps = int(st["num_timesteps"])
    model._n_updates = int(st["n_updates"])
    model._episode_num = int(st["episode_num"])
    rb = getattr(model, "replay_buffer", None)
    if rb is not None and (ck / CHECKPOINT_BUFFER).exists():
        buf = load_state(ck / CHECKPOINT_BUFFER)
        for k, a in buf["arrays"].items():
            if getattr(rb, k).shape != a.shape:
                raise ValueError(f"--resume: replay buffer {k} in {ck} has shape {a.shape}, expected {getattr(rb, k).shape}")
            getattr(rb, k)[...] = a
        rb.pos, rb.full = int(buf["pos"]), bool(buf["full"])


def _load_legacy_checkpoint(config: TrainConfig, env, ck: Path, tb):
    """``--trust-pickle``: continue from an SB3 ``last.zip`` + ``last_vecnormalize.pkl`` (pickles)."""
    from stable_baselines3.common.vec_env import VecNormalize

    from .policy import warn_pickle

    warn_pickle(ck / LEGACY_CHECKPOINT)
    env = VecNormalize.load(str(ck / "last_vecnormalize.pkl"), env.venv)
    model = _algo_class(config.algo).load(str(ck / LEGACY_CHECKPOINT), env=env, device="cpu", tensorboard_log=tb)
    if (ck / "last_replay_buffer.pkl").exists() and hasattr(model, "replay_buffer"):
        model.load_replay_buffer(str(ck / "last_replay_buffer.pkl"))
    return model, env


# ---------------------------------------------------------------------------------------
# (4) validation and checkpoints during training
# ---------------------------------------------------------------------------------------
def _callback_class():
    from stable_baselines3.common.callbacks import BaseCallback

    from .checkpoint_select import selection_score
    from .scenario_select import EVALUATED_DIR, evaluated_prefix
    from .evaluate import run_episodes, summarize
    from .obs_integral import augmenter_spec, wrap_actor

    class EvalCheckpointCallback(BaseCallback):
        """Every ``eval_freq`` env steps: fly ``eval_episodes`` validation episodes (seeds
        ``VALIDATION_SEED_BASE + k``, deterministic policy, frozen normalisation), log them
        (TensorBoard ``eval/*``, ``evaluations.csv``), keep the best model (``select_by``); every
        ``checkpoint_freq`` env steps: write ``checkpoints/last.*``."""

        def __init__(self, config: TrainConfig, run_dir: Path, train_env, t_start: float):
            super().__init__()
            self.config, self.run_dir, self.train_env = config, run_dir, train_env
            self.t_start = t_start
            self.csv = run_dir / "evaluations.csv"
            self.best = (np.inf, np.inf, np.inf)
            if self.csv.exists():  # resumed: the best so far
                with open(self.csv) as f:
                    rows = list(csv.DictReader(f))
                if rows:
                    self.best = min(self.score({k: float(v) for k, v in r.items()}) for r in rows)
            self.next_eval = self.next_ckpt = None
            self.last_eval_at = None
            self.hit_wall_limit = False
            self.tb = None
            self.reached_stop_rmse = False
            # where learning's wall clock goes (run_info.json "time_split_s"): env stepping with the
            # policy's forward pass (rollouts), gradient updates (between rollouts), validation, checkpoints
            self.seconds = dict.fromkeys(("rollouts", "updates", "validation", "checkpoints"), 0.0)
            self._rollout_t0 = self._rollout_t1 = None
            self._within_rollouts = 0.0  # validation and checkpoint seconds spent inside a rollout

        def _on_rollout_start(self) -> None:
            now = time.perf_counter()
            if self._rollout_t1 is not None:  # the update ran since the last rollout ended
                self.seconds["updates"] += now - self._rollout_t1
            self._rollout_t0, self._rollout_t1 = now, None

        def _on_rollout_end(self) -> None:
            self._rollout_t1 = time.perf_counter()
            self.seconds["rollouts"] += self._rollout_t1 - self._rollout_t0
            self._rollout_t0 = None

        def _on_training_end(self) -> None:
            if self._rollout_t0 is not None:  # learning stopped inside a rollout (stop_rmse, max_wall_s)
                self._on_rollout_end()

        def time_split(self) -> dict:
            """Seconds spent in each part of learning; validation and checkpoints run inside the
            rollouts (from the step callback) and are not counted twice."""
            s = dict(self.seconds)
            s["rollouts"] -= self._within_rollouts
            return {k: round(max(v, 0.0), 4) for k, v in s.items()}

        def _on_training_start(self) -> None:
            c, t = self.config, self.model.num_timesteps
            folder = self.logger.get_dir()
            if c.tensorboard and folder:
                # eval/* go through their own writer, at the step they were measured: SB3's logger
                # would write them at its next dump (a rollout later) and drop the final one.
                from torch.utils.tensorboard import SummaryWriter

                self.tb = SummaryWriter(log_dir=folder, filename_suffix=".eval")
            if c.eval_freq and t == 0:
                self.evaluate()  # the initial policy (a residual run: exactly the reference controller)
            self.next_eval = (t // c.eval_freq + 1) * c.eval_freq if c.eval_freq else None
            self.next_ckpt = (t // c.checkpoint_freq + 1) * c.checkpoint_freq if c.checkpoint_freq else None

        def score(self, row) -> tuple:
            """Lower is better (:func:`train.checkpoint_select.selection_score`, the ``select_by`` rule)."""
            return selection_score(row, self.config.select_by, self.config.select_chatter_max)

        def act(self, obs):
            return deterministic_action(self.model.policy, self.train_env.normalize_obs(obs))

        def evaluate(self) -> dict:
            t0 = time.perf_counter()
            try:
                return self._evaluate()
            finally:
                self._count("validation", time.perf_counter() - t0)

        def _count(self, part: str, seconds: float) -> None:
            self.seconds[part] += seconds
            if self._rollout_t0 is not None:
                self._within_rollouts += seconds

        def _evaluate(self) -> dict:
            c = self.config
            seeds = range(VALIDATION_SEED_BASE, VALIDATION_SEED_BASE + c.eval_episodes)
            res = run_episodes(wrap_actor(self.act, augmenter_spec(c)), c.eval_env_kwargs(), seeds)
            s = summarize(res)
            row = {"timesteps": int(self.model.num_timesteps), "wall_s": round(time.time() - self.t_start, 2),
                   "mean_return": s["return"], "return_lo": s["return_ci95"][0], "return_hi": s["return_ci95"][1],
                   "crash_rate": s["crash_rate"], "mean_length": s["length"], "position_rmse": s["position_rmse"],
                   "chatter": float(np.mean(res["chatter"]))}
            self.last_eval_at = row["timesteps"]
            new = not self.csv.exists()
            with open(self.csv, "a", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(row))
                if new:
                    w.writeheader()
                w.writerow(row)
            if self.tb is not None:
                for k in ("mean_return", "crash_rate", "mean_length", "position_rmse", "chatter"):
                    self.tb.add_scalar(f"eval/{k}", row[k], global_step=row["timesteps"])
                self.tb.flush()
            if (c.stop_rmse is not None and row["crash_rate"] == 0 and np.isfinite(row["position_rmse"])
                    and row["position_rmse"] <= c.stop_rmse):
                self.reached_stop_rmse = True  # learning stops at the next step (train.presets: time to fly)
            if c.keep_evaluated_policies:
                save_policy(self.model, self.train_env, self.run_dir / EVALUATED_DIR,
                            prefix=evaluated_prefix(row["timesteps"]))
            if self.score(row) < self.best:
                self.best = self.score(row)
                save_policy(self.model, self.train_env, self.run_dir, prefix="best_")
            if c.verbose:
                print(f"[eval] {row}")
            return row

        def _on_step(self) -> bool:
            t = self.model.num_timesteps
            if self.config.max_wall_s is not None and time.time() - self.t_start > self.config.max_wall_s:
                self.hit_wall_limit = True
                return False  # stop learning: the wall-clock cap was reached
            if self.reached_stop_rmse:
                return False
            if self.next_eval is not None and t >= self.next_eval:
                self.next_eval += self.config.eval_freq * max(1, (t - self.next_eval) // self.config.eval_freq + 1)
                self.evaluate()
            if self.next_ckpt is not None and t >= self.next_ckpt:
                self.next_ckpt += self.config.checkpoint_freq * max(1, (t - self.next_ckpt) // self.config.checkpoint_freq + 1)
                t0 = time.perf_counter()
                save_checkpoint(self.model, self.train_env, self.run_dir)
                self._count("checkpoints", time.perf_counter() - t0)
            return True

        def close(self) -> None:
            if self.tb is not None:
                self.tb.close()
                self.tb = None
            self.reached_stop_rmse = False

    return EvalCheckpointCallback


def deterministic_action(policy, obs) -> np.ndarray:
    """``policy.predict(obs, deterministic=True)[0]`` for a batch ``obs`` (N, d), bit for bit.

    For SB3's Gaussian actor-critic policies (PPO, with or without gSDE) it computes the same
    thing directly: the actor MLP's mean action, clipped to the action box. ``predict()``
    spends about two thirds of a validation step on per-call overhead (mode switches over
    every module, a distribution object with argument checks); validation flies ~1000 such
    steps per evaluation. Any other policy goes through ``predict()``.
    """
    import torch as th
    from stable_baselines3.common.distributions import DiagGaussianDistribution, StateDependentNoiseDistribution
    from stable_baselines3.common.policies import ActorCriticPolicy

    if not (isinstance(policy, ActorCriticPolicy) and not policy.squash_output
            and isinstance(policy.action_dist, (DiagGaussianDistribution, StateDependentNoiseDistribution))):
        return policy.predict(obs, deterministic=True)[0]
    if policy.training:
        policy.set_training_mode(False)
    with th.no_grad():
        features = policy.extract_features(th.as_tensor(np.array(obs)), policy.pi_features_extractor)
        mean = policy.action_net(policy.mlp_extractor.forward_actor(features))
    space = policy.action_space
    return np.clip(mean.numpy().reshape((-1, *space.shape)), space.low, space.high)


def steps_to_run(config: TrainConfig, remaining: int) -> int:
    """Env steps ``model.learn(remaining)`` really takes: it stops at the first whole
    iteration past ``remaining`` (PPO: ``num_envs * n_steps``; SAC/TD3: ``num_envs * train_freq``)."""
    n = config.resolved_values()["num_envs"]
    chunk = n * (config.n_steps if config.algo == "ppo" else config.train_freq)
    return -(-int(remaining) // chunk) * chunk


def progress_enabled(config: TrainConfig) -> bool:
    """A progress bar only on a terminal (not into redirected logs): stdout and stderr both TTYs."""
    return bool(config.progress_bar) and sys.stdout.isatty() and sys.stderr.isatty()


def _progress_class():
    from stable_baselines3.common.callbacks import BaseCallback

    class ProgressBar(BaseCallback):
        """tqdm bar over the steps this ``learn`` really takes (:func:`steps_to_run`)."""

        def __init__(self, total: int):
            super().__init__()
            self.total, self.bar = int(total), None

        def _on_training_start(self) -> None:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=self.total, unit="step", unit_scale=True, dynamic_ncols=True)

        def _on_step(self) -> bool:
            self.bar.update(self.training_env.num_envs)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    return ProgressBar


# ---------------------------------------------------------------------------------------
# (6) learning curve
# ---------------------------------------------------------------------------------------
def plot_curve(run_dir) -> Path | None:
    """``curve.png`` from ``evaluations.csv`` (validation return and crash rate); None if
    matplotlib or the data are missing."""
    run_dir = Path(run_dir)
    f = run_dir / "evaluations.csv"
    if not f.exists():
        return None
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    with open(f) as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return None
    col = lambda k: np.array([float(r[k]) for r in rows])  # noqa: E731
    t = col("timesteps")
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.2))
    ax[0].plot(t, col("mean_return"), "o-")
    ax[0].fill_between(t, col("return_lo"), col("return_hi"), alpha=0.3)
    ax[0].set_title("validation return (95 % CI)")
    ax[1].plot(t, col("crash_rate"), "o-", color="C3")
    ax[1].set_ylim(-0.05, 1.05)
    ax[1].set_title("crash rate")
    ax[2].plot(t, col("position_rmse"), "o-", color="C2")
    ax[2].set_yscale("log")
    ax[2].set_title("position RMSE (m)")
    for a in ax:
        a.set_xlabel("env steps")
        a.grid(alpha=0.3)
    fig.suptitle(run_dir.name, fontsize=9)
    fig.tight_layout()
    out = run_dir / "curve.png"
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def _versions() -> dict:
    import gymnasium
    import stable_baselines3
    import torch

    return {"python": platform.python_version(), "numpy": np.__version__, "torch": torch.__version__,
            "stable_baselines3": stable_baselines3.__version__, "gymnasium": gymnasium.__version__,
            "platform": platform.platform()}


# ---------------------------------------------------------------------------------------
# the run
# ---------------------------------------------------------------------------------------
RUN_MARKER = ".quad_gym_run"


class Terminated(KeyboardInterrupt):
    """SIGTERM during training: handled like Ctrl-C (what was learned is saved)."""


def _is_within(inner: Path, outer: Path) -> bool:
    return inner == outer or outer in inner.parents


def _check_deletable(run_dir: Path, output_dir: Path) -> None:
    """``--overwrite`` deletes ``run_dir`` only if it is a quad_gym run folder (marker file) and
    neither the working directory, nor a folder holding it, nor the output folder or one above it."""
    if run_dir.is_symlink():
        raise FileExistsError(f"--overwrite: {run_dir} is a symbolic link; not deleting it")
    real = run_dir.resolve()
    for what, other in (("the working directory", Path.cwd().resolve()), ("the output folder", output_dir.resolve())):
        if _is_within(other, real):
            raise FileExistsError(f"--overwrite: {run_dir} is or holds {what} ({other}); not deleting it")
    if not (run_dir / RUN_MARKER).is_file():
        raise FileExistsError(f"--overwrite: {run_dir} is not a quad_gym run folder (no {RUN_MARKER} file); "
                              "not deleting it (delete it yourself, or choose another --name / --output)")


def _write_marker(run_dir: Path) -> None:
    marker = run_dir / RUN_MARKER
    if not marker.exists():
        marker.write_text(json.dumps({"quad_gym_run": 1, "created": time.time()}) + "\n")


class _TermAsInterrupt:
    """While active (main thread only), SIGTERM raises :class:`Terminated` like Ctrl-C's KeyboardInterrupt."""

    def __enter__(self):
        import signal
        import threading

        self.previous, self.fired = None, False
        if threading.current_thread() is threading.main_thread():
            def handler(signum, frame):
                if self.fired:  # a second SIGTERM while saving: let the save finish
                    return
                self.fired = True
                raise Terminated("SIGTERM")

            self.previous = signal.signal(signal.SIGTERM, handler)
        return self

    def __exit__(self, *exc):
        import signal

        if self.previous is not None:
            signal.signal(signal.SIGTERM, self.previous)
        return False


STAGES_FILE = "stages.jsonl"


def _record_stage(run_dir: Path) -> None:
    """Before a resume overwrites them: append the finished stage's config and run info to ``stages.jsonl``."""
    info = run_dir / "run_info.json"
    _append_stages(run_dir, [{"config": json.loads((run_dir / "config.json").read_text()),
                              "run_info": json.loads(info.read_text()) if info.exists() else None}])


def _append_stages(run_dir: Path, stages: list) -> None:
    with open(run_dir / STAGES_FILE, "a") as f:
        f.write("".join(json.dumps(st, sort_keys=True) + "\n" for st in stages))


def train(config: TrainConfig, resume: bool = False, overwrite: bool = False, trust_pickle: bool = False) -> Path:
    """Train per ``config``; returns the run folder. ``resume=True`` continues from its last
    checkpoint up to ``config.total_timesteps`` (a legacy pickle checkpoint only with
    ``trust_pickle=True``). Whatever happens in learning (Ctrl-C, SIGTERM, a crash), the model
    and normalisation learned so far are saved and ``run_info.json`` gets the final status."""
    import torch as th
    from stable_baselines3.common.utils import set_random_seed

    from .policy import refuse_pickle

    t_call, cpu_call = time.perf_counter(), time.process_time()
    output_dir = Path(config.output_dir)
    run_dir = output_dir / config.name
    ck = run_dir / "checkpoints"
    legacy = False
    source = None  # a warm start's source policy, checked before any folder is made (a resume ignores it)
    if config.init_policy and not resume:
        from .warm_start import check_init_policy

        source = check_init_policy(config)
    if resume:
        if not (ck / CHECKPOINT_POLICY).exists():
            if not (ck / LEGACY_CHECKPOINT).exists():
                raise FileNotFoundError(f"--resume: no checkpoint in {ck} (file {CHECKPOINT_POLICY})")
            if not trust_pickle:
                raise refuse_pickle(ck / LEGACY_CHECKPOINT, "checkpoint")
            legacy = True
    elif run_dir.exists() and (not run_dir.is_dir() or any(run_dir.iterdir())):
        if not overwrite:
            raise FileExistsError(f"run folder {run_dir} exists; pass resume=True (--resume) or overwrite=True (--overwrite)")
        if not run_dir.is_dir():
            raise FileExistsError(f"--overwrite: {run_dir} is a file, not a run folder; not deleting it")
        _check_deletable(run_dir, output_dir)
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    _write_marker(run_dir)
    if not resume:
        config.to_json(run_dir / "config.json")

    # (1) seeds and threads: same seed -> same run (single-threaded torch on the CPU).
    th.set_num_threads(config.torch_threads)
    set_random_seed(config.seed)

    # (2) env, (3) model — fresh, or the last checkpoint with its normalisation statistics.
    env = make_env(config)
    tb = str(run_dir / "tb") if config.tensorboard else None
    if legacy:
        model, env = _load_legacy_checkpoint(config, env, ck, tb)
    else:
        model = make_model(config, env, tensorboard_log=tb)
        if resume:
            restore_checkpoint(model, env, ck)
        elif source is not None:  # warm start from a trained policy (train.warm_start), its lineage kept
            from .warm_start import inherited_stages, warm_start

            warm_start(model, env, source)
            _append_stages(run_dir, inherited_stages(config.init_policy))  # a fresh folder: the file starts here
    if resume:
        model.set_random_seed(config.seed + model.num_timesteps)  # fresh episodes: seed + t + i
        _record_stage(run_dir)  # only now: a refused resume leaves the run's files as they were
        config.to_json(run_dir / "config.json")
        from .sets import refresh_set_config

        refresh_set_config(output_dir, config.name)  # a run of a set: its set.json says what the runs are now

    info = {"status": "running", "resumed_from": int(model.num_timesteps) if resume else None,
            "versions": _versions(), "start_time": time.time()}
    (run_dir / "run_info.json").write_text(json.dumps(info, indent=2) + "\n")

    # (4) validation + checkpoints, (5) learn; save whatever was learned.
    t_start = time.time()
    setup_s = time.perf_counter() - t_call  # folder, env and model construction (numba-compiled kernels load here)
    t0_steps = int(model.num_timesteps)
    callback = _callback_class()(config, run_dir, env, t_start)
    remaining = max(0, config.total_timesteps - model.num_timesteps)
    callbacks = [callback]
    if progress_enabled(config) and remaining > 0:
        callbacks.append(_progress_class()(steps_to_run(config, remaining)))
    status = "crashed"
    with _TermAsInterrupt():
        try:
            if remaining > 0:
                model.learn(remaining, callback=callbacks, reset_num_timesteps=not resume, tb_log_name="run",
                            progress_bar=False)
            if config.eval_freq and remaining > 0 and model.num_timesteps != callback.last_eval_at:
                callback.evaluate()  # the final policy's validation numbers
            status = ("stopped_at_max_wall_s" if callback.hit_wall_limit else
                      "reached_stop_rmse" if callback.reached_stop_rmse else "completed")
        except Terminated:
            status = "terminated"
            raise
        except KeyboardInterrupt:
            status = "interrupted"
            raise
        finally:
            save_policy(model, env, run_dir)
            save_checkpoint(model, env, run_dir)
            callback.close()
            wall = time.time() - t_start
            info.update(status=status, num_timesteps=int(model.num_timesteps), wall_s=round(wall, 2),
                        steps_per_s=round((model.num_timesteps - t0_steps) / max(wall, 1e-9), 1),
                        setup_s=round(setup_s, 4), time_split_s=callback.time_split(),
                        cpu_s=round(time.process_time() - cpu_call, 2))
            (run_dir / "run_info.json").write_text(json.dumps(info, indent=2) + "\n")
            env.close()
    # (6) learning curve
    plot_curve(run_dir)
    return run_dir


# ---------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------
def _parse_value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def build_parser() -> argparse.ArgumentParser:
    from .policy import TRUST_PICKLE_HELP

    p = argparse.ArgumentParser(prog="quad-gym train", description="Train a policy on QuadAGDI-v0 (stable-baselines3).",
                                epilog="Other TrainConfig fields: --set FIELD=VALUE (train/config.py lists them).")
    p.add_argument("--config", help="start from this config.json (other flags override it)")
    p.add_argument("--preset", help="start from a named preset (train.presets: hover-fast); other flags override it")
    p.add_argument("--seeds", type=int, metavar="N",
                   help="train N independently seeded runs of the config into one policy set folder (train.sets)")
    p.add_argument("--algo", choices=ALGORITHMS,
                   help="learning algorithm (default ppo, the tuned one: every shipped policy); sac and td3 run but "
                        "are UNTUNED here (defaults not tuned to fly this task; see train/README.md)")
    p.add_argument("--task", help="task or '+' mix, e.g. random+hover (default random)")
    p.add_argument("--wind", help="wind preset (quad_gym.wind.WIND_PRESETS) or 'none' (default none)")
    p.add_argument("--randomize", help="randomization preset, e.g. uniform15 (default none)")
    p.add_argument("--residual", action="store_true", default=None,
                   help="learn a residual on top of the reference controller (AGDI)")
    p.add_argument("--action-mode", dest="action_mode", choices=("rotors", "wrench", "rates", "accel"),
                   help="what the policy commands (default rotors; 'rates': collective thrust and body rates "
                        "through the env's rate loop); with --residual: what the residual corrects, "
                        "'rotors' (rotor speeds) or 'accel' (the reference controller's acceleration, m/s^2)")
    p.add_argument("--timesteps", dest="total_timesteps", type=_count, metavar="N",
                   help="total env steps, e.g. 2e6 (default 2,000,000)")
    p.add_argument("--seed", type=int, help="training seed (default 0)")
    p.add_argument("--num-envs", dest="num_envs", type=int, help="parallel envs (default: ppo 128, sac/td3 16)")
    p.add_argument("--initial-noise", dest="initial_noise", type=float, help="initial-state noise scale (default 0)")
    p.add_argument("--episode-length", dest="episode_length", type=float, metavar="S",
                   help="training episode length in seconds (default: the task's)")
    p.add_argument("--eval-task", dest="eval_task", help="validation task (default: the first training task)")
    p.add_argument("--eval-episode-length", dest="eval_episode_length", type=float, metavar="S",
                   help="validation episode length in seconds")
    p.add_argument("--eval-freq", dest="eval_freq", type=_count, metavar="N",
                   help="env steps between validation evaluations (0: never; default 200,000)")
    p.add_argument("--init-policy", dest="init_policy", metavar="POLICY",
                   help="warm start: begin from this trained policy folder's weights and observation statistics "
                        "(a policy set with --seeds N: run k from its run k; train.warm_start)")
    p.add_argument("--output", dest="output_dir", help="parent folder of the run folder (default runs/)")
    p.add_argument("--name", dest="run_name",
                   help="run folder name: one plain folder name (no '/', not '.' or '..', not hidden)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="any TrainConfig field, VALUE as JSON (e.g. --set net_arch=[128,128])")
    p.add_argument("--resume", metavar="RUN_DIR",
                   help="continue RUN_DIR from its last checkpoint (safetensors + JSON: runs no code from files; "
                        "a legacy pickle checkpoint needs --trust-pickle)")
    p.add_argument("--trust-pickle", action="store_true", help=TRUST_PICKLE_HELP)
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing run folder (only one holding a quad_gym run marker)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (none anyway when stdout is not a terminal)")
    p.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    return p


def _count(text: str) -> int:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of steps, got {text!r}") from None
    if not math.isfinite(v) or v != int(v):
        raise argparse.ArgumentTypeError(f"expected a whole number of steps, got {text!r}")
    return int(v)


_CONFIG_FLAGS = {"config": "--config", "preset": "--preset", "algo": "--algo", "task": "--task", "wind": "--wind",
                 "randomize": "--randomize", "residual": "--residual", "action_mode": "--action-mode",
                 "total_timesteps": "--timesteps", "seed": "--seed", "num_envs": "--num-envs",
                 "initial_noise": "--initial-noise", "episode_length": "--episode-length", "eval_task": "--eval-task",
                 "eval_episode_length": "--eval-episode-length", "eval_freq": "--eval-freq", "init_policy": "--init-policy", "output_dir": "--output",
                 "run_name": "--name", "set": "--set"}
# the flags that set one TrainConfig field each (the others: --config, --preset, --set)
_FIELD_FLAGS = tuple(k for k in _CONFIG_FLAGS if k not in ("config", "preset", "set"))


def config_from_args(args) -> TrainConfig:
    if args.resume:
        run = Path(args.resume)
        if run.name in ("", ".", ".."):
            run = run.resolve()
        base = load_config(run / "config.json").to_dict()
        base["output_dir"] = str(run.parent)
        base["run_name"] = run.name
    elif args.config:
        base = load_config(args.config).to_dict()
    else:
        base = {}
    if args.preset:
        from .presets import preset

        base.update(preset(args.preset))
    for key in _FIELD_FLAGS:
        v = getattr(args, key)
        if v is not None:
            base[key] = v
    for item in args.set:
        if "=" not in item:
            raise ValueError(f"--set needs FIELD=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        base[k.strip()] = _parse_value(v)
    if args.no_progress:
        base["progress_bar"] = False
    return TrainConfig.from_dict(base)


def _refuse_set_overrides(args) -> None:
    """``--resume SET`` finishes the set's runs with the config stored in its ``set.json``; a flag that would
    change that config is refused (named), not silently ignored."""
    given = [flag for key, flag in _CONFIG_FLAGS.items() if getattr(args, key) not in (None, [], False)]
    if given:
        raise ValueError(f"--resume {args.resume} is a policy set: it continues with the config in its set.json, so "
                         f"{', '.join(given)} would be ignored; to train a finished run further, resume that run "
                         f"(--resume {Path(args.resume) / 'seedS'} --timesteps N)")


def main(argv=None) -> int:
    """``quad-gym train`` / ``python -m train.train``: returns 0; 2 on bad arguments or config;
    1 on a runtime error (one line; ``--debug`` for the traceback); 130 on Ctrl-C, 143 on SIGTERM."""
    args = build_parser().parse_args(argv)
    from .sets import is_set, run_seeds, train_set

    n_set = None
    try:
        if args.resume and is_set(args.resume):  # a policy set: finish / continue every run
            _refuse_set_overrides(args)
            meta = json.loads((Path(args.resume) / "set.json").read_text())
            config = TrainConfig.from_dict(meta["config"]).replace(
                seed=meta["seeds"][0], output_dir=str(Path(args.resume).parent), run_name=Path(args.resume).name)
            n_set = args.seeds if args.seeds is not None else len(meta["seeds"])  # --seeds N: grow the set
        else:
            config = config_from_args(args)
            n_set = args.seeds
        if n_set is not None:
            run_seeds(config, n_set)  # validates the count
    except (ValueError, FileNotFoundError, KeyError) as e:
        print(f"quad-gym train: error: {e}", file=sys.stderr)
        return 2
    try:
        if n_set is not None:
            run_dir = train_set(config, n_set, resume=bool(args.resume), overwrite=args.overwrite,
                                trust_pickle=args.trust_pickle)
        else:
            run_dir = train(config, resume=bool(args.resume), overwrite=args.overwrite, trust_pickle=args.trust_pickle)
    except Terminated:
        print(f"quad-gym train: terminated (SIGTERM); saved to {Path(config.output_dir) / config.name}", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"quad-gym train: interrupted; saved to {Path(config.output_dir) / config.name}", file=sys.stderr)
        return 130
    except (FileExistsError, FileNotFoundError) as e:
        if args.debug:
            raise
        print(f"quad-gym train: error: {e}", file=sys.stderr)
        return 2
    except Exception as e:  # noqa: BLE001 - one line for users; --debug shows the traceback
        if args.debug:
            raise
        print(f"quad-gym train: error: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    from .summary import run_summary

    print(run_summary(run_dir))
    return 0


if __name__ == "__main__":
    sys.exit(main())
