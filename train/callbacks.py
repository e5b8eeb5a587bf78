"""Training callbacks: validation and checkpoints during learning, the progress bar, and the fast
deterministic action the validation flies (:func:`train.train.train` uses them; split out of ``train.py``).

Validation (``eval_freq``): ``eval_episodes`` episodes on the validation seeds ``VALIDATION_SEED_BASE + k``
(deterministic policy, frozen normalisation), logged to ``evaluations.csv`` (and TensorBoard ``eval/*``); the
best by ``select_by`` is kept as ``best_policy.*``; checkpoints every ``checkpoint_freq`` env steps.
"""

from __future__ import annotations

import csv
import sys
import time
from pathlib import Path

import numpy as np

from .config import VALIDATION_SEED_BASE, TrainConfig

__all__ = ["eval_callback_class", "deterministic_action", "steps_to_run", "progress_enabled", "progress_class"]


# ---------------------------------------------------------------------------------------
# (4) validation and checkpoints during training
# ---------------------------------------------------------------------------------------
def eval_callback_class():
    from stable_baselines3.common.callbacks import BaseCallback

    from .checkpoint_select import selection_score
    from .scenario_select import EVALUATED_DIR, evaluated_prefix
    from .evaluate import run_episodes, summarize
    from .obs_integral import augmenter_spec, wrap_actor
    from .train import save_checkpoint, save_policy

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


def progress_class():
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
