"""``TrainConfig``: everything a training run depends on, validated, saved as JSON beside the model.

A run is fully described by its ``config.json``: ``python -m train.train --config
RUN/config.json`` repeats it (same seed -> same result on the same machine and library
versions: torch runs single-threaded and deterministic on the CPU).

Seed scheme (all integers, disjoint by construction)
----------------------------------------------------

* **Training** episodes: env ``i`` (global index, over all task parts) is seeded
  ``seed + i`` (stable-baselines3's ``VecEnv.seed`` convention) and then keeps its
  generator across autoresets. A resumed run reseeds with ``seed + num_timesteps + i``
  (so it does not replay the first episodes). Validation requires
  ``seed + total_timesteps + num_envs < VALIDATION_SEED_BASE``, so every training seed is
  below 10^9.
* **Validation** (periodic evaluation during training, best-model selection): episode
  ``k`` is seeded ``VALIDATION_SEED_BASE + k`` = 1,000,000,000 + k.
* **Test** (final numbers reported for a policy, :mod:`train.evaluate`): episode ``k`` is
  seeded ``TEST_SEED_BASE + k`` = 2,000,000,000 + k, never seen during training or model
  selection.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from quad_gym.envs.batch import EnvConfig


from quad_gym import plugins
from quad_gym.safe_io import read_json, write_json
__all__ = ["TrainConfig", "SECTIONS", "ALGORITHMS", "VALIDATION_SEED_BASE", "TEST_SEED_BASE", "load_config", "SELECT_BY",
           "selection_score", "best_row"]

ALGORITHMS = ("ppo", "sac", "td3")
# Per-part settings of a mix; sensors, latency, vehicle and estimator let one part train on a real vehicle's
# measurements (another airframe, its estimator in the loop).
TASK_ENV_KEYS = ("wind", "randomize", "initial_noise", "episode_length", "sensors", "latency", "vehicle", "estimator")
VALIDATION_SEED_BASE = 1_000_000_000
TEST_SEED_BASE = 2_000_000_000
# How a run ranks its validation evaluations (TrainConfig.select_by; selection_score below).
SELECT_BY = ("return", "rmse", "rmse_chatter")

# Per-algorithm defaults for fields left at None, chosen on a 2-core CPU machine (train/README.md):
# for PPO, small rollouts (128 envs x 64 steps) and 10 epochs of 2048-minibatches learned several
# times faster per wall-clock second than big rollouts (1024 x 32), although the big ones have
# ~4x the raw throughput: many policy iterations matter more than raw env steps here.
_ALGO_DEFAULTS = {
    "ppo": {"num_envs": 128, "batch_size": 2048, "learning_rate": 3e-4},
    "sac": {"num_envs": 16, "batch_size": 256, "learning_rate": 3e-4},
    "td3": {"num_envs": 16, "batch_size": 256, "learning_rate": 1e-3},
}


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


_SAFE_NAME_RULE = ("letters, digits, '_', '-', '.', '+', '=', ',', '@' only, not starting with '.' or '-', "
                   "at most 128 characters")
_SAFE_NAME_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-.+=,@")


def _is_safe_name(name) -> bool:
    """A single path component that names a folder inside its parent: no separators, not '.'
    / '..', not hidden, no control or shell characters (``--overwrite`` deletes that folder)."""
    return (isinstance(name, str) and 0 < len(name) <= 128 and set(name) <= _SAFE_NAME_CHARS
            and name[0] not in ".-")


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


SECTIONS = {
    "env": "environment: the QuadAGDI-v0 settings the policy trains in",
    "algorithm": "algorithm, learner and run",
    "reward": "training-reward shaping and extra loss terms (evaluation uses the env's own reward)",
    "observation": "observation: normalisation and the appended error channels",
    "selection": "validation, checkpoints and which policy is kept",
}


def _f(default, section: str, help: str, unit: str = "", factory=None):
    """A TrainConfig field: its section, unit and one-line help (``quad-gym train --help``, the train/README
    reference table) live in the field's metadata."""
    assert section in SECTIONS, section
    meta = {"section": section, "help": help, "unit": unit}
    if factory is not None:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass
