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
  architecture, observation statistics; :mod:`train.inference.policy`, no pickle), also written when
  training is interrupted by Ctrl-C / SIGTERM or crashes (``try/finally``);
* ``best_policy.*``, ``best_obs_norm.json``: the best validation evaluation;
* ``checkpoints/last_policy.*``, ``last_obs_norm.json`` (with the reward statistics),
  ``last_state.safetensors`` (optimizers, counters) and, for SAC/TD3,
  ``last_replay_buffer.safetensors``: the state ``--resume`` continues from (no pickle:
  :mod:`train.safe_state`; legacy ``last.zip`` checkpoints need ``--trust-pickle``);
* ``evaluations.csv`` and ``curve.png`` (validation learning curve), ``tb/`` (TensorBoard);
* with ``keep_evaluated_policies``: ``evaluated/step_<steps>_policy.*``, the policy of every
  validation evaluation (``quad-gym select``, :mod:`bench.select`, chooses among them afterwards).

Steps: (1) seeds and threads; (2) the batched env through the SB3 adapter, VecMonitor and
VecNormalize; (3) the model (residual: zero-initialised output, so it starts as AGDI; or a
warm start, ``init_policy``: :mod:`train.warm_start`); (4) a callback that evaluates on
held-out validation seeds and checkpoints; (5) learn, saving whatever happens; (6) the
learning curve. Seeds: see :mod:`train.config`.
"""

from __future__ import annotations

import json
import platform
import shutil
import time
from pathlib import Path
import signal
import threading

import numpy as np
import gymnasium

from quad_gym import safe_io

from .callbacks import _callback_class, _progress_class, plot_curve, progress_enabled, steps_to_run
from .checkpoints import _load_legacy_checkpoint, check_checkpoint, restore_checkpoint, save_checkpoint, save_policy
from .config import TrainConfig
from .model import make_env, make_model, zero_init_residual
from .run_folder import (CHECKPOINT_POLICY, LEGACY_CHECKPOINT, RUN_INFO_FILE, RUN_MARKER,
                         STAGES_FILE)
from .set_folder import (DONE_STATUSES, has_checkpoint, refresh_set_config, run_seeds, run_status, set_name,
                         write_set_file)
from .warm_start import check_init_policy, inherited_stages, init_source, warm_start
from .inference.policy import refuse_pickle

__all__ = ["train", "train_set", "make_env", "make_model", "zero_init_residual"]


def _versions() -> dict:
    import stable_baselines3  # SB3 (the rl extra): only when this path runs
    import torch  # torch (the rl extra): only when this path runs

    return {"python": platform.python_version(), "numpy": np.__version__, "torch": torch.__version__,
            "stable_baselines3": stable_baselines3.__version__, "gymnasium": gymnasium.__version__,
            "platform": platform.platform()}


# ---------------------------------------------------------------------------------------
# the run
# ---------------------------------------------------------------------------------------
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
        safe_io.write_json(marker, {"quad_gym_run": 1, "created": time.time()}, "run marker")


class _TermAsInterrupt:
    """While active (main thread only), SIGTERM raises :class:`Terminated` like Ctrl-C's KeyboardInterrupt."""

    def __enter__(self):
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
        if self.previous is not None:
            signal.signal(signal.SIGTERM, self.previous)
        return False


def _record_stage(run_dir: Path) -> None:
    """Before a resume overwrites them: append the finished stage's config and run info to ``stages.jsonl``."""
    info = run_dir / "run_info.json"
    _append_stages(run_dir, [{"config": safe_io.read_json(run_dir / "config.json", "training config"),
                              "run_info": safe_io.read_json(info, "run info file") if info.exists() else None}])


def _append_stages(run_dir: Path, stages: list) -> None:
    with safe_io.open_append(run_dir / STAGES_FILE, "stages file") as f:
        f.write("".join(json.dumps(st, sort_keys=True) + "\n" for st in stages))


def _write_run_info(run_dir: Path, info: dict) -> None:
    safe_io.write_json(run_dir / RUN_INFO_FILE, info, "run info file", indent=2)


