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

import csv
import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from .callbacks import deterministic_action, progress_enabled, steps_to_run
from .callbacks import eval_callback_class as _callback_class
from .callbacks import progress_class as _progress_class
from .config import TrainConfig

__all__ = ["train", "main", "make_env", "make_model", "zero_init_residual", "deterministic_action"]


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


def main(argv=None) -> int:
    """``quad-gym train`` (:func:`train.cli.main`, the command line generated from TrainConfig)."""
    from .cli import main as cli_main

    return cli_main(argv)


if __name__ == "__main__":
    sys.exit(main())