class TrainConfig:
    """A training run. ``None`` fields take the algorithm's default (``resolved()``). The fields are grouped in
    named sections (``SECTIONS``, each field's ``metadata["section"]``); ``config.json`` stays flat."""

    # -- algorithm and run --------------------------------------------------------------
    algo: str = _f("ppo", "algorithm", "learning algorithm: ppo (tuned; every shipped policy), sac or td3 (untuned)")
    total_timesteps: int = _f(2_000_000, "algorithm", "env steps to train (summed over envs)", "steps")
    seed: int = _f(0, "algorithm", "training seed (env i of the batch: seed + i)")
    num_envs: int | None = _f(None, "algorithm", "parallel envs (None: ppo 128, sac/td3 16)")
    output_dir: str = _f("runs", "algorithm", "parent folder of the run folder", "path")
    run_name: str | None = _f(None, "algorithm", "run folder name (None: <algo>_<task>[_residual]_s<seed>)")
    # -- environment (QuadAGDI-v0 keyword arguments) -----------------------------------
    task: str = _f("random", "env", "task, or a '+' mix (envs split evenly); a part may carry a label, "
                   "'random@hard', to appear twice under different task_env settings")
    task_options: dict = _f(None, "env", "per task (or labelled part): {option: value}", factory=dict)
    wind: Any = _f("none", "env", "wind preset name (quad_gym.wind.WIND_PRESETS), 'none' or a {preset: ...} table")
    randomize: Any = _f("none", "env", "parameter randomization preset, e.g. uniform15, or 'none'")
    action_mode: str = _f("rotors", "env", "what the policy commands: rotors, wrench or rates (collective thrust "
                          "+ body rates); with residual: what it corrects, rotors or accel (the controller's "
                          "acceleration)")
    residual: bool = _f(False, "env", "learn a residual on top of reference_controller")
    reference_controller: str = _f("agdi", "env", "the residual's controller: a registered name (agdi, pid, "
                                   "se3, ...); 'module:Class' from code, or with --allow-import")
    residual_scale: float = _f(0.1, "env", "residual rotor-speed range per action unit (fraction of hover)")
    residual_accel_scale: float = _f(2.0, "env", "residual acceleration per action unit (action_mode accel)",
                                     "m/s^2")
    action_time_constant: float = _f(0.0, "env", "the env's action low-pass time constant (0: off)", "s")
    action_filter_order: int = _f(1, "env", "low-pass stages of action_time_constant each, 1 or 2 "
                                  "(2: the env observes stage 1)")
    action_rate_limit: float = _f(0.0, "env", "the env's action rate limit after the low-pass: the most the "
                                  "applied action moves per second (0: off)", "1/s")
    initial_noise: float = _f(0.0, "env", "initial-state noise scale")
    episode_length: float | None = _f(None, "env", "training episode length (None: the task's)", "s")
    task_env: dict = _f(None, "env", "per part of a mix: env settings that differ from the fields above, "
                        f"keys {list(TASK_ENV_KEYS)}", factory=dict)
    env_options: dict = _f(None, "env", "any other QuadAGDI-v0 keyword arguments", factory=dict)

    # -- policy and learner --------------------------------------------------------------
    net_arch: list = _f(None, "algorithm", "hidden layer widths of actor and critic", factory=lambda: [64, 64])
    learning_rate: float | None = _f(None, "algorithm", "learning rate (None: ppo/sac 3e-4, td3 1e-3)")
    gamma: float = _f(0.99, "algorithm", "discount factor")
    batch_size: int | None = _f(None, "algorithm", "PPO minibatch / off-policy batch (None: ppo 2048 or "
                                "num_envs * n_steps, sac/td3 256)")
    n_steps: int = _f(64, "algorithm", "PPO: env steps per env per rollout", "steps")
    n_epochs: int = _f(10, "algorithm", "PPO: epochs per rollout")
    gae_lambda: float = _f(0.95, "algorithm", "PPO: GAE lambda")
    clip_range: float = _f(0.2, "algorithm", "PPO: clip range")
    ent_coef: float = _f(0.0, "algorithm", "PPO: entropy coefficient")
    vf_coef: float = _f(0.5, "algorithm", "PPO: value-loss coefficient")
    max_grad_norm: float = _f(0.5, "algorithm", "PPO: gradient-norm clip")
    target_kl: float | None = _f(None, "algorithm", "PPO: stop an update's epochs past this KL (None: never)")
    log_std_init: float | None = _f(None, "algorithm", "initial log-std of the actions (None: 0.0, residual -1.5)")
    use_sde: bool = _f(False, "algorithm", "PPO: generalized state-dependent exploration (smooth, gain-like noise)")
    sde_sample_freq: int = _f(-1, "algorithm", "resample the gSDE noise every n steps (-1: once per rollout)",
                              "steps")
    action_bias: str = _f("zero", "algorithm", "initial mean action, zero or hover (PPO; not for residual runs)")
    buffer_size: int = _f(300_000, "algorithm", "SAC/TD3: replay buffer size", "transitions")
    learning_starts: int = _f(10_000, "algorithm", "SAC/TD3: env steps before learning starts", "steps")
    train_freq: int = _f(1, "algorithm", "SAC/TD3: vector steps between updates", "steps")
    gradient_steps: int = _f(4, "algorithm", "SAC/TD3: gradient steps per update")
    tau: float = _f(0.005, "algorithm", "SAC/TD3: target-network soft-update rate")
    action_noise: float = _f(0.1, "algorithm", "TD3: Gaussian exploration noise std", "action units")
    # training-reward shaping (train.vec_env.TrackingRewardWrapper; evaluation uses the env's reward)
    tracking_reward: float = _f(0.0, "reward", "weight w of an added w exp(-|p - p_ref|^2 / sigma^2) per step "
                                "(0: none)")
    tracking_sigma: float = _f(0.05, "reward", "width sigma of the tracking reward", "m")
    # train.vec_env.ChatterPenaltyWrapper: subtract w mean_i |omega_i(t) - omega_i(t-dt)| per step, w per rad/s
    # of the applied rotor commands (residual: controller + residual; accel: the controller's); not wrench (0: none)
    chatter_penalty: float = _f(0.0, "reward", "subtract w mean_i |omega_i(t) - omega_i(t-dt)| of the applied "
                                "rotor commands per step (0: none)", "1/(rad/s)")
    # train.vec_env.ResidualPenaltyWrapper: subtract w mean_i a_i^2 per step, a the applied residual action
    residual_penalty: float = _f(0.0, "reward", "subtract w mean_i a_i^2 of the residual action per step "
                                 "(residual only; 0: none)")
    # observation: append the per-episode integral of the position error, clipped to +-this bound (m s),
    # scaled to [-1, 1] (train.inference.augment; applied identically when the policy flies; 0: off)
    obs_error_integral: float = _f(0.0, "observation", "append the episode's position-error integral, clipped "
                                   "to +-this bound and scaled to [-1, 1] (train.inference.augment; 0: off)", "m s")
    # observation: append tanh(position error / s) and tanh(velocity error / (s per second)), s this many m
    obs_fine_error: float = _f(0.0, "observation", "append tanh(position error / s) and tanh(velocity error / "
                               "(s per second)), s this scale (train.inference.augment; 0: off)", "m")
    # warm start (train.warm_start): a fresh run begins from this trained policy folder's weights and
    # observation statistics (a policy set: run k from its run k); None: from random weights
    init_policy: str | None = _f(None, "algorithm", "warm start from this trained policy folder (a set: run k "
                                 "from its run k; train.warm_start)", "path")
    # PPO only, train.smooth_ppo (CAPS, Mysore et al. 2021): add to the loss lambda_T E|mu(s_t) - mu(s_t+1)|
    # + lambda_S E|mu(s) - mu(s + sigma N(0, I))|, mu the mean action, s the (normalised) observation (0: off)
    smooth_temporal: float = _f(0.0, "reward", "PPO loss term lambda_T E|mu(s_t) - mu(s_t+1)| (CAPS; 0: off)")
    smooth_spatial: float = _f(0.0, "reward", "PPO loss term lambda_S E|mu(s) - mu(s + sigma N(0, I))| "
                               "(CAPS; 0: off)")
    smooth_sigma: float = _f(0.05, "reward", "the spatial term's observation noise sigma",
                             "normalised obs units")
    # PPO only, train.smooth_ppo: the terms on this many samples of each minibatch, the loss's own mean action
    # reused (faster); None: every sample, the original computation (recipes trained with it reproduce bit for bit)
    smooth_samples: int | None = _f(None, "reward", "the smoothness terms on this many samples of each minibatch, "
                                    "sharing the loss's mean action (faster; None: all, the original form)",
                                    "samples")
    # PPO only, train.smooth_ppo: add lambda_M E|mu(s)| (a residual's mu = 0 is the reference controller)
    mean_action_penalty: float = _f(0.0, "reward", "PPO loss term lambda_M E|mu(s)|, the mean action's norm "
                                    "(0: off)")
    # normalisation
    norm_obs: bool = _f(True, "observation", "normalise observations (VecNormalize)")
    norm_reward: bool = _f(True, "reward", "normalise rewards (VecNormalize)")
    clip_obs: float = _f(10.0, "observation", "clip normalised observations to +-this", "std")

    # -- evaluation, checkpoints, logging --------------------------------------------
    eval_freq: int = _f(200_000, "selection", "env steps between validation evaluations (0: never)", "steps")
    eval_episodes: int = _f(32, "selection", "validation episodes per evaluation")
    eval_task: str | None = _f(None, "selection", "validation task (None: the first training task)")
    eval_episode_length: float | None = _f(None, "selection", "validation episode length (None: the eval "
                                           "task's)", "s")
    # best model (selection_score, at the end of this module): "return" (highest), "rmse" (fewest crashes, then lowest RMSE) or
    # "rmse_chatter" (fewest crashes, then lowest RMSE among the evaluations with mean rotor chatter
    # <= select_chatter_max rad/s; those over it rank behind, by how far over)
    select_by: str = _f("return", "selection", "best model: return (highest), rmse (fewest crashes, then lowest "
                        "RMSE) or rmse_chatter (rmse among evaluations with chatter <= select_chatter_max)")
    select_chatter_max: float | None = _f(None, "selection", "chatter bound of select_by rmse_chatter "
                                          "(required by it, else None)", "rad/s")
    eval_wind: Any = _f("same", "selection", "validation wind ('same': the training wind)")
    eval_randomize: Any = _f("same", "selection", "validation randomization ('same': the training one)")
    eval_initial_noise: float | None = _f(None, "selection", "validation initial noise (None: the training one)")
    checkpoint_freq: int = _f(500_000, "selection", "env steps between checkpoints (0: only at the end)", "steps")
    keep_evaluated_policies: bool = _f(False, "selection", "keep the policy of every validation evaluation "
                                       "(evaluated/; quad-gym select chooses among them)")
    max_wall_s: float | None = _f(None, "algorithm", "stop learning after this long (a safety cap; None: none)",
                                  "s")
    stop_rmse: float | None = _f(None, "selection", "stop at the first validation with no crash and position "
                                 "RMSE <= this (None: never)", "m")
    torch_threads: int = _f(1, "algorithm", "torch CPU threads (1: deterministic)")
    progress_bar: bool = _f(True, "algorithm", "progress bar (only on a terminal)")
    tensorboard: bool = _f(True, "algorithm", "write TensorBoard logs (tb/)")
    verbose: int = _f(0, "algorithm", "stable-baselines3 verbosity")

    def __post_init__(self):
        self.validate()

    # -- validation -----------------------------------------------------------------------
    def validate(self) -> None:
        """Raise ``ValueError`` naming the first invalid field."""
        def bad(name, why):
            raise ValueError(f"TrainConfig.{name}: {why}, got {getattr(self, name)!r}")

        if self.algo not in ALGORITHMS:
            bad("algo", f"unknown algorithm; allowed: {list(ALGORITHMS)}")
        for name in ("total_timesteps", "seed", "eval_freq", "checkpoint_freq", "verbose"):
            v = getattr(self, name)
            if not _is_int(v) or v < 0:
                bad(name, "must be an integer >= 0")
        for name in ("n_steps", "n_epochs", "eval_episodes", "buffer_size", "train_freq", "gradient_steps",
                     "torch_threads"):
            v = getattr(self, name)
            if not _is_int(v) or v < 1:
                bad(name, "must be an integer >= 1")
        if not _is_int(self.learning_starts) or self.learning_starts < 0:
            bad("learning_starts", "must be an integer >= 0")
        for name in ("num_envs", "batch_size"):
            v = getattr(self, name)
            if v is not None and (not _is_int(v) or v < 1):
                bad(name, "must be an integer >= 1 or None")
        if self.learning_rate is not None and (not _is_num(self.learning_rate) or self.learning_rate <= 0):
            bad("learning_rate", "must be a number > 0 or None")
        for name in ("gamma", "gae_lambda"):
            v = getattr(self, name)
            if not _is_num(v) or not 0 < v <= 1:
                bad(name, "must be in (0, 1]")
        for name in ("clip_range", "vf_coef", "max_grad_norm", "clip_obs", "tracking_sigma", "smooth_sigma"):
            v = getattr(self, name)
            if not _is_num(v) or v <= 0:
                bad(name, "must be a number > 0")
        for name in ("ent_coef", "action_noise", "tracking_reward", "chatter_penalty", "residual_penalty",
                     "obs_error_integral", "obs_fine_error", "smooth_temporal", "smooth_spatial",
                     "mean_action_penalty", "action_rate_limit"):
            v = getattr(self, name)
            if not _is_num(v) or v < 0:
                bad(name, "must be a number >= 0")
        if isinstance(self.action_filter_order, bool) or self.action_filter_order not in (1, 2):
            bad("action_filter_order", "must be 1 or 2 (low-pass stages of action_time_constant each)")
        if not _is_num(self.residual_accel_scale) or self.residual_accel_scale <= 0:
            bad("residual_accel_scale", "must be a number of m/s^2 > 0")
        if not _is_num(self.tau) or not 0 < self.tau <= 1:
            bad("tau", "must be in (0, 1]")
        if self.init_policy is not None and (not isinstance(self.init_policy, str) or not self.init_policy):
            bad("init_policy", "must be a policy folder or set (a path) or None")
        if self.target_kl is not None and (not _is_num(self.target_kl) or self.target_kl <= 0):
            bad("target_kl", "must be a number > 0 or None")
        if self.max_wall_s is not None and (not _is_num(self.max_wall_s) or self.max_wall_s <= 0):
            bad("max_wall_s", "must be a number of seconds > 0 or None")
        if self.stop_rmse is not None and (not _is_num(self.stop_rmse) or self.stop_rmse <= 0 or not self.eval_freq):
            bad("stop_rmse", "must be a number of metres > 0 (with eval_freq > 0) or None")
        if self.log_std_init is not None and not _is_num(self.log_std_init):
            bad("log_std_init", "must be a finite number or None")
        if (not isinstance(self.net_arch, (list, tuple)) or not self.net_arch
                or not all(_is_int(h) and 1 <= h <= 65_536 for h in self.net_arch)):
            bad("net_arch", "must be a non-empty list of layer widths in [1, 65536]")
        self.net_arch = list(self.net_arch)
        if not _is_int(self.sde_sample_freq) or self.sde_sample_freq == 0 or self.sde_sample_freq < -1:
            bad("sde_sample_freq", "must be -1 or an integer >= 1")
        for name in ("residual", "norm_obs", "norm_reward", "progress_bar", "tensorboard", "use_sde",
                     "keep_evaluated_policies"):
            if not isinstance(getattr(self, name), bool):
                bad(name, "must be true or false")
        if not isinstance(self.task, str) or not self.task:
            bad("task", "must be a task name or a '+'-separated mix of task names")
        if not isinstance(self.output_dir, str) or not self.output_dir:
            bad("output_dir", "must be a non-empty path")
        if self.run_name is not None and not _is_safe_name(self.run_name):
            bad("run_name", f"must be None or one plain folder name ({_SAFE_NAME_RULE})")
        if self.run_name is None and not _is_safe_name(self.name):
            bad("task", f"gives the run folder name {self.name!r}, which is not {_SAFE_NAME_RULE}; set run_name")
        if self.select_by not in SELECT_BY:
            bad("select_by", f"must be one of {list(SELECT_BY)}")
        if self.select_by == "rmse_chatter":
            if (self.select_chatter_max is None or not _is_num(self.select_chatter_max)
                    or not self.select_chatter_max > 0):
                bad("select_chatter_max", "must be a chatter bound in rad/s > 0 with select_by='rmse_chatter'")
        elif self.select_chatter_max is not None:
            bad("select_chatter_max", "must be None unless select_by='rmse_chatter' (it would be ignored)")
        if self.action_bias not in ("zero", "hover"):
            bad("action_bias", "must be 'zero' or 'hover'")
        if self.action_mode not in ("rotors", "wrench", "rates", "accel", "residual", "residual_accel"):
            bad("action_mode", "must be 'rotors', 'wrench' or 'rates', or with residual=True 'rotors' or 'accel'")
        if self.action_mode in ("residual", "residual_accel"):  # normalise: the flag is the one source of truth
            self.residual, self.action_mode = True, ("accel" if self.action_mode == "residual_accel" else "rotors")
        if self.action_mode == "accel" and not self.residual:
            bad("action_mode", "'accel' is a residual's target: it needs residual=True")
        if self.residual and self.action_mode in ("wrench", "rates"):
            bad("action_mode", f"a residual corrects 'rotors' or 'accel', not {self.action_mode!r}")
        if self.chatter_penalty > 0 and not self.residual and self.action_mode in ("wrench", "rates"):
            bad("chatter_penalty", "needs rotor-speed actions (action_mode 'rotors' or residual=True), "
                                   f"not {self.action_mode!r}")
        for name in ("smooth_temporal", "smooth_spatial", "mean_action_penalty"):
            if getattr(self, name) > 0 and self.algo != "ppo":
                bad(name, f"is a PPO loss term (train.smooth_ppo); algo is {self.algo!r}")
        if self.smooth_samples is not None:
            if not _is_int(self.smooth_samples) or self.smooth_samples < 1:
                bad("smooth_samples", "must be an integer >= 1 or None")
            if self.smooth_temporal == self.smooth_spatial == self.mean_action_penalty == 0:
                bad("smooth_samples", "needs a smoothness term (smooth_temporal, smooth_spatial or "
                                      "mean_action_penalty > 0)")
        if self.residual_penalty > 0 and not self.residual:
            bad("residual_penalty", "needs residual=True (it penalises the residual action)")
        if not isinstance(self.task_options, dict) or not all(isinstance(v, dict) for v in self.task_options.values()):
            bad("task_options", "must be a dict {task_name: {option: value}}")
        parts = self.tasks
        for part in parts:
            base, _, label = part.partition("@")
            if "@" in part and not (base and label.isidentifier()):
                bad("task", f"part {part!r}: a labelled part is 'task@label', its label letters, digits and '_', "
                            "not starting with a digit (e.g. 'waypoints@again')")
        if len(set(parts)) < len(parts):
            bad("task", f"repeats a part ({self.task!r}); label the repeats, e.g. 'random+random@hard'")
        unknown = (set(self.task_options) - set(parts) - {self.task_of(t) for t in parts}
                   - ({self.eval_task} if self.eval_task else set()))
        if unknown:
            bad("task_options", f"has options for tasks not used: {sorted(unknown)}")
        if (not isinstance(self.task_env, dict) or not all(isinstance(v, dict) for v in self.task_env.values())
                or set(self.task_env) - set(self.tasks)
                or any(set(v) - set(TASK_ENV_KEYS) for v in self.task_env.values())):
            bad("task_env", f"must be a dict {{task in the mix: {{key: value}}}} with keys in {list(TASK_ENV_KEYS)}")
        if not isinstance(self.env_options, dict):
            bad("env_options", "must be a dict of QuadAGDI-v0 keyword arguments")
        clash = set(self.env_options) & {"task", "task_options", "wind", "randomize", "action_mode",
                                         "reference_controller", "residual_scale", "residual_accel_scale", "initial_noise",
                                         "episode_length", "action_time_constant", "action_filter_order",
                                         "action_rate_limit"}
        if clash:
            bad("env_options", f"must not repeat fields of TrainConfig {sorted(clash)}")
        r = self.resolved_values()
        if r["batch_size"] > r["num_envs"] * self.n_steps and self.algo == "ppo":
            bad("batch_size", f"must be <= num_envs * n_steps = {r['num_envs'] * self.n_steps} for PPO")
        if self.smooth_samples is not None and self.smooth_samples > r["batch_size"]:
            bad("smooth_samples", f"must be <= the minibatch, batch_size = {r['batch_size']}")
        if self.seed + self.total_timesteps + r["num_envs"] >= VALIDATION_SEED_BASE:
            bad("seed", f"seed + total_timesteps + num_envs must stay below {VALIDATION_SEED_BASE} "
                        "(training seeds are disjoint from validation/test seeds)")
        if len(self.tasks) > r["num_envs"]:
            bad("num_envs", f"must be >= the number of tasks in the mix ({len(self.tasks)})")
        # The env's own validation (tasks, wind, randomization, rates ...), naming its field.

        for name, kwargs in [("task", k) for k in self.env_kwargs_list()] + [("eval_task", self.eval_env_kwargs())]:
            try:
                EnvConfig(**kwargs)
            except (ValueError, TypeError) as e:
                raise ValueError(f"TrainConfig ({name} / env settings): {e}") from None

    # -- derived values -------------------------------------------------------------------
    @property
    def tasks(self) -> list[str]:
        """The parts of the mix, labels included ("random@hard")."""
        return [t.strip() for t in self.task.split("+")]

    @staticmethod
    def task_of(part: str) -> str:
        """The task a part of the mix flies: ``"random@hard"`` -> ``"random"``."""
        return part.partition("@")[0]

    def _task_options(self, part: str) -> dict:
        return dict(self.task_options.get(part, self.task_options.get(self.task_of(part), {})))

    def resolved_values(self) -> dict:
        d = _ALGO_DEFAULTS[self.algo]
        n = self.num_envs if self.num_envs is not None else d["num_envs"]
        bs = d["batch_size"] if self.algo != "ppo" else min(d["batch_size"], n * self.n_steps)
        return {
            "num_envs": n,
            "batch_size": self.batch_size if self.batch_size is not None else bs,
            "learning_rate": self.learning_rate if self.learning_rate is not None else d["learning_rate"],
            "log_std_init": self.log_std_init if self.log_std_init is not None else (-1.5 if self.residual else 0.0),
        }

    @property
    def env_observation_size(self) -> int:
        """The env's observation size for this config (before any augmenter): the env's own
        rule (``EnvConfig.observation_size``), the same for every task part of a mix."""
        return EnvConfig(**self.env_kwargs_list()[0]).observation_size

    @property
    def name(self) -> str:
        if self.run_name:
            return self.run_name
        task = self.task.replace("+", "-").replace("@", "_")
        return f"{self.algo}_{task}{'_residual' if self.residual else ''}_s{self.seed}"

    def _env_common(self) -> dict:
        kw = dict(self.env_options)
        accel = self.residual and self.action_mode == "accel"
        kw.update(
            action_mode=("residual_accel" if accel else "residual") if self.residual else self.action_mode,
            residual_scale=self.residual_scale,
            reference_controller=self.reference_controller,
        )
        if accel:  # only then: other runs' env kwargs stay as they were
            kw["residual_accel_scale"] = self.residual_accel_scale
        if self.action_time_constant:  # only when on: older runs' env kwargs stay as they were
            kw["action_time_constant"] = self.action_time_constant
        if self.action_filter_order != 1:
            kw["action_filter_order"] = self.action_filter_order
        if self.action_rate_limit:  # only when on, like the low-pass
            kw["action_rate_limit"] = self.action_rate_limit
        return kw

    def env_kwargs_list(self) -> list[dict]:
        """``QuadAGDI-v0`` kwargs of each task part of the training batch."""
        out = []
        for t in self.tasks:
            kw = self._env_common()
            kw.update(task=self.task_of(t), task_options=self._task_options(t), wind=self.wind,
                      randomize=self.randomize, initial_noise=self.initial_noise,
                      episode_length=self.episode_length)
            kw.update(self.task_env.get(t, {}))
            out.append(kw)
        return out

    def env_split(self) -> list[int]:
        """Number of envs of each task part (as even as possible, in task order)."""
        n, k = self.resolved_values()["num_envs"], len(self.tasks)
        return [n // k + (1 if j < n % k else 0) for j in range(k)]

    def eval_env_kwargs(self) -> dict:
        """``QuadAGDI-v0`` kwargs of the validation env."""
        t = self.eval_task or self.tasks[0]
        kw = self._env_common()
        kw.update(
            task=self.task_of(t),
            task_options=self._task_options(t),
            wind=self.wind if _same(self.eval_wind) else self.eval_wind,
            randomize=self.randomize if _same(self.eval_randomize) else self.eval_randomize,
            initial_noise=self.initial_noise if self.eval_initial_noise is None else self.eval_initial_noise,
            episode_length=self.eval_episode_length if self.eval_episode_length is not None else
            (self.episode_length if self.eval_task is None else None),
        )
        return kw

    # -- sections -------------------------------------------------------------------------
    @classmethod
    def section_fields(cls, section: str) -> list[str]:
        """The names of the fields in ``section`` (one of ``SECTIONS``), in declaration order."""
        if section not in SECTIONS:
            raise ValueError(f"TrainConfig section {section!r}: unknown; allowed: {list(SECTIONS)}")
        return [f.name for f in dataclasses.fields(cls) if f.metadata["section"] == section]

    def section(self, section: str) -> dict:
        """This config's values of one section, e.g. ``config.section("reward")``."""
        return {name: getattr(self, name) for name in self.section_fields(section)}

    # -- (de)serialisation ---------------------------------------------------------------
    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self, path) -> None:

        write_json(path, self.to_dict(), "training config", indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        if not isinstance(d, dict):
            raise ValueError(f"TrainConfig.from_dict needs a dict, got {type(d).__name__}")
        allowed = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - allowed)
        if unknown:
            raise ValueError(f"TrainConfig: unknown field(s) {unknown}; allowed: {sorted(allowed)}")
        return cls(**d)

    @classmethod
    def from_json(cls, path) -> "TrainConfig":
        return load_config(path)

    def replace(self, **changes) -> "TrainConfig":
        d = self.to_dict()
        d.update(changes)
        return TrainConfig.from_dict(d)


