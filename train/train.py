"""Train a policy on ``QuadAGDI-v0`` with stable-baselines3 (PPO, SAC or TD3), top to bottom.

    python -m train.train --algo ppo --task random+hover --initial-noise 0.5 --timesteps 5e6
    python -m train.train --residual --task helix --wind moderate_turbulence --randomize uniform15
    python -m train.train --resume runs/ppo_random_s0          # continue from the last checkpoint
    python -m train.train --config train/policies/ppo_tracking/config.json   # repeat a run

(``quad-gym train ...`` is the same entry point, :func:`main`.) One run writes, in
``<output_dir>/<run_name>/``:

* ``config.json`` (the :class:`~train.config.TrainConfig`; repeat the run with ``--config``),
  ``run_info.json`` (library versions, status, timings);
* ``model.zip`` + ``vecnormalize.pkl``: the final policy and its observation statistics
  (also written when training is interrupted by Ctrl-C or crashes: ``try/finally``);
* ``best_model.zip`` + ``best_vecnormalize.pkl``: the best validation evaluation;
* ``checkpoints/last.zip`` (+ ``last_vecnormalize.pkl``, ``last_replay_buffer.pkl`` for
  SAC/TD3): the state ``--resume`` continues from;
* ``evaluations.csv`` and ``curve.png`` (validation learning curve), ``tb/`` (TensorBoard).

Steps: (1) seeds and threads; (2) the batched env through the SB3 adapter, VecMonitor and
VecNormalize; (3) the model (residual: zero-initialised output, so it starts as AGDI);
(4) a callback that evaluates on held-out validation seeds and checkpoints; (5) learn,
saving whatever happens; (6) the learning curve. Seeds: see :mod:`train.config`.
"""

from __future__ import annotations