def train(config: TrainConfig, resume: bool = False, overwrite: bool = False, trust_pickle: bool = False) -> Path:
    """Train per ``config``; returns the run folder. ``resume=True`` continues from its last
    checkpoint up to ``config.total_timesteps`` (a legacy pickle checkpoint only with
    ``trust_pickle=True``). Whatever happens in learning (Ctrl-C, SIGTERM, a crash), the model
    and normalisation learned so far are saved and ``run_info.json`` gets the final status."""
    import torch as th  # torch (the rl extra): only when this path runs
    from stable_baselines3.common.utils import set_random_seed  # SB3 (the rl extra): only when this path runs


    t_call, cpu_call = time.perf_counter(), time.process_time()
    output_dir = Path(config.output_dir)
    if output_dir.exists() and not output_dir.is_dir():
        raise FileExistsError(f"--output {output_dir} is a file, not a folder (the parent folder of run folders)")
    run_dir = output_dir / config.name
    ck = run_dir / "checkpoints"
    legacy = False
    source = None  # a warm start's source policy, checked before any folder is made (a resume ignores it)
    if config.init_policy and not resume:
        source = check_init_policy(config)
    if resume:
        safe_io.recover_folder(ck)  # a checkpoint swap cut short: the previous checkpoint comes back
        check_checkpoint(ck)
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

            warm_start(model, env, source)
            _append_stages(run_dir, inherited_stages(config.init_policy))  # a fresh folder: the file starts here
    if resume:
        model.set_random_seed(config.seed + model.num_timesteps)  # fresh episodes: seed + t + i
        _record_stage(run_dir)  # only now: a refused resume leaves the run's files as they were
        config.to_json(run_dir / "config.json")
        refresh_set_config(output_dir, config.name)  # a run of a set: its set.json says what the runs are now

    info = {"status": "running", "resumed_from": int(model.num_timesteps) if resume else None,
            "versions": _versions(), "start_time": time.time()}
    _write_run_info(run_dir, info)

    # (4) validation + checkpoints, (5) learn; save whatever was learned.
    t_start = time.time()
    setup_s = time.perf_counter() - t_call  # folder, env and model construction (numba-compiled kernels load here)
    t0_steps = int(model.num_timesteps)
    callback = _callback_class()(config, run_dir, env, t_start)
    remaining = max(0, config.total_timesteps - model.num_timesteps)
    callbacks = [callback]
    if progress_enabled(config) and remaining > 0:
        callbacks.append(_progress_class()(steps_to_run(config, remaining)))
    status, failure = "crashed", None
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
        except OSError as e:  # a write failed (a full disk, a refused link): the run failed, the reason kept
            status, failure = "failed", f"{type(e).__name__}: {e}"
            raise
        finally:
            try:
                save_policy(model, env, run_dir)
                save_checkpoint(model, env, run_dir)
            except OSError as e:  # the first failure is the reason; this one follows from it, or is it
                status = "failed"
                failure = failure or f"saving the final policy or checkpoint: {type(e).__name__}: {e}"
                failure_error = e
            else:
                failure_error = None
            callback.close()
            wall = time.time() - t_start
            info.update(status=status, num_timesteps=int(model.num_timesteps), wall_s=round(wall, 2),
                        steps_per_s=round((model.num_timesteps - t0_steps) / max(wall, 1e-9), 1),
                        setup_s=round(setup_s, 4), time_split_s=callback.time_split(),
                        cpu_s=round(time.process_time() - cpu_call, 2))
            if failure is not None:
                info["failure"] = failure
            _write_run_info(run_dir, info)
            env.close()
    if failure_error is not None:
        raise failure_error
    # (6) learning curve
    plot_curve(run_dir)
    return run_dir


def train_set(config: TrainConfig, n: int, resume: bool = False, overwrite: bool = False, train_fn=None,
              trust_pickle: bool = False) -> Path:
    """Train ``n`` seeded runs of ``config`` one after the other into one set folder; returns it.

    ``resume=True`` continues every run that has a checkpoint and starts the others (a set
    interrupted half way is finished by the same command with ``--resume``)."""
    train_fn = train_fn or train
    seeds = run_seeds(config, n)
    name = set_name(config, n)
    set_dir = Path(config.output_dir) / name
    runs = [f"seed{s}" for s in seeds]
    set_dir.mkdir(parents=True, exist_ok=True)
    meta = {"name": name, "config": config.replace(run_name=None, output_dir=".").to_dict(), "seeds": seeds,
            "runs": runs}
    write_set_file(set_dir, meta)
    for k, (s, run) in enumerate(zip(seeds, runs)):
        c = config.replace(seed=s, output_dir=str(set_dir), run_name=run)
        if config.init_policy:  # warm start: run k from run k of a source set (train.warm_start)
            c = c.replace(init_policy=init_source(config.init_policy, k, n))
        info = set_dir / run / RUN_INFO_FILE
        if resume and info.exists() and run_status(info) in DONE_STATUSES:
            continue  # finished (all steps, or stopped at stop_rmse): nothing to resume
        has_ckpt = has_checkpoint(set_dir / run)
        kw = {"trust_pickle": True} if trust_pickle else {}
        train_fn(c, resume=resume and has_ckpt, overwrite=overwrite or (resume and not has_ckpt), **kw)
    return set_dir