def _same(v) -> bool:
    return isinstance(v, str) and v == "same"


def load_config(path, allow_imports=()) -> TrainConfig:
    """``TrainConfig`` from a ``config.json``; a missing, oversized, non-regular or corrupt file
    raises naming it. Its ``reference_controller`` must name a registered controller (a legacy
    path equal to a registered target becomes that name): a file names no code to import,
    unless its module is in ``allow_imports`` (``--allow-import``; :func:`quad_gym.plugins.name_from_file`)."""

    path = Path(path)
    d = read_json(path, "training config")
    if isinstance(d, dict) and "reference_controller" in d:
        d = dict(d, reference_controller=plugins.name_from_file(
            plugins.CONTROLLERS, d["reference_controller"], f"training config {path}", "reference_controller",
            allow_imports))
    try:
        return TrainConfig.from_dict(d)
    except ValueError as e:
        raise ValueError(f"training config {path}: {e}") from None

# ---------------------------------------------------------------------------------------
# The in-training selection key
# ---------------------------------------------------------------------------------------
# Which validation evaluation's model a run keeps as its best (``TrainConfig.select_by``).
#
# This is the choice made *during* training, on the one validation task (``eval_task``). To choose
# after training among every evaluation's policy on several bench scenarios at once, see
# :mod:`bench.select` (``quad-gym select``).
#
# One rule, shared by the training-time validation callback (:mod:`train.train`, which saves
# ``best_policy.*``) and the sweep summary (:mod:`train.sweep`), so both name the same evaluation.
# :func:`selection_score` maps one ``evaluations.csv`` row to a key; lower is better, and a new
# evaluation replaces the best only when its key is strictly lower (ties keep the earlier model).
#
# * ``"return"``: the highest mean return.
# * ``"rmse"``: the fewest crashes, then the lowest position RMSE. A residual's return falls with
#   its action penalties even while it tracks better, so return would keep the earliest model.
# * ``"rmse_chatter"``: the fewest crashes, then the evaluations whose mean rotor chatter
#   (rad/s, :func:`quad_gym.metrics.chatter`, the bench's metric) is at most ``select_chatter_max``,
#   among them the lowest position RMSE; an evaluation over the bound ranks behind every one within
#   it, by how far it is over. An RMSE-only choice keeps a run's lowest-error checkpoint even where
#   it chatters several times more than the controller it corrects; with this rule it keeps the
#   lowest-error checkpoint that stays quiet enough. (A residual run's first evaluation, at step 0,
#   is the reference controller itself, so a bound above its chatter always leaves a candidate.)
def _finite_or_inf(x) -> float:
    x = float(x)
    return x if math.isfinite(x) else math.inf