import argparse
import csv
import json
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
    tracking-reward shaping, rotor-chatter penalty), VecNormalize."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from quad_gym.envs.vector_env import QuadAGDIVectorEnv

    from .obs_integral import ErrorIntegralVecEnv, augmenter_spec
    from .vec_env import ChatterPenaltyWrapper, QuadSB3VecEnv, TrackingRewardWrapper

    parts = [QuadAGDIVectorEnv(num_envs=n, **kw) for n, kw in zip(config.env_split(), config.env_kwargs_list())]
    venv = QuadSB3VecEnv(parts)
    spec = augmenter_spec(config)
    if spec:  # the error-integral observation (train.obs_integral), the same when the policy flies
        venv = ErrorIntegralVecEnv(venv, spec["error_integral"], spec["dt"])
    venv = VecMonitor(venv, info_keywords=("termination",))
    if config.tracking_reward > 0:  # optional shaping; VecMonitor above still logs the env's reward
        venv = TrackingRewardWrapper(venv, config.tracking_reward, config.tracking_sigma)
    if config.chatter_penalty > 0:  # optional penalty on rotor-command changes (anti-chatter)
        venv = ChatterPenaltyWrapper(venv, config.chatter_penalty)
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
        model = PPO("MlpPolicy", env, n_steps=config.n_steps, batch_size=r["batch_size"], n_epochs=config.n_epochs,
                    gae_lambda=config.gae_lambda, clip_range=config.clip_range, ent_coef=config.ent_coef,
                    vf_coef=config.vf_coef, max_grad_norm=config.max_grad_norm, target_kl=config.target_kl,
                    use_sde=config.use_sde, sde_sample_freq=config.sde_sample_freq,
                    policy_kwargs=dict(net_arch=dict(pi=config.net_arch, vf=config.net_arch),
                                       log_std_init=r["log_std_init"], activation_fn=th.nn.Tanh),
                    **common)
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
    """``<prefix>model.zip`` and ``<prefix>vecnormalize.pkl`` in ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    _atomic(model.save, folder / f"{prefix}model.zip")
    _atomic(env.save, folder / f"{prefix}vecnormalize.pkl")


def save_checkpoint(model, env, run_dir: Path) -> None:
    ck = run_dir / "checkpoints"
    ck.mkdir(parents=True, exist_ok=True)
    _atomic(model.save, ck / "last.zip")
    _atomic(env.save, ck / "last_vecnormalize.pkl")
    if hasattr(model, "replay_buffer") and model.replay_buffer is not None:
        _atomic(model.save_replay_buffer, ck / "last_replay_buffer.pkl")
    (ck / "last.json").write_text(json.dumps({"num_timesteps": int(model.num_timesteps), "time": time.time()}) + "\n")


# ---------------------------------------------------------------------------------------
# (4) validation and checkpoints during training
# ---------------------------------------------------------------------------------------
def _callback_class():
    from stable_baselines3.common.callbacks import BaseCallback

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
            self.best = (np.inf, np.inf)
            if self.csv.exists():  # resumed: the best so far
                with open(self.csv) as f:
                    rows = list(csv.DictReader(f))
                if rows:
                    self.best = min(self.score({k: float(v) for k, v in r.items()}) for r in rows)
            self.next_eval = self.next_ckpt = None
            self.last_eval_at = None
            self.hit_wall_limit = False
            self.reached_stop_rmse = False

        def _on_training_start(self) -> None:
            c, t = self.config, self.model.num_timesteps
            if c.eval_freq and t == 0:
                self.evaluate()  # the initial policy (a residual run: exactly the reference controller)
            self.next_eval = (t // c.eval_freq + 1) * c.eval_freq if c.eval_freq else None
            self.next_ckpt = (t // c.checkpoint_freq + 1) * c.checkpoint_freq if c.checkpoint_freq else None

        def score(self, row) -> tuple:
            """Lower is better: ``select_by="return"`` ranks by mean return, ``"rmse"`` by crash
            rate, then position RMSE (a residual's return falls with its action penalty even
            while it tracks better, so return would keep the earliest model)."""
            if self.config.select_by == "rmse":
                rmse = row["position_rmse"]
                return (row["crash_rate"], rmse if np.isfinite(rmse) else np.inf)
            return (-row["mean_return"], 0.0)

        def act(self, obs):
            return self.model.policy.predict(self.train_env.normalize_obs(obs), deterministic=True)[0]

        def evaluate(self) -> dict:
            c = self.config
            seeds = range(VALIDATION_SEED_BASE, VALIDATION_SEED_BASE + c.eval_episodes)
            res = run_episodes(wrap_actor(self.act, augmenter_spec(c)), c.eval_env_kwargs(), seeds)
            s = summarize(res)
            row = {"timesteps": int(self.model.num_timesteps), "wall_s": round(time.time() - self.t_start, 2),
                   "mean_return": s["return"], "return_lo": s["return_ci95"][0], "return_hi": s["return_ci95"][1],
                   "crash_rate": s["crash_rate"], "mean_length": s["length"], "position_rmse": s["position_rmse"]}
            self.last_eval_at = row["timesteps"]
            new = not self.csv.exists()
            with open(self.csv, "a", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(row))
                if new:
                    w.writeheader()
                w.writerow(row)
            for k in ("mean_return", "crash_rate", "mean_length", "position_rmse"):
                self.logger.record(f"eval/{k}", row[k])
            if (c.stop_rmse is not None and row["crash_rate"] == 0 and np.isfinite(row["position_rmse"])
                    and row["position_rmse"] <= c.stop_rmse):
                self.reached_stop_rmse = True  # learning stops at the next step (train.presets: time to fly)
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
                save_checkpoint(self.model, self.train_env, self.run_dir)
            return True

    return EvalCheckpointCallback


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
def train(config: TrainConfig, resume: bool = False, overwrite: bool = False) -> Path:
    """Train per ``config``; returns the run folder. ``resume=True`` continues from its last
    checkpoint up to ``config.total_timesteps``. Whatever happens in learning, the model and
    normalisation learned so far are saved (``model.zip``, ``vecnormalize.pkl``)."""
    import torch as th
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecNormalize

    run_dir = Path(config.output_dir) / config.name
    if resume:
        if not (run_dir / "checkpoints" / "last.zip").exists():
            raise FileNotFoundError(f"--resume: no checkpoint in {run_dir / 'checkpoints'} (file last.zip)")
    elif run_dir.exists() and any(run_dir.iterdir()):
        if not overwrite:
            raise FileExistsError(f"run folder {run_dir} exists; pass resume=True (--resume) or overwrite=True (--overwrite)")
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    config.to_json(run_dir / "config.json")

    # (1) seeds and threads: same seed -> same run (single-threaded torch on the CPU).
    th.set_num_threads(config.torch_threads)
    set_random_seed(config.seed)

    # (2) env, (3) model — fresh, or the last checkpoint with its normalisation statistics.
    env = make_env(config)
    tb = str(run_dir / "tb") if config.tensorboard else None
    if resume:
        ck = run_dir / "checkpoints"
        env = VecNormalize.load(str(ck / "last_vecnormalize.pkl"), env.venv)
        model = _algo_class(config.algo).load(str(ck / "last.zip"), env=env, device="cpu", tensorboard_log=tb)
        if (ck / "last_replay_buffer.pkl").exists() and hasattr(model, "replay_buffer"):
            model.load_replay_buffer(str(ck / "last_replay_buffer.pkl"))
        model.set_random_seed(config.seed + model.num_timesteps)  # fresh episodes: seed + t + i
    else:
        model = make_model(config, env, tensorboard_log=tb)

    info = {"status": "running", "resumed_from": int(model.num_timesteps) if resume else None,
            "versions": _versions(), "start_time": time.time()}
    (run_dir / "run_info.json").write_text(json.dumps(info, indent=2) + "\n")

    # (4) validation + checkpoints, (5) learn; save whatever was learned.
    t_start = time.time()
    t0_steps = int(model.num_timesteps)
    callback = _callback_class()(config, run_dir, env, t_start)
    remaining = max(0, config.total_timesteps - model.num_timesteps)
    status = "crashed"
    try:
        if remaining > 0:
            model.learn(remaining, callback=callback, reset_num_timesteps=not resume, tb_log_name="run",
                        progress_bar=config.progress_bar)
        if config.eval_freq and remaining > 0 and model.num_timesteps != callback.last_eval_at:
            callback.evaluate()  # the final policy's validation numbers
        status = ("stopped_at_max_wall_s" if callback.hit_wall_limit else
                  "reached_stop_rmse" if callback.reached_stop_rmse else "completed")
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    finally:
        save_policy(model, env, run_dir)
        save_checkpoint(model, env, run_dir)
        wall = time.time() - t_start
        info.update(status=status, num_timesteps=int(model.num_timesteps), wall_s=round(wall, 2),
                    steps_per_s=round((model.num_timesteps - t0_steps) / max(wall, 1e-9), 1))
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
    p = argparse.ArgumentParser(prog="quad-gym train", description="Train a policy on QuadAGDI-v0 (stable-baselines3).")
    p.add_argument("--config", help="start from this config.json (other flags override it)")
    p.add_argument("--preset", help="start from a named preset (train.presets: hover-fast); other flags override it")
    p.add_argument("--seeds", type=int, metavar="N",
                   help="train N independently seeded runs of the config into one policy set folder (train.sets)")
    p.add_argument("--algo", choices=ALGORITHMS,
                   help="ppo (the tuned one: every shipped policy); sac and td3 run but are UNTUNED here "
                        "(defaults not tuned to fly this task; see train/README.md)")
    p.add_argument("--task", help="task or '+' mix, e.g. random+hover")
    p.add_argument("--wind", help="wind preset (quad_gym.wind.WIND_PRESETS) or 'none'")
    p.add_argument("--randomize", help="randomization preset, e.g. uniform15")
    p.add_argument("--residual", action="store_true", default=None, help="learn a residual on top of AGDI")
    p.add_argument("--action-mode", dest="action_mode", choices=("rotors", "wrench"))
    p.add_argument("--timesteps", dest="total_timesteps", type=lambda s: int(float(s)))
    p.add_argument("--seed", type=int)
    p.add_argument("--num-envs", dest="num_envs", type=int)
    p.add_argument("--initial-noise", dest="initial_noise", type=float)
    p.add_argument("--episode-length", dest="episode_length", type=float)
    p.add_argument("--eval-task", dest="eval_task")
    p.add_argument("--eval-episode-length", dest="eval_episode_length", type=float)
    p.add_argument("--eval-freq", dest="eval_freq", type=lambda s: int(float(s)))
    p.add_argument("--output", dest="output_dir", help="parent folder of the run folder (default runs/)")
    p.add_argument("--name", dest="run_name", help="run folder name")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="any TrainConfig field, VALUE as JSON (e.g. --set net_arch=[128,128])")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue RUN_DIR from its last checkpoint")
    p.add_argument("--overwrite", action="store_true", help="replace an existing run folder")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def config_from_args(args) -> TrainConfig:
    if args.resume:
        base = load_config(Path(args.resume) / "config.json").to_dict()
        base["output_dir"] = str(Path(args.resume).parent)
        base["run_name"] = Path(args.resume).name
    elif args.config:
        base = load_config(args.config).to_dict()
    else:
        base = {}
    if args.preset:
        from .presets import preset

        base.update(preset(args.preset))
    for key in ("algo", "task", "wind", "randomize", "residual", "action_mode", "total_timesteps", "seed", "num_envs",
                "initial_noise", "episode_length", "eval_task", "eval_episode_length", "eval_freq", "output_dir",
                "run_name"):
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


def main(argv=None) -> int:
    """``quad-gym train`` / ``python -m train.train``: returns 0, 2 on a bad config, 130 on Ctrl-C."""
    args = build_parser().parse_args(argv)
    from .sets import is_set, run_seeds, train_set

    n_set = None
    try:
        if args.resume and is_set(args.resume):  # a policy set: finish / continue every run
            meta = json.loads((Path(args.resume) / "set.json").read_text())
            base = TrainConfig.from_dict(meta["config"])
            config = base.replace(seed=meta["seeds"][0], output_dir=str(Path(args.resume).parent),
                                  run_name=Path(args.resume).name)
            n_set = len(meta["seeds"])
        else:
            config = config_from_args(args)
            if args.seeds is not None:
                n_set = args.seeds
        if n_set is not None:
            run_seeds(config, n_set)  # validates the count
    except (ValueError, FileNotFoundError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        if n_set is not None:
            run_dir = train_set(config, n_set, resume=bool(args.resume), overwrite=args.overwrite)
        else:
            run_dir = train(config, resume=bool(args.resume), overwrite=args.overwrite)
    except KeyboardInterrupt:
        print(f"interrupted; saved to {Path(config.output_dir) / config.name}", file=sys.stderr)
        return 130
    except (FileExistsError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"saved run to {run_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