def selection_score(row: dict, select_by: str, chatter_max: float | None = None) -> tuple:
    """Key of one validation row (``mean_return``, ``crash_rate``, ``position_rmse`` and, for
    ``"rmse_chatter"``, ``chatter``); lower is better. A missing or non-finite chatter counts
    as over the bound (a row written before this column existed is never preferred for it)."""
    if select_by == "rmse":
        return (row["crash_rate"], 0.0, _finite_or_inf(row["position_rmse"]))
    if select_by == "rmse_chatter":
        if chatter_max is None:
            raise ValueError("selection_score: select_by='rmse_chatter' needs chatter_max (rad/s > 0)")
        over = max(0.0, _finite_or_inf(row.get("chatter", math.nan)) - chatter_max)
        return (row["crash_rate"], over, _finite_or_inf(row["position_rmse"]))
    if select_by == "return":
        return (-row["mean_return"], 0.0, 0.0)
    raise ValueError(f"selection_score: select_by must be one of {list(SELECT_BY)}, got {select_by!r}")


def best_row(rows, select_by: str, chatter_max: float | None = None):
    """The row a run keeps (the first of equally scored ones, as the callback keeps it); None if no rows."""
    best, best_key = None, None
    for r in rows:
        k = selection_score(r, select_by, chatter_max)
        if best_key is None or k < best_key:
            best, best_key = r, k
    return best
